//! The extrinsic service over iceoryx2 shared memory: message layouts, publisher
//! and subscriber.
//!
//! Two publish-subscribe services: `lcec/extrinsic` (configurable) carries an
//! [`ExtrinsicMessage`] for every accepted extrinsic and as a heartbeat with the
//! current status; `<name>/events` carries [`EventMessage`]s (drift detected,
//! recalibration started, accepted, rejected, faults). Both keep a history of
//! one sample, so a perception process that starts late receives the extrinsic in
//! service at once. Messages are `#[repr(C)]`, fixed-size and self-contained (no
//! pointers), described for C and C++ subscribers by `include/lcec_extrinsic.h`.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use serde_json::json;

use crate::drift::DriftState;
use crate::geometry::Extrinsic;

/// Layout version of both messages; bumped on any change, checked by subscribers.
pub const MESSAGE_VERSION: u32 = 1;
/// Default name of the extrinsic service; events go to `<name>/events`.
pub const DEFAULT_SERVICE: &str = "lcec/extrinsic";

/// Why an extrinsic is in service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// The initial extrinsic of the configuration.
    Config = 0,
    /// Restored from the state directory at start.
    Restored = 1,
    /// Accepted from an online recalibration.
    Auto = 2,
    /// Set by hand (toolbox) and accepted by the gate.
    Manual = 3,
}

impl Origin {
    fn from_code(code: u32) -> Option<Self> {
        [Self::Config, Self::Restored, Self::Auto, Self::Manual].into_iter().find(|o| *o as u32 == code)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Config => "config",
            Self::Restored => "restored",
            Self::Auto => "auto",
            Self::Manual => "manual",
        }
    }
}

fn state_code(state: DriftState) -> u32 {
    match state {
        DriftState::Ok => 0,
        DriftState::Suspect => 1,
        DriftState::Degraded => 2,
        DriftState::Recalibrating => 3,
        DriftState::Unobservable => 4,
    }
}

fn state_of(code: u32) -> Option<DriftState> {
    use DriftState::*;
    [Ok, Suspect, Degraded, Recalibrating, Unobservable].into_iter().find(|s| state_code(*s) == code)
}

/// A NUL-padded frame id; longer names are cut at a character boundary.
fn frame_id(name: &str) -> [u8; 32] {
    let mut out = [0u8; 32];
    let mut end = name.len().min(31);
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&name.as_bytes()[..end]);
    out
}

fn frame_name(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// The extrinsic in service, as published. 528 bytes, 8-byte aligned.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("lcec_extrinsic_message")]
pub struct ExtrinsicMessage {
    /// [`MESSAGE_VERSION`].
    pub version: u32,
    /// Monitor state: 0 ok, 1 suspect, 2 degraded, 3 recalibrating, 4 unobservable.
    pub status: u32,
    /// Increases by one per message from one daemon run.
    pub sequence: u64,
    /// Sensor time (ns) of the data the status refers to, 0 before the first synced pair.
    pub sensor_time_ns: u64,
    /// Wall-clock time of publishing, ns since the Unix epoch.
    pub wall_time_ns: u64,
    /// `T_camera_lidar`, row-major 4×4.
    pub t_camera_lidar: [f64; 16],
    /// Covariance of (rx, ry, rz [rad], tx, ty, tz [m]), row-major 6×6; zeros when unknown.
    pub covariance: [f64; 36],
    /// The monitor's accumulated drift evidence (CUSUM, in σ units).
    pub drift_score: f64,
    /// 0 config, 1 restored, 2 auto, 3 manual.
    pub origin: u32,
    pub reserved: u32,
    /// NUL-padded UTF-8 frame ids.
    pub lidar_frame: [u8; 32],
    pub camera_frame: [u8; 32],
}

impl ExtrinsicMessage {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        sequence: u64,
        extrinsic: &Extrinsic,
        covariance: Option<&nalgebra::Matrix6<f64>>,
        status: DriftState,
        drift_score: f64,
        origin: Origin,
        sensor_time_ns: u64,
        wall_time_ns: u64,
        frames: (&str, &str),
    ) -> Self {
        let matrix = extrinsic.to_homogeneous();
        let mut t = [0.0; 16];
        for (i, value) in t.iter_mut().enumerate() {
            *value = matrix[(i / 4, i % 4)];
        }
        let mut cov = [0.0; 36];
        if let Some(c) = covariance {
            for (i, value) in cov.iter_mut().enumerate() {
                *value = c[(i / 6, i % 6)];
            }
        }
        Self {
            version: MESSAGE_VERSION,
            status: state_code(status),
            sequence,
            sensor_time_ns,
            wall_time_ns,
            t_camera_lidar: t,
            covariance: cov,
            drift_score,
            origin: origin as u32,
            reserved: 0,
            lidar_frame: frame_id(frames.0),
            camera_frame: frame_id(frames.1),
        }
    }

    /// The extrinsic, re-orthonormalised.
    pub fn extrinsic(&self) -> Extrinsic {
        let m = &self.t_camera_lidar;
        let rotation = nalgebra::Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
        crate::geometry::extrinsic_from_rt(&rotation, &nalgebra::Vector3::new(m[3], m[7], m[11]))
    }

    pub fn state(&self) -> Option<DriftState> {
        state_of(self.status)
    }

    pub fn origin(&self) -> Option<Origin> {
        Origin::from_code(self.origin)
    }

    /// One JSON object, as `lcec watch` prints it.
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "version": self.version,
            "sequence": self.sequence,
            "status": self.state().map_or("unknown", DriftState::as_str),
            "origin": self.origin().map_or("unknown", Origin::as_str),
            "sensor_time_ns": self.sensor_time_ns,
            "wall_time_ns": self.wall_time_ns,
            "T_camera_lidar": self.t_camera_lidar.chunks(4).collect::<Vec<_>>(),
            "covariance": self.covariance.chunks(6).collect::<Vec<_>>(),
            "drift_score": self.drift_score,
            "lidar_frame": frame_name(&self.lidar_frame),
            "camera_frame": frame_name(&self.camera_frame),
        })
    }
}

/// What happened, on the events service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    DriftDetected = 0,
    RecalibrationStarted = 1,
    RecalibrationAccepted = 2,
    RecalibrationRejected = 3,
    Fault = 4,
    Recovered = 5,
}

impl EventKind {
    const ALL: [Self; 6] = [
        Self::DriftDetected,
        Self::RecalibrationStarted,
        Self::RecalibrationAccepted,
        Self::RecalibrationRejected,
        Self::Fault,
        Self::Recovered,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::DriftDetected => "drift_detected",
            Self::RecalibrationStarted => "recalibration_started",
            Self::RecalibrationAccepted => "recalibration_accepted",
            Self::RecalibrationRejected => "recalibration_rejected",
            Self::Fault => "fault",
            Self::Recovered => "recovered",
        }
    }
}

/// One event. 160 bytes.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("lcec_event_message")]
pub struct EventMessage {
    pub version: u32,
    /// 0 drift detected, 1 recalibration started, 2 accepted, 3 rejected, 4 fault, 5 recovered.
    pub kind: u32,
    pub sequence: u64,
    pub wall_time_ns: u64,
    /// The drift score, or the gate's margin, as the kind implies.
    pub value: f64,
    /// NUL-padded UTF-8 detail ("camera v4l2:/dev/video0: disconnected", the gate's reason).
    pub detail: [u8; 128],
}

impl EventMessage {
    pub fn new(sequence: u64, kind: EventKind, value: f64, detail: &str, wall_time_ns: u64) -> Self {
        let mut bytes = [0u8; 128];
        let mut end = detail.len().min(127);
        while !detail.is_char_boundary(end) {
            end -= 1;
        }
        bytes[..end].copy_from_slice(&detail.as_bytes()[..end]);
        Self { version: MESSAGE_VERSION, kind: kind as u32, sequence, wall_time_ns, value, detail: bytes }
    }

    pub fn kind(&self) -> Option<EventKind> {
        EventKind::ALL.into_iter().find(|k| *k as u32 == self.kind)
    }

    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "version": self.version,
            "sequence": self.sequence,
            "event": self.kind().map_or("unknown", EventKind::as_str),
            "wall_time_ns": self.wall_time_ns,
            "value": self.value,
            "detail": frame_name(&self.detail),
        })
    }
}

/// A failure of the shared-memory layer.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 service {service:?}: {what}: {reason}")]
pub struct PublishError {
    pub service: String,
    pub what: &'static str,
    pub reason: String,
}

fn failed(service: &str, what: &'static str, reason: impl std::fmt::Debug) -> PublishError {
    PublishError { service: service.to_string(), what, reason: format!("{reason:?}") }
}

/// The events service that belongs to an extrinsic service.
pub fn events_service(service: &str) -> String {
    format!("{service}/events")
}

type Pub<T> = iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>;
type Sub<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;

fn open_service<T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>, PublishError> {
    let service_name: ServiceName = name.try_into().map_err(|e| failed(name, "service name", e))?;
    node.service_builder(&service_name)
        .publish_subscribe::<T>()
        .history_size(1)
        .subscriber_max_buffer_size(16)
        .max_subscribers(32)
        .open_or_create()
        .map_err(|e| failed(name, "open or create", e))
}

fn node() -> Result<Node<ipc::Service>, PublishError> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| failed("-", "create node", e))
}

/// The daemon's side: publishes extrinsics and events.
pub struct ExtrinsicPublisher {
    service: String,
    extrinsic: Pub<ExtrinsicMessage>,
    events: Pub<EventMessage>,
    node: Node<ipc::Service>,
}

impl ExtrinsicPublisher {
    pub fn new(service: &str) -> Result<Self, PublishError> {
        let node = node()?;
        let extrinsic = open_service::<ExtrinsicMessage>(&node, service)?
            .publisher_builder()
            .create()
            .map_err(|e| failed(service, "create publisher", e))?;
        let events_name = events_service(service);
        let events = open_service::<EventMessage>(&node, &events_name)?
            .publisher_builder()
            .create()
            .map_err(|e| failed(&events_name, "create publisher", e))?;
        Ok(Self { service: service.to_string(), extrinsic, events, node })
    }

    pub fn publish(&self, message: &ExtrinsicMessage) -> Result<(), PublishError> {
        self.extrinsic.send_copy(*message).map(|_| ()).map_err(|e| failed(&self.service, "send", e))
    }

    pub fn publish_event(&self, message: &EventMessage) -> Result<(), PublishError> {
        self.events.send_copy(*message).map(|_| ()).map_err(|e| failed(&self.service, "send event", e))
    }

    /// Delivers the history to subscribers that connected since the last send; call
    /// it periodically (the daemon does on every heartbeat).
    /// It also removes what subscribers that crashed left behind, so their slots and
    /// samples return to the service.
    pub fn update_connections(&self) {
        let _ = self.node.try_cleanup_dead_nodes();
        let _ = self.extrinsic.update_connections();
        let _ = self.events.update_connections();
    }
}

/// A perception process's side (and `lcec watch`'s).
pub struct ExtrinsicSubscriber {
    service: String,
    extrinsic: Sub<ExtrinsicMessage>,
    events: Sub<EventMessage>,
    node: Node<ipc::Service>,
}

impl ExtrinsicSubscriber {
    pub fn new(service: &str) -> Result<Self, PublishError> {
        let node = node()?;
        let extrinsic = open_service::<ExtrinsicMessage>(&node, service)?
            .subscriber_builder()
            .create()
            .map_err(|e| failed(service, "create subscriber", e))?;
        let events_name = events_service(service);
        let events = open_service::<EventMessage>(&node, &events_name)?
            .subscriber_builder()
            .create()
            .map_err(|e| failed(&events_name, "create subscriber", e))?;
        Ok(Self { service: service.to_string(), extrinsic, events, node })
    }

    pub fn receive(&self) -> Result<Option<ExtrinsicMessage>, PublishError> {
        match self.extrinsic.receive().map_err(|e| failed(&self.service, "receive", e))? {
            Some(sample) if sample.version == MESSAGE_VERSION => Ok(Some(*sample)),
            Some(sample) => Err(PublishError {
                service: self.service.clone(),
                what: "receive",
                reason: format!("message version {} (this build reads {MESSAGE_VERSION})", sample.version),
            }),
            None => Ok(None),
        }
    }

    pub fn receive_event(&self) -> Result<Option<EventMessage>, PublishError> {
        Ok(self.events.receive().map_err(|e| failed(&self.service, "receive event", e))?.map(|s| *s))
    }

    /// Sleeps up to `timeout` (less when the process is signalled).
    pub fn wait(&self, timeout: std::time::Duration) {
        let _ = self.node.wait(timeout);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::canonical_extrinsic;
    use std::time::{Duration, Instant};

    fn unique_service(test: &str) -> String {
        format!("lcec-test/{test}/{}", std::process::id())
    }

    #[test]
    fn message_round_trips_the_extrinsic_and_names() {
        let extrinsic =
            crate::metrics::perturb_in_lidar_frame(&canonical_extrinsic(), [1.0, -2.0, 0.5], [0.1, 0.2, -0.3]);
        let message = ExtrinsicMessage::new(
            7,
            &extrinsic,
            None,
            DriftState::Suspect,
            3.5,
            Origin::Auto,
            1,
            2,
            ("livox_frame", "cam0"),
        );
        assert!((message.extrinsic().to_homogeneous() - extrinsic.to_homogeneous()).abs().max() < 1e-12);
        let json = message.to_json();
        assert_eq!(json["status"], "suspect");
        assert_eq!(json["origin"], "auto");
        assert_eq!(json["camera_frame"], "cam0");
        assert_eq!(std::mem::size_of::<ExtrinsicMessage>(), 528);
        assert_eq!(std::mem::size_of::<EventMessage>(), 160);
        let long = "ü".repeat(40);
        assert_eq!(frame_name(&frame_id(&long)).chars().count(), 15, "cut at a character boundary");
    }

    #[test]
    fn a_late_subscriber_gets_the_latest_extrinsic_and_events_flow() {
        let service = unique_service("late");
        let publisher = ExtrinsicPublisher::new(&service).unwrap();
        for sequence in 0..3 {
            let message = ExtrinsicMessage::new(
                sequence,
                &canonical_extrinsic(),
                None,
                DriftState::Ok,
                0.0,
                Origin::Config,
                0,
                0,
                ("lidar", "camera"),
            );
            publisher.publish(&message).unwrap();
        }
        let subscriber = ExtrinsicSubscriber::new(&service).unwrap();
        publisher.update_connections();
        let deadline = Instant::now() + Duration::from_secs(2);
        let received = loop {
            if let Some(message) = subscriber.receive().unwrap() {
                break message;
            }
            assert!(Instant::now() < deadline, "history not delivered");
            subscriber.wait(Duration::from_millis(10));
        };
        assert_eq!(received.sequence, 2, "history of one: the latest only");
        assert!(subscriber.receive().unwrap().is_none());

        publisher.publish_event(&EventMessage::new(0, EventKind::RecalibrationRejected, 0.01, "no better", 5)).unwrap();
        let event = subscriber.receive_event().unwrap().unwrap();
        assert_eq!(event.to_json()["event"], "recalibration_rejected");
        assert_eq!(event.to_json()["detail"], "no better");
    }
}
