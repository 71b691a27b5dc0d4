//! Following a moving rig window by window, as `lcecd` does with every pair.
//!
//! Each window is first deskewed (`crate::deskew`) into the LiDAR frame of
//! its picture's instant by the velocity the odometry measured between the
//! windows before (KISS-ICP's constant velocity), then registered
//! (`crate::odometry`), deskewed again by the velocity that registration
//! implies at the window's centre and registered once more; the step so measured
//! sets the velocity the next window is deskewed by ([`RigFollower`]).
//! The poses so measured
//! place a calibration window's pairs in the LiDAR frame of one of them
//! ([`MergedWindow`]): at 10 m/s a second's pairs would otherwise smear the
//! scene over 10 m. Placed pair by pair, every 0.1 s registration's error
//! stays in the window; so a window also keeps its pairs as measured, to be
//! deskewed as one capture by one velocity refined over all of them — where
//! the rig held one velocity: its pairs then agree better than placed.
//!
//! One follower, so that the daemon's supervisor and `lcec bench accuracy
//! --deskew streaming`, which measures how well a capture cut into such
//! pairs ([`cut_into_windows`]) calibrates, run the same steps.

use nalgebra::{Isometry3, UnitQuaternion, UnitVector3, Vector3};
use serde::Serialize;
use thiserror::Error;

use crate::capture_velocity::{cross_window_spread, refined_velocity, CaptureVelocityParams, VelocityError};
use crate::cloud::{extend_channel, PointCloud};
use crate::deskew::{deskew, RigVelocity};
use crate::odometry::{LidarOdometry, Motion, OdometryParams};

/// The most a vehicle's velocity changes by in a second (m/s², about 1 g).
/// Two steps further apart are the odometry still locking on (restarted at
/// 30 m/s it measures 17, then 32 m/s, 7 m/s of it to the side), whose
/// extrapolated velocity would deskew a window worse than the step before
/// alone: such a window is registered once, and left deskewed by the step
/// before.
const MAX_ACCELERATION_MPS2: f64 = 10.0;

/// The most a rig's turn rate changes by in a second (rad/s², 150°/s²):
/// the weave of the daemon's driving test reaches 146°/s² at its heading's
/// peaks, where a gap's turn went wrong, and 166°/s² at most; a car's
/// slalom about 60°/s². What a prediction's turn may be off by across a gap.
const MAX_TURN_ACCELERATION_RADPS2: f64 = 150.0 * std::f64::consts::PI / 180.0;

/// Turns a gap's predictions are swept by (rad, 1.5°): at 20 m a point
/// moves 0.5 m, the registration's reach.
const TURN_SWEEP_STEP_RAD: f64 = 1.5 * std::f64::consts::PI / 180.0;

/// The widest turn a gap's predictions are swept to (rad, 24°): four pairs
/// dropped in a row at [`MAX_TURN_ACCELERATION_RADPS2`] may be off by
/// 22.5°. Past it the rig is as good as lost, and a sweep of more than 33
/// turns costs more than the pair itself.
const MAX_TURN_SWEEP_RAD: f64 = 24.0 * std::f64::consts::PI / 180.0;

/// A step's turn from which its axis is taken as the rig's vertical (rad, 0.2°).
const MIN_TURN_RAD: f64 = 0.2 * std::f64::consts::PI / 180.0;

/// Windows the odometry registered, and those it could not (too sparse, or
/// nothing to match: the drift monitor falls back on the scene signature
/// for those); `lcecd`'s health endpoint reports them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FollowCounts {
    pub registered: u64,
    pub failed: u64,
    /// Of those registered, the windows registered across a gap (pairs
    /// dropped or windows lost since the last one registered), their turn
    /// swept: each one a prediction bridged rather than a step measured.
    pub across_gaps: u64,
}

/// The rig followed window by window (module docs).
#[derive(Debug, Clone)]
pub struct RigFollower {
    odometry: LidarOdometry,
    /// The velocity between the last two windows registered and the time
    /// between their centres (s): what the next window is deskewed by.
    step: Option<(RigVelocity, f64)>,
    /// The centre (ns) of the last window registered.
    last_registered_ns: Option<u64>,
    /// The last window's picture's pose in the LiDAR frame of its centre,
    /// which the odometry registered it at.
    to_last_picture: Isometry3<f64>,
    /// The axis of the last step that turned by [`MIN_TURN_RAD`] or more:
    /// the rig's vertical, in the LiDAR's frame, which a gap's turns are
    /// swept about.
    turn_axis: Option<UnitVector3<f64>>,
    counts: FollowCounts,
}

impl RigFollower {
    pub fn new(params: OdometryParams) -> Self {
        Self {
            odometry: LidarOdometry::new(params),
            step: None,
            last_registered_ns: None,
            to_last_picture: Isometry3::identity(),
            turn_axis: None,
            counts: FollowCounts::default(),
        }
    }

    /// Registers `cloud` (times in seconds from the window's centre, which
    /// the sensor timed at `centre_ns`) deskewed to that centre, and then
    /// moves it, and its pose, into the LiDAR frame `skew_s` after the
    /// centre — its picture's instant — by the velocity at the centre that
    /// the registration measured; that pose, or `None` where it did not
    /// register. The odometry's steps are timed centre to centre, by the
    /// LiDAR alone: registered at its picture, a window lay mostly on one
    /// side of its pose's instant, and the steps fed back on themselves
    /// (32–45 ms early, the speed read 0.9–70 m/s off), and a free-running
    /// camera's changing skew timed them wrong (tests below). A window
    /// without times is registered as it is. A lost window keeps the
    /// velocity: the next is predicted across it from the last window
    /// registered, as across pairs the daemon dropped (until stop 45 it
    /// forgot it, and one lost right after a gap lost a weaving rig, 2.7–19 m
    /// off); once the odometry gives up (more than three in a row) and
    /// starts its map again, the follower starts again too.
    ///
    /// A window is registered twice ([`LidarOdometry::register_refined`]):
    /// first deskewed by the step between the two windows before, centred
    /// one and a half periods before its own centre; then deskewed by the
    /// step that registration ended, its turn rate extrapolated to the
    /// window's centre from that step and the one before, and registered
    /// again from there. The lag leaves a changing turn in the window, and
    /// registered once, the smear placed a weaving rig's pairs up to 11 cm
    /// to the side (2.2 cm registered again; by the step just ended, the
    /// turn not extrapolated, 2.8 cm; tests below). The linear velocity is
    /// not extrapolated: a Mid-70's 0.1 s steps are noisy sideways (up to
    /// 1 m/s at 10 m/s), and extrapolating half a step ahead amplifies that
    /// noise — on `bench accuracy --deskew streaming`'s straight 10 m/s
    /// drives, 25 of 40 calibrated within so, 27 as here (28 registered
    /// once). Where the two steps differ by more than a vehicle's
    /// ([`MAX_ACCELERATION_MPS2`]), or there is no step before, the window
    /// is registered once. `cloud` ends as the window the pose is of (on
    /// the ±15° weave of the tests below, each window's median smear under
    /// 1.5 cm).
    pub fn follow(&mut self, cloud: &mut PointCloud, centre_ns: u64, skew_s: f64) -> Option<Motion> {
        let before = self.step;
        let deskewed = before.and_then(|(velocity, _)| deskew(cloud, &velocity, 0.0).ok());
        // No step is measured where the odometry starts its map again.
        let period_s = (self.last_registered_ns.filter(|_| self.odometry.has_map()))
            .map(|t| centre_ns.saturating_sub(t) as f64 * 1e-9);
        // The step a registration ends, its turn rate extrapolated to the
        // window's centre from it and the one before, where the two are a vehicle's.
        let at_centre = |motion: &Motion| {
            let (period_s, (earlier, earlier_period_s)) = (period_s?, before?);
            let velocity = RigVelocity::from_motion(&motion.delta, period_s)?;
            let apart_s = (period_s + earlier_period_s) / 2.0;
            let acceleration = (velocity.linear - earlier.linear).norm() / apart_s;
            let turning = velocity.extrapolated(&earlier, apart_s, period_s / 2.0);
            (acceleration <= MAX_ACCELERATION_MPS2).then_some(RigVelocity { angular: turning.angular, ..velocity })
        };
        // Windows were dropped or lost since the last one registered where
        // more than one and a half windows passed (windows, not steps: the
        // step before may have spanned a gap too).
        let window_s = cloud.time_span().map(|(first_s, last_s)| last_s - first_s);
        let across_a_gap =
            before.zip(period_s).is_some_and(|((_, step_s), period_s)| period_s > 1.5 * window_s.unwrap_or(step_s));
        // The step before, over the time since the last window registered,
        // and across a gap the turns the rig may have made meanwhile.
        let predicted: Vec<Isometry3<f64>> = before
            .zip(period_s)
            .map(|((velocity, step_s), period_s)| {
                self.turns_it_may_have_made(&velocity, step_s, period_s, across_a_gap)
            })
            .unwrap_or_default();
        let registered = self.odometry.register_refined(deskewed.as_ref().unwrap_or(cloud), &predicted, |first| {
            deskew(cloud, &at_centre(first)?, 0.0).ok()
        });
        let Ok(motion) = registered else {
            self.counts.failed += 1;
            if !self.odometry.has_map() {
                (self.step, self.last_registered_ns, self.to_last_picture) = (None, None, Isometry3::identity());
            }
            if let Some(deskewed) = before.and_then(|(velocity, _)| deskew(cloud, &velocity, skew_s).ok()) {
                *cloud = deskewed;
            }
            return None;
        };
        self.counts.registered += 1;
        self.counts.across_gaps += u64::from(across_a_gap);
        if let Some(axis) = UnitVector3::try_new(motion.delta.rotation.scaled_axis(), MIN_TURN_RAD) {
            self.turn_axis = Some(axis);
        }
        self.step = period_s.and_then(|period_s| Some((RigVelocity::from_motion(&motion.delta, period_s)?, period_s)));
        self.last_registered_ns = Some(centre_ns);
        // To the picture's instant, by the velocity at the centre that the
        // registration measured (the turn extrapolated from the step it
        // ended), else the step before: 32 ms off, a weaving rig's pairs
        // 2.7 cm and 0.27° off, against 3.8 cm and 0.31° by the velocity
        // the window was registered deskewed by (test below).
        let velocity = at_centre(&motion).or(before.map(|(velocity, _)| velocity));
        let at_picture = velocity.and_then(|velocity| Some((deskew(cloud, &velocity, skew_s).ok()?, velocity)));
        let to_picture = match at_picture {
            Some((at_picture, velocity)) => {
                *cloud = at_picture;
                velocity.pose_after(skew_s)
            }
            None => Isometry3::identity(),
        };
        let delta = self.to_last_picture.inverse() * motion.delta * to_picture;
        self.to_last_picture = to_picture;
        Some(Motion { delta, pose: motion.pose * to_picture, map: motion.map })
    }

    /// Where the rig may be `period_s` after the last window registered,
    /// which it left at `velocity`, the mean of a step `step_s` long: that
    /// velocity's pose then, and `across_a_gap` (windows dropped or lost
    /// between), that pose turned about the rig's last turn axis by every
    /// [`TURN_SWEEP_STEP_RAD`] within what its turn may be off by; before
    /// any step turned, about the LiDAR's own z (a LiDAR is mounted with z
    /// near the vertical, and the registration mends a tilt; until stop 50
    /// such a gap went unswept, and a rig that began to turn in it was
    /// lost). The rate
    /// was measured half a step before the last window, so at
    /// [`MAX_TURN_ACCELERATION_RADPS2`] (α) the turn over `period_s` (T) is
    /// off by up to α·T·(T + step)/2. Why: a dropped pair
    /// or two later, the turn is what the prediction knows least. The
    /// weave of the daemon's driving test, at its heading's peak, turns
    /// 4.8° one way in 0.3 s where its rate before predicts 3.8° the other;
    /// from 8.6° off, the registration slid 4.9 m aside, and the rig was
    /// lost (tests below).
    fn turns_it_may_have_made(
        &self,
        velocity: &RigVelocity,
        step_s: f64,
        period_s: f64,
        across_a_gap: bool,
    ) -> Vec<Isometry3<f64>> {
        let predicted = velocity.pose_after(period_s);
        if !across_a_gap {
            return vec![predicted];
        }
        let axis = self.turn_axis.unwrap_or_else(Vector3::z_axis);
        let spread = MAX_TURN_ACCELERATION_RADPS2 * period_s * (period_s + step_s) / 2.0;
        let steps = (spread.min(MAX_TURN_SWEEP_RAD) / TURN_SWEEP_STEP_RAD).round() as i32;
        (-steps..=steps)
            .map(|k| predicted * UnitQuaternion::from_axis_angle(&axis, f64::from(k) * TURN_SWEEP_STEP_RAD))
            .collect()
    }

    /// The velocity the next window will be deskewed by, once two windows in a row registered.
    pub fn velocity(&self) -> Option<RigVelocity> {
        self.step.map(|(velocity, _)| velocity)
    }

    pub fn counts(&self) -> FollowCounts {
        self.counts
    }
}

/// Appends `from`'s points to `into`, moved by `to_into` (the pose of
/// `from`'s LiDAR frame in `into`'s). The intensities and tags are kept where
/// both clouds carry them; rings and times are dropped, as a window merged
/// from several has neither one ring order nor one time axis.
pub fn append_placed(into: &mut PointCloud, from: &PointCloud, to_into: &Isometry3<f64>) {
    into.points.extend(from.points.iter().map(|p| (to_into * p.cast::<f64>()).cast::<f32>()));
    extend_channel(&mut into.intensity, &from.intensity);
    extend_channel(&mut into.tag, &from.tag);
    into.ring = None;
    into.time = None;
}

/// Why a merged window could not be deskewed as one capture.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum JointDeskewError {
    #[error("its pairs carry no times, or the odometry had no velocity at its first pair")]
    Untimed,
    #[error(transparent)]
    Velocity(#[from] VelocityError),
    /// Placed pair by pair, the window's pairs agree better than deskewed
    /// by the one velocity: the rig's speed or turn changed over it.
    #[error(
        "placed pair by pair its pairs agree to {placed_m:.3} m, deskewed by one velocity to {jointly_m:.3} m \
         (the rig's speed or turn changed over the window)"
    )]
    NotSteady { placed_m: f64, jointly_m: f64 },
    /// One velocity turns the window otherwise than the odometry measured.
    #[error(
        "one velocity's heading departs {departed_deg:.2}° from the odometry's over the window \
         (the rig's turn changed over it)"
    )]
    TurnDeparted { departed_deg: f64 },
}

/// How far (°) one velocity's heading may depart from the odometry's at any
/// pair of a window deskewed by it. Measured: windows of a steady 10 m/s
/// drive 0.15° (the follower's test) and 0.37° (the supervisor's); of the
/// 3 m shuttle weaving 0.05 and 0.1 m (turning at up to 25 and 49°/s),
/// 1.7–36°, where the one velocity had settled at all.
const MAX_TURN_DEPARTURE_DEG: f64 = 1.0;

/// A calibration window merged from consecutive pairs of a moving rig, kept
/// two ways: each pair deskewed and placed by the odometry's poses in the
/// LiDAR frame of the first pair's picture, and (where the pairs carry
/// times and the odometry measured a velocity at the first) all the pairs'
/// points as measured, on one time axis from that picture's instant. The
/// second is what [`MergedWindow::deskewed_jointly`] deskews as one capture
/// by one velocity, refined over the whole window: on synthetic 10 m/s
/// Mid-70 drives through the scenes' boxes, 1 s captures cut into pairs and
/// placed by the streaming odometry calibrated within 1° / 0.1 m on 11 of
/// 20 seeds, deskewed so on 17, where the true velocity gives 16; on a road
/// cleared through them (stop 47), of 80 seeds, placed 72, jointly 75, the
/// true velocity 75, and this window's choice between the two 72: alike
/// within what a changed sample moves; with the odometry held to its
/// predictions (stop 48), placed 71, jointly 75, this window's choice 75;
/// its registrations stopping on a cycle (stop 49), placed 73, jointly 75,
/// this window's choice 77; on seeds 80–159, 76, 76 and 73: on a steady
/// road the choice is no better than either alone, and it is made for the
/// rigs that are not steady (docs/measurements/driving.md, *Calibrating
/// while driving*; docs/measurements/lcecd.md, *Held to its prediction*).
#[derive(Debug, Clone)]
pub struct MergedWindow {
    placed: PointCloud,
    /// The measured points and the velocity the odometry measured at the first pair.
    timed: Option<(PointCloud, RigVelocity)>,
    /// Each pair's picture instant on the timed capture's axis (s) and the
    /// odometry's rotation of its frame in the first pair's: the turn one
    /// velocity must follow.
    turns: Vec<(f64, UnitQuaternion<f64>)>,
    /// The first pair's centre on the sensor's clock (ns) and its picture's
    /// offset from it (s): the instant the timed capture's times count from.
    first_centre_ns: u64,
    skew_s: f64,
}

impl MergedWindow {
    /// A window begun on its first pair: `placed` its points deskewed into
    /// the LiDAR frame of its picture ([`RigFollower::follow`]), `measured`
    /// the same as the LiDAR measured them (times from the pair's centre,
    /// which the sensor timed at `centre_ns`; the picture `skew_s` after it),
    /// and `velocity` the odometry's there.
    pub fn begin(
        placed: PointCloud,
        measured: Option<&PointCloud>,
        velocity: Option<RigVelocity>,
        centre_ns: u64,
        skew_s: f64,
    ) -> Self {
        let turns = vec![(0.0, UnitQuaternion::identity())];
        let mut window = Self { placed, timed: None, turns, first_centre_ns: centre_ns, skew_s };
        if let (Some(measured), Some(velocity)) = (measured, velocity) {
            let timed = PointCloud {
                intensity: measured.intensity.as_ref().map(|_| Vec::new()),
                time: Some(Vec::new()),
                ..PointCloud::default()
            };
            window.timed = Some((timed, velocity));
            window.append_timed(measured, centre_ns);
        }
        window
    }

    /// Adds a later pair: `placed` deskewed as in [`MergedWindow::begin`],
    /// `to_first` the pose of its frame in the first pair's (the odometry's),
    /// `measured` and `centre_ns` as there. A pair without `measured` points
    /// or times ends the timed capture: a window with a gap is no capture.
    pub fn add(
        &mut self,
        placed: &PointCloud,
        to_first: &Isometry3<f64>,
        measured: Option<&PointCloud>,
        centre_ns: u64,
    ) {
        append_placed(&mut self.placed, placed, to_first);
        let from_first_ns = i128::from(centre_ns) - i128::from(self.first_centre_ns);
        self.turns.push((from_first_ns as f64 * 1e-9, to_first.rotation));
        match measured {
            Some(measured) => self.append_timed(measured, centre_ns),
            None => self.timed = None,
        }
    }

    fn append_timed(&mut self, measured: &PointCloud, centre_ns: u64) {
        let Some((timed, _)) = &mut self.timed else { return };
        let (Some(times), Some(into)) = (&measured.time, &mut timed.time) else {
            self.timed = None;
            return;
        };
        // In integers first: sensor clocks count nanoseconds since an epoch decades back.
        let from_first_ns = i128::from(centre_ns) - i128::from(self.first_centre_ns);
        let offset_s = from_first_ns as f64 * 1e-9 - self.skew_s;
        into.extend(times.iter().map(|t| t + offset_s));
        timed.points.extend_from_slice(&measured.points);
        extend_channel(&mut timed.intensity, &measured.intensity);
    }

    /// The pairs as placed by the odometry.
    pub fn placed(&self) -> &PointCloud {
        &self.placed
    }

    /// The whole window deskewed into the LiDAR frame of its first pair's
    /// picture by one velocity: the odometry's at the first pair, refined by
    /// the joint stage of [`crate::capture_velocity`] over every pair
    /// ([`refined_velocity`]) — where the rig held it. Deskewed so, a steady
    /// drive's pairs agree better than placed one by one (each 0.1 s
    /// registration's error stays in its pair); a rig that braked, sped up
    /// or turned unevenly over the window has no one velocity, and its
    /// pairs placed by the odometry agree better ([`cross_window_spread`]:
    /// braking at 2 m/s² from 10 m/s, 2.5 cm median off the scene placed,
    /// 10 cm deskewed by one velocity; the follower's tests), or one
    /// velocity turns otherwise than the odometry's heading
    /// ([`JointDeskewError::TurnDeparted`]: a weaving rig's). Where it cannot
    /// be deskewed so, the caller has [`MergedWindow::placed`].
    pub fn deskewed_jointly(&self, params: &CaptureVelocityParams) -> Result<PointCloud, JointDeskewError> {
        let (timed, streaming) = self.timed.as_ref().ok_or(JointDeskewError::Untimed)?;
        let velocity = refined_velocity(timed, *streaming, params)?;
        // The joint stage pairs each pair's points with the others', which
        // a wrong velocity can still bring together where the pairs overlap
        // little (a Mid-70's petals): on a weaving drive, pairs 3–5 mm apart
        // lay 9–22 cm off the scene, 2 cm placed. The odometry's heading is
        // good to a tenth of a degree; one velocity that turns otherwise is
        // not the rig's.
        let departed_deg = (self.turns.iter())
            .map(|(t, odometry)| (velocity.pose_after(*t).rotation.inverse() * odometry).angle())
            .fold(0.0, f64::max)
            .to_degrees();
        if departed_deg > MAX_TURN_DEPARTURE_DEG {
            return Err(JointDeskewError::TurnDeparted { departed_deg });
        }
        let jointly = deskew(timed, &velocity, 0.0).map_err(|_| JointDeskewError::Untimed)?;
        let spread = |cloud: &PointCloud| cross_window_spread(cloud, timed, params).unwrap_or(f64::INFINITY);
        let (placed_m, jointly_m) = (spread(&self.placed), spread(&jointly));
        if placed_m < jointly_m {
            return Err(JointDeskewError::NotSteady { placed_m, jointly_m });
        }
        Ok(jointly)
    }

    /// The window [deskewed jointly](MergedWindow::deskewed_jointly) where
    /// it can be, else [as placed](MergedWindow::placed) with why not: what
    /// `lcecd` calibrates and gates on.
    pub fn deskewed_else_placed(&self, params: &CaptureVelocityParams) -> (PointCloud, Option<JointDeskewError>) {
        match self.deskewed_jointly(params) {
            Ok(cloud) => (cloud, None),
            Err(why) => (self.placed.clone(), Some(why)),
        }
    }
}

/// A timed capture cut into the `count` consecutive windows of `window_s`
/// from `first_s` (on the capture's time axis) that a driver would have
/// streamed: each window's start and its points, their times as measured.
/// Points outside the windows are left out; none without times.
pub fn cut_into_windows(cloud: &PointCloud, first_s: f64, window_s: f64, count: usize) -> Vec<(f64, PointCloud)> {
    let Some(times) = cloud.time.as_ref() else { return Vec::new() };
    let mut members = vec![Vec::new(); count];
    for (i, &t) in times.iter().enumerate() {
        if let Some(window) = usize::try_from(window_of(t, first_s, window_s)).ok().and_then(|w| members.get_mut(w)) {
            window.push(i);
        }
    }
    members
        .iter()
        .enumerate()
        .map(|(window, indices)| (first_s + window as f64 * window_s, cloud.select(indices)))
        .collect()
}

/// The window a point measured at `time_s` falls in, counted from `first_s`:
/// the one rule by which [`cut_into_windows`] and `crate::capture_velocity`'s
/// joint stage assign points to windows.
pub(crate) fn window_of(time_s: f64, first_s: f64, window_s: f64) -> i64 {
    ((time_s - first_s) / window_s).floor() as i64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::lidar::{scan_driving, timed_window, LidarNoise};
    use crate::sim::scene::Scene;
    use crate::sim::LidarModel;
    use nalgebra::{Point3, Vector3};

    /// Window `k` (0.1 s) of a Mid-70 driving through `scene` at `speed_mps`,
    /// its times from its centre, and its centre (ns).
    fn drive_window(scene: &Scene, k: usize, speed_mps: f64) -> (PointCloud, u64) {
        drive_window_along(scene, k, |t| speed_mps * t)
    }

    /// [`drive_window`] of a rig `travel(t)` metres on at time `t`.
    fn drive_window_along(scene: &Scene, k: usize, travel: impl Fn(f64) -> f64) -> (PointCloud, u64) {
        drive_window_from(scene, k, |t| Isometry3::translation(travel(t), 0.0, 0.0))
    }

    /// [`drive_window`] of a rig whose LiDAR frame is at `rig(t)` at time `t`.
    fn drive_window_from(scene: &Scene, k: usize, rig: impl Fn(f64) -> Isometry3<f64>) -> (PointCloud, u64) {
        timed_window(scene, LidarModel::Mid70, 0.1 * k as f64, 0.1, &LidarNoise::default(), 3, rig)
    }

    /// Scene 3 with a road cleared over a straight drive of `metres` from
    /// the origin (the weaving shuttle's path passes within 1.5 m of none
    /// of its objects: it needs none).
    fn road(metres: f64) -> Scene {
        Scene::generate(3).with_road_driven(0.0, metres)
    }

    /// The weaving shuttle's first 48 pairs, as `lcecd`'s driving test replays them.
    fn weave() -> (Vec<(PointCloud, u64)>, impl Fn(f64) -> Isometry3<f64>) {
        let scene = Scene::generate(3);
        let rig = crate::sim::lidar::weaving_shuttle(3.0, 0.1, 4.8);
        ((0..48).map(|k| drive_window_from(&scene, k, &rig)).collect(), rig)
    }

    #[test]
    fn a_capture_is_cut_into_windows_in_time_order() {
        let capture = scan_driving(&Scene::generate(3), LidarModel::Mid70, 0.0, 0.35, &LidarNoise::default(), 3, 0.0);
        let (first, _) = capture.time_span().unwrap();
        // Three windows of 0.1 s: the last 0.05 s left out.
        let windows = cut_into_windows(&capture, first, 0.1, 3);
        assert_eq!(windows.len(), 3);
        for (k, (start_s, window)) in windows.iter().enumerate() {
            assert!((start_s - (first + 0.1 * k as f64)).abs() < 1e-12);
            let (from, to) = window.time_span().unwrap();
            assert!(from >= *start_s && to < start_s + 0.1, "window {k}: {from}..{to}");
            assert!(window.len() > 1000, "window {k}: {} points", window.len());
        }
        let kept: usize = windows.iter().map(|(_, w)| w.len()).sum();
        assert!(kept < capture.len() && kept > capture.len() * 8 / 10);
        // From 0.2 s: points before the first window are left out, a window beyond the capture is empty.
        let later: Vec<usize> = cut_into_windows(&capture, first + 0.2, 0.1, 3).iter().map(|(_, w)| w.len()).collect();
        assert_eq!(later, [windows[2].1.len(), capture.len() - kept, 0]);
        // No times: nothing to cut.
        assert!(cut_into_windows(&PointCloud { time: None, ..capture.clone() }, first, 0.1, 3).is_empty());
    }

    /// How far apart two headings are (rad, 0 to π), across the ±π wrap.
    fn heading_off(a: f64, b: f64) -> f64 {
        ((a - b + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI).abs()
    }

    /// Follows a rig turning on the spot to heading `yaw(t)` (rad) for
    /// `windows` 0.1 s windows of scene 3: a point shot at time t is seen
    /// from that heading, so a window smears by its turn. Asserts each
    /// window's heading within 0.5°; returns the raw and deskewed median
    /// smear of each window from the fourth (by then the follower has two
    /// steps to extrapolate from, and a velocity to register by).
    fn follow_a_turn(yaw: impl Fn(f64) -> f64, windows: usize) -> Vec<(f32, f32)> {
        let scene = Scene::generate(3);
        let heading = |t: f64| nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, yaw(t)).cast::<f32>();
        let mut follower = RigFollower::new(OdometryParams::default());
        let mut smears = Vec::new();
        for k in 0..windows {
            let (scanned, centre_ns) = drive_window(&scene, k, 0.0);
            let centre_s = centre_ns as f64 * 1e-9;
            let times = scanned.time.as_ref().expect("a Livox window is timed");
            let seen_at = |t: f64, p: &Point3<f32>| heading(t).inverse() * p;
            // Each point as the turning rig measures it, and as it lies in the rig's frame at the centre.
            let measured: Vec<Point3<f32>> =
                scanned.points.iter().zip(times).map(|(p, &t)| seen_at(centre_s + t, p)).collect();
            let at_centre: Vec<Point3<f32>> = scanned.points.iter().map(|p| seen_at(centre_s, p)).collect();
            let median_off = |points: &[Point3<f32>]| {
                let mut off: Vec<f32> = points.iter().zip(&at_centre).map(|(p, q)| (p - q).norm()).collect();
                off.sort_by(f32::total_cmp);
                off[off.len() / 2]
            };
            let mut window = PointCloud { points: measured, ..scanned.clone() };
            let raw = median_off(&window.points);
            let motion = follower.follow(&mut window, centre_ns, 0.0);
            let motion = motion.unwrap_or_else(|| panic!("window {k} registered"));
            let (_, _, measured_yaw) = motion.pose.rotation.euler_angles();
            // The pose is the heading of the window's centre relative to the first's.
            let turned = yaw(centre_s) - yaw(0.05);
            assert!(
                heading_off(measured_yaw, turned) < 0.5_f64.to_radians(),
                "window {k}: yaw {:.2}° for {:.2}°",
                measured_yaw.to_degrees(),
                turned.to_degrees()
            );
            if k >= 3 {
                smears.push((raw, median_off(&window.points)));
            }
        }
        smears
    }

    #[test]
    fn a_rig_turning_a_corner_is_followed_and_deskewed_for_eight_seconds() {
        // 20°/s (a vehicle's corner): a 0.1 s window smears over 2°. Eight
        // seconds of it, twice the four after which the odometry used to
        // stop turning (its unrenormalised quaternion).
        let turn = 20.0_f64.to_radians();
        for (k, (raw, deskewed)) in follow_a_turn(|t| turn * t, 80).into_iter().enumerate() {
            assert!(
                deskewed < 0.02 && deskewed < 0.2 * raw,
                "window {}, median smear: raw {raw:.3} m, deskewed {deskewed:.3} m",
                k + 3
            );
        }
    }

    #[test]
    fn a_rig_whose_turn_rate_changes_is_followed_and_deskewed() {
        // Weaving ±15° with a 4 s period, from one end of the weave (not yet
        // turning): the turn rate swings between ±23.6°/s and changes by up
        // to 3.7°/s within a window, so the velocity between the two windows
        // before, 0.1–0.2 s old, misses part of each window's turn.
        let (amplitude, period) = (15.0_f64.to_radians(), 4.0);
        let smears = follow_a_turn(|t| amplitude * (std::f64::consts::TAU * t / period).cos(), 80);
        // Deskewed by the velocity extrapolated to each window's centre:
        // the worst window 0.9 cm, 5 % of the raw smear over the drive (by
        // the step before alone: 3.1 cm, 23 %).
        for (k, (raw, deskewed)) in smears.iter().enumerate() {
            assert!(*deskewed < 0.015, "window {}, median smear: raw {raw:.3} m, deskewed {deskewed:.3} m", k + 3);
        }
        let (raw, deskewed): (f32, f32) = smears.iter().fold((0.0, 0.0), |(r, d), (a, b)| (r + a, d + b));
        assert!(deskewed < 0.1 * raw, "summed median smears: raw {raw:.3} m, deskewed {deskewed:.3} m");
    }

    #[test]
    fn a_weaving_rigs_poses_do_not_hang_on_the_odometrys_iteration_cap() {
        // Held to their predictions, five of these registrations went round
        // two or three poses millimetres apart until the odometry's cap of
        // 50 iterations (docs/measurements/lcecd.md, *Held to its
        // prediction*), so the pose each returned was whichever the cap
        // stopped on: with a cap of 51 the first pair to move, the fourth,
        // lay 0.9 mm elsewhere. Stopping on a cycle, the cap is not reached
        // and the poses are the same whatever it is.
        let (windows, _) = weave();
        let poses = |max_iterations| {
            let mut follower = RigFollower::new(OdometryParams { max_iterations, ..OdometryParams::default() });
            (windows.iter().take(17))
                .map(|(measured, centre_ns)| follower.follow(&mut measured.clone(), *centre_ns, 0.0).map(|m| m.pose))
                .collect::<Vec<_>>()
        };
        for (k, (fifty, more)) in poses(50).iter().zip(&poses(51)).enumerate() {
            let (fifty, more) = (fifty.unwrap_or_else(|| panic!("pair {k} registered")), more.unwrap());
            let apart = fifty.inverse() * more;
            assert!(
                apart.translation.vector.norm() < 1e-9 && apart.rotation.angle() < 1e-9,
                "pair {k}: {:.1e} m, {:.1e} rad apart",
                apart.translation.vector.norm(),
                apart.rotation.angle()
            );
        }
    }

    #[test]
    fn a_weaving_rigs_pairs_are_placed_where_it_was_over_a_window() {
        // The 3 m shuttle weaving 0.1 m to the side (headings to ±12°,
        // turning at up to 49°/s, the rate changing by up to 166°/s²), as
        // `lcecd`'s weaving drive: each pair of a second's window placed
        // by the odometry against where it truly was at its picture, the
        // pictures on time, 32 ms early (as the daemon test's recording's)
        // or late. Registered once, deskewed by the step before, the
        // turn's smear placed pairs up to 11 cm to the side and 0.38° off;
        // registered again deskewed anew, 2.2 cm and 0.15° (pictures on
        // time). Registered at the pictures, 32 ms early 13 cm and 0.64°
        // (late, 3.7 cm and 0.44°); at the windows' centres and moved to
        // the pictures by the velocity the pair was registered deskewed
        // by, 2.8 cm and 0.18° (3.8 cm, 0.31°); moved by the velocity at
        // the centre that the registration measured, as here, 2.6 cm and
        // 0.16° (2.7 cm, 0.27°).
        let (windows, rig) = weave();
        for skew_s in [0.0, -0.032, 0.032] {
            let mut follower = RigFollower::new(OdometryParams::default());
            // Each pair's pose and the true pose at its picture.
            let poses: Vec<(Isometry3<f64>, Isometry3<f64>)> = (windows.iter().take(45).enumerate())
                .map(|(k, (measured, centre_ns))| {
                    let motion = follower.follow(&mut measured.clone(), *centre_ns, skew_s);
                    let picture_s = *centre_ns as f64 * 1e-9 + skew_s;
                    (motion.unwrap_or_else(|| panic!("pair {k} registered")).pose, rig(picture_s))
                })
                .collect();
            let (mut worst_m, mut worst_deg) = (0.0f64, 0.0f64);
            for first in [5, 15, 25, 35] {
                for k in first + 1..first + 10 {
                    let measured = poses[first].0.inverse() * poses[k].0;
                    let truth = poses[first].1.inverse() * poses[k].1;
                    let error = truth.inverse() * measured;
                    worst_m = worst_m.max(error.translation.vector.norm());
                    worst_deg = worst_deg.max(error.rotation.angle().to_degrees());
                }
            }
            let max_deg = if skew_s == 0.0 { 0.2 } else { 0.3 };
            assert!(
                worst_m < 0.03 && worst_deg < max_deg,
                "pictures {skew_s:+} s off the windows' centres: pairs placed up to {worst_m:.3} m, {worst_deg:.2}° off"
            );
        }
    }

    #[test]
    fn a_free_running_cameras_pairs_are_followed_at_their_pictures_instants() {
        // A camera at 10.3 Hz beside the LiDAR's 10 Hz windows: each window
        // pairs with the nearest picture, up to 49 ms before or after its
        // centre; the skew shrinks 3 ms a pair and wraps by a picture's
        // period every 3.3 s (here at pair 16). Each pair's pose is of its
        // picture's instant. Registered there, a step taken as the windows'
        // 0.1 s, the speed read 3 % low before the wrap, 9.6 and then
        // 2.7 m/s after it, and the pairs after it were placed up to 25 cm
        // off; registered at the windows' centres and moved to the
        // pictures, within 2.0 cm, the speed read 4.93–5.08 m/s (timed
        // picture to picture instead, 1.5 cm and 4.92–5.14 m/s, but see the
        // next test). Those figures were taken driving through the scene's
        // box 5.3 m on; on a road cleared through it (since stop 48) the
        // pairs lie within 1.0 cm along the drive, where a skew timed wrong
        // shows, and the speed reads 4.92–5.08 m/s, but from pair 18 on,
        // 9 m down the road, the drive is poorly held sideways, up to
        // 6.3 cm: nothing beside the road is in the Mid-70's view, and the
        // courtyard's walls are flat.
        let (scene, speed) = (road(12.0), 5.0);
        let mut follower = RigFollower::new(OdometryParams::default());
        let picture_period = 1.0 / 10.3;
        let mut first = None;
        for k in 0..24 {
            let (mut cloud, centre_ns) = drive_window(&scene, k, speed);
            let centre_s = centre_ns as f64 * 1e-9;
            let picture_s = ((centre_s - 0.048) / picture_period).round() * picture_period + 0.048;
            let skew_s = picture_s - centre_s;
            let pose = follower.follow(&mut cloud, centre_ns, skew_s).unwrap_or_else(|| panic!("pair {k}")).pose;
            if k < 5 {
                continue;
            }
            let &mut (first_pose, first_s) = first.get_or_insert((pose, picture_s));
            let travelled = (first_pose.inverse() * pose).translation.vector;
            let off = travelled - Vector3::x() * speed * (picture_s - first_s);
            assert!(
                off.x.abs() < 0.015 && off.yz().norm() < 0.1,
                "pair {k} (skew {skew_s:+.3} s) placed {:.3} m along the drive and {:.3} m across it off",
                off.x,
                off.yz().norm()
            );
            let read = follower.velocity().map(|v| v.linear.norm());
            assert!(
                read.is_some_and(|v| (v - speed).abs() < 0.2),
                "pair {k} (skew {skew_s:+.3} s): speed read {read:?}"
            );
        }
    }

    #[test]
    fn a_weaving_rig_is_followed_as_steadily_whatever_its_cameras_skew() {
        // `lcecd`'s weaving drive, its recording of one period looped (as
        // the daemon test replays it) four times, its pictures 45 ms before
        // or after the windows' centres. The follower registers each window
        // at its centre and then moves it to its picture: deskewed to the
        // picture and registered there, most of a window lay on one side of
        // the instant its pose was of, and the step that deskewed the next
        // window fed back on itself: 45 ms early, over six loops, the speed
        // read swung up to 70 m/s off the rig's (32 ms early, 0.9 m/s off);
        // here it stays within 0.1 m/s of the rig's, skew or none.
        let (windows, rig) = weave();
        for skew_s in [-0.045, 0.045] {
            let mut follower = RigFollower::new(OdometryParams::default());
            for n in 0..48 * 4 {
                let (measured, centre_ns) = &windows[n % 48];
                let centre_ns = centre_ns + (n / 48) as u64 * 4_800_000_000;
                let motion = follower.follow(&mut measured.clone(), centre_ns, skew_s);
                assert!(motion.is_some(), "skew {skew_s} s: pair {n} registered");
                let centre_s = centre_ns as f64 * 1e-9;
                let stepped = (rig(centre_s).translation.vector - rig(centre_s - 0.1).translation.vector).norm();
                let read = follower.velocity().map_or(0.0, |v| v.linear.norm());
                assert!(
                    n < 3 || (read - stepped / 0.1).abs() < 0.1,
                    "skew {skew_s} s: pair {n}, speed read {read:.3} m/s for {:.3}",
                    stepped / 0.1
                );
            }
        }
    }

    /// Follows the pairs `taken` of `windows` (the rest dropped, as `lcecd`
    /// drops those it falls behind on), the pair `lost` cut to 20 points so
    /// that it cannot register, and asserts that every other pair from the
    /// fifth on is placed within 5 cm of where `rig` was, relative to pair
    /// 5; `what` names the case. The follower's counts at the end.
    fn assert_followed_within_5_cm(
        windows: &[(PointCloud, u64)],
        rig: &impl Fn(f64) -> Isometry3<f64>,
        taken: impl Iterator<Item = usize>,
        lost: Option<usize>,
        what: &str,
    ) -> FollowCounts {
        let mut follower = RigFollower::new(OdometryParams::default());
        // The pose measured and the true pose at pair 5, once locked on.
        let mut locked_on = (Isometry3::identity(), Isometry3::identity());
        for k in taken {
            let (cloud, centre_ns) = &windows[k];
            let mut cloud = cloud.clone();
            if Some(k) == lost {
                cloud = PointCloud { points: cloud.points[..20].to_vec(), ..PointCloud::default() };
                assert!(follower.follow(&mut cloud, *centre_ns, 0.0).is_none(), "{what}: the sparse pair registered");
                continue;
            }
            let motion = follower.follow(&mut cloud, *centre_ns, 0.0);
            let pose = motion.unwrap_or_else(|| panic!("{what}: pair {k} registered")).pose;
            let true_pose = rig(*centre_ns as f64 * 1e-9);
            if k == 5 {
                locked_on = (pose, true_pose);
            }
            let truth = locked_on.1.inverse() * true_pose;
            let off_m = (truth.inverse() * (locked_on.0.inverse() * pose)).translation.vector.norm();
            assert!(k < 5 || off_m < 0.05, "{what}: pair {k} placed {off_m:.3} m off");
        }
        follower.counts()
    }

    #[test]
    fn a_rig_is_followed_across_the_pairs_a_daemon_fell_behind_on() {
        // One pair in four dropped. Each pair after a gap is predicted on by
        // the time passed, not by one step of the last motion, as it was
        // until stop 40: then pair 14 was placed 2.1 m off, past the second gap.
        let (windows, rig) = weave();
        let taken = (0..6).chain((6..45).filter(|k| k % 4 != 0));
        let counts = assert_followed_within_5_cm(&windows, &rig, taken, None, "one in four dropped");
        // Pairs 8, 12, …, 40 dropped with a pair after them: nine gaps bridged.
        assert_eq!(counts, FollowCounts { registered: 35, failed: 0, across_gaps: 9 });
    }

    #[test]
    fn a_weaving_rig_is_followed_across_two_to_four_pairs_dropped_in_a_row() {
        // Gaps where the weave's turn rate changes most (its heading at a
        // peak, from pairs 8 and 32) and least (crossing the line, from
        // pair 14). Predicted by the turn rate before the gap alone, the
        // turn came out up to 8.6° wrong, and the registration slid up to
        // 8.4 m: the rig was lost in 8 of these 9 gaps. Swept over the turns
        // it may have made, every pair stays placed within 5 cm (measured
        // up to 4.2 cm).
        let (windows, rig) = weave();
        for (gap, from) in [2, 3, 4].into_iter().flat_map(|gap| [8, 14, 32].map(|from| (gap, from))) {
            let taken = (0..48).filter(|k| !(from..from + gap).contains(k));
            let counts =
                assert_followed_within_5_cm(&windows, &rig, taken, None, &format!("{gap} dropped from {from}"));
            assert_eq!(counts.across_gaps, 1, "{gap} dropped from {from}");
        }
    }

    #[test]
    fn a_rig_that_begins_to_turn_while_pairs_are_dropped_is_followed() {
        // Standing for a second, then turning on the spot at 150°/s² (the
        // most `MAX_TURN_ACCELERATION_RADPS2` allows for) up to 45°/s, the
        // first pairs of the turn dropped. No step before the gap turned,
        // so none showed the rig's vertical: until the sweep took the
        // LiDAR's z for it, four dropped went unswept, and the pair after
        // them, 13.5° on, was registered at 0.02°: the rig was lost. Each pair through the turn's first 36°
        // within 0.5° (measured up to 0.06°) and 5 cm (3.3 cm) of where it stood.
        let scene = Scene::generate(3);
        let (acceleration, top_rate) = (MAX_TURN_ACCELERATION_RADPS2, 45_f64.to_radians());
        let yaw = move |t: f64| {
            let (turning_s, ramp_s) = ((t - 1.0).max(0.0), top_rate / acceleration);
            let ramped_s = turning_s.min(ramp_s);
            0.5 * acceleration * ramped_s * ramped_s + top_rate * (turning_s - ramped_s)
        };
        let rig = move |t: f64| Isometry3::rotation(Vector3::z() * yaw(t));
        for gap in 2..=4 {
            let mut follower = RigFollower::new(OdometryParams::default());
            for k in (0..20).filter(|k| !(10..10 + gap).contains(k)) {
                let (mut cloud, centre_ns) = drive_window_from(&scene, k, rig);
                let motion = follower.follow(&mut cloud, centre_ns, 0.0);
                let pose = motion.unwrap_or_else(|| panic!("{gap} dropped: pair {k} registered")).pose;
                let (_, _, measured_yaw) = pose.rotation.euler_angles();
                let turned = yaw(centre_ns as f64 * 1e-9) - yaw(0.05);
                assert!(
                    heading_off(measured_yaw, turned) < 0.5_f64.to_radians() && pose.translation.vector.norm() < 0.05,
                    "{gap} dropped: pair {k} at {:.2}° for {:.2}°, {:.3} m from where it stood",
                    measured_yaw.to_degrees(),
                    turned.to_degrees(),
                    pose.translation.vector.norm()
                );
            }
            assert_eq!(follower.counts().across_gaps, 1, "{gap} dropped");
        }
    }

    #[test]
    fn a_window_lost_after_dropped_pairs_is_predicted_across_as_they_are() {
        // The weave's pairs dropped two or three in a row, and the window
        // after the gap, or the one after that, lost (too few points). Until
        // the follower kept its velocity across a lost window, the next was
        // predicted by the odometry's last step from the coasted pose, and
        // these lost the rig: 19 m, 4.6 m and 15.6 m off (the second 0.21 m);
        // the sweep needs windows, not steps, to tell a gap (the step before
        // spanned one): 2.2 m. Each pair stays within 5 cm here (measured up
        // to 4.1 cm).
        let (windows, rig) = weave();
        for (gap, from, lost) in [(2, 8, 10), (2, 8, 11), (3, 14, 18), (3, 20, 24)] {
            let taken = (0..48).filter(|k| !(from..from + gap).contains(k));
            let what = format!("{gap} dropped from {from}, {lost} lost");
            let counts = assert_followed_within_5_cm(&windows, &rig, taken, Some(lost), &what);
            assert_eq!(counts.failed, 1, "{what}");
        }
    }

    #[test]
    fn a_rig_already_at_thirty_metres_a_second_is_locked_onto_within_four_windows() {
        // `lcecd` restarted on the road: the first motion is predicted as none, 3 m short.
        // (On 1 m voxels this drive is lost after three windows.) Six windows, 18 m: the
        // courtyard's front wall ends the drive soon after. Locked onto the speed: from
        // window 3 each step within 0.3 m along the drive (measured 0.11). Sideways the
        // road holds it within 1 m a step (measured 0.75): nothing beside the road is in
        // the Mid-70's view, and the walls are flat (through the scene's box 5.3 m on, as
        // until stop 48, each step was within 0.3 m every way; on the roads of seeds 0–15
        // the worst step from window 3 is 0.05–3.3 m off, mostly sideways, held to the
        // predictions or not: `odometry::hold_to`).
        let scene = road(18.0);
        let mut follower = RigFollower::new(OdometryParams::default());
        for k in 0..6 {
            let (mut window, centre_ns) = drive_window(&scene, k, 30.0);
            let motion = follower.follow(&mut window, centre_ns, 0.0);
            let motion = motion.unwrap_or_else(|| panic!("window {k} registered"));
            if k >= 3 {
                let step = motion.delta.translation.vector;
                assert!((step.x - 3.0).abs() < 0.3 && step.yz().norm() < 1.0, "window {k}: a step of {step:?}");
            }
        }
    }

    #[test]
    fn a_lost_window_is_counted_and_predicted_across_until_the_odometry_gives_up() {
        let scene = road(7.0);
        let mut follower = RigFollower::new(OdometryParams::default());
        // From a standing start the first motions are measured from no prediction: five windows in.
        for k in 0..5 {
            let (mut window, centre_ns) = drive_window(&scene, k, 10.0);
            assert!(follower.follow(&mut window, centre_ns, 0.0).is_some(), "window {k}");
        }
        let velocity = follower.velocity().expect("a velocity after four motions");
        assert!((velocity.linear - Vector3::new(10.0, 0.0, 0.0)).norm() < 1.0, "{velocity:?}");
        // A window with too few points to register: counted, the velocity kept, and the
        // next window's motion measured across it from the last one registered.
        let sparse = || PointCloud { points: vec![Point3::new(5.0, 0.0, 0.0); 3], ..Default::default() };
        assert!(follower.follow(&mut sparse(), 550_000_000, 0.0).is_none());
        assert_eq!(follower.velocity(), Some(velocity));
        assert_eq!(follower.counts(), FollowCounts { registered: 5, failed: 1, across_gaps: 0 });
        let (mut window, centre_ns) = drive_window(&scene, 6, 10.0);
        let motion = follower.follow(&mut window, centre_ns, 0.0).expect("the window after the lost one");
        assert_eq!(follower.counts(), FollowCounts { registered: 6, failed: 1, across_gaps: 1 });
        assert!((motion.delta.translation.vector - Vector3::new(2.0, 0.0, 0.0)).norm() < 0.2, "{motion:?}");
        let velocity = follower.velocity().expect("a velocity across the lost window");
        assert!((velocity.linear - Vector3::new(10.0, 0.0, 0.0)).norm() < 1.0, "{velocity:?}");
        // Four lost in a row: the odometry starts its map again, and the follower its velocity.
        for k in 7..11 {
            assert!(follower.follow(&mut sparse(), 50_000_000 + k * 100_000_000, 0.0).is_none());
        }
        assert_eq!(follower.velocity(), None);
        assert_eq!(follower.counts(), FollowCounts { registered: 6, failed: 5, across_gaps: 1 });
    }

    /// Ten pairs after `lead_in` of a Mid-70 rig `travel(t)` metres on at
    /// time `t`, followed from pair 0 and merged into one window, each pair's
    /// picture `skew_s` after its centre.
    fn merged_window(scene: &Scene, travel: impl Fn(f64) -> f64 + Copy, skew_s: f64, lead_in: usize) -> MergedWindow {
        merged_window_from(scene, move |t| Isometry3::translation(travel(t), 0.0, 0.0), skew_s, lead_in)
    }

    /// [`merged_window`] of a rig whose LiDAR frame is at `rig(t)` at time `t`.
    fn merged_window_from(
        scene: &Scene,
        rig: impl Fn(f64) -> Isometry3<f64> + Copy,
        skew_s: f64,
        lead_in: usize,
    ) -> MergedWindow {
        let mut follower = RigFollower::new(OdometryParams::default());
        for k in 0..lead_in {
            let (mut cloud, centre_ns) = drive_window_from(scene, k, rig);
            follower.follow(&mut cloud, centre_ns, 0.0).expect("lead-in registered");
        }
        let mut window: Option<(MergedWindow, Isometry3<f64>)> = None;
        for k in lead_in..lead_in + 10 {
            let (measured, centre_ns) = drive_window_from(scene, k, rig);
            let mut placed = measured.clone();
            let pose = follower.follow(&mut placed, centre_ns, skew_s).expect("registered").pose;
            match &mut window {
                None => {
                    let merged = MergedWindow::begin(placed, Some(&measured), follower.velocity(), centre_ns, skew_s);
                    window = Some((merged, pose));
                }
                Some((merged, first)) => merged.add(&placed, &(first.inverse() * pose), Some(&measured), centre_ns),
            }
        }
        window.expect("a window").0
    }

    #[test]
    fn a_window_of_pairs_is_deskewed_as_one_capture_from_the_odometrys_velocity() {
        let (scene, speed) = (road(13.0), 10.0);
        let pair = |k: usize| drive_window(&scene, k, speed);
        // Ten pairs from the fourth on, the picture at the first one's centre plus 20 ms.
        let skew_s = 0.02;
        let window = merged_window(&scene, |t| speed * t, skew_s, 3);
        let at_picture = scene.driven(speed * (0.35 + skew_s));
        let jointly = window.deskewed_jointly(&CaptureVelocityParams::default()).expect("deskewed as one capture");
        assert_eq!(jointly.len(), window.placed().len());
        // The same capture deskewed by the true velocity: the floor (range noise, grazing rays).
        let true_velocity = RigVelocity { linear: Vector3::new(speed, 0.0, 0.0), angular: Vector3::zeros() };
        let truth = deskew(&window.timed.as_ref().expect("a capture").0, &true_velocity, 0.0).unwrap();
        let off = |cloud: &PointCloud| at_picture.median_off_surface(cloud);
        let (placed, jointly, truth) = (off(window.placed()), off(&jointly), off(&truth));
        // Measured: placed 2.2 cm (7.9 cm before the odometry held its
        // registrations to their predictions, stop 48), jointly 1.60 cm, by
        // the true velocity 1.59 cm.
        assert!(
            jointly < truth + 0.002 && jointly < 0.8 * placed,
            "median off the scene: placed {placed:.4} m, jointly {jointly:.4} m, by the true velocity {truth:.4} m"
        );
        // A pair without its measured points leaves no capture to deskew.
        let mut gapped = window.clone();
        gapped.add(window.placed(), &Isometry3::identity(), None, 2_000_000_000);
        assert_eq!(gapped.deskewed_jointly(&CaptureVelocityParams::default()).unwrap_err(), JointDeskewError::Untimed);
        // Nor does one begun without a velocity.
        let unmoving = MergedWindow::begin(window.placed().clone(), Some(&pair(3).0), None, 0, 0.0);
        assert_eq!(
            unmoving.deskewed_jointly(&CaptureVelocityParams::default()).unwrap_err(),
            JointDeskewError::Untimed
        );
    }

    #[test]
    fn a_braking_rigs_window_is_taken_as_placed_not_deskewed_by_one_velocity() {
        // Braking at 2 m/s² from 10 m/s: over the window's second the speed
        // falls from 9.3 to 7.3 m/s, and no one velocity places all its pairs.
        let travel = |t: f64| 10.0 * t - t * t;
        let scene = road(travel(1.6));
        // From a standing start the odometry locks on over five windows.
        let window = merged_window(&scene, travel, 0.0, 6);
        let params = CaptureVelocityParams::default();
        let (cloud, why) = window.deskewed_else_placed(&params);
        let Some(JointDeskewError::NotSteady { placed_m, jointly_m }) = why else {
            panic!("a braking rig's window deskewed by one velocity: {why:?}")
        };
        assert!(placed_m < jointly_m, "{placed_m} m, {jointly_m} m");
        assert_eq!(cloud.points, window.placed().points);
        // Rightly: the pairs as placed lie nearer the scene than the capture deskewed by one velocity.
        let (timed, streaming) = window.timed.as_ref().expect("a capture");
        let one_velocity = deskew(timed, &refined_velocity(timed, *streaming, &params).unwrap(), 0.0).unwrap();
        let at_picture = scene.driven(travel(0.65));
        let (placed, jointly) = (at_picture.median_off_surface(&cloud), at_picture.median_off_surface(&one_velocity));
        assert!(placed < jointly, "median off the scene: placed {placed:.4} m, by one velocity {jointly:.4} m");
    }

    #[test]
    fn a_weaving_rigs_window_is_taken_as_placed_its_one_velocity_turning_otherwise() {
        // The 3 m shuttle weaving 0.05 m to the side (headings to ±6°,
        // turning at up to 25°/s), as `lcec sim --recording --weave` drives
        // it: from 1.15 s in, the joint stage settles on a velocity that
        // turns 6° from the odometry's heading, its points 21 cm off the
        // scene where the pairs as placed lie 1.6 cm off.
        let (scene, params) = (Scene::generate(3), CaptureVelocityParams::default());
        let rig = crate::sim::lidar::weaving_shuttle(3.0, 0.05, 4.8);
        let window = merged_window_from(&scene, &rig, 0.0, 11);
        let (cloud, why) = window.deskewed_else_placed(&params);
        let Some(JointDeskewError::TurnDeparted { departed_deg }) = why else {
            panic!("a weaving rig's window deskewed by one velocity: {why:?}")
        };
        assert!(departed_deg > 2.0 * MAX_TURN_DEPARTURE_DEG, "{departed_deg}°");
        assert_eq!(cloud.points, window.placed().points);
        let (timed, streaming) = window.timed.as_ref().expect("a capture");
        let one_velocity = deskew(timed, &refined_velocity(timed, *streaming, &params).unwrap(), 0.0).unwrap();
        // The first pair's picture: its centre, 1.15 s into the drive.
        let off_scene = |cloud: &PointCloud| scene.median_off_surface_from(&rig(1.15), cloud);
        let (placed, jointly) = (off_scene(&cloud), off_scene(&one_velocity));
        assert!(
            placed < 0.02 && jointly > 5.0 * placed,
            "median off the scene: placed {placed:.4} m, by one velocity {jointly:.4} m"
        );
    }

    #[test]
    fn a_windows_times_count_from_its_first_picture_on_a_clock_of_decades() {
        // A sensor clock in nanoseconds since 1970: 1.7e18 ns, beyond f64's integers.
        let (first_ns, skew_s) = (1_700_000_000_123_456_789_u64, 0.02);
        let pair = |t: f64| PointCloud {
            points: vec![nalgebra::Point3::new(5.0, 0.0, 0.0)],
            time: Some(vec![t]),
            ..PointCloud::default()
        };
        let velocity = RigVelocity { linear: Vector3::new(10.0, 0.0, 0.0), angular: Vector3::zeros() };
        let mut window = MergedWindow::begin(pair(0.0), Some(&pair(-0.04)), Some(velocity), first_ns, skew_s);
        window.add(&pair(0.0), &Isometry3::identity(), Some(&pair(0.03)), first_ns + 100_000_000);
        let times = window.timed.as_ref().and_then(|(timed, _)| timed.time.clone()).expect("timed");
        let expected = [-0.04 - skew_s, 0.1 + 0.03 - skew_s];
        assert!(times.iter().zip(expected).all(|(t, e)| (t - e).abs() < 1e-9), "{times:?} for {expected:?}");
    }

    #[test]
    fn a_placed_window_keeps_the_channels_both_clouds_carry() {
        let cloud = |x: f32, tag: Option<u8>| PointCloud {
            points: vec![nalgebra::Point3::new(x, 0.0, 0.0)],
            intensity: Some(vec![x]),
            ring: Some(vec![1]),
            time: Some(vec![0.0]),
            tag: tag.map(|t| vec![t]),
        };
        let mut into = cloud(1.0, Some(7));
        append_placed(&mut into, &cloud(2.0, None), &Isometry3::translation(0.0, 1.0, 0.0));
        assert_eq!(into.points, vec![nalgebra::Point3::new(1.0, 0.0, 0.0), nalgebra::Point3::new(2.0, 1.0, 0.0)]);
        assert_eq!(into.intensity, Some(vec![1.0, 2.0]));
        assert_eq!((into.tag, into.ring, into.time), (None, None, None));
    }
}
