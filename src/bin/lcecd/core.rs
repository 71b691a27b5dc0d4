//! The core thread: drives the [`Supervisor`] with the pairs the sensors
//! deliver, runs calibrations on a pool of nicer threads
//! ([`background`](crate::background); the supervisor enforces the time
//! budget), and carries out its outputs — publish over iceoryx2, persist,
//! record, emit events. Every heartbeat it publishes the status, retries
//! writes that failed (disk full), and raises or clears faults from the
//! sensors' ages. It never blocks on I/O for longer than one queue wait, so the
//! extrinsic in service is published whatever the sensors do.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use lcec::calibrate::{Calibrator, FrameInput};
use lcec::capture_velocity::CaptureVelocityParams;
use lcec::daemon::config::Config;
use lcec::daemon::gate::GateParams;
use lcec::daemon::health::{DriftSample, LiveFrame};
use lcec::daemon::health::{FaultChange, Telemetry};
use lcec::daemon::queue::ThinningQueue;
use lcec::daemon::state::{Decision, Persisted, StateStore};
use lcec::daemon::supervisor::{CalibrationJob, CalibrationReport, Output, Pair, Supervisor, SupervisorParams};
use lcec::geometry::{CameraModel, Extrinsic};
use lcec::publish::{EventKind, EventMessage, ExtrinsicMessage, ExtrinsicPublisher};
use tokio::sync::watch;
use tracing::{debug, error, info, warn};

use crate::background::calibration_pool;

/// A sensor with no data for this long is a fault.
const SILENT_AFTER: Duration = Duration::from_secs(2);
/// The live page's overlay is refreshed from a pair at most this often.
const LIVE_FRAME_EVERY: Duration = Duration::from_secs(1);
/// Decisions kept for a state directory that cannot be written, until it can.
const MAX_PENDING_RECORDS: usize = 256;

/// When the core loop last turned, for the watchdog.
#[derive(Debug, Clone)]
pub struct Progress {
    base: Instant,
    last_ms: Arc<AtomicU64>,
}

impl Progress {
    fn new() -> Self {
        Self { base: Instant::now(), last_ms: Arc::new(AtomicU64::new(0)) }
    }

    fn mark(&self) {
        self.last_ms.store(self.base.elapsed().as_millis() as u64, Ordering::Relaxed);
    }

    pub fn since_last(&self) -> Duration {
        self.base.elapsed().saturating_sub(Duration::from_millis(self.last_ms.load(Ordering::Relaxed)))
    }
}

/// A manual extrinsic from the live page, answered once it is queued for the gate.
pub struct ManualRequest {
    pub extrinsic: Extrinsic,
    pub reply: tokio::sync::oneshot::Sender<Result<(), String>>,
}

pub struct CoreSetup {
    pub manual: mpsc::Receiver<ManualRequest>,
    pub config: Config,
    pub camera: CameraModel,
    /// The calibrator (and its loaded segmenter) every recalibration shares.
    pub calibrator: Arc<Calibrator>,
    pub service: Persisted,
    pub store: Option<StateStore>,
    pub pairs: Arc<ThinningQueue<Pair>>,
    pub telemetry: Arc<Telemetry>,
    pub shutdown: watch::Receiver<bool>,
}

pub struct CoreHandle {
    thread: JoinHandle<()>,
    progress: Progress,
}

impl CoreHandle {
    pub fn progress(&self) -> Progress {
        self.progress.clone()
    }

    pub fn join(self) {
        if self.thread.join().is_err() {
            error!("the core thread panicked");
        }
    }
}

fn supervisor_params(config: &Config) -> SupervisorParams {
    let r = &config.recalibration;
    SupervisorParams {
        drift: config.drift_params(),
        rate_hz: config.monitor.rate_hz,
        recalibration_enabled: r.enabled,
        calibration_frames: r.frames,
        validation_frames: r.validation_frames,
        pairs_per_window: (config.lidar.calibration_window_s / config.lidar.window_s).round().max(1.0) as usize,
        time_budget: Duration::from_secs_f64(r.time_budget_s),
        retry_after: Duration::from_secs_f64(r.retry_after_s),
        gate: GateParams {
            min_gain: r.min_gain,
            max_rotation_sigma_deg: r.max_rotation_sigma_deg,
            max_translation_sigma_m: r.max_translation_sigma_m,
            ..GateParams::default()
        },
        odometry: config.odometry_params(),
    }
}

pub fn spawn(setup: CoreSetup) -> Result<CoreHandle> {
    let progress = Progress::new();
    let core_progress = progress.clone();
    let nicer_by = setup.config.recalibration.nicer_by;
    let calibrations = calibration_pool(nicer_by).context("starting the calibration threads")?;
    let thread = std::thread::Builder::new()
        .name("lcecd core".into())
        .spawn(move || Core::new(setup, calibrations, core_progress).run())
        .context("starting the core thread")?;
    Ok(CoreHandle { thread, progress })
}

type CalibrationResult = (CalibrationReport, Duration);

struct Core {
    supervisor: Supervisor,
    calibrator: Arc<Calibrator>,
    calibrations: rayon::ThreadPool,
    config: Config,
    telemetry: Arc<Telemetry>,
    pairs: Arc<ThinningQueue<Pair>>,
    shutdown: watch::Receiver<bool>,
    progress: Progress,
    publisher: Option<ExtrinsicPublisher>,
    store: Option<StateStore>,
    unsaved: Option<Persisted>,
    unrecorded: VecDeque<Decision>,
    calibration: Option<mpsc::Receiver<CalibrationResult>>,
    manual: mpsc::Receiver<ManualRequest>,
    last_live_frame: Option<Instant>,
    sequence: u64,
    event_sequence: u64,
    last_heartbeat: Instant,
}

fn wall_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default().as_nanos() as u64
}

impl Core {
    fn new(setup: CoreSetup, calibrations: rayon::ThreadPool, progress: Progress) -> Self {
        let supervisor = Supervisor::new(supervisor_params(&setup.config), setup.camera, setup.service);
        Self {
            supervisor,
            calibrator: setup.calibrator,
            calibrations,
            config: setup.config,
            telemetry: setup.telemetry,
            pairs: setup.pairs,
            shutdown: setup.shutdown,
            progress,
            publisher: None,
            store: setup.store,
            unsaved: None,
            unrecorded: VecDeque::new(),
            calibration: None,
            manual: setup.manual,
            last_live_frame: None,
            sequence: 0,
            event_sequence: 0,
            last_heartbeat: Instant::now(),
        }
    }

    fn run(mut self) {
        self.connect_publisher();
        self.publish();
        self.telemetry.set_core(self.supervisor.snapshot());
        let heartbeat = Duration::from_secs_f64(self.config.publish.heartbeat_s);
        while !*self.shutdown.borrow() {
            self.progress.mark();
            if let Some(pair) = self.pairs.pop_timeout(Duration::from_millis(100)) {
                self.telemetry.pairs_waiting.store(self.pairs.len() as u64, Ordering::Relaxed);
                if self.last_live_frame.is_none_or(|t| t.elapsed() >= LIVE_FRAME_EVERY) {
                    self.last_live_frame = Some(Instant::now());
                    self.telemetry.set_live_frame(LiveFrame { image: pair.image.clone(), cloud: pair.cloud.clone() });
                }
                let scored_before = self.scored();
                let started = Instant::now();
                let outputs = self.supervisor.on_pair(Instant::now(), pair);
                let took = started.elapsed().as_secs_f64();
                if self.scored() == scored_before {
                    self.telemetry.stages().follow.add(took);
                } else {
                    self.telemetry.stages().prepare_and_score.add(took);
                    let s = self.supervisor.snapshot();
                    if let Some(score) = s.last_score {
                        debug!(
                            margin = score.margin,
                            nid = score.nid,
                            points = score.points,
                            evidence = s.evidence,
                            state = s.state.as_str(),
                            "scored"
                        );
                    }
                    self.telemetry.push_drift(DriftSample {
                        unix_s: lcec::daemon::state::now_unix_s(),
                        evidence: s.evidence,
                        margin: s.last_score.map(|score| score.margin),
                        state: s.state.as_str(),
                    });
                }
                self.carry_out(outputs);
            }
            self.telemetry.pairs_dropped.store(self.pairs.dropped(), Ordering::Relaxed);
            self.telemetry.pairs_dropped_in_a_row.store(self.pairs.longest_run_dropped(), Ordering::Relaxed);
            self.poll_calibration();
            while let Ok(request) = self.manual.try_recv() {
                let answer =
                    self.supervisor.on_manual(Instant::now(), request.extrinsic).map(|outputs| self.carry_out(outputs));
                let _ = request.reply.send(answer);
            }
            let outputs = self.supervisor.on_tick(Instant::now());
            if !outputs.is_empty() {
                // Over its time budget: a late result will not be used.
                self.calibration = None;
                self.carry_out(outputs);
            }
            if self.last_heartbeat.elapsed() >= heartbeat {
                self.heartbeat();
            }
            self.telemetry.set_core(self.supervisor.snapshot());
        }
        info!("core stopped");
    }

    fn scored(&self) -> u64 {
        let counts = self.supervisor.monitor_counts();
        counts.scored + counts.skipped
    }

    fn poll_calibration(&mut self) {
        let Some(results) = &self.calibration else { return };
        let (report, took) = match results.try_recv() {
            Ok(done) => done,
            Err(mpsc::TryRecvError::Empty) => return,
            Err(mpsc::TryRecvError::Disconnected) => {
                (CalibrationReport::failed("the calibration thread died"), Duration::ZERO)
            }
        };
        self.calibration = None;
        match &report.result {
            Some(Ok(c)) => info!(took_s = took.as_secs_f64(), inliers = c.inliers, "calibration finished"),
            Some(Err(reason)) => warn!(took_s = took.as_secs_f64(), "calibration failed: {reason}"),
            None => info!(took_s = took.as_secs_f64(), "manual check: its windows deskewed"),
        }
        if report.result.is_some() {
            self.telemetry.stages().calibrate.add(took.as_secs_f64());
        }
        let outputs = self.supervisor.on_calibration(Instant::now(), report);
        self.carry_out(outputs);
    }

    fn carry_out(&mut self, outputs: Vec<Output>) {
        for output in outputs {
            match output {
                Output::Publish => self.publish(),
                Output::Event { kind, value, detail } => self.event(kind, value, &detail),
                Output::Persist(persisted) => {
                    self.unsaved = Some(persisted);
                    self.save();
                }
                Output::Record(decision) => {
                    info!(decision = decision.decision, origin = decision.origin.as_str(), why = %decision.why, "recalibration");
                    self.telemetry.push_decision(serde_json::to_value(&*decision).unwrap_or_default());
                    if self.unrecorded.len() == MAX_PENDING_RECORDS {
                        self.unrecorded.pop_front();
                    }
                    self.unrecorded.push_back(*decision);
                    self.save();
                }
                Output::Calibrate(job) => {
                    self.calibration = Some(start_calibration(&self.calibrations, Arc::clone(&self.calibrator), *job))
                }
            }
        }
    }

    fn connect_publisher(&mut self) {
        if self.publisher.is_some() {
            return;
        }
        match ExtrinsicPublisher::new(&self.config.publish.service) {
            Ok(publisher) => {
                self.publisher = Some(publisher);
                self.fault("publish", None);
            }
            Err(err) => self.fault("publish", Some(err.to_string())),
        }
    }

    fn publish(&mut self) {
        let Some(publisher) = &self.publisher else { return };
        let s = self.supervisor.snapshot();
        self.sequence += 1;
        let message = ExtrinsicMessage::new(
            self.sequence,
            &s.service.extrinsic,
            s.covariance.as_ref(),
            s.state,
            s.evidence,
            s.service.origin,
            s.sensor_time_ns,
            wall_ns(),
            (&self.config.extrinsic.lidar_frame, &self.config.extrinsic.camera_frame),
        );
        match publisher.publish(&message) {
            Ok(()) => {
                self.telemetry.published.fetch_add(1, Ordering::Relaxed);
            }
            Err(err) => {
                self.telemetry.publish_errors.fetch_add(1, Ordering::Relaxed);
                warn!("{err}");
            }
        }
    }

    fn event(&mut self, kind: EventKind, value: f64, detail: &str) {
        info!(event = kind.as_str(), value, "{detail}");
        let Some(publisher) = &self.publisher else { return };
        self.event_sequence += 1;
        let message = EventMessage::new(self.event_sequence, kind, value, detail, wall_ns());
        if let Err(err) = publisher.publish_event(&message) {
            self.telemetry.publish_errors.fetch_add(1, Ordering::Relaxed);
            warn!("{err}");
        }
    }

    /// Raises or clears a fault, emitting an event on each transition.
    fn fault(&mut self, source: &'static str, reason: Option<String>) {
        match self.telemetry.faults.set(source, reason) {
            Some(FaultChange::Raised(reason)) => {
                warn!(source, "fault: {reason}");
                self.event(EventKind::Fault, 0.0, &format!("{source}: {reason}"));
            }
            Some(FaultChange::Cleared) => {
                info!(source, "recovered");
                self.event(EventKind::Recovered, 0.0, source);
            }
            None => {}
        }
    }

    /// Writes what is pending; on failure keeps it for the next heartbeat.
    fn save(&mut self) {
        let Some(store) = &self.store else { return };
        let mut failure = None;
        if let Some(persisted) = &self.unsaved {
            match store.save(persisted) {
                Ok(()) => self.unsaved = None,
                Err(err) => failure = Some(err.to_string()),
            }
        }
        while failure.is_none() {
            let Some(decision) = self.unrecorded.front() else { break };
            match store.record(decision) {
                Ok(()) => {
                    self.unrecorded.pop_front();
                }
                Err(err) => failure = Some(err.to_string()),
            }
        }
        if failure.is_some() {
            self.telemetry.state_write_errors.fetch_add(1, Ordering::Relaxed);
        }
        self.fault("state", failure);
    }

    fn heartbeat(&mut self) {
        self.last_heartbeat = Instant::now();
        self.connect_publisher();
        self.publish();
        if let Some(publisher) = &self.publisher {
            publisher.update_connections();
        }
        if self.unsaved.is_some() || !self.unrecorded.is_empty() {
            self.save();
        }
        let io = self.telemetry.io().clone();
        let uptime = self.telemetry.started.elapsed();
        let silence = |error: Option<String>, last: Option<Instant>, what: &str| {
            error.or_else(|| match last {
                Some(t) if t.elapsed() > SILENT_AFTER => {
                    Some(format!("no {what} for {:.1} s", t.elapsed().as_secs_f64()))
                }
                None if uptime > SILENT_AFTER => Some(format!("no {what} since start")),
                _ => None,
            })
        };
        self.fault("lidar", silence(io.last_lidar_error, io.last_lidar_data, "LiDAR data"));
        self.fault("camera", silence(io.last_camera_error, io.last_camera_frame, "camera frames"));
    }
}

/// Runs a calibration (or a manual check's deskew) on the calibration pool;
/// the result comes back on the channel.
fn start_calibration(
    pool: &rayon::ThreadPool,
    calibrator: Arc<Calibrator>,
    job: CalibrationJob,
) -> mpsc::Receiver<CalibrationResult> {
    let (done, results) = mpsc::sync_channel(1);
    pool.spawn(move || {
        let started = Instant::now();
        let deskewed = job.deskewed(&CaptureVelocityParams::default());
        for why in &deskewed.placed {
            debug!("a window taken as placed by the odometry: {why}");
        }
        let inputs: Vec<FrameInput<'_>> = (deskewed.frames.iter())
            .zip(&job.frames)
            .map(|(cloud, (_, image))| FrameInput::new(cloud, image, &job.camera))
            .collect();
        let calibrate = || calibrator.calibrate(&inputs, &job.initial).map_err(|e| e.to_string());
        let result = (!job.frames.is_empty()).then(calibrate);
        let report = CalibrationReport { result, validation: deskewed.validation };
        let _ = done.send((report, started.elapsed()));
    });
    results
}
