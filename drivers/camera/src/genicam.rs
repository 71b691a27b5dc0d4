//! GenICam cameras (GigE Vision, USB3 Vision) through libaravis.
//!
//! Aravis speaks GVCP/GVSP and U3V and interprets the camera's GenICam XML, so
//! we set features by their standard names (`PixelFormat`, `ExposureTime`,
//! `Gain`, `TriggerMode`) and receive buffers from its stream thread through a
//! pool we allocate once. A camera that stops delivering (cable pulled, power
//! lost) shows as consecutive buffer timeouts; after `lost_after_timeouts` of
//! them the camera is dropped and reopened with backoff.
//!
//! Device ids are aravis's: `Vendor-Serial` as discovered, an IP address (opened
//! directly, without a discovery broadcast), or `Fake_1`, aravis's in-process fake
//! camera, which this module enables on demand so anyone can try the pipeline
//! without hardware.
//!
//! Aravis keeps process-wide interface state that is not thread-safe; every call
//! that touches it (enabling an interface, discovery, opening) holds one lock.

use std::ffi::CString;
use std::sync::Mutex;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use aravis::prelude::*;
use aravis::{glib, AcquisitionMode, Buffer, BufferStatus, Camera, Stream};

use crate::error::CameraError;
use crate::frame::{DeviceClockMap, Frame, FrameTime, SensorClock};
use crate::pixel::{PixelFormat, RawImage};
pub use crate::reconnect::Backoff;
use crate::reconnect::Reconnector;
use crate::source::CameraSource;

static ARAVIS: Mutex<()> = Mutex::new(());

/// How frames are triggered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Trigger {
    /// The camera runs at its own frame rate.
    FreeRun,
    /// One frame per `next_frame` call, by the `TriggerSoftware` command.
    Software,
    /// A hardware line (`Line0`, `Line1`): frames come when the line fires.
    Line(String),
}

impl std::str::FromStr for Trigger {
    type Err = String;

    /// `free`, `software`, or a line name such as `Line1`.
    fn from_str(text: &str) -> Result<Self, String> {
        match text.to_ascii_lowercase().as_str() {
            "free" | "freerun" | "off" => Ok(Self::FreeRun),
            "software" => Ok(Self::Software),
            _ if text.starts_with("Line") => Ok(Self::Line(text.to_string())),
            _ => Err(format!("unknown trigger {text:?} (free, software, or a line such as Line1)")),
        }
    }
}

/// What to ask of the camera; `None` leaves a feature as the camera has it.
#[derive(Debug, Clone, PartialEq)]
pub struct GenicamConfig {
    /// Aravis device id, IP address, or `Fake_1`.
    pub id: String,
    pub pixel_format: Option<PixelFormat>,
    pub exposure_us: Option<f64>,
    pub gain_db: Option<f64>,
    pub frame_rate: Option<f64>,
    pub trigger: Trigger,
    /// Buffers in the pool aravis fills (2–64).
    pub buffers: u32,
    /// How long to wait for one buffer.
    pub timeout: Duration,
    /// Consecutive timeouts after which the camera counts as lost and is reopened.
    pub lost_after_timeouts: u32,
    pub reconnect: Backoff,
}

impl GenicamConfig {
    pub fn new(id: &str) -> Self {
        Self {
            id: id.to_string(),
            pixel_format: None,
            exposure_us: None,
            gain_db: None,
            frame_rate: None,
            trigger: Trigger::FreeRun,
            buffers: 8,
            timeout: Duration::from_secs(2),
            lost_after_timeouts: 3,
            reconnect: Backoff::default(),
        }
    }
}

/// A camera aravis found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GenicamDevice {
    pub id: String,
    pub vendor: String,
    pub model: String,
    /// `GigEVision`, `USB3Vision` or `Fake`.
    pub protocol: String,
    pub address: String,
}

/// Makes aravis's in-process fake interface available (device `Fake_1`). No sockets.
pub fn enable_fake_interface() {
    let _guard = ARAVIS.lock().unwrap_or_else(|poison| poison.into_inner());
    let name = CString::new("Fake").unwrap_or_default();
    // SAFETY: `arv_enable_interface` reads a NUL-terminated string that outlives the call;
    // the interface list it changes is process-wide, which the ARAVIS lock serialises.
    unsafe { aravis_sys::arv_enable_interface(name.as_ptr()) }
}

/// Runs aravis discovery and lists what answered. GigE Vision discovery broadcasts on
/// every network interface: call it only where that is wanted (never in tests outside a
/// private network namespace).
pub fn list() -> Vec<GenicamDevice> {
    let _guard = ARAVIS.lock().unwrap_or_else(|poison| poison.into_inner());
    // SAFETY: aravis's global device list is only touched under the ARAVIS lock.
    let devices = unsafe { aravis::get_device_list() };
    let text = |c: &CString| c.to_string_lossy().into_owned();
    devices
        .iter()
        .map(|d| GenicamDevice {
            id: text(&d.id),
            vendor: text(&d.vendor),
            model: text(&d.model),
            protocol: text(&d.protocol),
            address: text(&d.address),
        })
        .collect()
}

struct Session {
    camera: Camera,
    stream: Stream,
    format: PixelFormat,
    exposure_us: Option<f64>,
    gain_db: Option<f64>,
    /// False once the camera stopped answering: stopping it then only waits out
    /// aravis's command retries (seconds) for nothing.
    reachable: bool,
}

impl Drop for Session {
    fn drop(&mut self) {
        if self.reachable {
            let _ = self.camera.stop_acquisition();
        }
    }
}

/// A GenICam camera as a [`CameraSource`].
pub struct GenicamSource {
    name: String,
    config: GenicamConfig,
    session: Option<Session>,
    reconnector: Reconnector,
    clock: DeviceClockMap,
    last_frame_id: Option<u64>,
    timeouts_in_a_row: u32,
    delivered: u64,
    dropped: u64,
}

impl GenicamSource {
    /// Opens and configures the camera; errors here are final (wrong id, unsupported setting).
    pub fn open(config: GenicamConfig) -> Result<Self, CameraError> {
        let name = format!("genicam:{}", config.id);
        validate(&name, &config)?;
        if config.id.starts_with("Fake") {
            enable_fake_interface();
        }
        let session = connect(&name, &config)?;
        Ok(Self {
            name,
            reconnector: Reconnector::new(config.reconnect),
            config,
            session: Some(session),
            clock: DeviceClockMap::new(Duration::from_secs(1)),
            last_frame_id: None,
            timeouts_in_a_row: 0,
            delivered: 0,
            dropped: 0,
        })
    }

    /// The pixel format in force.
    pub fn pixel_format(&self) -> Option<PixelFormat> {
        self.session.as_ref().map(|s| s.format)
    }

    /// Successful reconnects since open.
    pub fn reconnects(&self) -> u64 {
        self.reconnector.reconnects()
    }
}

fn validate(name: &str, config: &GenicamConfig) -> Result<(), CameraError> {
    let bad = |setting: &str, reason: String| {
        Err(CameraError::Config { device: name.to_string(), setting: setting.into(), reason })
    };
    if config.id.is_empty() {
        return bad("id", "is empty".into());
    }
    if !(2..=64).contains(&config.buffers) {
        return bad("buffers", format!("{} is outside 2..=64", config.buffers));
    }
    if config.timeout.is_zero() || config.lost_after_timeouts == 0 {
        return bad("timeout", "timeout and lost_after_timeouts must be above zero".into());
    }
    for (setting, value) in [("exposure_us", config.exposure_us), ("frame_rate", config.frame_rate)] {
        if value.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
            return bad(setting, format!("{} is not a positive number", value.unwrap_or_default()));
        }
    }
    if config.gain_db.is_some_and(|v| !v.is_finite()) {
        return bad("gain_db", "is not a number".into());
    }
    Ok(())
}

/// Checks `value` against the camera's bounds for `setting` before setting it, so the
/// error names the range instead of aravis's register-level complaint.
fn within(name: &str, setting: &str, value: f64, bounds: Result<(f64, f64), glib::Error>) -> Result<(), CameraError> {
    match bounds {
        Ok((min, max)) if value < min || value > max => Err(CameraError::Config {
            device: name.to_string(),
            setting: setting.into(),
            reason: format!("{value} is outside the camera's range {min}..={max}"),
        }),
        _ => Ok(()),
    }
}

fn connect(name: &str, config: &GenicamConfig) -> Result<Session, CameraError> {
    let failed = |operation: &'static str| {
        move |err: glib::Error| CameraError::Genicam { device: name.to_string(), operation, reason: err.to_string() }
    };
    let camera = {
        let _guard = ARAVIS.lock().unwrap_or_else(|poison| poison.into_inner());
        Camera::new(Some(&config.id)).map_err(failed("open"))?
    };
    let offered: Vec<String> = camera
        .dup_available_pixel_formats_as_strings()
        .map_err(failed("list pixel formats"))?
        .iter()
        .map(|s| s.to_string())
        .collect();
    let format = match config.pixel_format {
        Some(format) if offered.iter().any(|o| PixelFormat::from_genicam_name(o) == Some(format)) => format,
        Some(format) => {
            return Err(CameraError::Config {
                device: name.to_string(),
                setting: "pixel_format".into(),
                reason: format!("{} is not offered; the camera offers {}", format.genicam_name(), offered.join(", ")),
            })
        }
        None => PixelFormat::ALL
            .into_iter()
            .find(|f| offered.iter().any(|o| PixelFormat::from_genicam_name(o) == Some(*f)))
            .ok_or_else(|| CameraError::Config {
                device: name.to_string(),
                setting: "pixel_format".into(),
                reason: format!("the camera offers only formats lcec cannot convert: {}", offered.join(", ")),
            })?,
    };
    let genicam_name = offered
        .iter()
        .find(|o| PixelFormat::from_genicam_name(o) == Some(format))
        .cloned()
        .unwrap_or_else(|| format.genicam_name().to_string());
    camera.set_pixel_format_from_string(&genicam_name).map_err(failed("set PixelFormat"))?;
    if let Some(exposure) = config.exposure_us {
        within(name, "exposure_us", exposure, camera.exposure_time_bounds())?;
        camera.set_exposure_time(exposure).map_err(failed("set ExposureTime"))?;
    }
    if let Some(gain) = config.gain_db {
        within(name, "gain_db", gain, camera.gain_bounds())?;
        camera.set_gain(gain).map_err(failed("set Gain"))?;
    }
    if let Some(rate) = config.frame_rate {
        within(name, "frame_rate", rate, camera.frame_rate_bounds())?;
        camera.set_frame_rate(rate).map_err(failed("set AcquisitionFrameRate"))?;
    }
    match &config.trigger {
        Trigger::FreeRun => camera.clear_triggers().map_err(failed("clear triggers"))?,
        Trigger::Software => camera.set_trigger("Software").map_err(failed("set TriggerSource Software"))?,
        Trigger::Line(line) => camera.set_trigger(line).map_err(failed("set TriggerSource"))?,
    }
    camera.set_acquisition_mode(AcquisitionMode::Continuous).map_err(failed("set AcquisitionMode"))?;
    let payload = camera.payload().map_err(failed("read PayloadSize"))?;
    let stream = camera.create_stream().map_err(failed("create stream"))?;
    for _ in 0..config.buffers {
        stream.push_buffer(Buffer::new_allocate(payload as usize));
    }
    camera.start_acquisition().map_err(failed("start acquisition"))?;
    Ok(Session {
        exposure_us: camera.exposure_time().ok(),
        gain_db: camera.gain().ok(),
        camera,
        stream,
        format,
        reachable: true,
    })
}

impl CameraSource for GenicamSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn next_frame(&mut self) -> Result<Frame, CameraError> {
        loop {
            if self.session.is_none() {
                let (name, config) = (&self.name, &self.config);
                self.session = Some(self.reconnector.attempt(name, || connect(name, config))?);
                self.last_frame_id = None;
                self.timeouts_in_a_row = 0;
            }
            let Some(session) = self.session.as_ref() else { continue };
            if self.config.trigger == Trigger::Software {
                session.camera.software_trigger().map_err(|err| CameraError::Genicam {
                    device: self.name.clone(),
                    operation: "TriggerSoftware",
                    reason: err.to_string(),
                })?;
            }
            let timeout_us = self.config.timeout.as_micros().min(u128::from(u64::MAX)) as u64;
            let Some(buffer) = session.stream.timeout_pop_buffer(timeout_us) else {
                self.timeouts_in_a_row += 1;
                if self.timeouts_in_a_row >= self.config.lost_after_timeouts {
                    if let Some(mut lost) = self.session.take() {
                        lost.reachable = false;
                        // Releasing a dead GigE device waits out aravis's GVCP retries
                        // (≈ 9 s); do it off the caller's thread.
                        let _ = std::thread::Builder::new().name("genicam teardown".into()).spawn(move || drop(lost));
                    }
                    return Err(CameraError::Disconnected {
                        device: self.name.clone(),
                        reason: format!("{} buffer timeouts in a row", self.timeouts_in_a_row),
                    });
                }
                return Err(CameraError::Timeout { device: self.name.clone(), waited: self.config.timeout });
            };
            self.timeouts_in_a_row = 0;
            let result = self.convert(&buffer);
            if let Some(session) = self.session.as_ref() {
                session.stream.push_buffer(buffer);
            }
            match result {
                Some(frame) => return frame,
                // Incomplete buffer (lost packets): counted, and the next one is awaited.
                None => self.dropped += 1,
            }
        }
    }
}

impl GenicamSource {
    /// The frame in a filled buffer; `None` for a buffer aravis could not complete.
    fn convert(&mut self, buffer: &Buffer) -> Option<Result<Frame, CameraError>> {
        if buffer.status() != BufferStatus::Success {
            return None;
        }
        let session = self.session.as_ref()?;
        let received = match buffer.system_timestamp() {
            0 => SystemTime::now(),
            ns => UNIX_EPOCH + Duration::from_nanos(ns),
        };
        let frame_id = buffer.frame_id();
        if let Some(last) = self.last_frame_id {
            self.dropped += frame_id.saturating_sub(last).saturating_sub(1);
        }
        self.last_frame_id = Some(frame_id);
        let (width, height) = (buffer.image_width().max(0) as u32, buffer.image_height().max(0) as u32);
        let data = buffer.image_data();
        let (x_padding, _) = buffer.image_padding();
        let raw = RawImage {
            format: session.format,
            width,
            height,
            stride: session.format.min_stride(width) + x_padding.max(0) as usize,
            data: &data,
        };
        let sequence = self.delivered;
        let image = match raw.to_rgb() {
            Ok(image) => image,
            Err(source) => return Some(Err(CameraError::Frame { device: self.name.clone(), sequence, source })),
        };
        let sensor = Duration::from_nanos(buffer.timestamp());
        let capture = self.clock.capture_time(sensor, received);
        self.delivered += 1;
        Some(Ok(Frame {
            image,
            sequence,
            dropped: self.dropped,
            time: FrameTime { sensor: Some(sensor), clock: SensorClock::Device, received, capture },
            exposure_us: session.exposure_us,
            gain_db: session.gain_db,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fake(config: GenicamConfig) -> Result<GenicamSource, CameraError> {
        GenicamSource::open(GenicamConfig { timeout: Duration::from_secs(5), ..config })
    }

    #[test]
    fn fake_camera_streams_rgb_with_increasing_timestamps() {
        let config = GenicamConfig {
            pixel_format: Some(PixelFormat::Rgb24),
            exposure_us: Some(5_000.0),
            frame_rate: Some(50.0),
            ..GenicamConfig::new("Fake_1")
        };
        let mut source = fake(config).unwrap();
        assert_eq!(source.pixel_format(), Some(PixelFormat::Rgb24));
        let frames: Vec<Frame> = (0..4).map(|_| source.next_frame().unwrap()).collect();
        for pair in frames.windows(2) {
            assert!(pair[1].time.sensor > pair[0].time.sensor, "device timestamps increase");
            assert!(pair[1].time.capture >= pair[0].time.capture);
            assert_eq!(pair[1].sequence, pair[0].sequence + 1);
        }
        let frame = &frames[0];
        assert_eq!(frame.time.clock, SensorClock::Device);
        assert_eq!(frame.image.dimensions(), (512, 512), "the fake camera's default sensor size");
        assert_eq!(frame.exposure_us, Some(5_000.0));
        // The fake renders a non-trivial test pattern, not a blank image.
        let distinct: std::collections::HashSet<_> = frame.image.pixels().map(|p| p.0).collect();
        assert!(distinct.len() > 16, "only {} distinct colours", distinct.len());
    }

    #[test]
    fn fake_camera_bayer_and_software_trigger() {
        let config = GenicamConfig {
            pixel_format: Some(PixelFormat::Bayer(crate::BayerPattern::Grbg)),
            trigger: Trigger::Software,
            ..GenicamConfig::new("Fake_1")
        };
        let mut source = fake(config).unwrap();
        let first = source.next_frame().unwrap();
        let second = source.next_frame().unwrap();
        assert!(second.time.sensor > first.time.sensor);
        assert_eq!(second.dropped, 0);
    }

    #[test]
    fn bad_settings_name_the_setting() {
        let err = fake(GenicamConfig { pixel_format: Some(PixelFormat::Yuyv), ..GenicamConfig::new("Fake_1") })
            .err()
            .unwrap()
            .to_string();
        assert!(err.starts_with("genicam:Fake_1: pixel_format: YUV422_8 is not offered; the camera offers"), "{err}");
        assert!(err.contains("Mono8") && err.contains("RGB8"), "{err}");
        let err = fake(GenicamConfig { exposure_us: Some(1e12), ..GenicamConfig::new("Fake_1") }).err().unwrap();
        assert!(err.to_string().contains("exposure_us: 1000000000000 is outside the camera's range"), "{err}");
        let err = fake(GenicamConfig { buffers: 1, ..GenicamConfig::new("Fake_1") }).err().unwrap();
        assert!(err.to_string().contains("buffers"), "{err}");
        enable_fake_interface();
        let err = fake(GenicamConfig::new("Fake_9")).err().unwrap().to_string();
        assert!(err.starts_with("genicam:Fake_9: open:"), "{err}");
    }
}
