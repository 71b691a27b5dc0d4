//! `lcecd.toml`: the daemon's configuration, read strictly.
//!
//! Every table rejects unknown keys, every value is range-checked, and every error
//! names the file, the dotted key and the reason — a typo in a vehicle's
//! configuration stops the daemon at start instead of silently running on a
//! default. `config/lcecd.toml` is the commented reference.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// The fastest a recording is replayed (`lidar.replay_speed`). The LiDAR's
/// packets are paced by the host's timer, whose 1 ms resolution is, at 10×,
/// 10 ms of the recording the pairing reads its clock from: a sixth of its
/// default 60 ms skew limit. (On this project's 2-core machine the core fell
/// behind before that: docs/measurements/lcecd.md, *Replayed faster*.)
pub const MAX_REPLAY_SPEED: f64 = 10.0;

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {key}: {reason}")]
pub struct ConfigError {
    pub file: String,
    pub key: String,
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub lidar: LidarConfig,
    pub camera: CameraConfig,
    pub extrinsic: ExtrinsicConfig,
    #[serde(default)]
    pub sync: SyncConfig,
    #[serde(default)]
    pub monitor: MonitorConfig,
    #[serde(default)]
    pub recalibration: RecalibrationConfig,
    #[serde(default)]
    pub segmenter: SegmenterConfig,
    #[serde(default)]
    pub publish: PublishConfig,
    pub state: StateConfig,
    #[serde(default)]
    pub health: HealthConfig,
    #[serde(default)]
    pub systemd: SystemdConfig,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LidarModel {
    /// SDK1: broadcast discovery, handshake, heartbeat.
    Mid70,
    /// SDK2: streams to its stored destination.
    Mid360,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarConfig {
    pub model: LidarModel,
    /// This computer's address on the sensor network (unused by a replay).
    #[serde(default = "unspecified")]
    pub host_ip: Ipv4Addr,
    /// The LiDAR's address (Mid-70: this or `broadcast_code`; Mid-360: required).
    #[serde(default)]
    pub ip: Option<Ipv4Addr>,
    /// Mid-70: the 15-character broadcast code printed on the device.
    #[serde(default)]
    pub broadcast_code: Option<String>,
    /// Mid-70: the port broadcasts arrive on (55000 on a vehicle).
    #[serde(default = "default_broadcast_port")]
    pub broadcast_port: u16,
    /// Host ports for commands and point data (0: any free port; Mid-70 tells the LiDAR
    /// in the handshake; Mid-360 ports must match its stored destination).
    #[serde(default)]
    pub command_port: u16,
    #[serde(default)]
    pub data_port: u16,
    /// Mid-360: host port of its IMU stream (0: any free port).
    #[serde(default)]
    pub imu_port: u16,
    /// The LiDAR's command port (default: 65000 for a Mid-70, 56100 for a Mid-360).
    #[serde(default)]
    pub lidar_command_port: Option<u16>,
    /// Mid-360: at start, point its stored destinations at `host_ip` and these ports
    /// and put it into sampling (0x0100), then read its work state back (0x0101).
    #[serde(default = "default_true")]
    pub configure: bool,
    /// Mid-360: receive its streams on this multicast group (joined on the interface
    /// of `host_ip`); with `configure`, the LiDAR is pointed at the group.
    #[serde(default)]
    pub multicast: Option<Ipv4Addr>,
    /// Record every datagram received from the LiDAR to this pcap file (debugging in
    /// the field; it grows by ~1.5 MB/s for a Mid-70). Replaced at each start.
    #[serde(default)]
    pub record: Option<PathBuf>,
    /// Replay this recording of the LiDAR's datagrams (pcap or pcapng: what
    /// `record` writes, a `tcpdump`, `lcec sim --recording`) instead of
    /// listening on the network: its packets at their recorded pace, and the
    /// camera — a `dir:` replay recorded beside it — in step with them, both
    /// stamped onto the present. The daemon stops when it ends.
    #[serde(default)]
    pub replay: Option<PathBuf>,
    /// With `replay`: start again after the last packet, the sensor's clock
    /// running on (the camera's `replay_loop` must say the same).
    #[serde(default)]
    pub replay_loop: bool,
    /// With `replay`: how many times faster than recorded both replays run
    /// (1 = the recorded pace, at most [`MAX_REPLAY_SPEED`]). The pairing
    /// and the odometry read the recording's own clock, so a drive replayed
    /// faster is the same drive, given less time: where the core cannot keep
    /// up, it drops pairs as on a loaded vehicle. The daemon's timers stay
    /// the host's: `monitor.rate_hz` scores a k-times replay's pairs at
    /// 1/k of the recorded rate, and the recalibration's budget and retry
    /// delay pass k times the recording.
    #[serde(default = "default_replay_speed")]
    pub replay_speed: f64,
    /// Points accumulated per drift-scoring window (s).
    #[serde(default = "default_window")]
    pub window_s: f64,
    /// Points accumulated per calibration window (s).
    #[serde(default = "default_calibration_window")]
    pub calibration_window_s: f64,
}

fn default_true() -> bool {
    true
}
fn unspecified() -> Ipv4Addr {
    Ipv4Addr::UNSPECIFIED
}
fn default_broadcast_port() -> u16 {
    55000
}
fn default_replay_speed() -> f64 {
    1.0
}
fn default_window() -> f64 {
    0.1
}
fn default_calibration_window() -> f64 {
    1.0
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// `v4l2:/dev/video0`, `v4l2:NAME`, `genicam:ID` or `dir:PATH` (a replay).
    pub source: String,
    /// `[width, height]` (required for V4L2).
    #[serde(default)]
    pub size: Option<[u32; 2]>,
    #[serde(default)]
    pub format: Option<String>,
    #[serde(default)]
    pub fps: Option<f64>,
    #[serde(default)]
    pub exposure_us: Option<f64>,
    #[serde(default)]
    pub gain_db: Option<f64>,
    /// GenICam: `free`, `software` or a line (`Line1`).
    #[serde(default)]
    pub trigger: Option<String>,
    /// ROS/OpenCV camera YAML of the camera's intrinsics.
    pub intrinsics: PathBuf,
    /// Replay sources: start again after the last image.
    #[serde(default)]
    pub replay_loop: bool,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtrinsicConfig {
    /// The extrinsic JSON used when the state directory holds none.
    pub initial: PathBuf,
    #[serde(default = "default_lidar_frame")]
    pub lidar_frame: String,
    #[serde(default = "default_camera_frame")]
    pub camera_frame: String,
}

fn default_lidar_frame() -> String {
    "lidar".into()
}
fn default_camera_frame() -> String {
    "camera_optical".into()
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyncConfig {
    /// Largest |camera time − window centre| paired (ms); other frames are dropped and counted.
    pub max_skew_ms: f64,
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self { max_skew_ms: 60.0 }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MonitorConfig {
    /// Pairs scored per second at most (the rest are dropped, counted).
    pub rate_hz: f64,
    /// Probe sizes of the drift score (`lcec::drift::DriftParams`).
    pub rotation_probe_deg: f64,
    pub wide_rotation_probe_deg: f64,
    pub translation_probe_m: f64,
    pub axial_probe_m: f64,
    /// Scenes that learn the rig's baseline after start or an accepted recalibration.
    pub learn_frames: usize,
    pub cusum_slack: f64,
    /// The slack of sightings that end by distance (`odometry = true`).
    pub cusum_slack_by_distance: f64,
    pub suspect_at: f64,
    pub degraded_at: f64,
    /// A rig that always sees the same scene (a fixed installation): every
    /// pair is evidence of its own, the baseline is learnt on that scene, and
    /// a recalibration's windows are consecutive pairs. False (a vehicle):
    /// pairs of a scene seen again count as one, and each window of a
    /// recalibration or manual check waits for a scene of its own.
    pub fixed_scene: bool,
    /// On a vehicle: measure the rig's travel from the LiDAR windows
    /// (`lcec::odometry`), so that the pairs of one stretch of road,
    /// `sighting_distance_m` long, count as one sighting, and a
    /// recalibration's windows start that far apart. False: sightings end,
    /// and windows are told apart, by scene signature alone (on a drive,
    /// several to a scene).
    pub odometry: bool,
    pub sighting_distance_m: f64,
    /// On a vehicle: a sighting also ends once the rig has turned this far (°).
    pub sighting_turn_deg: f64,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        let d = crate::drift::DriftParams::default();
        Self {
            rate_hz: 10.0,
            rotation_probe_deg: d.rotation_probe_deg,
            wide_rotation_probe_deg: d.wide_rotation_probe_deg,
            translation_probe_m: d.translation_probe_m,
            axial_probe_m: d.axial_probe_m,
            learn_frames: d.learn_frames,
            cusum_slack: d.cusum_slack,
            cusum_slack_by_distance: d.cusum_slack_by_distance,
            suspect_at: d.suspect_at,
            degraded_at: d.degraded_at,
            fixed_scene: false,
            odometry: true,
            sighting_distance_m: d.sighting_distance_m,
            sighting_turn_deg: d.sighting_turn_deg,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecalibrationConfig {
    pub enabled: bool,
    /// Calibration windows solved jointly.
    pub frames: usize,
    /// Further windows, not used by the solver, on which the gate compares.
    pub validation_frames: usize,
    /// Give up a recalibration after this long (s).
    pub time_budget_s: f64,
    /// How many steps nicer (lower in the scheduler's priority, 0–19) than
    /// the daemon the calibration threads run: 0 shares the CPU evenly
    /// with everything else; at 10 a calibration takes what the daemon
    /// and the other processes leave, and on a computer kept busy by them
    /// it may run out of `time_budget_s`.
    pub nicer_by: i32,
    /// The candidate's NID must beat the extrinsic in service by this much on the
    /// validation windows.
    pub min_gain: f64,
    /// Upper bounds on the candidate's 1-σ uncertainty.
    pub max_rotation_sigma_deg: f64,
    pub max_translation_sigma_m: f64,
    /// Wait this long after a rejected candidate before trying again (s).
    pub retry_after_s: f64,
}

impl Default for RecalibrationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            frames: 3,
            validation_frames: 2,
            time_budget_s: 60.0,
            nicer_by: 10,
            min_gain: 0.002,
            max_rotation_sigma_deg: 0.5,
            max_translation_sigma_m: 0.05,
            retry_after_s: 30.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SegmenterKind {
    /// Weight-free graph segmentation.
    Classic,
    /// MobileSAM over ONNX Runtime (`model_dir` required).
    Sam,
}

/// `[segmenter]`: which segmenter recalibrations use; the SAM keys mirror
/// `lcec::segment::sam::SamParams` and its `AmgParams`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmenterConfig {
    pub kind: SegmenterKind,
    /// Directory with the encoder and decoder ONNX files.
    pub model_dir: Option<PathBuf>,
    pub encoder: String,
    pub decoder: String,
    /// libonnxruntime.so; unset: `ORT_DYLIB_PATH`, then one in `model_dir`.
    pub runtime: Option<PathBuf>,
    pub threads: usize,
    /// `[segmenter.amg]`: the automatic mask generator (MobileSAM's defaults).
    pub amg: crate::segment::amg::AmgParams,
}

impl Default for SegmenterConfig {
    /// The classic segmenter.
    fn default() -> Self {
        Self {
            kind: SegmenterKind::Classic,
            model_dir: None,
            encoder: "encoder.onnx".into(),
            decoder: "decoder.onnx".into(),
            runtime: None,
            threads: 2,
            amg: Default::default(),
        }
    }
}

impl SegmenterConfig {
    /// The SAM segmenter's parameters from this table.
    pub fn sam_params(&self) -> crate::segment::sam::SamParams {
        crate::segment::sam::SamParams {
            encoder_file: self.encoder.clone(),
            decoder_file: self.decoder.clone(),
            runtime: self.runtime.clone(),
            threads: self.threads,
            amg: self.amg.clone(),
            ..Default::default()
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PublishConfig {
    pub service: String,
    /// Status messages (heartbeats) at this interval (s).
    pub heartbeat_s: f64,
}

impl Default for PublishConfig {
    fn default() -> Self {
        Self { service: crate::publish::DEFAULT_SERVICE.into(), heartbeat_s: 1.0 }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateConfig {
    pub dir: PathBuf,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HealthConfig {
    /// `/healthz`, `/metrics` and the live page; keep it on localhost.
    pub bind: SocketAddr,
    /// Token that publishing a manual extrinsic from the live page requires
    /// (default: a random one, logged at start).
    pub token: Option<String>,
}

impl Default for HealthConfig {
    fn default() -> Self {
        Self { bind: SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 8090)), token: None }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SystemdConfig {
    /// READY=1 after the first synchronised pair, or after this long regardless (s).
    pub ready_timeout_s: f64,
}

impl Default for SystemdConfig {
    fn default() -> Self {
        Self { ready_timeout_s: 30.0 }
    }
}

/// A validation error: the dotted key and why.
fn bad(key: &str, reason: String) -> Result<(), (String, String)> {
    Err((key.to_string(), reason))
}

impl Config {
    /// Reads and validates a configuration file. Relative paths inside it are taken
    /// from the file's directory.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: file.clone(),
            key: "-".into(),
            reason: e.to_string(),
        })?;
        let mut config = Self::parse(&text).map_err(|(key, reason)| ConfigError { file, key, reason })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let optional = (config.lidar.record.iter_mut().chain(&mut config.lidar.replay))
            .chain(&mut config.segmenter.model_dir)
            .chain(&mut config.segmenter.runtime);
        for p in [&mut config.camera.intrinsics, &mut config.extrinsic.initial, &mut config.state.dir]
            .into_iter()
            .chain(optional)
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        if let Some(dir) = config.camera.source.strip_prefix("dir:") {
            if Path::new(dir).is_relative() {
                config.camera.source = format!("dir:{}", base.join(dir).display());
            }
        }
        Ok(config)
    }

    /// Parses and validates TOML text; errors are `(dotted key, reason)`.
    pub fn parse(text: &str) -> Result<Self, (String, String)> {
        let deserializer = toml::Deserializer::parse(text).map_err(|e| ("-".to_string(), e.to_string()))?;
        let config: Config = serde_path_to_error::deserialize(deserializer).map_err(|e| {
            let key = e.path().to_string();
            let reason = e.into_inner().message().to_string();
            (if key == "." { "-".into() } else { key }, reason)
        })?;
        config.validate()?;
        Ok(config)
    }

    /// The LiDAR on the network: what each model needs to be found.
    fn validate_network(&self) -> Result<(), (String, String)> {
        if self.lidar.host_ip.is_unspecified() {
            return bad("lidar.host_ip", "name this computer's address on the sensor network".into());
        }
        if self.lidar.model == LidarModel::Mid360 && self.lidar.ip.is_none() {
            return bad("lidar.ip", "a Mid-360 streams to its stored destination; name its address".into());
        }
        if self.lidar.model == LidarModel::Mid360 && self.lidar.data_port == 0 && !self.lidar.configure {
            return bad("lidar.data_port", "an unconfigured Mid-360 streams to a fixed port; name it (56301)".into());
        }
        if self.lidar.model == LidarModel::Mid70 && self.lidar.ip.is_none() && self.lidar.broadcast_code.is_none() {
            return bad("lidar.ip", "name the Mid-70 by ip or by broadcast_code".into());
        }
        if let Some(group) = self.lidar.multicast {
            if !group.is_multicast() {
                return bad("lidar.multicast", format!("{group} is not a multicast group (224.0.0.0/4)"));
            }
            if self.lidar.model != LidarModel::Mid360 {
                return bad("lidar.multicast", "only a Mid-360 (SDK2) streams to a group".into());
            }
        }
        if let Some(code) = &self.lidar.broadcast_code {
            if code.len() != 15 || !code.is_ascii() {
                return bad("lidar.broadcast_code", format!("{code:?} is not the 15-character code on the device"));
            }
        }
        if self.lidar.replay_loop {
            return bad("lidar.replay_loop", "only a replay loops (set lidar.replay)".into());
        }
        if self.lidar.replay_speed != 1.0 {
            return bad("lidar.replay_speed", "only a replay runs faster (set lidar.replay)".into());
        }
        Ok(())
    }

    /// A LiDAR replay: the camera must be the recording's too, looping alike.
    fn validate_replay(&self) -> Result<(), (String, String)> {
        if self.lidar.record.is_some() {
            return bad("lidar.record", "a replay is not recorded again (unset record or replay)".into());
        }
        if !self.camera.source.starts_with("dir:") {
            let reason =
                format!("{}: a LiDAR replay pairs with the camera recorded beside it (dir:PATH)", self.camera.source);
            return bad("camera.source", reason);
        }
        if self.camera.replay_loop != self.lidar.replay_loop {
            let reason = format!(
                "must match lidar.replay_loop ({}): the two replays of one recording loop as one",
                self.lidar.replay_loop
            );
            return bad("camera.replay_loop", reason);
        }
        let speed = self.lidar.replay_speed;
        if !(speed.is_finite() && speed > 0.0 && speed <= MAX_REPLAY_SPEED) {
            return bad("lidar.replay_speed", format!("must lie in (0, {MAX_REPLAY_SPEED}], got {speed}"));
        }
        Ok(())
    }

    fn validate(&self) -> Result<(), (String, String)> {
        let positive = |key: &str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                bad(key, format!("must be a positive number, got {value}"))
            }
        };
        positive("lidar.window_s", self.lidar.window_s)?;
        positive("lidar.calibration_window_s", self.lidar.calibration_window_s)?;
        if self.lidar.replay.is_some() {
            self.validate_replay()?;
        } else {
            self.validate_network()?;
        }
        if let Err(reason) = self.camera.source.parse::<lcec_camera::SourceSpec>() {
            return bad("camera.source", reason);
        }
        if let Some(format) = &self.camera.format {
            if let Err(reason) = format.parse::<lcec_camera::PixelFormat>() {
                return bad("camera.format", reason);
            }
        }
        if let Some([w, h]) = self.camera.size {
            if w == 0 || h == 0 {
                return bad("camera.size", format!("[{w}, {h}] is not a frame size"));
            }
        }
        if let Some(fps) = self.camera.fps {
            positive("camera.fps", fps)?;
        }
        positive("sync.max_skew_ms", self.sync.max_skew_ms)?;
        let m = &self.monitor;
        positive("monitor.rate_hz", m.rate_hz)?;
        positive("monitor.rotation_probe_deg", m.rotation_probe_deg)?;
        positive("monitor.wide_rotation_probe_deg", m.wide_rotation_probe_deg)?;
        positive("monitor.translation_probe_m", m.translation_probe_m)?;
        positive("monitor.axial_probe_m", m.axial_probe_m)?;
        positive("monitor.cusum_slack", m.cusum_slack)?;
        positive("monitor.cusum_slack_by_distance", m.cusum_slack_by_distance)?;
        positive("monitor.suspect_at", m.suspect_at)?;
        positive("monitor.sighting_distance_m", m.sighting_distance_m)?;
        positive("monitor.sighting_turn_deg", m.sighting_turn_deg)?;
        if m.degraded_at.partial_cmp(&m.suspect_at) != Some(std::cmp::Ordering::Greater) {
            return bad("monitor.degraded_at", format!("must be above suspect_at ({})", m.suspect_at));
        }
        if m.learn_frames < 5 {
            return bad("monitor.learn_frames", format!("{} frames cannot estimate a spread (≥ 5)", m.learn_frames));
        }
        let r = &self.recalibration;
        if r.frames == 0 || r.validation_frames == 0 {
            return bad("recalibration.frames", "frames and validation_frames must be at least 1".into());
        }
        positive("recalibration.time_budget_s", r.time_budget_s)?;
        if !(0..=19).contains(&r.nicer_by) {
            return bad("recalibration.nicer_by", format!("must be a niceness step of 0–19, got {}", r.nicer_by));
        }
        positive("recalibration.max_rotation_sigma_deg", r.max_rotation_sigma_deg)?;
        positive("recalibration.max_translation_sigma_m", r.max_translation_sigma_m)?;
        positive("recalibration.retry_after_s", r.retry_after_s)?;
        if !(r.min_gain.is_finite() && r.min_gain >= 0.0) {
            return bad("recalibration.min_gain", format!("must be ≥ 0, got {}", r.min_gain));
        }
        let s = &self.segmenter;
        if s.kind == SegmenterKind::Sam && s.model_dir.is_none() {
            return bad("segmenter.model_dir", "kind = \"sam\" needs the directory with the ONNX files".into());
        }
        let a = &s.amg;
        if !(1..=64).contains(&a.points_per_side) {
            return bad("segmenter.amg.points_per_side", format!("must be 1..64, got {}", a.points_per_side));
        }
        if s.threads == 0 {
            return bad("segmenter.threads", "must be at least 1".into());
        }
        if a.points_per_batch == 0 || a.crop_n_points_downscale_factor == 0 {
            return bad(
                "segmenter.amg.points_per_batch",
                "points_per_batch and crop_n_points_downscale_factor must be at least 1".into(),
            );
        }
        for (key, value) in [
            ("segmenter.amg.pred_iou_thresh", a.pred_iou_thresh),
            ("segmenter.amg.stability_score_thresh", a.stability_score_thresh),
            ("segmenter.amg.box_nms_thresh", a.box_nms_thresh),
            ("segmenter.amg.crop_nms_thresh", a.crop_nms_thresh),
            ("segmenter.amg.crop_overlap_ratio", a.crop_overlap_ratio),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return bad(key, format!("must be within 0..1, got {value}"));
            }
        }
        positive("segmenter.amg.stability_score_offset", a.stability_score_offset as f64)?;
        if a.crop_n_layers > 3 {
            let crops = (1..=a.crop_n_layers).map(|l| 4usize.pow(l as u32)).sum::<usize>() + 1;
            return bad(
                "segmenter.amg.crop_n_layers",
                format!("{} layers is {crops} crops; use 0..3", a.crop_n_layers),
            );
        }
        if self.publish.service.is_empty() {
            return bad("publish.service", "is empty".into());
        }
        positive("publish.heartbeat_s", self.publish.heartbeat_s)?;
        positive("systemd.ready_timeout_s", self.systemd.ready_timeout_s)?;
        if self.health.token.as_ref().is_some_and(|t| t.len() < 8) {
            return bad("health.token", "is shorter than 8 characters".into());
        }
        Ok(())
    }

    /// The LiDAR's command port, from the configuration or the model's default.
    pub fn lidar_command_port(&self) -> u16 {
        self.lidar.lidar_command_port.unwrap_or(match self.lidar.model {
            LidarModel::Mid70 => lcec_livox::session::LIDAR_COMMAND_PORT,
            LidarModel::Mid360 => 56100,
        })
    }

    /// The LiDAR odometry's parameters, where `[monitor]` wants travel measured
    /// (a vehicle with `odometry = true`).
    pub fn odometry_params(&self) -> Option<crate::odometry::OdometryParams> {
        (self.monitor.odometry && !self.monitor.fixed_scene).then(crate::odometry::OdometryParams::default)
    }

    /// The drift monitor's parameters from `[monitor]`.
    pub fn drift_params(&self) -> crate::drift::DriftParams {
        let m = &self.monitor;
        crate::drift::DriftParams {
            rotation_probe_deg: m.rotation_probe_deg,
            wide_rotation_probe_deg: m.wide_rotation_probe_deg,
            translation_probe_m: m.translation_probe_m,
            axial_probe_m: m.axial_probe_m,
            learn_frames: m.learn_frames,
            cusum_slack: m.cusum_slack,
            cusum_slack_by_distance: m.cusum_slack_by_distance,
            suspect_at: m.suspect_at,
            degraded_at: m.degraded_at,
            sighting_distance_m: m.sighting_distance_m,
            sighting_turn_deg: m.sighting_turn_deg,
            same_scene_correlation: if m.fixed_scene {
                crate::drift::EVERY_FRAME_A_NEW_SCENE
            } else {
                crate::drift::DriftParams::default().same_scene_correlation
            },
            ..crate::drift::DriftParams::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
[lidar]
model = "mid70"
host_ip = "127.0.0.1"
ip = "127.0.0.1"

[camera]
source = "dir:frames"
intrinsics = "camera.yaml"

[extrinsic]
initial = "extrinsic.json"

[state]
dir = "state"
"#;

    #[test]
    fn the_shipped_example_and_a_minimal_file_parse() {
        let example = include_str!("../../config/lcecd.toml");
        let config = Config::parse(example).unwrap_or_else(|e| panic!("config/lcecd.toml: {e:?}"));
        assert_eq!(config.publish.service, "lcec/extrinsic");
        assert_eq!(config.recalibration, RecalibrationConfig::default(), "the example states the defaults");
        let minimal = Config::parse(MINIMAL).unwrap();
        assert_eq!(minimal.monitor, MonitorConfig::default());
        assert_eq!(minimal.health.bind.to_string(), "127.0.0.1:8090");
    }

    #[test]
    fn errors_name_the_key_and_the_reason() {
        let with = |extra: &str| Config::parse(&format!("{MINIMAL}\n{extra}")).unwrap_err();
        let (key, reason) = with("[monitor]\nrate_hz = -1.0");
        assert_eq!((key.as_str(), reason.as_str()), ("monitor.rate_hz", "must be a positive number, got -1"));
        let (key, reason) = with("[monitor]\nrate_hz = 10.0\ncusum_slak = 1.0");
        assert_eq!(key, "monitor.cusum_slak");
        assert!(reason.contains("unknown field `cusum_slak`"), "{reason}");
        let (key, reason) = with("[health]\nbind = \"localhost\"");
        assert_eq!(key, "health.bind");
        assert!(reason.contains("invalid socket address"), "{reason}");
        let (key, _) = with("[recalibration]\nframes = \"three\"");
        assert_eq!(key, "recalibration.frames");
        let (key, reason) = with("[recalibration]\nnicer_by = 20");
        assert_eq!(
            (key.as_str(), reason.as_str()),
            ("recalibration.nicer_by", "must be a niceness step of 0–19, got 20")
        );
        let err = Config::parse(&MINIMAL.replace("mid70", "mid40")).unwrap_err();
        assert_eq!(err.0, "lidar.model");
        let err = Config::parse(
            &MINIMAL
                .replace("ip = \"127.0.0.1\"\n\n[camera]", "ip = \"127.0.0.1\"\nmulticast = \"10.0.0.1\"\n\n[camera]"),
        )
        .unwrap_err();
        assert_eq!(err.0, "lidar.multicast", "{err:?}");
        let err = Config::parse(&MINIMAL.replace("dir:frames", "usb:1")).unwrap_err();
        assert_eq!(err.0, "camera.source");
        let err = Config::parse(&MINIMAL.replace("mid70", "mid360").replace("\nip = \"127.0.0.1\"", "")).unwrap_err();
        assert_eq!(err, ("lidar.ip".into(), "a Mid-360 streams to its stored destination; name its address".into()));
        let err = Config::parse(&MINIMAL.replace("[state]\ndir = \"state\"", "")).unwrap_err();
        assert!(err.1.contains("missing field `state`"), "{err:?}");
        assert_eq!(with("[segmenter]\nkind = \"sam\"").0, "segmenter.model_dir");
        assert_eq!(with("[segmenter]\nkind = \"mobilesam\"").0, "segmenter.kind");
        let (key, reason) = with("[segmenter.amg]\npred_iou_thresh = 1.5");
        assert_eq!((key.as_str(), reason.as_str()), ("segmenter.amg.pred_iou_thresh", "must be within 0..1, got 1.5"));
        assert_eq!(with("[segmenter.amg]\npoints_per_side = 0").0, "segmenter.amg.points_per_side");
        assert_eq!(with("[segmenter.amg]\npoints_per_sid = 8").0, "segmenter.amg.points_per_sid");
    }

    #[test]
    fn a_replay_needs_no_network_but_the_recorded_camera_looping_alike() {
        let replay = MINIMAL.replace("host_ip = \"127.0.0.1\"\nip = \"127.0.0.1\"", "replay = \"drive/lidar.pcap\"");
        let config = Config::parse(&replay).unwrap();
        assert_eq!(config.lidar.replay, Some(PathBuf::from("drive/lidar.pcap")));
        assert!(!config.lidar.replay_loop);
        let looped = |lidar: bool, camera: bool| {
            replay
                .replace("replay = \"drive/lidar.pcap\"", &format!("replay = \"x.pcap\"\nreplay_loop = {lidar}"))
                .replace(
                    "intrinsics = \"camera.yaml\"",
                    &format!("intrinsics = \"camera.yaml\"\nreplay_loop = {camera}"),
                )
        };
        assert!(Config::parse(&looped(true, true)).unwrap().lidar.replay_loop);
        let err = Config::parse(&looped(true, false)).unwrap_err();
        assert_eq!(err.0, "camera.replay_loop", "{err:?}");
        assert!(err.1.contains("must match lidar.replay_loop (true)"), "{err:?}");
        let err = Config::parse(&replay.replace("dir:frames", "v4l2:/dev/video0")).unwrap_err();
        assert_eq!(err.0, "camera.source", "{err:?}");
        assert!(err.1.contains("the camera recorded beside it"), "{err:?}");
        let err = Config::parse(&replay.replace("lidar.pcap\"", "lidar.pcap\"\nrecord = \"again.pcap\"")).unwrap_err();
        assert_eq!(err.0, "lidar.record", "{err:?}");
        // Live, the network keys are required again, and only a replay loops.
        let err = Config::parse(&MINIMAL.replace("host_ip = \"127.0.0.1\"\n", "")).unwrap_err();
        assert_eq!(err.0, "lidar.host_ip", "{err:?}");
        let err =
            Config::parse(&MINIMAL.replace("ip = \"127.0.0.1\"\n\n", "ip = \"127.0.0.1\"\nreplay_loop = true\n\n"))
                .unwrap_err();
        assert_eq!(err.0, "lidar.replay_loop", "{err:?}");
    }

    #[test]
    fn a_replay_runs_up_to_ten_times_faster_and_only_a_replay_does() {
        let replay = MINIMAL.replace("host_ip = \"127.0.0.1\"\nip = \"127.0.0.1\"", "replay = \"drive/lidar.pcap\"");
        assert_eq!(Config::parse(&replay).unwrap().lidar.replay_speed, 1.0);
        let at = |speed: &str| replay.replace("lidar.pcap\"", &format!("lidar.pcap\"\nreplay_speed = {speed}"));
        assert_eq!(Config::parse(&at("2.5")).unwrap().lidar.replay_speed, 2.5);
        assert_eq!(Config::parse(&at("10")).unwrap().lidar.replay_speed, 10.0);
        for speed in ["0", "-1", "10.5", "nan", "inf"] {
            let err = Config::parse(&at(speed)).unwrap_err();
            assert_eq!(err.0, "lidar.replay_speed", "{speed}: {err:?}");
            assert!(err.1.starts_with("must lie in (0, 10]"), "{speed}: {err:?}");
        }
        let live = MINIMAL.replace("ip = \"127.0.0.1\"\n\n", "ip = \"127.0.0.1\"\nreplay_speed = 2\n\n");
        let err = Config::parse(&live).unwrap_err();
        assert_eq!(err, ("lidar.replay_speed".into(), "only a replay runs faster (set lidar.replay)".into()));
    }

    #[test]
    fn relative_paths_are_taken_from_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lcecd.toml");
        std::fs::write(&path, MINIMAL).unwrap();
        let config = Config::load(&path).unwrap();
        assert_eq!(config.state.dir, dir.path().join("state"));
        assert_eq!(config.camera.source, format!("dir:{}", dir.path().join("frames").display()));
        std::fs::write(&path, format!("{MINIMAL}\n[segmenter]\nkind = \"sam\"\nmodel_dir = \"models\"")).unwrap();
        let config = Config::load(&path).unwrap();
        assert_eq!(config.segmenter.model_dir, Some(dir.path().join("models")));
        std::fs::write(&path, MINIMAL.replace("ip = \"127.0.0.1\"\n\n", "replay = \"drive.pcap\"\n\n")).unwrap();
        assert_eq!(Config::load(&path).unwrap().lidar.replay, Some(dir.path().join("drive.pcap")));
        let err = Config::load(&dir.path().join("missing.toml")).unwrap_err().to_string();
        assert!(err.contains("missing.toml: -:"), "{err}");
    }
}
