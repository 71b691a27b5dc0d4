//! LiDAR odometry: how far the rig has moved, from its own point windows.
//!
//! The drift monitor needs to know when the view in front of the camera is
//! new ground (docs/measurements/lcecd.md, *On a continuous drive*): a
//! scene's slope offset persists for metres of travel, while the image
//! signature calls a frame new after about one, so a road's correlated
//! offsets count many times over. `lcecd` has no wheel odometry or vehicle
//! bus, so it measures travel from the LiDAR windows it receives anyway.
//!
//! The method is KISS-ICP's (Vizzo et al., "KISS-ICP: In Defense of
//! Point-to-Point ICP", RA-L 2023) with two changes: each window is
//! downsampled on a voxel grid, predicted by constant velocity, and
//! registered to a local voxel map of the windows before it by Gauss–Newton
//! with a Geman–McClure kernel, within a correspondence distance that adapts
//! to how far the motions stray from their predictions; the map keeps at most
//! `max_points_per_voxel` points per voxel and forgets voxels beyond
//! `max_range_m`. The changes: residuals are point-to-*plane* (the plane of the
//! map points around the nearest one), see [`LidarOdometry::align`]'s note;
//! and a registration is held, weakly, to its constant-velocity prediction,
//! which decides the directions its points barely constrain ([`hold_to`]).
//! It registers windows as it is given them: `lcecd`'s supervisor deskews
//! each one first (`crate::deskew`) with the velocity measured between the
//! windows before, as KISS-ICP does, and again by the motion the first
//! registration measured, then registers it once more
//! ([`LidarOdometry::register_refined`]); where a window carries no times it
//! stays smeared along the motion (1 m in 0.1 s at 10 m/s), but consecutive
//! windows are smeared alike, and the monitor reads only how far apart
//! they are.
//!
//! Why it is written here: the one Rust port (`simple-icp` 0.2) panics when
//! its normal equations are singular (a window with no correspondences) and
//! prints to stdout, neither of which a daemon can have; the algorithm is a
//! page long and reuses nalgebra.

use std::collections::VecDeque;

use rustc_hash::{FxHashMap, FxHashSet};

use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Vector3, Vector6};
use rayon::prelude::*;
use thiserror::Error;

use crate::cloud::PointCloud;
use crate::deskew::RigVelocity;

/// Parameters of the registration (KISS-ICP's, scaled for a 100 m LiDAR).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryParams {
    /// Edge of the map's voxels (m); windows are downsampled at half and
    /// one and a half of it for the map and the registration.
    pub voxel_m: f64,
    /// Points nearer than this are the vehicle itself; farther than
    /// `max_range_m` too sparse to register.
    pub min_range_m: f64,
    pub max_range_m: f64,
    pub max_points_per_voxel: usize,
    /// Correspondence distance scale (m) until a motion has been seen.
    pub initial_threshold_m: f64,
    /// Deviations from the prediction below this (m) do not teach the threshold.
    pub min_motion_m: f64,
    pub max_iterations: usize,
    /// Gauss–Newton stops when a pose comes within this (m and rad) of the
    /// last, or of one of the few before (a cycle; see `LidarOdometry::align`).
    pub convergence: f64,
    /// Registration needs at least this many downsampled points.
    pub min_points: usize,
    /// How hard a registration is held to its prediction, relative to the
    /// best-constrained direction of its points (see [`hold_to`]); 0: not.
    pub prediction_weight: f64,
}

impl Default for OdometryParams {
    fn default() -> Self {
        Self {
            voxel_m: 0.5,
            min_range_m: 1.0,
            max_range_m: 100.0,
            max_points_per_voxel: 20,
            initial_threshold_m: 2.0,
            min_motion_m: 0.1,
            max_iterations: 50,
            convergence: 1e-4,
            min_points: 50,
            prediction_weight: 1e-3,
        }
    }
}

/// Why a window was not registered.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum OdometryError {
    #[error("{points} points left after downsampling, registration needs {needed}")]
    TooFewPoints { points: usize, needed: usize },
    #[error("{correspondences} of {points} points found a map point within {distance_m:.2} m: the motion is not constrained")]
    Unconstrained { correspondences: usize, points: usize, distance_m: f64 },
}

/// One registered window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// The rig's pose at this window in the frame of the last window
    /// registered: the window before, unless windows were lost between
    /// (a coasted pose is a guess, not a measurement to step from).
    pub delta: Isometry3<f64>,
    /// The rig's pose at this window in the odometry frame (see [`LidarOdometry::pose`]).
    pub pose: Isometry3<f64>,
    /// The map the pose was measured in: 1 for the odometry's first, one
    /// more each time it starts again. Poses of one map are measured from
    /// each other; between two, the travel is a guess (coasted through
    /// the windows lost, then held), so what places windows by their poses
    /// (`lcecd`'s calibration windows) must not mix maps.
    pub map: u64,
}

/// The estimator: feed it consecutive windows.
#[derive(Debug, Clone)]
pub struct LidarOdometry {
    params: OdometryParams,
    map: VoxelMap,
    /// The latest window's pose in the odometry frame (coasted, where it
    /// was lost).
    pose: Isometry3<f64>,
    /// The pose of the last window registered (or where the map started):
    /// what a caller's predictions, and each motion's delta, are from.
    registered: Isometry3<f64>,
    /// One window's step of the last motion measured (over the windows
    /// lost before it, if any): the constant-velocity prediction; `None`
    /// until a motion is measured (or a caller predicts one), when the rig
    /// is predicted standing and the prediction does not hold the
    /// registration ([`hold_to`]).
    velocity: Option<Isometry3<f64>>,
    threshold: AdaptiveThreshold,
    /// Windows lost in a row since the last one registered.
    lost_in_a_row: usize,
    /// Maps started, the current one among them ([`Motion::map`]).
    maps_started: u64,
}

/// Lost windows in a row the odometry coasts through at its last velocity,
/// its map kept (0.3 s at 10 Hz); after more, it no longer knows how the rig
/// moves: it holds the pose where the last coasted window left it and
/// starts its map again.
const MAX_COASTED_WINDOWS: usize = 3;

/// Points of a window that [`LidarOdometry::fitness`] reads: a fifth of a
/// Mid-70 window's ~1200, which chose the same prediction as all of them on
/// every gap of `crate::follow`'s tests, at a quarter of the cost (a sweep
/// of 31 turns 14–22 → 3–5 ms in the test build, 1.9 ms in release).
const FITNESS_POINTS: usize = 250;

/// Source points a task of [`LidarOdometry::align`]'s parallel search takes
/// at least: a Mid-70 window's ~1200 make four or five, enough for two
/// cores, each worth far more than handing it over.
const MIN_POINTS_PER_TASK: usize = 256;

impl LidarOdometry {
    pub fn new(params: OdometryParams) -> Self {
        Self {
            params,
            map: VoxelMap::default(),
            pose: Isometry3::identity(),
            registered: Isometry3::identity(),
            velocity: None,
            threshold: AdaptiveThreshold::default(),
            lost_in_a_row: 0,
            maps_started: 0,
        }
    }

    /// The rig's pose at the latest window, in the frame of the first. A
    /// window that fails to register is taken to lie one step of the last
    /// motion on, and the next one is registered against the map as it was
    /// (for up to [`MAX_COASTED_WINDOWS`] lost in a row; then the map starts
    /// again where the rig was last placed), so the travel of a gap is not
    /// lost. Until stop 39 the map started again at once from the pose before
    /// the gap: every lost window shortened the distance driven by a step
    /// (1 m at 10 m/s), and a Mid-70, whose consecutive 0.1 s windows see
    /// different petals of its pattern, could not register the next window
    /// against a map of one window and lost the rest of a drive.
    pub fn pose(&self) -> Isometry3<f64> {
        self.pose
    }

    /// The odometry predicting its first motion as `motion` (a window's
    /// pose in the frame of the one before), rather than none: where the
    /// rig's speed is known roughly, the first registration starts there,
    /// and is held to it where its points say little ([`hold_to`]).
    pub fn predicting(self, motion: Isometry3<f64>) -> Self {
        Self { velocity: Some(motion), ..self }
    }

    /// Whether the next window registered measures a step: the map holds
    /// windows before it (not so for the first, or after a restart).
    pub fn has_map(&self) -> bool {
        !self.map.is_empty()
    }

    /// Registers the next window. On an error the rig coasts
    /// ([`LidarOdometry::pose`]); points that are not finite or out of range
    /// are left out.
    pub fn register(&mut self, cloud: &PointCloud) -> Result<Motion, OdometryError> {
        self.register_refined(cloud, &[], |_| None)
    }

    /// Registers the next window as [`LidarOdometry::register`] does, then,
    /// where `refine` gives the window anew for the motion first measured
    /// (deskewed by it: `crate::follow`), registers that from the pose first
    /// found and maps it in the window's stead. Why twice: a window deskewed
    /// by the velocity of the windows before keeps whatever the rig's turn
    /// rate changed by since, and its registration turns that smear into a
    /// step to the side — the 3 m shuttle weaving to ±12° at up to 49°/s
    /// had its pairs placed up to 11 cm aside within a second, re-deskewed
    /// and registered again 2.2 cm (`crate::follow`'s tests), for a second
    /// registration that starts where the first ended. Where the refined
    /// window does not register, the first registration stands.
    ///
    /// `predicted`, where not empty, are poses the window may lie at in the
    /// frame of the last one registered, in place of the constant-velocity
    /// prediction (the last step once more); the registration starts from
    /// the one the map fits best ([`LidarOdometry::fitness`]). A caller that
    /// knows the windows' times predicts across windows it dropped, or that
    /// the odometry lost: `lcecd`'s core thread drops pairs while the worker
    /// calibrates, and predicted one step on where the rig had driven two or
    /// more, its odometry read 10–80 m/s on a 2 m/s weaving drive. Why
    /// several: across a gap the turn is what a prediction knows least
    /// (`crate::follow`).
    pub fn register_refined(
        &mut self,
        cloud: &PointCloud,
        predicted: &[Isometry3<f64>],
        refine: impl FnOnce(&Motion) -> Option<PointCloud>,
    ) -> Result<Motion, OdometryError> {
        let p = self.params;
        let (for_map, source) = self.downsampled(cloud);
        if source.len() < p.min_points {
            self.lose_the_window();
            return Err(OdometryError::TooFewPoints { points: source.len(), needed: p.min_points });
        }
        if self.map.is_empty() {
            self.lost_in_a_row = 0;
            self.maps_started += 1;
            self.registered = self.pose;
            self.map.add(&for_map, &self.pose, &p);
            return Ok(Motion { delta: Isometry3::identity(), pose: self.pose, map: self.maps_started });
        }
        let sigma = self.threshold.value(&p);
        let prediction = match predicted {
            [] => self.pose * self.velocity.unwrap_or_else(Isometry3::identity),
            [only] => self.registered * only,
            several => {
                // Scored side by side (a gap's sweep has up to 33), then the
                // first of the fittest taken, as one by one.
                let fitted: Vec<(f64, Isometry3<f64>)> = several
                    .par_iter()
                    .map(|delta| {
                        let pose = self.registered * delta;
                        (self.fitness(&source, &pose), pose)
                    })
                    .collect();
                fitted
                    .into_iter()
                    .reduce(|best, next| if next.0 > best.0 { next } else { best })
                    .expect("two predictions or more")
                    .1
            }
        };
        // A prediction from a measured motion holds the registration where the points do not.
        let held = (!predicted.is_empty() || self.velocity.is_some()).then_some(&prediction);
        let first = match self.align(&source, &prediction, held, sigma) {
            Ok(pose) => renormalised(pose),
            Err(error) => {
                self.lose_the_window();
                return Err(error);
            }
        };
        let map = self.maps_started;
        let refined =
            refine(&Motion { delta: self.registered.inverse() * first, pose: first, map }).and_then(|again| {
                let (for_map, source) = self.downsampled(&again);
                if source.len() < p.min_points {
                    return None;
                }
                let pose = self.align(&source, &first, held, sigma).ok()?;
                Some((renormalised(pose), for_map))
            });
        let (pose, for_map) = refined.unwrap_or((first, for_map));
        let windows = (self.lost_in_a_row + 1) as f64;
        self.lost_in_a_row = 0;
        self.threshold.learn(&(prediction.inverse() * pose), &self.params);
        let delta = self.registered.inverse() * pose;
        (self.pose, self.registered) = (pose, pose);
        // One window's step of the motion since the last registered.
        self.velocity = Some(RigVelocity::from_motion(&delta, windows).map_or(delta, |v| v.pose_after(1.0)));
        self.map.add(&for_map, &pose, &self.params);
        self.map.forget_beyond(&pose.translation.vector.into(), self.params.max_range_m);
        Ok(Motion { delta, pose, map })
    }

    /// How well the map fits `source` placed at `pose`: each point whose
    /// nearest map point lies within a voxel's edge counts 1 − (d/edge)².
    /// Point to point, unlike the registration: the ground's plane fits
    /// every turn of the rig about its vertical, its walls' points do not.
    /// Read on [`FITNESS_POINTS`] of them, evenly strided.
    fn fitness(&self, source: &[Point3<f64>], pose: &Isometry3<f64>) -> f64 {
        let reach = self.params.voxel_m;
        source
            .iter()
            .step_by(source.len().div_ceil(FITNESS_POINTS).max(1))
            .map(|point| pose * point)
            .filter_map(|moved| self.map.nearest(&moved, reach, reach).map(|near| (near - moved).norm_squared()))
            .map(|d2| 1.0 - d2 / (reach * reach))
            .sum()
    }

    /// `cloud`'s points within range, downsampled for the map and, coarser,
    /// for the registration.
    fn downsampled(&self, cloud: &PointCloud) -> (Vec<Point3<f64>>, Vec<Point3<f64>>) {
        let p = &self.params;
        let (min2, max2) = (p.min_range_m.powi(2), p.max_range_m.powi(2));
        let in_range: Vec<Point3<f64>> = cloud
            .points
            .iter()
            .map(|q| q.cast::<f64>())
            .filter(|q| (min2..=max2).contains(&q.coords.norm_squared()))
            .collect();
        let for_map = voxel_downsample(&in_range, 0.5 * p.voxel_m);
        let source = voxel_downsample(&for_map, 1.5 * p.voxel_m);
        (for_map, source)
    }

    /// A window that did not register: the rig coasts on a step, its map
    /// kept; past [`MAX_COASTED_WINDOWS`] in a row the motion and the map
    /// are forgotten, and the next window starts a map where the rig was
    /// last placed.
    fn lose_the_window(&mut self) {
        self.lost_in_a_row += 1;
        if self.lost_in_a_row <= MAX_COASTED_WINDOWS {
            self.pose = renormalised(self.pose * self.velocity.unwrap_or_else(Isometry3::identity));
        } else {
            self.map = VoxelMap::default();
            self.velocity = None;
            self.threshold = AdaptiveThreshold::default();
        }
    }

    /// Point-to-plane Gauss–Newton from `initial`: correspondences within
    /// 3σ, Geman–McClure weights of scale σ/3 (KISS-ICP's choices). Why
    /// planes, not KISS-ICP's points: a LiDAR whose rays repeat from window
    /// to window hits the ground and any wall along the motion at the same
    /// sensor coordinates wherever the rig is, so point-to-point pairs them
    /// with themselves and holds the rig still (on a synthetic Mid-360 drive
    /// at 10 m/s it measured 0.3 m for 11 m); a point's distance to the
    /// plane there does not change as the rig slides along it.
    ///
    /// It stops when the pose comes back within `convergence` of one of
    /// the last [`CYCLE_POSES`] it reached: of the last, when the steps
    /// have died away; of one before, when it cycles. Why the second: the
    /// correspondences, and so each step, are a function of the pose alone,
    /// so an iteration back at a pose it has been at goes round the same
    /// poses to the cap. Held to a prediction, a registration did so on two
    /// or three sets of nearest map points a few millimetres apart (in
    /// `cargo bench --bench odometry`'s weave, five of 24 to the cap of
    /// 50); each pose of such a cycle is the optimum of the correspondences
    /// of the one before, and none is better than the rest, so it returns
    /// the last, as the cap did.
    fn align(
        &self,
        source: &[Point3<f64>],
        initial: &Isometry3<f64>,
        held: Option<&Isometry3<f64>>,
        sigma: f64,
    ) -> Result<Isometry3<f64>, OdometryError> {
        let (max_distance, kernel, voxel_m) = (3.0 * sigma, sigma / 3.0, self.params.voxel_m);
        let mut planes = FxHashMap::default();
        let mut pose = *initial;
        let mut reached = VecDeque::from([pose]);
        for _ in 0..self.params.max_iterations {
            // The nearest map points, and the planes of voxels not met
            // before, searched in parallel: most of an iteration, and on
            // `lcecd`'s core thread the registration is what each pair waits
            // for. The sums below then run in the points' order as ever, so
            // a registration's every bit is what one thread computed.
            let nearest: Vec<Option<(Point3<f64>, Voxel)>> = source
                .par_iter()
                .with_min_len(MIN_POINTS_PER_TASK)
                .map(|point| {
                    let moved = pose * point;
                    self.map.nearest(&moved, voxel_m, max_distance).map(|target| (moved, voxel_of(&target, voxel_m)))
                })
                .collect();
            let unseen: FxHashSet<Voxel> =
                nearest.iter().flatten().map(|(_, voxel)| *voxel).filter(|voxel| !planes.contains_key(voxel)).collect();
            planes.par_extend(unseen.into_par_iter().map(|voxel| (voxel, self.map.plane_around(voxel))));
            let (mut jtj, mut jtr, mut correspondences) = (Matrix6::zeros(), Vector6::zeros(), 0);
            for (moved, voxel) in nearest.iter().flatten() {
                let Some((centre, normal)) = planes[voxel] else {
                    continue;
                };
                correspondences += 1;
                let residual = normal.dot(&(moved - centre));
                let weight = kernel.powi(2) / (kernel + residual * residual).powi(2);
                // d(residual)/d(translation, rotation) of a left perturbation.
                let j =
                    Vector6::from_iterator(normal.iter().copied().chain(moved.coords.cross(&normal).iter().copied()));
                jtj += j * j.transpose() * weight;
                jtr += j * residual * weight;
            }
            let unconstrained =
                || OdometryError::Unconstrained { correspondences, points: source.len(), distance_m: max_distance };
            if correspondences < self.params.min_points {
                return Err(unconstrained());
            }
            if let Some(prediction) = held {
                hold_to(prediction, &pose, self.params.prediction_weight, &mut jtj, &mut jtr);
            }
            let step = jtj.cholesky().ok_or_else(unconstrained)?.solve(&-jtr);
            let update = Isometry3::new(step.fixed_rows::<3>(0).into(), step.fixed_rows::<3>(3).into());
            pose = update * pose;
            if reached.iter().any(|before| twist(&(pose * before.inverse())).norm() < self.params.convergence) {
                break;
            }
            if reached.len() == CYCLE_POSES {
                reached.pop_back();
            }
            reached.push_front(pose);
        }
        Ok(pose)
    }
}

/// Adds to a registration's normal equations (`jtj`, `jtr`, of a left
/// perturbation of `pose`) a prior holding it to `prediction`: the twist
/// from the one to the other, weighted by `weight` times the largest
/// eigenvalue of the points' translation block, and of their rotation
/// block, alike in every direction. Why: a road with nothing beside it
/// in a Mid-70's 70° view constrains a 0.1 s window's step sideways only
/// by what lies ahead, and the registration slid: followed along the
/// synthetic scenes' roads at 10 m/s, the worst step of a 20 m drive was
/// 0.82 m off (median of 16 scenes; worst 3.7 m), held so 0.21 m (0.78);
/// at 20 m/s 1.37 → 0.20 m (docs/measurements/lcecd.md, *Held to its
/// prediction*). A
/// direction the points constrain moves as they say (at 1e-3 the prior
/// is a thousandth of their weight there), one they barely constrain
/// stays where the prediction put it. Heavier weights held the roads
/// better but not a weaving rig, whose sideways motion changes every
/// window (at 1e-2 `crate::follow`'s weaving pairs 5–8 cm off). A
/// registration held off its points' own optimum cycles the more often
/// between sets of correspondences millimetres apart, which
/// [`LidarOdometry::align`] stops on (until stop 49 it went on to the
/// iteration cap, and `cargo bench --bench odometry`'s follower row took
/// 1.4 times as long as unheld; now as long).
fn hold_to(
    prediction: &Isometry3<f64>,
    pose: &Isometry3<f64>,
    weight: f64,
    jtj: &mut Matrix6<f64>,
    jtr: &mut Vector6<f64>,
) {
    if weight <= 0.0 {
        return;
    }
    let twist = twist(&(pose * prediction.inverse()));
    let strongest = |block: Matrix3<f64>| weight * block.symmetric_eigenvalues().max();
    let (linear, angular) =
        (strongest(jtj.fixed_view::<3, 3>(0, 0).into_owned()), strongest(jtj.fixed_view::<3, 3>(3, 3).into_owned()));
    let held = Vector6::new(linear, linear, linear, angular, angular, angular);
    *jtj += Matrix6::from_diagonal(&held);
    *jtr += held.component_mul(&twist);
}

/// How many of the poses a registration last reached it compares each new
/// one with ([`LidarOdometry::align`]): the last, for convergence, and the
/// three before, for a cycle (the weave's were of two and three poses).
const CYCLE_POSES: usize = 4;

/// `motion` as a Gauss–Newton step's twist: its translation, then its
/// rotation's scaled axis.
fn twist(motion: &Isometry3<f64>) -> Vector6<f64> {
    Vector6::from_iterator(motion.translation.vector.iter().chain(motion.rotation.scaled_axis().iter()).copied())
}

/// `pose` with its rotation a unit quaternion again.
///
/// Why each pose is renormalised: nalgebra's products of unit quaternions
/// are not renormalised and its inverse is the conjugate, so a norm off by
/// ε multiplies through the constant-velocity recursion — the next pose is
/// the last one times the step between the two before, norm n_k²·n_(k-1) —
/// and a rounding error of 1e-16 grows by 1 + √2 a window: after 40 windows
/// (4 s) the quaternion's norm fell through 0.8 to 0, where nalgebra's
/// rotation formula shears points and then leaves them unrotated. Until
/// stop 40 the odometry stopped measuring rotation four seconds into any
/// drive, and on 0.5 m voxels the shear lost three quarters of a standing
/// Mid-70's windows.
fn renormalised(mut pose: Isometry3<f64>) -> Isometry3<f64> {
    pose.rotation.renormalize();
    pose
}

/// The correspondence distance scale: the RMS of the motions' deviations
/// from their constant-velocity predictions (KISS-ICP eq. 4–6).
#[derive(Debug, Clone, Copy, Default)]
struct AdaptiveThreshold {
    sum_squares: f64,
    samples: usize,
}

impl AdaptiveThreshold {
    fn value(&self, params: &OdometryParams) -> f64 {
        if self.samples == 0 {
            params.initial_threshold_m
        } else {
            (self.sum_squares / self.samples as f64).sqrt()
        }
    }

    fn learn(&mut self, deviation: &Isometry3<f64>, params: &OdometryParams) {
        // A rotation by θ moves a point at the maximum range by 2·r·sin(θ/2).
        let turned = 2.0 * params.max_range_m * (deviation.rotation.angle() / 2.0).sin();
        let error = turned + deviation.translation.vector.norm();
        if error > params.min_motion_m {
            self.sum_squares += error * error;
            self.samples += 1;
        }
    }
}

pub(crate) type Voxel = [i32; 3];

/// Map points a plane is fitted to at least.
const MIN_PLANE_POINTS: usize = 6;

pub(crate) fn voxel_of(point: &Point3<f64>, size: f64) -> Voxel {
    [0, 1, 2].map(|axis| (point[axis] / size).floor() as i32)
}

/// `voxel` and its 26 neighbours: where a point's nearest map points and its plane are looked for.
pub(crate) fn neighbours(voxel: Voxel) -> [Voxel; 27] {
    let [x, y, z] = voxel;
    let offset = |i: usize, stride: usize| (i / stride % 3) as i32 - 1;
    std::array::from_fn(|i| [x + offset(i, 9), y + offset(i, 3), z + offset(i, 1)])
}

/// The first point of each voxel of edge `size`.
fn voxel_downsample(points: &[Point3<f64>], size: f64) -> Vec<Point3<f64>> {
    let mut seen = FxHashSet::with_capacity_and_hasher(points.len(), Default::default());
    points.iter().filter(|p| seen.insert(voxel_of(p, size))).copied().collect()
}

/// The plane through `points`: their centroid and the normal of least
/// spread, if there are enough of them and they are flat (least spread a
/// tenth of the middle one).
pub(crate) fn flat_plane(points: &[Point3<f64>]) -> Option<(Point3<f64>, Vector3<f64>)> {
    if points.len() < MIN_PLANE_POINTS {
        return None;
    }
    let n = points.len() as f64;
    let centre = Point3::from(points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n);
    let covariance = points.iter().map(|p| (p - centre) * (p - centre).transpose()).sum::<Matrix3<f64>>() / n;
    let eigen = covariance.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let (least, middle) = (eigen.eigenvalues[order[0]], eigen.eigenvalues[order[1]]);
    (least <= 0.1 * middle).then(|| (centre, eigen.eigenvectors.column(order[0]).into_owned()))
}

/// The local map: points in the first window's frame, hashed by voxel.
///
/// Hashed by FxHash (`rustc-hash`), not std's SipHash: every registration
/// looks up 27 voxels per point and iteration, and SipHash, made to resist
/// keys chosen by an attacker, cost two thirds of a registration
/// (`cargo bench --bench odometry`: a Mid-70 drive 76 → 24 ms). The keys are
/// voxel coordinates of the sensor's own points, and the maps are only
/// looked up (`retain` drops by a test of each voxel alone), so the results
/// cannot depend on the hash.
#[derive(Debug, Clone, Default)]
struct VoxelMap {
    voxels: FxHashMap<Voxel, Vec<Point3<f64>>>,
}

impl VoxelMap {
    fn is_empty(&self) -> bool {
        self.voxels.is_empty()
    }

    fn add(&mut self, points: &[Point3<f64>], pose: &Isometry3<f64>, params: &OdometryParams) {
        for point in points {
            let point = pose * point;
            let voxel = self.voxels.entry(voxel_of(&point, params.voxel_m)).or_default();
            if voxel.len() < params.max_points_per_voxel {
                voxel.push(point);
            }
        }
    }

    /// Drops the voxels whose first point lies beyond `range` of `centre`.
    fn forget_beyond(&mut self, centre: &Point3<f64>, range: f64) {
        self.voxels.retain(|_, points| points.first().is_some_and(|p| (p - centre).norm() <= range));
    }

    /// The plane through the map points in the 27 voxels around `voxel` ([`flat_plane`]).
    fn plane_around(&self, voxel: Voxel) -> Option<(Point3<f64>, Vector3<f64>)> {
        let points: Vec<Point3<f64>> =
            neighbours(voxel).iter().filter_map(|key| self.voxels.get(key)).flatten().copied().collect();
        flat_plane(&points)
    }

    /// The nearest map point within `max_distance`, searched in the 27 voxels around `point`.
    fn nearest(&self, point: &Point3<f64>, size: f64, max_distance: f64) -> Option<Point3<f64>> {
        let mut best: Option<(f64, Point3<f64>)> = None;
        for key in neighbours(voxel_of(point, size)) {
            for candidate in self.voxels.get(&key).map_or(&[][..], Vec::as_slice) {
                let d2 = (candidate - point).norm_squared();
                if best.is_none_or(|(b, _)| d2 < b) {
                    best = Some((d2, *candidate));
                }
            }
        }
        best.filter(|(d2, _)| *d2 < max_distance * max_distance).map(|(_, p)| p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::lidar::{scan, LidarNoise};
    use crate::sim::scene::Scene;
    use crate::sim::LidarModel;

    /// 0.1 s LiDAR windows of a synthetic scene, the rig `at_m[k]` metres
    /// forward for the k-th (increasing), on a road cleared along the drive.
    fn windows(lidar: LidarModel, seed: u64, at_m: &[f64]) -> Vec<PointCloud> {
        let scene = Scene::generate(seed).with_road_driven(at_m[0], at_m[at_m.len() - 1]);
        let noise = LidarNoise::default();
        at_m.iter()
            .enumerate()
            .map(|(k, &m)| scan(&scene.driven(m), lidar, k as f64 * 0.1, 0.1, &noise, seed))
            .collect()
    }

    /// Registers every window, each one required to register; the rig's final position.
    fn position(windows: &[PointCloud], what: &str) -> Vector3<f64> {
        let mut odometry = LidarOdometry::new(OdometryParams::default());
        for (k, cloud) in windows.iter().enumerate() {
            odometry.register(cloud).unwrap_or_else(|e| panic!("{what}, window {k}: {e}"));
        }
        odometry.pose().translation.vector
    }

    #[test]
    fn measures_the_distance_driven_at_ten_metres_a_second_from_a_standing_start() {
        // 11 windows 1 m apart along the LiDAR's x axis: the first motion is predicted as none.
        let at_m: Vec<f64> = (0..12).map(f64::from).collect();
        for lidar in [LidarModel::Mid70, LidarModel::Mid360, LidarModel::Spin64] {
            let at = position(&windows(lidar, 3, &at_m), &lidar.to_string());
            assert!((at - Vector3::new(11.0, 0.0, 0.0)).norm() < 0.4, "{lidar}: at {at:?} after 11 m driven");
        }
    }

    #[test]
    fn a_rig_that_stands_still_stays_where_it_is() {
        // A Livox pattern never repeats: every window samples the scene afresh.
        for lidar in [LidarModel::Mid70, LidarModel::Mid360] {
            let at = position(&windows(lidar, 5, &[0.0; 20]), &lidar.to_string());
            assert!(at.norm() < 0.1, "{lidar}: {:.3} m from where it stood", at.norm());
        }
    }

    #[test]
    fn a_rig_that_turns_for_eight_seconds_is_followed_through_the_turn() {
        // A rig turning on the spot at 5°/s: window k sees the scene yawed back by k·0.5°.
        // Until the poses were renormalised, the quaternion's rounding error grew a
        // window at a time and the odometry stopped turning after four seconds.
        let step = 0.5_f64.to_radians();
        let turned: Vec<PointCloud> = (windows(LidarModel::Mid70, 3, &[0.0; 80]).into_iter().enumerate())
            .map(|(k, cloud)| {
                let back = nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, -step * k as f64).cast::<f32>();
                PointCloud { points: cloud.points.iter().map(|p| back * p).collect(), ..cloud }
            })
            .collect();
        let mut odometry = LidarOdometry::new(OdometryParams::default());
        for (k, cloud) in turned.iter().enumerate() {
            let motion = odometry.register(cloud).unwrap_or_else(|e| panic!("window {k}: {e}"));
            let (_, _, yaw) = motion.pose.rotation.euler_angles();
            let expected = step * k as f64;
            assert!((yaw - expected).abs() < 0.2_f64.to_radians(), "window {k}: yaw {:.2}°", yaw.to_degrees());
        }
        assert!(odometry.pose().translation.vector.norm() < 0.1, "{:?}", odometry.pose().translation);
    }

    #[test]
    fn a_window_too_sparse_to_register_is_an_error_and_the_rig_coasts_through_it() {
        let drive = windows(LidarModel::Mid70, 3, &[0.0, 0.5, 1.0, 1.5, 2.0]);
        let sparse = PointCloud { points: drive[2].points[..20].to_vec(), ..PointCloud::default() };
        let x = |odometry: &LidarOdometry| odometry.pose().translation.x;
        let mut odometry = LidarOdometry::new(OdometryParams::default());
        odometry.register(&drive[0]).unwrap();
        odometry.register(&drive[1]).unwrap();
        assert!((x(&odometry) - 0.5).abs() < 0.1, "{:.3} m before the gap", x(&odometry));
        let error = odometry.register(&sparse).unwrap_err();
        assert!(matches!(error, OdometryError::TooFewPoints { needed: 50, .. }), "{error}");
        assert!(error.to_string().contains("registration needs 50"), "{error}");
        // The lost window lies a step of the last motion on, and the next one registers
        // against the map as it was, its motion measured from the last window registered
        // (two steps), and the step it predicts the next by one window's.
        assert!((x(&odometry) - 1.0).abs() < 0.1, "{:.3} m at the lost window", x(&odometry));
        let after = odometry.register(&drive[3]).unwrap();
        assert_eq!(after.map, 1, "coasted, in the first map still");
        assert!((after.delta.translation.x - 1.0).abs() < 0.1, "{after:?}");
        assert!((after.pose.translation.x - 1.5).abs() < 0.1, "the distance driven kept: {after:?}");
        let motion = odometry.register(&drive[4]).unwrap();
        assert!((motion.delta.translation.x - 0.5).abs() < 0.1, "{motion:?}");
        assert!((motion.pose.translation.x - 2.0).abs() < 0.1, "{motion:?}");

        // Beyond three lost windows in a row the rig's motion is no longer known: it holds,
        // and the next window starts a map there.
        let mut odometry = LidarOdometry::new(OdometryParams::default());
        odometry.register(&drive[0]).unwrap();
        odometry.register(&drive[1]).unwrap();
        for _ in 0..MAX_COASTED_WINDOWS + 2 {
            assert!(odometry.register(&sparse).is_err());
        }
        let held = x(&odometry);
        assert!((held - (0.5 + 0.5 * MAX_COASTED_WINDOWS as f64)).abs() < 0.1, "{held:.3} m after the gap");
        let restarted = odometry.register(&drive[2]).unwrap();
        assert_eq!((restarted.delta, restarted.pose.translation.x), (Isometry3::identity(), held));
        // In a second map, which the first's poses cannot be placed by.
        assert_eq!(restarted.map, 2);
    }

    #[test]
    fn of_several_predictions_the_registration_starts_from_the_one_the_map_fits() {
        // A rig standing, then turned 30° in one window: predicted standing
        // (or turned 60°), the registration stays about 30° off; offered
        // 0°, 30° and 60°, it starts from the 30° the map fits and lands there.
        let drive = windows(LidarModel::Mid70, 3, &[0.0; 3]);
        let turn = 30.0_f64.to_radians();
        let back = nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, -turn).cast::<f32>();
        let turned = PointCloud { points: drive[2].points.iter().map(|p| back * p).collect(), ..drive[2].clone() };
        let yawed = |degrees: f64| Isometry3::rotation(Vector3::z() * degrees.to_radians());
        let degrees_off = |predicted: &[Isometry3<f64>]| {
            let mut odometry = LidarOdometry::new(OdometryParams::default());
            odometry.register(&drive[0]).unwrap();
            odometry.register(&drive[1]).unwrap();
            let motion = odometry.register_refined(&turned, predicted, |_| None).unwrap();
            (motion.delta.rotation.euler_angles().2 - turn).abs().to_degrees()
        };
        for wrong in [&[][..], &[yawed(60.0)]] {
            assert!(degrees_off(wrong) > 20.0, "from {wrong:?}: {:.2}° off", degrees_off(wrong));
        }
        let swept = degrees_off(&[yawed(0.0), yawed(30.0), yawed(60.0)]);
        assert!(swept < 0.2, "{swept:.2}° off");
    }

    /// A window of a corridor along LiDAR x seen from anywhere in it: two
    /// walls 3 m either side and the ground, every 0.25 m for 40 m ahead.
    fn corridor() -> PointCloud {
        let along = (0..160).map(|i| 1.0 + i as f32 * 0.25);
        let across = |x: f32| (0..12).map(move |j| (x, j as f32 * 0.25 - 1.5));
        let points = along
            .flat_map(across)
            .flat_map(|(x, h)| [Point3::new(x, 3.0, h), Point3::new(x, -3.0, h), Point3::new(x, h * 2.0, -1.5)])
            .collect();
        PointCloud { points, ..PointCloud::default() }
    }

    #[test]
    fn a_corridor_registers_at_its_prediction_along_it() {
        // Walls along the motion and the ground say nothing about how far
        // the rig went along them: held to its prediction the registration
        // keeps the step predicted there and measures the rest; unheld, its
        // normal equations are singular.
        let predicted = Isometry3::translation(1.0, 0.0, 0.0);
        let mut held = LidarOdometry::new(OdometryParams::default()).predicting(predicted);
        held.register(&corridor()).unwrap();
        // The second window 0.2 m to the left of where the first was seen from.
        let aside = PointCloud {
            points: corridor().points.iter().map(|p| Point3::new(p.x, p.y - 0.2, p.z)).collect(),
            ..PointCloud::default()
        };
        let step = held.register(&aside).unwrap().delta.translation.vector;
        assert!((step - Vector3::new(1.0, 0.2, 0.0)).norm() < 0.01, "a step of {step:?}");
        let unheld = OdometryParams { prediction_weight: 0.0, ..OdometryParams::default() };
        let mut unheld = LidarOdometry::new(unheld).predicting(predicted);
        unheld.register(&corridor()).unwrap();
        let error = unheld.register(&aside).unwrap_err();
        assert!(matches!(error, OdometryError::Unconstrained { .. }), "{error}");
    }

    #[test]
    fn an_empty_window_is_an_error_not_a_panic() {
        let mut odometry = LidarOdometry::new(OdometryParams::default());
        assert!(odometry.register(&PointCloud::default()).is_err());
        assert!(odometry.register(&PointCloud::default()).is_err());
        assert_eq!(odometry.pose(), Isometry3::identity());
    }
}
