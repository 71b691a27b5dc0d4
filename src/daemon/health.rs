//! What the daemon reports about itself: counters and gauges shared by its
//! tasks, the active faults, and their renderings — Prometheus text for
//! `/metrics`, JSON for `/healthz`.
//!
//! Producers update atomics or short-held mutexes; nothing here blocks I/O.
//! A fault is a named condition (`lidar`, `camera`, `state`, `publish`) with a
//! reason; [`Faults::set`] reports when one is raised or cleared so the daemon
//! can emit an event exactly once per transition.

use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use lcec_livox::net::Counters as LidarCounters;

use crate::daemon::supervisor::Snapshot;
use crate::daemon::sync::SyncCounts;
use crate::drift::DriftState;

/// A change of one fault.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FaultChange {
    Raised(String),
    Cleared,
}

/// The active faults by source.
#[derive(Debug, Default)]
pub struct Faults(Mutex<BTreeMap<&'static str, String>>);

impl Faults {
    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<&'static str, String>> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Raises (`Some(reason)`) or clears (`None`) the fault of `source`; returns the
    /// change, if it is one (a new reason for an active fault is not).
    pub fn set(&self, source: &'static str, reason: Option<String>) -> Option<FaultChange> {
        let mut faults = self.lock();
        match reason {
            Some(reason) => {
                let was_active = faults.insert(source, reason.clone()).is_some();
                (!was_active).then_some(FaultChange::Raised(reason))
            }
            None => faults.remove(source).map(|_| FaultChange::Cleared),
        }
    }

    pub fn active(&self) -> BTreeMap<&'static str, String> {
        self.lock().clone()
    }
}

/// Latest values of the I/O side.
#[derive(Debug, Clone, Default)]
pub struct IoGauges {
    pub sync: SyncCounts,
    /// Camera time − LiDAR window centre of the last pair (s).
    pub last_skew_s: f64,
    pub last_lidar_data: Option<Instant>,
    pub last_camera_frame: Option<Instant>,
    /// Receive buffer the kernel granted on the LiDAR data socket (bytes).
    pub granted_receive_buffer: usize,
    /// Why the LiDAR or camera could not be opened, or the camera's last error
    /// (cleared by the next good frame).
    pub last_lidar_error: Option<String>,
    /// The clock of the LiDAR's packet times (`NoSync`, `Ptp`, `Gps`, …).
    pub lidar_time_base: Option<String>,
    pub last_camera_error: Option<String>,
    /// Where the data is a recording replayed (`[lidar] replay`), not live.
    pub replay: Option<ReplayGauge>,
}

/// A replay's pace and how far into the recording it has come.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ReplayGauge {
    /// Times faster than recorded (`[lidar] replay_speed`).
    pub speed: f64,
    /// Recorded seconds replayed since the first datagram (a loop runs on).
    pub recorded_s: f64,
}

/// Durations of the core's stages: the last one, their sum and count.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct StageTime {
    pub last_s: f64,
    pub sum_s: f64,
    pub count: u64,
}

impl StageTime {
    pub fn add(&mut self, seconds: f64) {
        self.last_s = seconds;
        self.sum_s += seconds;
        self.count += 1;
    }
}

/// Stage latencies.
#[derive(Debug, Clone, Copy, Default)]
pub struct Stages {
    /// A pair followed and scored by the drift monitor.
    pub prepare_and_score: StageTime,
    /// A pair not scored: followed (deskewed and registered), and added to
    /// a calibration window while one is collected. What the core spends
    /// on every pair, so what decides whether it keeps up with the LiDAR
    /// or drops pairs.
    pub follow: StageTime,
    pub calibrate: StageTime,
}

/// Drift scores kept for the live page's plot (one minute at 10 Hz).
pub const DRIFT_HISTORY: usize = 600;
/// Decisions kept for the live page.
pub const RECENT_DECISIONS: usize = 50;

/// One scored pair, for the live page's plot.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct DriftSample {
    pub unix_s: f64,
    pub evidence: f64,
    pub margin: Option<f64>,
    pub state: &'static str,
}

/// The newest camera image and LiDAR window, for the live overlay.
#[derive(Debug)]
pub struct LiveFrame {
    pub image: image::RgbImage,
    pub cloud: crate::cloud::PointCloud,
}

fn push_bounded<T>(queue: &Mutex<VecDeque<T>>, item: T, capacity: usize) {
    let mut queue = queue.lock().unwrap_or_else(|p| p.into_inner());
    if queue.len() == capacity {
        queue.pop_front();
    }
    queue.push_back(item);
}

/// Prometheus text being written.
#[derive(Default)]
struct Exposition(String);

impl Exposition {
    fn metric(&mut self, name: &str, kind: &str, help: &str, samples: &[(&str, f64)]) {
        let _ = writeln!(self.0, "# HELP lcecd_{name} {help}\n# TYPE lcecd_{name} {kind}");
        for (labels, value) in samples {
            let labels = if labels.is_empty() { String::new() } else { format!("{{{labels}}}") };
            let _ = writeln!(self.0, "lcecd_{name}{labels} {value}");
        }
    }

    /// One sample per value of the label `key` (`lcecd_fault{source="lidar"} 1`).
    fn by(&mut self, name: &str, kind: &str, help: &str, key: &str, samples: &[(&str, f64)]) {
        let labels: Vec<String> = samples.iter().map(|(value, _)| format!("{key}=\"{value}\"")).collect();
        let samples: Vec<(&str, f64)> = labels.iter().zip(samples).map(|(l, (_, v))| (l.as_str(), *v)).collect();
        self.metric(name, kind, help, &samples);
    }
}

/// Everything `/healthz` and `/metrics` report.
#[derive(Debug)]
pub struct Telemetry {
    pub started: Instant,
    pub lidar: Arc<LidarCounters>,
    pub lidar_windows: AtomicU64,
    pub lidar_time_jumps: AtomicU64,
    pub camera_frames: AtomicU64,
    /// Frames the device itself reports lost.
    pub camera_device_dropped: AtomicU64,
    /// Frames dropped by the camera queue because the daemon fell behind.
    pub camera_overflow: AtomicU64,
    pub camera_errors: AtomicU64,
    /// Pairs dropped by the core's queue.
    pub pairs_dropped: AtomicU64,
    /// The most pairs the queue dropped in a row: the longest gap the
    /// odometry had to bridge by prediction (`lcec::daemon::queue`).
    pub pairs_dropped_in_a_row: AtomicU64,
    /// Pairs waiting for the core when it last took one: above zero for
    /// long, the core is behind and about to drop pairs.
    pub pairs_waiting: AtomicU64,
    pub published: AtomicU64,
    pub publish_errors: AtomicU64,
    pub state_write_errors: AtomicU64,
    pub io: Mutex<IoGauges>,
    pub stages: Mutex<Stages>,
    pub core: Mutex<Option<Snapshot>>,
    pub faults: Faults,
    drift_history: Mutex<VecDeque<DriftSample>>,
    decisions: Mutex<VecDeque<serde_json::Value>>,
    live_frame: Mutex<Option<Arc<LiveFrame>>>,
}

/// The odometry on health: windows registered or not, and the rig's motion
/// (speed, turn rate) between the last two registered; `None` without odometry.
fn odometry_json(core: &Snapshot) -> Option<serde_json::Value> {
    let counts = core.odometry?;
    Some(serde_json::json!({
        "registered": counts.registered,
        "failed": counts.failed,
        "across_gaps": counts.across_gaps,
        "speed_mps": core.velocity.map(|v| v.linear.norm()),
        "turn_rate_dps": core.velocity.map(|v| v.angular.norm().to_degrees()),
    }))
}

impl Telemetry {
    pub fn new(lidar: Arc<LidarCounters>) -> Self {
        Self {
            started: Instant::now(),
            lidar,
            lidar_windows: AtomicU64::new(0),
            lidar_time_jumps: AtomicU64::new(0),
            camera_frames: AtomicU64::new(0),
            camera_device_dropped: AtomicU64::new(0),
            camera_overflow: AtomicU64::new(0),
            camera_errors: AtomicU64::new(0),
            pairs_dropped: AtomicU64::new(0),
            pairs_dropped_in_a_row: AtomicU64::new(0),
            pairs_waiting: AtomicU64::new(0),
            published: AtomicU64::new(0),
            publish_errors: AtomicU64::new(0),
            state_write_errors: AtomicU64::new(0),
            io: Mutex::default(),
            stages: Mutex::default(),
            core: Mutex::default(),
            faults: Faults::default(),
            drift_history: Mutex::default(),
            decisions: Mutex::default(),
            live_frame: Mutex::default(),
        }
    }

    pub fn push_drift(&self, sample: DriftSample) {
        push_bounded(&self.drift_history, sample, DRIFT_HISTORY);
    }

    pub fn push_decision(&self, decision: serde_json::Value) {
        push_bounded(&self.decisions, decision, RECENT_DECISIONS);
    }

    pub fn set_live_frame(&self, frame: LiveFrame) {
        *self.live_frame.lock().unwrap_or_else(|p| p.into_inner()) = Some(Arc::new(frame));
    }

    pub fn live_frame(&self) -> Option<Arc<LiveFrame>> {
        self.live_frame.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// What the live page shows: health, counters for rates, the drift plot, decisions.
    pub fn live_json(&self) -> serde_json::Value {
        let (healthy, mut body) = self.health_json();
        let n = |c: &AtomicU64| c.load(Ordering::Relaxed);
        body["healthy"] = serde_json::json!(healthy);
        body["counters"] = serde_json::json!({
            "lidar_packets": n(&self.lidar.packets),
            "lidar_points": n(&self.lidar.points),
            "camera_frames": n(&self.camera_frames),
            "pairs_dropped": n(&self.pairs_dropped),
            "pairs_dropped_in_a_row_max": n(&self.pairs_dropped_in_a_row),
            "pairs_waiting": n(&self.pairs_waiting),
            "published": n(&self.published),
        });
        body["sync_skew_s"] = serde_json::json!(self.io().last_skew_s);
        body["drift_history"] = serde_json::json!(*self.drift_history.lock().unwrap_or_else(|p| p.into_inner()));
        body["decisions"] = serde_json::json!(*self.decisions.lock().unwrap_or_else(|p| p.into_inner()));
        if let Some(core) = self.core() {
            body["recalibrations"] = serde_json::json!(core.recalibrations);
        }
        body
    }

    pub fn io(&self) -> std::sync::MutexGuard<'_, IoGauges> {
        self.io.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn stages(&self) -> std::sync::MutexGuard<'_, Stages> {
        self.stages.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn set_core(&self, snapshot: Snapshot) {
        *self.core.lock().unwrap_or_else(|p| p.into_inner()) = Some(snapshot);
    }

    pub fn core(&self) -> Option<Snapshot> {
        self.core.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// `/healthz`: healthy when no fault is active (the extrinsic in service is
    /// served either way), with the monitor's state and the extrinsic in service.
    pub fn health_json(&self) -> (bool, serde_json::Value) {
        let faults = self.faults.active();
        let core = self.core();
        let io = self.io().clone();
        let age = |t: Option<Instant>| t.map(|t| t.elapsed().as_secs_f64());
        let body = serde_json::json!({
            "status": if faults.is_empty() { "ok" } else { "fault" },
            "faults": faults,
            "uptime_s": self.started.elapsed().as_secs_f64(),
            "state": core.as_ref().map(|c| c.state.as_str()),
            "drift_evidence": core.as_ref().map(|c| c.evidence),
            "extrinsic": core.as_ref().map(|c| crate::io::extrinsic::matrix_rows(&c.service.extrinsic)),
            "origin": core.as_ref().map(|c| c.service.origin.as_str()),
            "last_verdict": core.as_ref().and_then(|c| c.last_verdict.clone()),
            "lidar_data_age_s": age(io.last_lidar_data),
            "lidar_time_base": io.lidar_time_base,
            "replay": io.replay,
            "camera_frame_age_s": age(io.last_camera_frame),
            "sync": io.sync,
            "odometry": core.as_ref().and_then(odometry_json),
        });
        (faults.is_empty(), body)
    }

    /// `/metrics` in the Prometheus text exposition format.
    pub fn prometheus(&self) -> String {
        let mut e = Exposition::default();
        let n = |c: &AtomicU64| c.load(Ordering::Relaxed) as f64;
        let lidar = &self.lidar;
        e.metric(
            "lidar_packets_total",
            "counter",
            "LiDAR datagrams from the configured LiDAR.",
            &[("", n(&lidar.packets))],
        );
        e.metric("lidar_points_total", "counter", "LiDAR points decoded.", &[("", n(&lidar.points))]);
        e.metric("lidar_imu_samples_total", "counter", "LiDAR IMU samples decoded.", &[("", n(&lidar.imu_samples))]);
        e.metric(
            "lidar_decode_errors_total",
            "counter",
            "LiDAR datagrams that did not decode.",
            &[("", n(&lidar.decode_errors))],
        );
        e.by(
            "lidar_drops_total",
            "counter",
            "LiDAR data lost, by kind.",
            "kind",
            &[
                ("udp_cnt_gap", n(&lidar.lost)),
                ("slow_consumer", n(&lidar.dropped_batches)),
                ("foreign_source", n(&lidar.foreign)),
            ],
        );
        e.metric("lidar_windows_total", "counter", "LiDAR windows accumulated.", &[("", n(&self.lidar_windows))]);
        e.metric(
            "lidar_time_jumps_total",
            "counter",
            "LiDAR sensor-time jumps and gaps.",
            &[("", n(&self.lidar_time_jumps))],
        );
        e.metric("camera_frames_total", "counter", "Camera frames received.", &[("", n(&self.camera_frames))]);
        e.by(
            "camera_dropped_frames_total",
            "counter",
            "Camera frames lost, by where.",
            "where",
            &[("device", n(&self.camera_device_dropped)), ("queue", n(&self.camera_overflow))],
        );
        e.metric(
            "camera_errors_total",
            "counter",
            "Camera errors (unplug, stall, corrupt frame).",
            &[("", n(&self.camera_errors))],
        );
        let io = self.io().clone();
        e.metric("sync_pairs_total", "counter", "Synchronised LiDAR-camera pairs.", &[("", io.sync.pairs as f64)]);
        e.by(
            "sync_unpaired_total",
            "counter",
            "Frames and windows that found no partner within the skew.",
            "kind",
            &[("frame", io.sync.unpaired_frames as f64), ("window", io.sync.unpaired_windows as f64)],
        );
        e.metric(
            "sync_skew_seconds",
            "gauge",
            "Camera time minus LiDAR window centre of the last pair.",
            &[("", io.last_skew_s)],
        );
        e.metric(
            "pairs_dropped_total",
            "counter",
            "Pairs dropped because the core fell behind.",
            &[("", n(&self.pairs_dropped))],
        );
        e.metric(
            "pairs_dropped_in_a_row_max",
            "gauge",
            "The most pairs dropped in a row: the longest gap the odometry bridged by prediction.",
            &[("", n(&self.pairs_dropped_in_a_row))],
        );
        e.metric(
            "pairs_waiting",
            "gauge",
            "Pairs waiting for the core when it last took one; at the backlog's bound the core drops pairs.",
            &[("", n(&self.pairs_waiting))],
        );
        e.metric(
            "published_total",
            "counter",
            "Messages published on the extrinsic service.",
            &[("", n(&self.published))],
        );
        e.metric("publish_errors_total", "counter", "Failed publishes.", &[("", n(&self.publish_errors))]);
        e.metric(
            "state_write_errors_total",
            "counter",
            "Failed writes to the state directory.",
            &[("", n(&self.state_write_errors))],
        );
        if let Some(core) = self.core() {
            e.metric(
                "drift_score",
                "gauge",
                "Accumulated drift evidence (CUSUM, sigma units).",
                &[("", core.evidence)],
            );
            if let Some(score) = core.last_score {
                e.metric("drift_margin", "gauge", "NID margin of the last scored pair.", &[("", score.margin)]);
            }
            let states = [
                DriftState::Ok,
                DriftState::Suspect,
                DriftState::Degraded,
                DriftState::Recalibrating,
                DriftState::Unobservable,
            ];
            let one_hot: Vec<(&str, f64)> =
                states.iter().map(|s| (s.as_str(), f64::from(u8::from(*s == core.state)))).collect();
            e.by("state", "gauge", "Monitor state (1 for the current one).", "state", &one_hot);
            e.by(
                "monitor_frames_total",
                "counter",
                "Pairs the monitor scored or skipped.",
                "result",
                &[
                    ("scored", core.counts.scored as f64),
                    ("skipped", core.counts.skipped as f64),
                    ("rate_limited", core.rate_limited as f64),
                ],
            );
            e.metric(
                "monitor_sightings_total",
                "counter",
                "Scenes come into view among the scored pairs, each one piece of drift evidence.",
                &[("", core.counts.sightings as f64)],
            );
            if let Some(odometry) = core.odometry {
                e.by(
                    "odometry_windows_total",
                    "counter",
                    "LiDAR windows the odometry registered, or could not (their sightings end by signature).",
                    "result",
                    &[("registered", odometry.registered as f64), ("failed", odometry.failed as f64)],
                );
                e.metric(
                    "odometry_gaps_bridged_total",
                    "counter",
                    "Of the windows registered, those registered across dropped pairs or lost windows, their turn swept.",
                    &[("", odometry.across_gaps as f64)],
                );
            }
            if let Some(velocity) = core.velocity {
                e.metric(
                    "odometry_speed_mps",
                    "gauge",
                    "The rig's speed between the last two windows the odometry registered.",
                    &[("", velocity.linear.norm())],
                );
                e.metric(
                    "odometry_turn_rate_dps",
                    "gauge",
                    "The rig's turn rate between the last two windows the odometry registered (°/s).",
                    &[("", velocity.angular.norm().to_degrees())],
                );
            }
            let r = core.recalibrations;
            e.by(
                "recalibrations_total",
                "counter",
                "Recalibrations by outcome.",
                "result",
                &[("started", r.started as f64), ("accepted", r.accepted as f64), ("rejected", r.rejected as f64)],
            );
        }
        let stages = *self.stages();
        let stages = [("score", stages.prepare_and_score), ("follow", stages.follow), ("calibrate", stages.calibrate)];
        let last: Vec<(&str, f64)> = stages.iter().map(|(name, t)| (*name, t.last_s)).collect();
        e.by("stage_last_seconds", "gauge", "Latency of the last run of each core stage.", "stage", &last);
        let _ =
            writeln!(e.0, "# HELP lcecd_stage_seconds Latency of the core stages.\n# TYPE lcecd_stage_seconds summary");
        for (name, t) in &stages {
            let _ = writeln!(
                e.0,
                "lcecd_stage_seconds_sum{{stage=\"{name}\"}} {}\nlcecd_stage_seconds_count{{stage=\"{name}\"}} {}",
                t.sum_s, t.count
            );
        }
        let faults = self.faults.active();
        let sources = ["lidar", "camera", "state", "publish"];
        let active: Vec<(&str, f64)> =
            sources.iter().map(|s| (*s, f64::from(u8::from(faults.contains_key(s))))).collect();
        e.by("fault", "gauge", "Active faults (1) by source.", "source", &active);
        e.metric("uptime_seconds", "gauge", "Seconds since start.", &[("", self.started.elapsed().as_secs_f64())]);
        e.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_report_each_transition_once() {
        let faults = Faults::default();
        assert_eq!(
            faults.set("lidar", Some("silent for 2.0 s".into())),
            Some(FaultChange::Raised("silent for 2.0 s".into()))
        );
        assert_eq!(faults.set("lidar", Some("silent for 3.0 s".into())), None);
        assert_eq!(faults.active()["lidar"], "silent for 3.0 s");
        assert_eq!(faults.set("lidar", None), Some(FaultChange::Cleared));
        assert_eq!(faults.set("lidar", None), None);
    }

    #[test]
    fn metrics_are_prometheus_text() {
        let telemetry = Telemetry::new(Arc::default());
        telemetry.lidar.packets.fetch_add(7, Ordering::Relaxed);
        telemetry.faults.set("camera", Some("unplugged".into()));
        telemetry.stages().follow.add(0.012);
        telemetry.stages().follow.add(0.018);
        telemetry.pairs_dropped_in_a_row.store(3, Ordering::Relaxed);
        telemetry.pairs_waiting.store(5, Ordering::Relaxed);
        let text = telemetry.prometheus();
        assert!(text.contains("# TYPE lcecd_lidar_packets_total counter\nlcecd_lidar_packets_total 7\n"), "{text}");
        assert!(text.contains("lcecd_fault{source=\"camera\"} 1\n"), "{text}");
        assert!(text.contains("lcecd_fault{source=\"lidar\"} 0\n"), "{text}");
        assert!(
            text.contains("# TYPE lcecd_pairs_dropped_in_a_row_max gauge\nlcecd_pairs_dropped_in_a_row_max 3\n"),
            "{text}"
        );
        assert!(text.contains("# TYPE lcecd_pairs_waiting gauge\nlcecd_pairs_waiting 5\n"), "{text}");
        assert!(text.contains("lcecd_stage_last_seconds{stage=\"follow\"} 0.018\n"), "{text}");
        assert!(text.contains("lcecd_stage_seconds_sum{stage=\"follow\"} 0.03"), "{text}");
        assert!(text.contains("lcecd_stage_seconds_count{stage=\"follow\"} 2\n"), "{text}");
        for line in text.lines().filter(|l| !l.starts_with('#')) {
            let (name, value) = line.rsplit_once(' ').unwrap();
            assert!(value.parse::<f64>().is_ok(), "{line}");
            assert!(name.starts_with("lcecd_"), "{line}");
        }
        let (healthy, body) = telemetry.health_json();
        assert!(!healthy);
        assert_eq!(body["faults"]["camera"], "unplugged");
        assert!(body["replay"].is_null(), "live data: {body}");
        telemetry.io().replay = Some(ReplayGauge { speed: 4.0, recorded_s: 12.5 });
        assert_eq!(telemetry.health_json().1["replay"], serde_json::json!({"speed": 4.0, "recorded_s": 12.5}));
    }
}
