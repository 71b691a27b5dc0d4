//! The daemon's decisions, without I/O: what to do with each synchronised
//! pair, when to recalibrate, and whether to accept the result.
//!
//! Like a sans-IO protocol core it takes values (pairs, calibration results,
//! the current instant) and returns [`Output`]s that the caller carries out —
//! publish, persist, record, emit an event, run a calibration. The daemon's
//! core thread drives it; tests drive it directly, frame by frame.
//!
//! **Flow.** While monitoring, at most `rate_hz` pairs per second are scored by
//! the [`DriftMonitor`]. When it reports `degraded` (and recalibration is
//! enabled), the supervisor collects `calibration_frames + validation_frames`
//! calibration windows, each merged from `pairs_per_window` consecutive pairs
//! (a Livox cloud needs about a second to fill the image), asks for a
//! calibration of the first ones from the extrinsic in service, and hands the
//! result to the [gate](crate::daemon::gate) with the rest.
//!
//! **Every window a scene of its own.** A window starts only on a pair that
//! shows none of the scenes the windows collected so far began on
//! ([`DriftParams::shows_scene`], the rule the monitor's sightings end by):
//! where the odometry knows the rig's pose, a pair at least
//! `sighting_distance_m` from where each of them began or turned
//! `sighting_turn_deg` from its heading there; where it does not,
//! one whose [`SceneSignature`] differs. Pairs of those scenes are passed
//! over. A vehicle standing at a light would otherwise hand the solver and
//! the gate one scene several times, and a validation window that is the
//! solver's own scene again proves nothing: a score's false minimum is the
//! scene's, and it would pass. By distance, a bus passing the standing
//! vehicle does not make the street a new scene, and a street whose views
//! all look alike does not stall the collection. While the rig does not move
//! on (or the view does not change), collection waits, within the time
//! budget. A fixed installation
//! ([`EVERY_FRAME_A_NEW_SCENE`](crate::drift::EVERY_FRAME_A_NEW_SCENE)) takes
//! consecutive pairs.
//!
//! **Verdict.** Accepted: the new
//! extrinsic is persisted, recorded, published, and the monitor learns its
//! baseline again. Rejected, failed or over the time budget: the extrinsic in
//! service stays, the decision is recorded, the drift evidence is cleared (a
//! drift must be detected afresh) and no new attempt starts before
//! `retry_after`.

use std::time::{Duration, Instant};

use image::RgbImage;
use serde_json::json;

use crate::calibrate::Calibration;
use crate::capture_velocity::CaptureVelocityParams;
use crate::cloud::PointCloud;
use crate::daemon::gate::{judge, Candidate, GateParams, ValidationFrame, Verdict};
use crate::daemon::state::{now_unix_s, Decision, Persisted};
use crate::deskew::RigVelocity;
use crate::drift::{
    monitor_samples, score_pair, Baseline, DriftMonitor, DriftParams, DriftState, FrameScore, MonitorCounts,
    MonitorImage, RigPose, SceneSignature, SceneView,
};
use crate::follow::{FollowCounts, JointDeskewError, MergedWindow, RigFollower};
use crate::geometry::{CameraModel, Extrinsic};
use crate::odometry::{Motion, OdometryParams};
use crate::pnp::{rotation_sigma_deg, translation_sigma_m};
use crate::publish::{EventKind, Origin};
use nalgebra::Isometry3;

/// Parameters of the supervisor (from `[monitor]` and `[recalibration]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorParams {
    pub drift: DriftParams,
    /// Pairs scored per second at most.
    pub rate_hz: f64,
    pub recalibration_enabled: bool,
    pub calibration_frames: usize,
    pub validation_frames: usize,
    /// Monitoring pairs merged into one calibration window.
    pub pairs_per_window: usize,
    /// Collection plus calibration must finish within this.
    pub time_budget: Duration,
    pub retry_after: Duration,
    pub gate: GateParams,
    /// LiDAR odometry over every pair, so that the monitor's sightings end by
    /// distance travelled ([`DriftParams::sighting_distance_m`]); `None`
    /// ends them by scene signature alone (and a fixed installation needs none).
    pub odometry: Option<OdometryParams>,
}

impl Default for SupervisorParams {
    fn default() -> Self {
        Self {
            drift: DriftParams::default(),
            rate_hz: 10.0,
            recalibration_enabled: true,
            calibration_frames: 3,
            validation_frames: 2,
            pairs_per_window: 10,
            time_budget: Duration::from_secs(60),
            retry_after: Duration::from_secs(30),
            gate: GateParams::default(),
            odometry: Some(OdometryParams::default()),
        }
    }
}

/// A synchronised LiDAR window and camera frame.
#[derive(Debug, Clone)]
pub struct Pair {
    /// The window's points; their times, where the driver gives them, in
    /// seconds from the window's centre (what the odometry deskews by).
    pub cloud: PointCloud,
    pub image: RgbImage,
    /// Sensor time of the window's centre (ns, the LiDAR's clock).
    pub sensor_time_ns: u64,
    /// Camera time − window centre (s).
    pub skew_s: f64,
}

/// Calibration windows to solve from the extrinsic in service, and the
/// gate's windows to deskew for [`Supervisor::on_calibration`].
///
/// Every window is deskewed by the worker ([`CalibrationJob::deskewed`]):
/// as one capture it takes about a tenth of a second a window, which the
/// core thread, handling a pair every 0.1 s, cannot spare.
#[derive(Debug, Clone)]
pub struct CalibrationJob {
    /// Windows to calibrate on; none for a manual check (a person gave the
    /// candidate), whose job is only to deskew `validation`.
    pub frames: Vec<(MergedWindow, RgbImage)>,
    /// The gate's windows; their images stay with the supervisor.
    pub validation: Vec<MergedWindow>,
    pub initial: Extrinsic,
    pub camera: CameraModel,
}

/// A [`CalibrationJob`]'s windows as they are calibrated and gated on.
#[derive(Debug, Clone)]
pub struct DeskewedJob {
    /// One cloud per [`CalibrationJob::frames`] window, in order.
    pub frames: Vec<PointCloud>,
    /// One cloud per [`CalibrationJob::validation`] window, in order.
    pub validation: Vec<PointCloud>,
    /// Why each window taken as placed was (a fixed installation's have no times).
    pub placed: Vec<JointDeskewError>,
}

impl CalibrationJob {
    /// Each window deskewed as one capture where it can be, else as the
    /// odometry placed it ([`MergedWindow::deskewed_else_placed`]).
    pub fn deskewed(&self, params: &CaptureVelocityParams) -> DeskewedJob {
        let mut placed = Vec::new();
        let mut deskew = |window: &MergedWindow| {
            let (cloud, why) = window.deskewed_else_placed(params);
            placed.extend(why);
            cloud
        };
        let frames = self.frames.iter().map(|(window, _)| deskew(window)).collect();
        let validation = self.validation.iter().map(&mut deskew).collect();
        DeskewedJob { frames, validation, placed }
    }
}

/// What came of a [`CalibrationJob`], for [`Supervisor::on_calibration`].
#[derive(Debug, Clone)]
pub struct CalibrationReport {
    /// The calibration, or why none came; `None` where the job asked for
    /// none ([`CalibrationJob::frames`] empty).
    pub result: Option<Result<Calibration, String>>,
    /// The job's validation windows as deskewed ([`DeskewedJob::validation`]).
    pub validation: Vec<PointCloud>,
}

impl CalibrationReport {
    /// No calibration came, for `reason`.
    pub fn failed(reason: impl Into<String>) -> Self {
        Self { result: Some(Err(reason.into())), validation: Vec::new() }
    }
}

/// What the caller must do.
#[derive(Debug, Clone)]
pub enum Output {
    /// The extrinsic in service or the monitor's state changed: publish a message now.
    Publish,
    Event {
        kind: EventKind,
        value: f64,
        detail: String,
    },
    /// Make this the persisted extrinsic in service.
    Persist(Persisted),
    /// Append to the history.
    Record(Box<Decision>),
    /// Run this job (a calibration, or a manual check's deskew) off the
    /// caller's thread and report with [`Supervisor::on_calibration`].
    Calibrate(Box<CalibrationJob>),
}

/// Outcomes of recalibrations so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecalibrationCounts {
    pub started: u64,
    pub accepted: u64,
    pub rejected: u64,
}

/// The supervisor's state as health, metrics and heartbeats report it.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub service: Persisted,
    /// Covariance of the extrinsic in service, where a calibration computed it.
    pub covariance: Option<nalgebra::Matrix6<f64>>,
    pub state: DriftState,
    pub evidence: f64,
    pub last_score: Option<FrameScore>,
    pub baseline: Baseline,
    pub baseline_learnt: bool,
    pub counts: MonitorCounts,
    /// `None` without odometry (sightings end by signature alone).
    pub odometry: Option<FollowCounts>,
    /// The rig's velocity between the last two windows the odometry
    /// registered (what the next pair is deskewed by), if it has one.
    pub velocity: Option<RigVelocity>,
    pub rate_limited: u64,
    pub recalibrations: RecalibrationCounts,
    /// Why the last candidate was accepted or rejected.
    pub last_verdict: Option<String>,
    pub sensor_time_ns: u64,
}

/// Why windows are being collected.
#[derive(Debug, Clone, Copy)]
enum Purpose {
    /// Drift was detected: calibrate, then gate.
    Recalibration,
    /// A person proposed this extrinsic: gate it.
    Manual(Extrinsic),
}

impl Purpose {
    /// Whose decision it ends in.
    fn origin(self) -> Origin {
        match self {
            Self::Recalibration => Origin::Auto,
            Self::Manual(_) => Origin::Manual,
        }
    }
}

/// A pair as the LiDAR measured it, before [`RigFollower::follow`] deskewed
/// it, and the velocity the odometry measured at it.
struct Measured {
    cloud: PointCloud,
    velocity: Option<RigVelocity>,
}

/// Windows being collected for a recalibration or a manual check.
struct Collection {
    started: Instant,
    purpose: Purpose,
    /// Windows wanted in all.
    needed: usize,
    windows: Vec<(MergedWindow, RgbImage)>,
    /// The window being merged, and the pairs merged into it.
    current: Option<(MergedWindow, RgbImage)>,
    merged: usize,
    /// The odometry's motion at the window's first pair, where it knew it.
    window_first: Option<Motion>,
    /// What each window's first pair showed and where, collected or being merged.
    scenes: Vec<SceneView>,
    /// Pairs passed over because they showed a scene already collected.
    repeated_pairs: u64,
    /// Windows given up on and begun again because their pairs could not
    /// be placed together: the odometry started a new map amid them, or,
    /// on a vehicle, did not know the first pair's pose.
    windows_begun_again: u64,
}

impl Collection {
    fn new(started: Instant, purpose: Purpose, needed: usize) -> Self {
        Self {
            started,
            purpose,
            needed,
            windows: Vec::new(),
            current: None,
            merged: 0,
            window_first: None,
            scenes: Vec::new(),
            repeated_pairs: 0,
            windows_begun_again: 0,
        }
    }

    /// Merges `pair` (taken with the rig where `motion` places it, where the
    /// odometry knows it) into the window being collected, or starts a window
    /// on it if it shows a new scene; true once all windows are there. A moving rig's
    /// pairs are merged in the LiDAR frame of the window's first, the one its
    /// image was taken from: at 10 m/s a 1 s window would otherwise smear the
    /// scene over 10 m. A pair whose pose is not known, in a window whose
    /// first pose is, cannot be placed and is passed over. Nor can a pair
    /// in another of the odometry's maps than the window's first
    /// ([`Motion::map`]: the travel between the two is a guess, coasted
    /// then held, and at 10 m/s four windows lost leave it a metre or more
    /// short), or, on a vehicle (odometry on), any pair after a first whose
    /// pose the odometry did not know: the window is given up on and begun
    /// again on that pair. Where the pairs
    /// come `measured` too (on a vehicle), the window also keeps them as one
    /// timed capture ([`MergedWindow`]).
    fn add(
        &mut self,
        pair: Pair,
        motion: Option<Motion>,
        measured: Option<Measured>,
        params: &SupervisorParams,
    ) -> bool {
        let pose = motion.map(|motion| motion.pose);
        let in_another_map = self.window_first.zip(motion).is_some_and(|(first, now)| first.map != now.map);
        let first_unplaced = params.odometry.is_some() && self.window_first.is_none();
        if self.current.is_some() && (in_another_map || first_unplaced) {
            self.current = None;
            self.merged = 0;
            // The scene of the window given up on (the last begun) is not collected.
            self.scenes.pop();
            self.windows_begun_again += 1;
        }
        match &mut self.current {
            Some(window) => {
                let to_window = match (self.window_first.map(|first| first.pose), pose) {
                    (Some(first), Some(now)) => first.inverse() * now,
                    (Some(_), None) => return false,
                    (None, _) => Isometry3::identity(),
                };
                let measured = measured.as_ref().map(|m| &m.cloud);
                window.0.add(&pair.cloud, &to_window, measured, pair.sensor_time_ns);
            }
            None => {
                let scene = SceneView {
                    signature: SceneSignature::of_image(&pair.image, &params.drift),
                    pose: motion.map(RigPose::from),
                };
                if self.scenes.iter().any(|seen| params.drift.shows_scene(seen, &scene)) {
                    self.repeated_pairs += 1;
                    return false;
                }
                self.scenes.push(scene);
                let (measured, velocity) = measured.map_or((None, None), |m| (Some(m.cloud), m.velocity));
                let window =
                    MergedWindow::begin(pair.cloud, measured.as_ref(), velocity, pair.sensor_time_ns, pair.skew_s);
                self.current = Some((window, pair.image));
                self.window_first = motion;
            }
        }
        self.merged += 1;
        if self.merged >= params.pairs_per_window {
            self.windows.extend(self.current.take());
            self.merged = 0;
        }
        self.windows.len() >= self.needed
    }

    /// How far it got, for a message.
    fn progress(&self) -> String {
        format!(
            "{} of {} windows, each of a new scene ({} pairs of a scene already collected passed over, {} windows begun again, their pairs not placeable together)",
            self.windows.len(),
            self.needed,
            self.repeated_pairs,
            self.windows_begun_again
        )
    }
}

enum Phase {
    Monitoring,
    /// Boxed: the windows are the bulk of the phase.
    Collecting(Box<Collection>),
    /// Waiting for the worker: a calibration and its gate's windows, or a
    /// manual check's windows alone, deskewed.
    Calibrating {
        started: Instant,
        purpose: Purpose,
        /// The validation windows' images, waiting for their clouds from the worker.
        validation_images: Vec<MonitorImage>,
    },
}

/// The decision core.
pub struct Supervisor {
    params: SupervisorParams,
    camera: CameraModel,
    service: Persisted,
    covariance: Option<nalgebra::Matrix6<f64>>,
    monitor: DriftMonitor,
    /// The LiDAR odometry over every pair, where the rig moves.
    follower: Option<RigFollower>,
    phase: Phase,
    next_score_at: Option<Instant>,
    retry_at: Option<Instant>,
    last_score: Option<FrameScore>,
    rate_limited: u64,
    recalibrations: RecalibrationCounts,
    last_verdict: Option<String>,
    sensor_time_ns: u64,
}

impl Supervisor {
    /// Starts monitoring `service` (restored from the state directory or from the configuration).
    pub fn new(params: SupervisorParams, camera: CameraModel, service: Persisted) -> Self {
        Self {
            monitor: DriftMonitor::new(params.drift),
            follower: params.odometry.map(RigFollower::new),
            params,
            camera,
            service,
            covariance: None,
            phase: Phase::Monitoring,
            next_score_at: None,
            retry_at: None,
            last_score: None,
            rate_limited: 0,
            recalibrations: RecalibrationCounts::default(),
            last_verdict: None,
            sensor_time_ns: 0,
        }
    }

    /// Pairs the monitor has scored or skipped (cheap, unlike a [`Snapshot`]).
    pub fn monitor_counts(&self) -> MonitorCounts {
        self.monitor.counts()
    }

    pub fn snapshot(&self) -> Snapshot {
        let (baseline, baseline_learnt) = self.monitor.baseline();
        Snapshot {
            service: self.service.clone(),
            covariance: self.covariance,
            state: self.monitor.state(),
            evidence: self.monitor.evidence(),
            last_score: self.last_score,
            baseline,
            baseline_learnt,
            counts: self.monitor.counts(),
            odometry: self.follower.as_ref().map(RigFollower::counts),
            velocity: self.follower.as_ref().and_then(RigFollower::velocity),
            rate_limited: self.rate_limited,
            recalibrations: self.recalibrations,
            last_verdict: self.last_verdict.clone(),
            sensor_time_ns: self.sensor_time_ns,
        }
    }

    /// Folds in one synchronised pair.
    pub fn on_pair(&mut self, now: Instant, mut pair: Pair) -> Vec<Output> {
        self.sensor_time_ns = pair.sensor_time_ns;
        // Every pair, in every phase: the odometry's map follows the rig only window by window.
        let collecting = matches!(self.phase, Phase::Collecting(_));
        let (motion, measured) = self.follow_the_rig(&mut pair, collecting);
        match &mut self.phase {
            Phase::Monitoring => self.monitor_pair(now, &pair, motion.map(RigPose::from)),
            Phase::Collecting(collection) => {
                if collection.add(pair, motion, measured, &self.params) {
                    return self.windows_collected();
                }
                Vec::new()
            }
            Phase::Calibrating { .. } => Vec::new(),
        }
    }

    /// Registers `pair` with the odometry, where there is one — deskewed
    /// first into the LiDAR frame of the camera's instant ([`RigFollower`]),
    /// so that the registration, the drift score and the calibration windows
    /// all see the scene the picture shows (at 10 m/s a window's points are
    /// otherwise smeared over a metre). With `keep_measured` (a window is
    /// being collected, to be deskewed as one capture too), also the pair as
    /// measured and the velocity measured at it.
    fn follow_the_rig(&mut self, pair: &mut Pair, keep_measured: bool) -> (Option<Motion>, Option<Measured>) {
        let Some(follower) = self.follower.as_mut() else { return (None, None) };
        let measured = keep_measured.then(|| pair.cloud.clone());
        let motion = follower.follow(&mut pair.cloud, pair.sensor_time_ns, pair.skew_s);
        (motion, measured.map(|cloud| Measured { cloud, velocity: follower.velocity() }))
    }

    /// Scores `pair` (taken with the rig at `pose`, where the odometry knows it).
    fn monitor_pair(&mut self, now: Instant, pair: &Pair, pose: Option<RigPose>) -> Vec<Output> {
        // At most rate_hz on average: the next slot is one interval after the previous
        // *slot*, not after the previous pair, so pairs arriving at the rate with jitter
        // are all scored, while a faster stream is thinned.
        let interval = Duration::from_secs_f64(1.0 / self.params.rate_hz.max(1e-3));
        if self.next_score_at.is_some_and(|at| now < at) {
            self.rate_limited += 1;
            return Vec::new();
        }
        let previous_slot = now.checked_sub(interval).unwrap_or(now);
        let slot = self.next_score_at.map_or(previous_slot, |at| at.max(previous_slot));
        self.next_score_at = Some(slot + interval);
        let drift = &self.params.drift;
        let image = MonitorImage::new(&pair.image, &self.camera, drift);
        let samples = monitor_samples(&pair.cloud, &self.camera, &self.service.extrinsic, drift);
        let score = score_pair(&image, &samples, &self.service.extrinsic, drift);
        if let Ok(score) = &score {
            self.last_score = Some(*score);
        }
        let before = self.monitor.state();
        let after = self.monitor.observe_at(score.as_ref(), pose);
        let mut outputs = Vec::new();
        if after != before {
            outputs.push(Output::Publish);
            if after == DriftState::Degraded {
                outputs.push(Output::Event {
                    kind: EventKind::DriftDetected,
                    value: self.monitor.evidence(),
                    detail: format!(
                        "drift evidence {:.1} reached {:.1}{}",
                        self.monitor.evidence(),
                        drift.degraded_at,
                        self.monitor.leading().map_or(String::new(), |l| format!(", most on {l}"))
                    ),
                });
            }
        }
        let may_retry = self.retry_at.is_none_or(|at| now >= at);
        if after == DriftState::Degraded && self.params.recalibration_enabled && may_retry {
            self.monitor.set_recalibrating(true);
            self.recalibrations.started += 1;
            let needed = self.params.calibration_frames + self.params.validation_frames;
            self.phase = Phase::Collecting(Box::new(Collection::new(now, Purpose::Recalibration, needed)));
            outputs.push(Output::Publish);
            outputs.push(Output::Event {
                kind: EventKind::RecalibrationStarted,
                value: self.monitor.evidence(),
                detail: format!(
                    "collecting {} + {} windows, each of a new scene",
                    self.params.calibration_frames, self.params.validation_frames
                ),
            });
        }
        outputs
    }

    /// A person proposes `extrinsic`: it is gated like a computed candidate (on fresh
    /// validation windows; no uncertainty bound, it has none) and, if accepted, published
    /// with origin `manual`. Refused while a recalibration or another check runs.
    pub fn on_manual(&mut self, now: Instant, extrinsic: Extrinsic) -> Result<Vec<Output>, String> {
        if !matches!(self.phase, Phase::Monitoring) {
            return Err("a recalibration or another manual check is in progress".into());
        }
        self.monitor.set_recalibrating(true);
        let needed = self.params.validation_frames;
        self.phase = Phase::Collecting(Box::new(Collection::new(now, Purpose::Manual(extrinsic), needed)));
        Ok(vec![
            Output::Publish,
            Output::Event {
                kind: EventKind::RecalibrationStarted,
                value: 0.0,
                detail: format!(
                    "manual extrinsic: collecting {} validation windows, each of a new scene",
                    self.params.validation_frames
                ),
            },
        ])
    }

    fn monitor_image(&self, image: &RgbImage) -> MonitorImage {
        MonitorImage::new(image, &self.camera, &self.params.drift)
    }

    fn windows_collected(&mut self) -> Vec<Output> {
        let Phase::Collecting(collection) = std::mem::replace(&mut self.phase, Phase::Monitoring) else {
            return Vec::new();
        };
        let Collection { started, purpose, windows, .. } = *collection;
        let (frames, gate_windows) = match purpose {
            // Its windows are all the gate's, deskewed by the worker as a recalibration's are.
            Purpose::Manual(_) => (Vec::new(), windows),
            Purpose::Recalibration => {
                let mut frames = windows;
                let gate_windows = frames.split_off(self.params.calibration_frames);
                (frames, gate_windows)
            }
        };
        let validation_images = gate_windows.iter().map(|(_, image)| self.monitor_image(image)).collect();
        let validation = gate_windows.into_iter().map(|(window, _)| window).collect();
        self.phase = Phase::Calibrating { started, purpose, validation_images };
        vec![Output::Calibrate(Box::new(CalibrationJob {
            frames,
            validation,
            initial: self.service.extrinsic,
            camera: self.camera,
        }))]
    }

    /// Ends a recalibration that outlived its time budget; call it regularly.
    pub fn on_tick(&mut self, now: Instant) -> Vec<Output> {
        let started = match &self.phase {
            Phase::Collecting(collection) => collection.started,
            Phase::Calibrating { started, .. } => *started,
            Phase::Monitoring => return Vec::new(),
        };
        if now.duration_since(started) <= self.params.time_budget {
            return Vec::new();
        }
        let (what, origin) = match &self.phase {
            Phase::Collecting(collection) => {
                (format!("collecting windows: {}", collection.progress()), collection.purpose.origin())
            }
            Phase::Calibrating { purpose: Purpose::Manual(_), .. } => {
                ("deskewing its windows".to_string(), Origin::Manual)
            }
            _ => ("calibrating".to_string(), Origin::Auto),
        };
        let reason = format!("time budget of {:.0} s exceeded while {what}", self.params.time_budget.as_secs_f64());
        self.phase = Phase::Monitoring;
        self.reject(now, origin, reason, None, json!({}))
    }

    /// What came of the last [`Output::Calibrate`].
    pub fn on_calibration(&mut self, now: Instant, report: CalibrationReport) -> Vec<Output> {
        let Phase::Calibrating { purpose, validation_images: images, .. } =
            std::mem::replace(&mut self.phase, Phase::Monitoring)
        else {
            // Abandoned at its time budget: a late result is not trusted.
            return Vec::new();
        };
        let origin = purpose.origin();
        let (candidate, covariance, details) = match (purpose, report.result) {
            (Purpose::Manual(_), Some(Err(reason))) => {
                return self.reject(now, origin, format!("deskewing its windows failed: {reason}"), None, json!({}));
            }
            (Purpose::Manual(extrinsic), _) => (Candidate::manual(extrinsic), None, json!({})),
            (Purpose::Recalibration, Some(Ok(calibration))) => {
                let details = json!({
                    "inliers": calibration.inliers,
                    "correspondences": calibration.correspondences,
                    "mean_error_px": calibration.mean_error_px,
                    "rotation_sigma_deg": calibration.rotation_sigma_deg,
                    "translation_sigma_m": calibration.translation_sigma_m,
                    "local_rotation_sigma_deg": calibration.local_covariance.map(|c| rotation_sigma_deg(&c)),
                    "local_translation_sigma_m": calibration.local_covariance.map(|c| translation_sigma_m(&c)),
                    "start_nid": calibration.start_nid,
                    "final_nid": calibration.final_nid,
                });
                // Published with the precision the gate bounded (`Candidate::computed`).
                let covariance = calibration.local_covariance.unwrap_or(calibration.covariance);
                (Candidate::computed(&calibration), Some(covariance), details)
            }
            (Purpose::Recalibration, result) => {
                let reason = result.and_then(Result::err).unwrap_or_else(|| "the worker ran none".into());
                return self.reject(now, origin, format!("calibration failed: {reason}"), None, json!({}));
            }
        };
        if report.validation.len() != images.len() {
            let reason = format!(
                "the worker came back with {} validation windows for {}",
                report.validation.len(),
                images.len()
            );
            return self.reject(now, origin, reason, None, json!({}));
        }
        let validation: Vec<ValidationFrame> = (images.into_iter().zip(report.validation))
            .map(|(image, cloud)| ValidationFrame { image, cloud })
            .collect();
        self.decide(now, origin, candidate, covariance, &validation, details)
    }

    /// Gates `candidate` and carries out the verdict.
    fn decide(
        &mut self,
        now: Instant,
        origin: Origin,
        candidate: Candidate,
        covariance: Option<nalgebra::Matrix6<f64>>,
        validation: &[ValidationFrame],
        details: serde_json::Value,
    ) -> Vec<Output> {
        let (verdict, evidence) =
            judge(&candidate, &self.service.extrinsic, validation, &self.params.drift, &self.params.gate);
        let evidence_json =
            json!({ "gate": evidence, "calibration": details, "drift_evidence": self.monitor.evidence() });
        if let Verdict::Reject(reason) = verdict {
            return self.reject(now, origin, reason.to_string(), Some(&candidate.extrinsic), evidence_json);
        }
        let old = self.service.extrinsic;
        self.service = Persisted {
            extrinsic: candidate.extrinsic,
            origin,
            accepted_unix_s: now_unix_s(),
            rotation_sigma_deg: evidence.rotation_sigma_deg,
            translation_sigma_m: evidence.translation_sigma_m,
        };
        self.covariance = covariance;
        self.recalibrations.accepted += 1;
        let why = format!(
            "{}; NID gain {:.4} on {} validation windows, change {:.2}° / {:.3} m",
            if origin == Origin::Manual { "manual extrinsic" } else { "drift detected" },
            evidence.mean_gain,
            evidence.service_nid.len(),
            evidence.change_deg,
            evidence.change_m
        );
        self.last_verdict = Some(format!("accepted: {why}"));
        self.monitor.rebaseline();
        self.retry_at = None;
        vec![
            Output::Persist(self.service.clone()),
            Output::Record(Box::new(Decision::new(
                true,
                origin,
                why.clone(),
                &old,
                &self.service.extrinsic,
                evidence_json,
            ))),
            Output::Publish,
            Output::Event { kind: EventKind::RecalibrationAccepted, value: evidence.mean_gain, detail: why },
        ]
    }

    fn reject(
        &mut self,
        now: Instant,
        origin: Origin,
        reason: String,
        candidate: Option<&Extrinsic>,
        evidence: serde_json::Value,
    ) -> Vec<Output> {
        self.recalibrations.rejected += 1;
        self.last_verdict = Some(format!("rejected: {reason}"));
        self.monitor.set_recalibrating(false);
        self.monitor.clear_evidence();
        self.retry_at = Some(now + self.params.retry_after);
        let service = self.service.extrinsic;
        vec![
            Output::Record(Box::new(Decision::new(
                false,
                origin,
                reason.clone(),
                &service,
                candidate.unwrap_or(&service),
                evidence,
            ))),
            Output::Publish,
            Output::Event { kind: EventKind::RecalibrationRejected, value: 0.0, detail: reason },
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drift::EVERY_FRAME_A_NEW_SCENE;
    use crate::metrics::perturb_in_lidar_frame;
    use crate::sim::{lidar, simulate, LidarModel, SimFrame, SimParams};
    use nalgebra::Vector3;
    use std::sync::OnceLock;

    /// One rig at 600×400, and ten 0.1 s windows of one 1 s Mid-70 scan (as the emulator loops it).
    fn rig() -> &'static (SimFrame, Vec<PointCloud>) {
        static RIG: OnceLock<(SimFrame, Vec<PointCloud>)> = OnceLock::new();
        RIG.get_or_init(|| scene(3, None))
    }

    /// Another scene, seen by the same rig.
    fn other_scene() -> &'static (SimFrame, Vec<PointCloud>) {
        static OTHER: OnceLock<(SimFrame, Vec<PointCloud>)> = OnceLock::new();
        OTHER.get_or_init(|| scene(4, Some(rig().0.truth)))
    }

    /// The scene of `seed` (the rig's extrinsic drawn from it unless given).
    fn scene(seed: u64, extrinsic: Option<Extrinsic>) -> (SimFrame, Vec<PointCloud>) {
        let camera = CameraModel::pinhole(600, 400, 450.0, 450.0, 300.0, 200.0);
        let frame = simulate(&SimParams { seed, seconds: Some(0.01), camera, extrinsic, ..SimParams::default() });
        let scan = lidar::scan(&frame.scene, LidarModel::Mid70, 0.0, 1.0, &lidar::LidarNoise::default(), seed);
        let times = scan.time.clone().unwrap();
        let windows = (0..10)
            .map(|w| {
                let mut cloud = PointCloud { intensity: Some(Vec::new()), ..PointCloud::default() };
                for (i, t) in times.iter().enumerate() {
                    if (t * 10.0).floor() as usize == w {
                        cloud.points.push(scan.points[i]);
                        cloud.intensity.as_mut().unwrap().push(scan.intensity_at(i));
                    }
                }
                cloud
            })
            .collect();
        (frame, windows)
    }

    fn pairs() -> impl Iterator<Item = Pair> {
        pairs_of(rig())
    }

    fn pairs_of((frame, windows): &'static (SimFrame, Vec<PointCloud>)) -> impl Iterator<Item = Pair> {
        windows.iter().cycle().enumerate().map(|(i, cloud)| Pair {
            cloud: cloud.clone(),
            image: frame.image.clone(),
            sensor_time_ns: i as u64 * 100_000_000,
            skew_s: 0.0,
        })
    }

    fn service(extrinsic: Extrinsic) -> Persisted {
        Persisted {
            extrinsic,
            origin: Origin::Config,
            accepted_unix_s: 0.0,
            rotation_sigma_deg: None,
            translation_sigma_m: None,
        }
    }

    /// The rig loops one scene, as a fixed installation sees it: every pair is evidence.
    fn params() -> SupervisorParams {
        SupervisorParams {
            drift: DriftParams { same_scene_correlation: EVERY_FRAME_A_NEW_SCENE, ..DriftParams::default() },
            odometry: None,
            pairs_per_window: 2,
            calibration_frames: 2,
            validation_frames: 1,
            ..SupervisorParams::default()
        }
    }

    #[test]
    fn five_minutes_of_a_correct_extrinsic_trigger_nothing() {
        let (frame, _) = rig();
        let mut supervisor = Supervisor::new(params(), frame.camera, service(frame.truth));
        let start = Instant::now();
        // 3000 pairs = 5 minutes at 10 Hz, on a clock that advances 100 ms per pair.
        for (i, pair) in pairs().take(3000).enumerate() {
            let outputs = supervisor.on_pair(start + Duration::from_millis(100 * i as u64 + 100), pair);
            assert!(outputs.iter().all(|o| matches!(o, Output::Publish)), "pair {i}: {outputs:?}");
        }
        let s = supervisor.snapshot();
        assert_eq!(s.state, DriftState::Ok);
        assert!(s.baseline_learnt);
        assert_eq!((s.counts.scored, s.recalibrations.started), (3000, 0));
    }

    #[test]
    fn a_vehicle_standing_before_one_scene_learns_and_raises_nothing() {
        let (frame, _) = rig();
        let drifted = perturb_in_lidar_frame(&frame.truth, [0.0, 0.0, 0.5], [0.0; 3]);
        // As `lcecd` runs on a vehicle: the odometry measures the rig's travel (none).
        let params =
            SupervisorParams { drift: DriftParams::default(), odometry: Some(OdometryParams::default()), ..params() };
        let mut supervisor = Supervisor::new(params, frame.camera, service(drifted));
        let start = Instant::now();
        for (i, pair) in pairs().take(600).enumerate() {
            let outputs = supervisor.on_pair(start + Duration::from_millis(100 * i as u64 + 100), pair);
            assert!(outputs.is_empty(), "pair {i}: {outputs:?}");
        }
        let s = supervisor.snapshot();
        assert_eq!((s.state, s.baseline_learnt, s.counts.scored), (DriftState::Ok, false, 600));
        assert_eq!(s.counts.sightings, 1, "standing: one sighting");
        assert_eq!(s.odometry, Some(FollowCounts { registered: 600, failed: 0, across_gaps: 0 }));
    }

    /// Feeds the rig's pairs from `start` until the supervisor asks for a
    /// calibration (within 40): at which pair, the job, and the events on the way.
    fn until_a_calibration(
        supervisor: &mut Supervisor,
        start: Instant,
    ) -> (usize, CalibrationJob, Vec<(EventKind, String)>) {
        let mut events = Vec::new();
        for (i, pair) in pairs().take(40).enumerate() {
            for output in supervisor.on_pair(start + Duration::from_millis(100 * i as u64), pair) {
                match output {
                    Output::Event { kind, detail, .. } => events.push((kind, detail)),
                    Output::Calibrate(job) => return (i, *job, events),
                    _ => {}
                }
            }
        }
        panic!("no calibration requested in 40 pairs; events {events:?}")
    }

    /// `outputs`, with each manual check's job run as the worker runs it
    /// (its windows deskewed, nothing calibrated) and what the supervisor
    /// made of the report in its place.
    fn with_checks_run(supervisor: &mut Supervisor, now: Instant, outputs: Vec<Output>) -> Vec<Output> {
        let mut done = Vec::new();
        for output in outputs {
            match output {
                Output::Calibrate(job) => {
                    assert!(job.frames.is_empty(), "a manual check calibrates nothing");
                    let validation = job.deskewed(&CaptureVelocityParams::default()).validation;
                    done.extend(supervisor.on_calibration(now, CalibrationReport { result: None, validation }));
                }
                other => done.push(other),
            }
        }
        done
    }

    /// The drifted extrinsic in service that the recalibration tests start from.
    fn drifted() -> Extrinsic {
        perturb_in_lidar_frame(&rig().0.truth, [1.0, -0.8, 0.7], [0.06, -0.06, 0.05])
    }

    #[test]
    fn drift_starts_a_recalibration_and_a_failed_one_keeps_the_extrinsic() {
        let (frame, _) = rig();
        let drifted = drifted();
        let mut supervisor = Supervisor::new(params(), frame.camera, service(drifted));
        let start = Instant::now();
        let (at, job, events) = until_a_calibration(&mut supervisor, start);
        let kinds: Vec<EventKind> = events.iter().map(|e| e.0).collect();
        assert_eq!(kinds, [EventKind::DriftDetected, EventKind::RecalibrationStarted]);
        // The alarm names the probe axis and side that carry the evidence.
        assert!(events[0].1.contains(", most on "), "{}", events[0].1);
        assert!(at < 20, "calibration requested only after {at} pairs");
        assert_eq!((job.frames.len(), job.validation.len()), (2, 1));
        let w = &rig().1;
        let merged = job.frames[0].0.placed().len();
        assert!(
            (0..10).any(|k| merged == w[k].len() + w[(k + 1) % 10].len()),
            "two consecutive windows merged: {merged}"
        );
        // A fixed installation's windows are taken as placed: no odometry, no capture.
        let joint = job.frames[0].0.deskewed_jointly(&CaptureVelocityParams::default());
        assert_eq!(joint.unwrap_err(), JointDeskewError::Untimed);
        assert_eq!(job.initial, drifted);
        assert_eq!(supervisor.snapshot().state, DriftState::Recalibrating);

        let now = start + Duration::from_secs(5);
        let outputs = supervisor.on_calibration(now, CalibrationReport::failed("too few correspondences"));
        let recorded = outputs.iter().find_map(|o| if let Output::Record(d) = o { Some(d) } else { None }).unwrap();
        assert_eq!(recorded.decision, "rejected");
        assert!(recorded.why.contains("too few correspondences"));
        assert!(!outputs.iter().any(|o| matches!(o, Output::Persist(_))));
        let s = supervisor.snapshot();
        assert_eq!((s.state, s.service.extrinsic, s.recalibrations.rejected), (DriftState::Ok, drifted, 1));
        // The evidence builds again, but no new attempt before retry_after.
        for (i, pair) in pairs().take(20).enumerate() {
            let outputs = supervisor.on_pair(now + Duration::from_millis(100 * i as u64 + 100), pair);
            assert!(!outputs.iter().any(|o| matches!(o, Output::Event { kind: EventKind::RecalibrationStarted, .. })));
        }
        assert_eq!(supervisor.snapshot().state, DriftState::Degraded);
    }

    #[test]
    fn a_calibration_is_gated_on_the_validation_windows_the_worker_deskewed() {
        let (frame, _) = rig();
        let recalibrating = || {
            let mut supervisor = Supervisor::new(params(), frame.camera, service(drifted()));
            let (_, job, _) = until_a_calibration(&mut supervisor, Instant::now());
            (supervisor, job)
        };
        let (mut supervisor, job) = recalibrating();
        let deskewed = job.deskewed(&CaptureVelocityParams::default());
        // A fixed installation's windows have no times: all three taken as placed.
        assert_eq!(deskewed.placed, [JointDeskewError::Untimed; 3]);
        assert_eq!(deskewed.frames[1], *job.frames[1].0.placed());
        assert_eq!(deskewed.validation, [job.validation[0].placed().clone()]);
        let answer = || Ok(Calibration::answer(frame.truth, 0.05));
        let report = CalibrationReport { result: Some(answer()), validation: deskewed.validation };
        let outputs = supervisor.on_calibration(Instant::now(), report);
        assert!(
            outputs.iter().any(|o| matches!(o, Output::Persist(p) if p.extrinsic == frame.truth)),
            "the truth, gated on the returned window against the drifted extrinsic: {outputs:?}"
        );
        // A report short of the gate's windows is not gated on fewer.
        let (mut supervisor, _) = recalibrating();
        let outputs =
            supervisor.on_calibration(Instant::now(), CalibrationReport { result: Some(answer()), validation: vec![] });
        let recorded = outputs.iter().find_map(|o| if let Output::Record(d) = o { Some(d) } else { None }).unwrap();
        assert_eq!(recorded.decision, "rejected");
        assert!(recorded.why.contains("worker came back with 0 validation windows for 1"), "{}", recorded.why);
    }

    #[test]
    fn a_manual_extrinsic_goes_through_the_gate() {
        let (frame, _) = rig();
        let drifted = perturb_in_lidar_frame(&frame.truth, [1.0, -0.8, 0.7], [0.06, -0.06, 0.05]);
        let params = SupervisorParams { recalibration_enabled: false, ..params() };
        let mut supervisor = Supervisor::new(params, frame.camera, service(frame.truth));
        let start = Instant::now();
        let feed = |supervisor: &mut Supervisor, from: u64| -> Vec<Output> {
            let outputs = pairs()
                .take(4)
                .enumerate()
                .flat_map(|(i, pair)| supervisor.on_pair(start + Duration::from_millis(100 * (from + i as u64)), pair))
                .collect();
            with_checks_run(supervisor, start, outputs)
        };
        // A worse extrinsic than the one in service is refused and recorded as manual.
        supervisor.on_manual(start, drifted).unwrap();
        assert!(supervisor.on_manual(start, drifted).is_err(), "one check at a time");
        let outputs = feed(&mut supervisor, 0);
        let decision = outputs.iter().find_map(|o| if let Output::Record(d) = o { Some(d) } else { None }).unwrap();
        assert_eq!((decision.decision, decision.origin), ("rejected", Origin::Manual));
        assert_eq!(supervisor.snapshot().service.extrinsic, frame.truth);

        // From a drifted extrinsic in service, the truth proposed by hand is accepted.
        let mut supervisor = Supervisor::new(params, frame.camera, service(drifted));
        supervisor.on_manual(start, frame.truth).unwrap();
        let outputs = feed(&mut supervisor, 0);
        assert!(
            outputs.iter().any(
                |o| matches!(o, Output::Persist(p) if p.origin == Origin::Manual && p.rotation_sigma_deg.is_none())
            ),
            "{outputs:?}"
        );
        let s = supervisor.snapshot();
        assert_eq!((s.service.extrinsic, s.service.origin), (frame.truth, Origin::Manual));

        // A check whose worker died is refused, saying so, and the service stands.
        let mut supervisor = Supervisor::new(params, frame.camera, service(drifted));
        supervisor.on_manual(start, frame.truth).unwrap();
        let jobs: Vec<Output> = pairs()
            .take(4)
            .enumerate()
            .flat_map(|(i, pair)| supervisor.on_pair(start + Duration::from_millis(100 * i as u64), pair))
            .collect();
        assert!(jobs.iter().any(|o| matches!(o, Output::Calibrate(_))), "{jobs:?}");
        let outputs = supervisor.on_calibration(start, CalibrationReport::failed("the thread died"));
        let recorded = outputs.iter().find_map(|o| if let Output::Record(d) = o { Some(d) } else { None }).unwrap();
        assert_eq!((recorded.decision, recorded.origin), ("rejected", Origin::Manual));
        assert!(recorded.why.contains("deskewing its windows failed: the thread died"), "{}", recorded.why);
        assert_eq!(supervisor.snapshot().service.extrinsic, drifted);
    }

    #[test]
    fn a_moving_rig_merges_its_pairs_in_the_lidar_frame_of_the_windows_first() {
        let (frame, windows) = rig();
        let params = SupervisorParams { pairs_per_window: 3, ..params() };
        let pair =
            |k: usize| Pair { cloud: windows[k].clone(), image: frame.image.clone(), sensor_time_ns: 0, skew_s: 0.0 };
        let ahead =
            |x: f64| Some(Motion { delta: Isometry3::identity(), pose: Isometry3::translation(x, 0.0, 0.0), map: 1 });
        let mut collection = Collection::new(Instant::now(), Purpose::Recalibration, 1);
        assert!(!collection.add(pair(0), ahead(0.0), None, &params));
        // A pair the odometry lost cannot be placed in the window: passed over.
        assert!(!collection.add(pair(1), None, None, &params));
        assert!(!collection.add(pair(1), ahead(1.0), None, &params));
        assert!(collection.add(pair(2), ahead(2.5), None, &params));
        let merged = collection.windows[0].0.placed();
        assert_eq!(merged.len(), windows[0].len() + windows[1].len() + windows[2].len());
        // Each pair's points as the first pair's LiDAR saw them: the rig had moved on by 1 and 2.5 m.
        let mut merged_points = merged.points.iter();
        for (k, moved) in [(0, 0.0), (1, 1.0), (2, 2.5)] {
            // The pair's own points first, so that zip stops without taking one of the next pair's.
            for (original, seen) in windows[k].points.iter().zip(merged_points.by_ref()) {
                let expected = original + nalgebra::Vector3::new(moved as f32, 0.0, 0.0);
                assert!((seen - expected).norm() < 1e-4, "pair {k}: {seen:?} for {expected:?}");
            }
        }
    }

    #[test]
    fn a_window_is_begun_again_where_its_pairs_cannot_be_placed_together() {
        let (frame, windows) = rig();
        let vehicle = SupervisorParams { pairs_per_window: 3, odometry: Some(OdometryParams::default()), ..params() };
        let pair =
            |k: usize| Pair { cloud: windows[k].clone(), image: frame.image.clone(), sensor_time_ns: 0, skew_s: 0.0 };
        let at = |x: f64, map: u64| {
            Some(Motion { delta: Isometry3::identity(), pose: Isometry3::translation(x, 0.0, 0.0), map })
        };
        let mut collection = Collection::new(Instant::now(), Purpose::Recalibration, 1);
        assert!(!collection.add(pair(0), at(0.0, 1), None, &vehicle));
        assert!(!collection.add(pair(1), at(1.0, 1), None, &vehicle));
        // The odometry started a new map: this pose is not measured from the window's first.
        assert!(!collection.add(pair(2), at(1.2, 2), None, &vehicle));
        assert_eq!((collection.windows_begun_again, collection.windows.len()), (1, 0));
        assert!(!collection.add(pair(0), at(2.2, 2), None, &vehicle));
        assert!(collection.add(pair(1), at(3.7, 2), None, &vehicle));
        // The window holds pairs 2, 0 and 1 of the second map, placed from pair 2's pose.
        let merged = collection.windows[0].0.placed();
        assert_eq!(merged.len(), windows[2].len() + windows[0].len() + windows[1].len());
        let (second, third) = (windows[2].len(), windows[2].len() + windows[0].len());
        for (index, original, moved) in [(second, &windows[0], 1.0f32), (third, &windows[1], 2.5)] {
            let expected = original.points[0] + nalgebra::Vector3::new(moved, 0.0, 0.0);
            assert!((merged.points[index] - expected).norm() < 1e-4, "{:?} for {expected:?}", merged.points[index]);
        }
        assert!(collection.progress().contains("1 windows begun again"), "{}", collection.progress());
        // On a vehicle, a window whose first pair the odometry lost places no pair after it:
        // begun again on the next.
        let mut collection = Collection::new(Instant::now(), Purpose::Recalibration, 1);
        assert!(!collection.add(pair(0), None, None, &vehicle));
        assert!(!collection.add(pair(1), at(0.0, 1), None, &vehicle));
        assert_eq!(collection.windows_begun_again, 1);
    }

    #[test]
    fn a_driving_rigs_pairs_are_deskewed_to_the_cameras_instant_by_the_odometrys_velocity() {
        let (frame, _) = rig();
        let (speed, window_s) = (10.0, 0.1);
        let noise = lidar::LidarNoise::default();
        // Window k as a Livox on a rig at 10 m/s measures it, its times from
        // the window's centre, where the picture is taken.
        let pair = |k: usize| {
            let driving = |t| Isometry3::translation(speed * t, 0.0, 0.0);
            let (cloud, sensor_time_ns) =
                lidar::timed_window(&frame.scene, LidarModel::Mid70, k as f64 * window_s, window_s, &noise, 3, driving);
            Pair { cloud, image: frame.image.clone(), sensor_time_ns, skew_s: 0.0 }
        };
        // How far a pair's points lie from the scene's surfaces as the LiDAR
        // sees them from where the rig is at the picture (median, m).
        let off_the_scene = |cloud: &PointCloud, k: usize| {
            frame.scene.driven(speed * (k as f64 + 0.5) * window_s).median_off_surface(cloud)
        };
        let vehicle = SupervisorParams { odometry: Some(OdometryParams::default()), ..params() };
        let mut supervisor = Supervisor::new(vehicle, frame.camera, service(frame.truth));
        // From a standing start the first motions are measured from no prediction: five windows in.
        for k in 0..5 {
            assert!(supervisor.follow_the_rig(&mut pair(k), false).0.is_some(), "window {k} registered");
        }
        let measured =
            supervisor.follower.as_ref().and_then(RigFollower::velocity).expect("a velocity after four motions");
        assert!((measured.linear - Vector3::new(speed, 0.0, 0.0)).norm() < 1.0, "{measured:?}");
        // Smeared 5–15 cm as measured (by how the scene lies along the rays), within 2 cm deskewed.
        for k in 5..10 {
            let (raw, mut deskewed) = (pair(k), pair(k));
            supervisor.follow_the_rig(&mut deskewed, false).0.expect("registered");
            let (before, after) = (off_the_scene(&raw.cloud, k), off_the_scene(&deskewed.cloud, k));
            assert!(
                after < 0.02 && after < 0.5 * before,
                "pair {k} off the scene: raw {before:.3} m, deskewed {after:.3} m"
            );
        }
        // Without times, a pair is taken as it is.
        let mut timeless = pair(10);
        timeless.cloud.time = None;
        let points = timeless.cloud.points.clone();
        supervisor.follow_the_rig(&mut timeless, false);
        assert_eq!(timeless.cloud.points, points);

        // A calibration window of ten pairs on: placed by the odometry, and as one capture.
        let mut collection = Collection::new(Instant::now(), Purpose::Recalibration, 1);
        let vehicle = SupervisorParams { pairs_per_window: 10, ..vehicle };
        for k in 11..21 {
            let mut pair = pair(k);
            let (motion, measured) = supervisor.follow_the_rig(&mut pair, true);
            assert!(measured.is_some(), "pair {k} kept as measured");
            assert_eq!(collection.add(pair, motion, measured, &vehicle), k == 20);
        }
        let window = &collection.windows[0].0;
        let jointly = window.deskewed_jointly(&CaptureVelocityParams::default()).expect("deskewed as one capture");
        // The worker deskews a gate's window as it does a calibration window.
        let job = CalibrationJob {
            frames: vec![(window.clone(), frame.image.clone())],
            validation: vec![window.clone()],
            initial: frame.truth,
            camera: frame.camera,
        };
        let deskewed = job.deskewed(&CaptureVelocityParams::default());
        assert!(deskewed.placed.is_empty(), "{:?}", deskewed.placed);
        assert_eq!((&deskewed.frames[0], &deskewed.validation[0]), (&jointly, &jointly));
        let (placed, jointly) = (off_the_scene(window.placed(), 11), off_the_scene(&jointly, 11));
        assert!(
            jointly < 0.02 && jointly < placed,
            "median off the scene: placed {placed:.3} m, jointly {jointly:.3} m"
        );
        // Monitoring keeps no copy.
        assert!(supervisor.follow_the_rig(&mut pair(21), false).1.is_none());
    }

    #[test]
    fn where_the_rig_is_known_a_window_is_a_new_scene_by_the_distance_driven() {
        let (frame, windows) = rig();
        let (other, _) = other_scene();
        let vehicle = SupervisorParams { drift: DriftParams::default(), pairs_per_window: 1, ..params() };
        let pair =
            |image: &RgbImage| Pair { cloud: windows[0].clone(), image: image.clone(), sensor_time_ns: 0, skew_s: 0.0 };
        let ahead =
            |x: f64| Some(Motion { delta: Isometry3::identity(), pose: Isometry3::translation(x, 0.0, 0.0), map: 1 });
        let collected = |c: &Collection| (c.windows.len(), c.repeated_pairs);
        let mut collection = Collection::new(Instant::now(), Purpose::Recalibration, 4);
        assert!(!collection.add(pair(&frame.image), ahead(0.0), None, &vehicle));
        // Standing (1 m on): another view, a bus passing, is still the scene of the first window.
        assert!(!collection.add(pair(&other.image), ahead(1.0), None, &vehicle));
        assert_eq!(collected(&collection), (1, 1));
        // The same view 4 m on is a scene of its own.
        assert!(!collection.add(pair(&frame.image), ahead(4.0), None, &vehicle));
        assert_eq!(collected(&collection), (2, 1));
        // Where the odometry lost the rig, the signature decides: the first view again is
        // passed over, the other one starts a window.
        assert!(!collection.add(pair(&frame.image), None, None, &vehicle));
        assert_eq!(collected(&collection), (2, 2));
        assert!(!collection.add(pair(&other.image), None, None, &vehicle));
        assert_eq!(collected(&collection), (3, 2));
        // A fixed installation takes every pair.
        let fixed = SupervisorParams { pairs_per_window: 1, ..params() };
        let mut collection = Collection::new(Instant::now(), Purpose::Recalibration, 2);
        assert!(!collection.add(pair(&frame.image), ahead(0.0), None, &fixed));
        assert!(collection.add(pair(&frame.image), ahead(0.0), None, &fixed));
    }

    #[test]
    fn each_window_waits_for_a_scene_of_its_own() {
        let (frame, _) = rig();
        let drifted = perturb_in_lidar_frame(&frame.truth, [1.0, -0.8, 0.7], [0.06, -0.06, 0.05]);
        let vehicle = SupervisorParams {
            drift: DriftParams::default(),
            recalibration_enabled: false,
            validation_frames: 2,
            ..params()
        };
        let start = Instant::now();
        let at = |i: usize| start + Duration::from_millis(100 * i as u64);
        let standing = |supervisor: &mut Supervisor| {
            for (i, pair) in pairs().take(40).enumerate() {
                assert!(supervisor.on_pair(at(i), pair).is_empty(), "pair {i} of one scene");
            }
        };

        // Standing before one scene, the first window is collected and the second never starts.
        let mut supervisor = Supervisor::new(vehicle, frame.camera, service(drifted));
        supervisor.on_manual(start, frame.truth).unwrap();
        standing(&mut supervisor);
        assert!(supervisor.on_tick(at(40)).is_empty(), "within the time budget it waits");
        // The view changes: the second window is of the new scene, and the check completes.
        let outputs: Vec<Output> = pairs_of(other_scene())
            .take(2)
            .enumerate()
            .flat_map(|(i, pair)| supervisor.on_pair(at(40 + i), pair))
            .collect();
        let outputs = with_checks_run(&mut supervisor, at(42), outputs);
        assert!(outputs.iter().any(|o| matches!(o, Output::Persist(p) if p.origin == Origin::Manual)), "{outputs:?}");
        assert_eq!(supervisor.snapshot().service.extrinsic, frame.truth);

        // A view that never changes runs out the time budget, and the rejection says why.
        let mut supervisor = Supervisor::new(vehicle, frame.camera, service(drifted));
        supervisor.on_manual(start, frame.truth).unwrap();
        standing(&mut supervisor);
        let outputs = supervisor.on_tick(start + vehicle.time_budget + Duration::from_secs(1));
        let decision = outputs.iter().find_map(|o| if let Output::Record(d) = o { Some(d) } else { None }).unwrap();
        assert_eq!(decision.decision, "rejected");
        assert!(decision.why.contains("1 of 2 windows, each of a new scene (38 pairs"), "{}", decision.why);
        assert_eq!(supervisor.snapshot().service.extrinsic, drifted);
    }

    #[test]
    fn a_recalibration_over_its_time_budget_is_abandoned() {
        let (frame, _) = rig();
        let drifted = perturb_in_lidar_frame(&frame.truth, [2.0, 0.0, 0.0], [0.0; 3]);
        let params = SupervisorParams { time_budget: Duration::from_secs(10), ..params() };
        let mut supervisor = Supervisor::new(params, frame.camera, service(drifted));
        let start = Instant::now();
        let mut collecting = false;
        for (i, pair) in pairs().take(30).enumerate() {
            let outputs = supervisor.on_pair(start + Duration::from_millis(100 * i as u64), pair);
            if outputs.iter().any(|o| matches!(o, Output::Event { kind: EventKind::RecalibrationStarted, .. })) {
                collecting = true;
                break;
            }
        }
        assert!(collecting);
        assert!(supervisor.on_tick(start + Duration::from_secs(5)).is_empty());
        let outputs = supervisor.on_tick(start + Duration::from_secs(20));
        assert!(outputs.iter().any(|o| matches!(o, Output::Event { kind: EventKind::RecalibrationRejected, detail, .. } if detail.contains("time budget"))), "{outputs:?}");
        // A result arriving after the budget is not used.
        assert!(supervisor
            .on_calibration(start + Duration::from_secs(21), CalibrationReport::failed("late"))
            .is_empty());
    }
}
