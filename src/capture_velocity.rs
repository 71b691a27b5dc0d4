//! A timed capture's own velocity: how the rig moved while the LiDAR
//! accumulated it, from its points alone.
//!
//! `lcec calibrate --velocity odometry` and `lcec bench accuracy --deskew
//! odometry` deskew a capture taken while driving (`crate::deskew`) with no
//! odometry beside it, so the velocity has to come from the capture itself.
//! It is measured in two stages:
//!
//! 1. **Window by window**: the capture cut into windows of `window_s`,
//!    registered in turn by [`LidarOdometry`] (each pass deskewing them by
//!    the pass before), the velocity the mean of the steps. That finds the
//!    forward speed within 1 %, but a forward-looking Livox window sees
//!    another part of its rosette every 0.1 s, so consecutive windows share
//!    few surfaces, and one window registered a little sideways along a
//!    wall — the direction such a scene constrains least — stays in the
//!    estimate: of 40 synthetic Mid-70 drives at 10 m/s, 4 came out more
//!    than 0.3 m/s or 0.03 rad/s off, up to 0.96 m/s
//!    (docs/measurements/driving.md, *Calibrating while driving*).
//! 2. **The capture jointly**: the whole capture deskewed by that estimate,
//!    every (downsampled) point paired with the nearest points of *other*
//!    windows (their centroid), and Gauss–Newton on the velocity itself. Two points on one
//!    surface measured at `τp` and `τq` drift apart along its normal by
//!    `(τp − τq)` times the velocity's error, so each pair measures the
//!    error directly, and each window is compared with the map of all the
//!    others, which together cover the whole field of view. This is
//!    continuous-time registration (CT-ICP, Dellenbach et al., ICRA 2022)
//!    with one constant twist for the whole capture; the first stage is its
//!    starting point, as Gauss–Newton needs one within about a correspondence
//!    distance (from a standing start it converged on none of 40 drives).
//!
//! Pure: a cloud in, a velocity out. The pairs are tallied in fixed chunks
//! on rayon and summed in order, so the result does not depend on threads.

use nalgebra::{Matrix6, Point3, Vector3, Vector6};
use rayon::prelude::*;
use rustc_hash::{FxHashMap, FxHashSet};
use thiserror::Error;

use crate::cloud::PointCloud;
use crate::deskew::{deskew, RigVelocity};
use crate::follow::{cut_into_windows, window_of};
use crate::odometry::{flat_plane, neighbours, voxel_of, LidarOdometry, OdometryError, OdometryParams, Voxel};

/// Parameters of [`measured_velocity`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureVelocityParams {
    /// The windows the first stage registers in turn (s): `lcecd`'s default
    /// window. With the first stage alone at 1 m voxels (stop 37), windows
    /// of 0.05 s measured the sideways speed no better, of 0.25 s (2.5 m
    /// apart at 10 m/s) lost it; not measured again with the joint stage.
    pub window_s: f64,
    /// The first stage's registration. Its voxels are half `lcecd`'s: a
    /// 0.1 s Mid-70 window downsampled at 1.5 m keeps about 200 points, too
    /// few (0.14 m/s median error over 40 synthetic drives, against 0.03 at
    /// 0.5 m, whose windows keep about 550; docs/measurements/driving.md,
    /// *Calibrating while driving*).
    pub odometry: OdometryParams,
    /// Voxel edge (m) of the joint stage: its points downsampled per window
    /// at this edge, the map's at half of it, and a point's nearest map
    /// points looked for in the 27 voxels around it.
    pub voxel_m: f64,
    /// Map points of other windows each point is compared with: the
    /// centroid of its nearest ones, not the nearest alone (see
    /// `PlacedMap::pair`).
    pub neighbours: usize,
    /// Map points farther than this (m) from a point are not its surface.
    pub max_distance_m: f64,
    /// Geman–McClure scale (m) of the pairs' residuals.
    pub kernel_m: f64,
    /// Gauss–Newton's iterations at most. From a first estimate metres a
    /// second off sideways (20 m/s drives) it took 15–17; one still moving
    /// by more than ten times `convergence` after them is an error.
    pub max_iterations: usize,
    /// Gauss–Newton stops when the update's norm falls below this (m/s and
    /// rad/s: 1 mm/s moves a point at the end of a 1 s capture by 0.5 mm).
    pub convergence: f64,
    /// The joint stage needs at least this many pairs on planes.
    pub min_pairs: usize,
}

impl Default for CaptureVelocityParams {
    fn default() -> Self {
        Self {
            window_s: 0.1,
            odometry: OdometryParams { voxel_m: 0.5, ..OdometryParams::default() },
            voxel_m: 0.5,
            neighbours: 10,
            max_distance_m: 1.0,
            kernel_m: 0.1,
            max_iterations: 40,
            convergence: 1e-3,
            min_pairs: 200,
        }
    }
}

/// Why a capture's velocity could not be measured.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum VelocityError {
    #[error("the cloud carries no per-point times")]
    NoTimes,
    #[error("the capture spans {seconds:.3} s: at least two windows of {window_s} s are needed")]
    TooShort { seconds: f64, window_s: f64 },
    #[error("no window registered against the one before (the last, from {from_s:.3} s: {reason})")]
    Lost { from_s: f64, reason: OdometryError },
    #[error("only {pairs} points lie on a surface that another window saw too ({needed} needed)")]
    TooFewPairs { pairs: usize, needed: usize },
    #[error("the {pairs} points on surfaces two windows saw leave the velocity unconstrained")]
    Unconstrained { pairs: usize },
    #[error("the joint registration had not settled after {iterations} iterations (its last step {step:.3})")]
    NotSettled { iterations: usize, step: f64 },
}

/// Registration passes of the first stage: the first over windows as
/// measured, each later one over windows deskewed by the pass before. On a
/// synthetic 10 m/s Mid-70 capture the first pass measured 9.1 m/s (its
/// windows smeared by a metre each), the second 9.9, the third 10.0. Two
/// passes and the joint stage measured the same on 40 drives, but without
/// each pass's first registration predicted they lost one (5.9 m/s off):
/// three for the margin.
const PASSES: usize = 3;

/// The rig's constant velocity (a twist, see [`RigVelocity`]) over a timed
/// capture, measured from the capture alone (module docs).
pub fn measured_velocity(cloud: &PointCloud, params: &CaptureVelocityParams) -> Result<RigVelocity, VelocityError> {
    let first_estimate = window_by_window(cloud, params)?;
    refined_velocity(cloud, first_estimate, params)
}

/// The first stage: windows registered in turn, the mean of their steps. A
/// window that does not register is passed over, as `lcecd`'s odometry
/// passes it over (the rig coasts through it).
fn window_by_window(cloud: &PointCloud, params: &CaptureVelocityParams) -> Result<RigVelocity, VelocityError> {
    let window_s = params.window_s;
    if cloud.time.is_none() {
        return Err(VelocityError::NoTimes);
    }
    let (first, last) = cloud.time_span().unwrap_or((0.0, 0.0));
    let seconds = (last - first).max(0.0);
    // Whole windows only: the points after the last are left out.
    let count = if window_s > 0.0 && seconds.is_finite() { (seconds / window_s).floor() as usize } else { 0 };
    if count < 2 {
        return Err(VelocityError::TooShort { seconds, window_s });
    }
    let windows = cut_into_windows(cloud, first, window_s, count);
    let mut velocity = RigVelocity::default();
    for _ in 0..PASSES {
        // Each pass's first registration starts from the last pass's motion.
        let mut odometry = LidarOdometry::new(params.odometry).predicting(velocity.pose_after(window_s));
        let (mut sum, mut steps, mut lost) = (RigVelocity::default(), 0, None);
        // Windows since the last one registered: a motion's delta spans those lost between.
        let mut since_registered = 1;
        for (from_s, points) in &windows {
            let deskewed = deskew(points, &velocity, from_s + window_s / 2.0).map_err(|_| VelocityError::NoTimes)?;
            let measures_a_step = odometry.has_map();
            match odometry.register(&deskewed) {
                Ok(motion) if measures_a_step => {
                    let spanned_s = window_s * f64::from(since_registered);
                    let step = RigVelocity::from_motion(&motion.delta, spanned_s).unwrap_or_default();
                    (sum.linear, sum.angular) = (sum.linear + step.linear, sum.angular + step.angular);
                    (steps, since_registered) = (steps + 1, 1);
                }
                Ok(_) => since_registered = 1,
                Err(reason) => {
                    lost = Some(VelocityError::Lost { from_s: *from_s, reason });
                    since_registered += 1;
                }
            }
        }
        if steps == 0 {
            return Err(lost.unwrap_or(VelocityError::TooShort { seconds, window_s }));
        }
        velocity = RigVelocity { linear: sum.linear / steps as f64, angular: sum.angular / steps as f64 };
    }
    Ok(velocity)
}

/// A downsampled point of the capture: where it was measured (its own LiDAR
/// frame), when, and in which window.
#[derive(Debug, Clone, Copy)]
struct Timed {
    point: Point3<f64>,
    /// Seconds from the capture's middle.
    tau: f64,
    window: i64,
}

/// The joint stage's two samples of a capture, in one pass: the first point
/// of each window's voxels of edge `voxel_m` (the points paired) and of edge
/// `voxel_m / 2` (the map they are paired with), within the first stage's
/// ranges; the windows counted from `first_s`.
fn source_and_map(
    cloud: &PointCloud,
    times: &[f64],
    (first_s, middle_s): (f64, f64),
    params: &CaptureVelocityParams,
) -> (Vec<Timed>, Vec<Timed>) {
    let (min2, max2) = (params.odometry.min_range_m.powi(2), params.odometry.max_range_m.powi(2));
    let (mut source, mut map) = (Vec::new(), Vec::new());
    let (mut source_voxels, mut map_voxels) = (FxHashSet::default(), FxHashSet::default());
    for (p, &t) in cloud.points.iter().zip(times) {
        let point = p.cast::<f64>();
        if !(min2..=max2).contains(&point.coords.norm_squared()) {
            continue;
        }
        let window = window_of(t, first_s, params.window_s);
        let timed = Timed { point, tau: t - middle_s, window };
        for (voxel_m, seen, kept) in
            [(params.voxel_m, &mut source_voxels, &mut source), (0.5 * params.voxel_m, &mut map_voxels, &mut map)]
        {
            let [x, y, z] = voxel_of(&point, voxel_m);
            if seen.insert((x, y, z, window)) {
                kept.push(timed);
            }
        }
    }
    (source, map)
}

/// The second stage, also on its own: the capture's velocity by
/// Gauss–Newton from `initial` (a velocity the rig was already known to
/// move at, as `lcecd`'s streaming odometry knows it), every source point
/// paired with its nearest map points of other windows. `initial` must lie
/// within about the 1 m pairing distance over the capture; from standing
/// still it converged on no 10 m/s drive (docs/measurements/driving.md).
pub fn refined_velocity(
    cloud: &PointCloud,
    initial: RigVelocity,
    params: &CaptureVelocityParams,
) -> Result<RigVelocity, VelocityError> {
    let times = cloud.time.as_deref().ok_or(VelocityError::NoTimes)?;
    let (first_s, last_s) = cloud.time_span().ok_or(VelocityError::NoTimes)?;
    let span = (first_s, 0.5 * (first_s + last_s));
    let (source, map) = source_and_map(cloud, times, span, params);
    let mut velocity = initial;
    let mut last_step = f64::INFINITY;
    for _ in 0..params.max_iterations {
        let place = |timed: &Timed| Timed { point: velocity.pose_after(timed.tau) * timed.point, ..*timed };
        let placed = PlacedMap::new(map.iter().map(place).collect(), params.voxel_m);
        let normal_equations = source
            .par_chunks(1024)
            .map(|chunk| {
                let mut sum = NormalEquations::default();
                for timed in chunk {
                    if let Some((residual, jacobian)) = placed.pair(&place(timed), params) {
                        sum.add(residual, &jacobian, params.kernel_m);
                    }
                }
                sum
            })
            .collect::<Vec<_>>()
            .into_iter()
            .fold(NormalEquations::default(), NormalEquations::merged);
        if normal_equations.pairs < params.min_pairs {
            return Err(VelocityError::TooFewPairs { pairs: normal_equations.pairs, needed: params.min_pairs });
        }
        let step = normal_equations.step().ok_or(VelocityError::Unconstrained { pairs: normal_equations.pairs })?;
        velocity.linear += step.fixed_rows::<3>(0);
        velocity.angular += step.fixed_rows::<3>(3);
        last_step = step.norm();
        if last_step < params.convergence {
            return Ok(velocity);
        }
    }
    if last_step > 10.0 * params.convergence {
        return Err(VelocityError::NotSettled { iterations: params.max_iterations, step: last_step });
    }
    Ok(velocity)
}

/// How well a capture's windows agree where they are placed: the median
/// distance of its points (downsampled as the joint stage's) from the planes
/// of the nearest points of *other* windows — the joint stage's pairing, of
/// a cloud already in one frame. `placed` holds the capture's points (in its
/// order) however they were brought into one frame, `capture` their times.
/// Lower is sharper: where one velocity fits the capture, deskewing by it
/// brings its windows together better than a registration of each window
/// does; where the rig's speed changed, one velocity smears them apart.
/// `None` where no point finds another window's surface.
pub fn cross_window_spread(placed: &PointCloud, capture: &PointCloud, params: &CaptureVelocityParams) -> Option<f64> {
    let times = capture.time.as_deref().filter(|times| times.len() == placed.len())?;
    let span = capture.time_span()?;
    let span = (span.0, 0.5 * (span.0 + span.1));
    let (source, map) = source_and_map(placed, times, span, params);
    let map = PlacedMap::new(map, params.voxel_m);
    let mut distances: Vec<f64> =
        source.par_iter().filter_map(|timed| map.pair(timed, params).map(|(residual, _)| residual.abs())).collect();
    distances.sort_by(f64::total_cmp);
    distances.get(distances.len() / 2).copied()
}

/// The capture's map points placed by the current velocity, hashed by
/// voxel, with each occupied voxel's plane (that of the points in the 27
/// voxels around it, where they are flat).
struct PlacedMap {
    points: Vec<Timed>,
    voxels: FxHashMap<Voxel, Vec<usize>>,
    normals: FxHashMap<Voxel, Vector3<f64>>,
    voxel_m: f64,
}

impl PlacedMap {
    fn new(points: Vec<Timed>, voxel_m: f64) -> Self {
        let mut voxels: FxHashMap<Voxel, Vec<usize>> = FxHashMap::default();
        for (i, timed) in points.iter().enumerate() {
            voxels.entry(voxel_of(&timed.point, voxel_m)).or_default().push(i);
        }
        let keys: Vec<Voxel> = voxels.keys().copied().collect();
        let normals = keys
            .par_iter()
            .filter_map(|&key| {
                let around: Vec<Point3<f64>> =
                    neighbours(key).iter().filter_map(|k| voxels.get(k)).flatten().map(|&i| points[i].point).collect();
                flat_plane(&around).map(|(_, normal)| (key, normal))
            })
            .collect::<Vec<_>>()
            .into_iter()
            .collect();
        Self { points, voxels, normals, voxel_m }
    }

    /// `timed`'s residual along the plane of its nearest map points of
    /// other windows, from their centroid, and the residual's derivative by
    /// the velocity (linear, angular): moving the twist by δ moves a point
    /// measured at τ by `τ·(δv + δω × p)`, the point itself by its own τ and
    /// the centroid by the mean τ of its points.
    ///
    /// Why a centroid: the single nearest point of another window lies
    /// beside this one along the surface by however the two windows'
    /// patterns interleave there; where the pattern turns with time, as a
    /// Mid-360's does, that offset turns with the time between them, and
    /// any error of the plane's normal (a curved or cornered surface) makes
    /// it a residual that grows with time — a velocity. A standing 1 s
    /// Mid-360 capture measured 0.005 rad/s of yaw so; from the centroid of
    /// the ten nearest, 0.0001 rad/s.
    fn pair(&self, timed: &Timed, params: &CaptureVelocityParams) -> Option<(f64, Vector6<f64>)> {
        let p = timed.point;
        let wanted = params.neighbours.max(1);
        let max_d2 = params.max_distance_m.powi(2);
        // The nearest points of other windows within reach, nearest first.
        let mut nearest: Vec<(f64, usize)> = Vec::with_capacity(wanted + 1);
        for key in neighbours(voxel_of(&p, self.voxel_m)) {
            for &i in self.voxels.get(&key).map_or(&[][..], Vec::as_slice) {
                let other = &self.points[i];
                let d2 = (other.point - p).norm_squared();
                if other.window == timed.window || d2 > max_d2 || nearest.len() == wanted && d2 >= nearest[wanted - 1].0
                {
                    continue;
                }
                let at = nearest.partition_point(|&(d, _)| d <= d2);
                nearest.insert(at, (d2, i));
                nearest.truncate(wanted);
            }
        }
        let &(_, first) = nearest.first()?;
        let normal = self.normals.get(&voxel_of(&self.points[first].point, self.voxel_m))?;
        let n = nearest.len() as f64;
        let centroid =
            Point3::from(nearest.iter().map(|&(_, i)| self.points[i].point.coords).sum::<Vector3<f64>>() / n);
        let centroid_tau = nearest.iter().map(|&(_, i)| self.points[i].tau).sum::<f64>() / n;
        let residual = normal.dot(&(p - centroid));
        let linear = normal * (timed.tau - centroid_tau);
        let angular = p.coords.cross(normal) * timed.tau - centroid.coords.cross(normal) * centroid_tau;
        Some((residual, Vector6::from_iterator(linear.iter().chain(angular.iter()).copied())))
    }
}

/// Weighted Gauss–Newton sums over the pairs.
#[derive(Debug, Clone, Copy)]
struct NormalEquations {
    jtj: Matrix6<f64>,
    jtr: Vector6<f64>,
    pairs: usize,
}

impl Default for NormalEquations {
    fn default() -> Self {
        Self { jtj: Matrix6::zeros(), jtr: Vector6::zeros(), pairs: 0 }
    }
}

impl NormalEquations {
    /// One pair, weighted by Geman–McClure of scale `kernel_m`.
    fn add(&mut self, residual: f64, jacobian: &Vector6<f64>, kernel_m: f64) {
        let weight = kernel_m.powi(2) / (kernel_m + residual * residual).powi(2);
        self.jtj += jacobian * jacobian.transpose() * weight;
        self.jtr += jacobian * residual * weight;
        self.pairs += 1;
    }

    fn merged(self, other: Self) -> Self {
        Self { jtj: self.jtj + other.jtj, jtr: self.jtr + other.jtr, pairs: self.pairs + other.pairs }
    }

    /// The Gauss–Newton update; `None` where the pairs leave the velocity
    /// unconstrained (singular normal equations).
    fn step(&self) -> Option<Vector6<f64>> {
        Some(self.jtj.cholesky()?.solve(&-self.jtr))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::lidar::{scan_driving, LidarNoise};
    use crate::sim::scene::Scene;
    use crate::sim::LidarModel;

    /// A standing capture's points as a rig moving at `velocity` would
    /// have measured them: each world point in the LiDAR frame of its own
    /// time (measured from the capture's middle), a motion the simulator's
    /// forward drive cannot make (sideways, turning).
    fn measured_while_moving(standing: &PointCloud, velocity: &RigVelocity) -> PointCloud {
        let times = standing.time.as_ref().unwrap();
        let (first, last) = standing.time_span().unwrap();
        let middle = 0.5 * (first + last);
        let points = standing
            .points
            .iter()
            .zip(times)
            .map(|(p, &t)| (velocity.pose_after(t - middle).inverse() * p.cast::<f64>()).cast())
            .collect();
        PointCloud { points, ..standing.clone() }
    }

    /// `seconds` of `lidar` over synthetic scene `seed`, the rig driving
    /// forward at `speed_mps` (0: standing) on a road cleared along the
    /// drive, as the LiDAR measures it.
    fn capture(lidar: LidarModel, seed: u64, seconds: f64, speed_mps: f64) -> PointCloud {
        let scene = Scene::generate(seed).with_road_driven(0.0, speed_mps * seconds);
        scan_driving(&scene, lidar, 0.0, seconds, &LidarNoise::default(), seed, speed_mps)
    }

    /// Ten metres a second along LiDAR x: the simulator's drives.
    fn forward_at_10() -> RigVelocity {
        RigVelocity { linear: Vector3::x() * 10.0, ..RigVelocity::default() }
    }

    fn assert_near(measured: &RigVelocity, truth: &RigVelocity, linear_mps: f64, angular_radps: f64) {
        assert!((measured.linear - truth.linear).norm() < linear_mps, "{measured:?} against {truth:?}");
        assert!((measured.angular - truth.angular).norm() < angular_radps, "{measured:?} against {truth:?}");
    }

    #[test]
    fn a_drives_velocity_is_measured_from_its_own_points() {
        // A second of a Mid-70 on a rig driving at 10 m/s, as the LiDAR
        // measures it (`lcec sim --seed 29 --speed 10`, on its road): the
        // windows alone put it 0.36 m/s off, jointly 0.003 m/s (driving
        // through the scene's boxes, until stop 48: 0.24 m/s and 0.13 rad/s).
        let capture = capture(LidarModel::Mid70, 29, 1.0, 10.0);
        let truth = forward_at_10();
        let params = CaptureVelocityParams::default();
        assert_near(&measured_velocity(&capture, &params).unwrap(), &truth, 0.05, 0.005);
    }

    #[test]
    fn a_sideways_and_turning_motion_is_measured_too() {
        let standing = capture(LidarModel::Mid70, 11, 1.0, 0.0);
        let truth = RigVelocity { linear: Vector3::new(8.0, 1.5, -0.3), angular: Vector3::new(0.01, -0.02, 0.2) };
        let capture = measured_while_moving(&standing, &truth);
        let params = CaptureVelocityParams::default();
        // The windows alone: 0.036 m/s and 0.0026 rad/s off.
        assert_near(&measured_velocity(&capture, &params).unwrap(), &truth, 0.02, 0.002);
    }

    #[test]
    fn a_standing_rig_measures_no_motion() {
        // A Mid-360's pattern turns with time: the nearest point of another
        // window alone measured 0.005 rad/s of yaw here.
        let standing = capture(LidarModel::Mid360, 0, 1.0, 0.0);
        let velocity = measured_velocity(&standing, &CaptureVelocityParams::default()).unwrap();
        assert_near(&velocity, &RigVelocity::default(), 0.01, 0.001);
    }

    #[test]
    fn the_joint_stage_mends_what_the_windows_alone_get_wrong() {
        // Seed 22 at 10 m/s on its road: the windows alone, on 1 m voxels,
        // put the rig 0.58 m/s off; the joint stage from there within
        // 5 cm/s (0.15 cm/s). Over seeds 0–23 the windows alone were
        // 0.016–0.58 m/s off on 1 m voxels and 0.007–0.059 m/s on 0.5 m,
        // and the joint stage brought every one within 1 cm/s. (Until the
        // odometry held its registrations to their predictions, stop 48,
        // the windows alone on 1 m voxels were up to 3.4 m/s off; until it
        // stopped on a cycle, stop 49, seed 0's were 0.85 m/s, now 0.39.)
        let capture = capture(LidarModel::Mid70, 22, 1.0, 10.0);
        let truth = forward_at_10();
        let odometry = OdometryParams { voxel_m: 1.0, ..OdometryParams::default() };
        let coarse = CaptureVelocityParams { odometry, ..CaptureVelocityParams::default() };
        let windows_alone = window_by_window(&capture, &coarse).unwrap();
        assert!((windows_alone.linear - truth.linear).norm() > 0.5, "{windows_alone:?}");
        assert_near(&refined_velocity(&capture, windows_alone, &coarse).unwrap(), &truth, 0.05, 0.005);
    }

    #[test]
    fn a_capture_without_times_or_too_short_is_an_error() {
        let capture = capture(LidarModel::Mid70, 3, 0.6, 10.0);
        let params = CaptureVelocityParams::default();
        let timeless = PointCloud { time: None, ..capture.clone() };
        assert_eq!(measured_velocity(&timeless, &params), Err(VelocityError::NoTimes));
        let long_windows = CaptureVelocityParams { window_s: 0.5, ..params };
        let error = measured_velocity(&capture, &long_windows).unwrap_err();
        assert!(matches!(error, VelocityError::TooShort { .. }), "{error}");
    }

    /// Two 0.1 s windows, each of a wall of 400 points facing the LiDAR at `x` m.
    fn two_walls(x: [f32; 2]) -> PointCloud {
        let wall = |x: f32, t: f64| {
            (0..400).map(move |i| (Point3::new(x, (i % 20) as f32 * 0.3 - 3.0, (i / 20) as f32 * 0.3 - 3.0), t))
        };
        let (points, times): (Vec<_>, Vec<_>) = wall(x[0], 0.0).chain(wall(x[1], 0.15)).unzip();
        PointCloud { points, time: Some(times), ..PointCloud::default() }
    }

    #[test]
    fn a_capture_with_nothing_seen_twice_is_an_error() {
        // The two walls 5 m apart: no point has another window's within reach.
        let error =
            refined_velocity(&two_walls([10.0, 15.0]), RigVelocity::default(), &CaptureVelocityParams::default())
                .unwrap_err();
        assert_eq!(error, VelocityError::TooFewPairs { pairs: 0, needed: 200 });
        assert!(error.to_string().contains("only 0 points lie on a surface"), "{error}");
    }

    #[test]
    fn a_joint_registration_that_does_not_settle_is_an_error() {
        // One iteration from a start 2 m/s off sideways cannot settle.
        let capture = capture(LidarModel::Mid70, 3, 0.6, 10.0);
        let start = RigVelocity { linear: Vector3::new(10.0, 2.0, 0.0), ..RigVelocity::default() };
        let params = CaptureVelocityParams { max_iterations: 1, ..CaptureVelocityParams::default() };
        let error = refined_velocity(&capture, start, &params).unwrap_err();
        assert!(matches!(error, VelocityError::NotSettled { iterations: 1, step } if step > 0.01), "{error}");
        assert!(error.to_string().contains("had not settled after 1 iterations"), "{error}");
    }

    #[test]
    fn a_capture_of_one_wall_leaves_the_velocity_unconstrained() {
        // One wall seen twice fixes the motion towards it, not along it.
        let error =
            refined_velocity(&two_walls([10.0, 10.0]), RigVelocity::default(), &CaptureVelocityParams::default())
                .unwrap_err();
        assert!(matches!(error, VelocityError::Unconstrained { pairs } if pairs >= 200), "{error}");
        assert!(error.to_string().contains("leave the velocity unconstrained"), "{error}");
    }
}
