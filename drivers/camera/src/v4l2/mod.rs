//! V4L2 capture (USB/UVC and MIPI cameras): open by path or by name, negotiate
//! format, size and rate, stream through memory-mapped buffers, convert to RGB,
//! and reopen with backoff when the device goes away.
//!
//! The kernel is reached through the narrow [`device::V4l2Device`] seam;
//! [`kernel::KernelBackend`] implements it with the `v4l` crate and
//! [`fake::FakeBackend`] with a scripted camera, so everything here is tested
//! without a device node.

pub mod device;
pub mod fake;
pub mod kernel;

use std::path::PathBuf;
use std::time::{Duration, SystemTime};

use crate::error::CameraError;
use crate::frame::{monotonic_to_wall, Frame, FrameTime, SensorClock};
use crate::pixel::{PixelFormat, RawImage};
pub use crate::reconnect::Backoff;
use crate::reconnect::Reconnector;
use crate::source::CameraSource;
use device::{means_unplugged, DeviceIdentity, V4l2Backend, V4l2Device, V4l2Format};

/// Which V4L2 device to open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceSelector {
    /// A node path, `/dev/video0` or a udev link such as `/dev/v4l/by-id/...`.
    Path(PathBuf),
    /// The device whose bus id equals this (`usb-0000:00:14.0-1`), or whose card name
    /// contains it, case-insensitively (`C920`). Survives renumbering after a replug.
    Name(String),
}

impl DeviceSelector {
    /// `/…` is a path, anything else a name or bus id.
    pub fn parse(text: &str) -> Self {
        if text.starts_with('/') {
            Self::Path(PathBuf::from(text))
        } else {
            Self::Name(text.to_string())
        }
    }
}

impl std::fmt::Display for DeviceSelector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Path(path) => write!(f, "v4l2:{}", path.display()),
            Self::Name(name) => write!(f, "v4l2:{name}"),
        }
    }
}

/// What to ask of the device.
#[derive(Debug, Clone, PartialEq)]
pub struct V4l2Config {
    pub device: DeviceSelector,
    /// A specific format, or `None` for the first the device offers in
    /// [`PixelFormat::ALL`]'s order (uncompressed before MJPEG).
    pub format: Option<PixelFormat>,
    pub width: u32,
    pub height: u32,
    /// Frames per second, or `None` for the driver's default.
    pub fps: Option<f64>,
    /// Memory-mapped buffers in the driver's queue (2–32).
    pub buffers: u32,
    /// How long a dequeue waits before reporting a stalled camera.
    pub timeout: Duration,
    pub reconnect: Backoff,
}

impl V4l2Config {
    pub fn new(device: DeviceSelector, width: u32, height: u32) -> Self {
        Self {
            device,
            format: None,
            width,
            height,
            fps: None,
            buffers: 4,
            timeout: Duration::from_secs(2),
            reconnect: Backoff::default(),
        }
    }
}

/// The settings a device accepted.
#[derive(Debug, Clone, PartialEq)]
pub struct Negotiated {
    pub path: PathBuf,
    pub identity: DeviceIdentity,
    pub format: PixelFormat,
    pub width: u32,
    pub height: u32,
    pub stride: usize,
    /// The rate the driver set, when it can set one.
    pub fps: Option<f64>,
}

/// A V4L2 camera as a [`CameraSource`].
pub struct V4l2Source {
    name: String,
    config: V4l2Config,
    backend: Box<dyn V4l2Backend>,
    device: Option<(Box<dyn V4l2Device>, Negotiated)>,
    /// The driver's sequence number of the last frame in this session.
    last_sequence: Option<u32>,
    delivered: u64,
    dropped: u64,
    reconnector: Reconnector,
}

impl V4l2Source {
    /// Opens a kernel V4L2 device.
    pub fn open(config: V4l2Config) -> Result<Self, CameraError> {
        Self::open_with(config, Box::new(kernel::KernelBackend))
    }

    /// Opens through any backend (the fake in tests). Errors here are final: a device that
    /// cannot be opened or negotiated at start is a configuration problem.
    pub fn open_with(config: V4l2Config, backend: Box<dyn V4l2Backend>) -> Result<Self, CameraError> {
        let name = config.device.to_string();
        validate(&name, &config)?;
        let opened = connect(&name, &config, backend.as_ref())?;
        Ok(Self {
            name,
            reconnector: Reconnector::new(config.reconnect),
            config,
            backend,
            device: Some(opened),
            last_sequence: None,
            delivered: 0,
            dropped: 0,
        })
    }

    /// The settings in force (of the current session, after a reconnect the new one's).
    pub fn negotiated(&self) -> Option<&Negotiated> {
        self.device.as_ref().map(|(_, negotiated)| negotiated)
    }

    /// Successful reconnects since open.
    pub fn reconnects(&self) -> u64 {
        self.reconnector.reconnects()
    }
}

impl CameraSource for V4l2Source {
    fn name(&self) -> &str {
        &self.name
    }

    fn next_frame(&mut self) -> Result<Frame, CameraError> {
        loop {
            if self.device.is_none() {
                let (name, config, backend) = (&self.name, &self.config, self.backend.as_ref());
                self.device = Some(self.reconnector.attempt(name, || connect(name, config, backend))?);
                self.last_sequence = None;
            }
            let Some((device, negotiated)) = self.device.as_mut() else { continue };
            let buffer = match device.dequeue(self.config.timeout) {
                Ok(buffer) => buffer,
                Err(err) if means_unplugged(&err) => {
                    self.device = None;
                    return Err(CameraError::Disconnected { device: self.name.clone(), reason: err.to_string() });
                }
                Err(err) if err.kind() == std::io::ErrorKind::TimedOut => {
                    return Err(CameraError::Timeout { device: self.name.clone(), waited: self.config.timeout });
                }
                Err(source) => {
                    return Err(CameraError::Io { device: self.name.clone(), operation: "VIDIOC_DQBUF", source })
                }
            };
            let received = SystemTime::now();
            if let Some(last) = self.last_sequence {
                self.dropped += u64::from(buffer.sequence.saturating_sub(last).saturating_sub(1));
            }
            self.last_sequence = Some(buffer.sequence);
            if buffer.corrupt {
                // The driver flags a frame it knows is damaged: skip it like a lost one.
                self.dropped += 1;
                continue;
            }
            let raw = RawImage {
                format: negotiated.format,
                width: negotiated.width,
                height: negotiated.height,
                stride: negotiated.stride,
                data: buffer.data,
            };
            let sequence = self.delivered;
            let image = raw.to_rgb().map_err(|source| {
                self.dropped += 1;
                CameraError::Frame { device: self.name.clone(), sequence, source }
            })?;
            let (clock, capture) = if buffer.monotonic {
                (SensorClock::Monotonic, monotonic_to_wall(buffer.timestamp))
            } else {
                (SensorClock::None, received)
            };
            self.delivered += 1;
            return Ok(Frame {
                image,
                sequence,
                dropped: self.dropped,
                time: FrameTime { sensor: Some(buffer.timestamp), clock, received, capture },
                exposure_us: None,
                gain_db: None,
            });
        }
    }
}

fn validate(name: &str, config: &V4l2Config) -> Result<(), CameraError> {
    let bad = |setting: &str, reason: String| {
        Err(CameraError::Config { device: name.to_string(), setting: setting.into(), reason })
    };
    if config.width == 0 || config.height == 0 {
        return bad("size", format!("{}x{} is not a frame size", config.width, config.height));
    }
    if !(2..=32).contains(&config.buffers) {
        return bad("buffers", format!("{} is outside 2..=32", config.buffers));
    }
    if let Some(fps) = config.fps {
        if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
            return bad("fps", format!("{fps} is not a frame rate in (0, 1000]"));
        }
    }
    if config.timeout.is_zero() {
        return bad("timeout", "must be longer than zero".into());
    }
    Ok(())
}

/// Finds the node for a selector among the backend's devices.
fn locate(name: &str, selector: &DeviceSelector, backend: &dyn V4l2Backend) -> Result<PathBuf, CameraError> {
    let wanted = match selector {
        DeviceSelector::Path(path) => return Ok(path.clone()),
        DeviceSelector::Name(wanted) => wanted,
    };
    let mut seen = Vec::new();
    for path in backend.device_paths() {
        let Ok(device) = backend.open(&path) else { continue };
        let Ok(identity) = device.identity() else { continue };
        if identity.bus == *wanted || identity.card.to_lowercase().contains(&wanted.to_lowercase()) {
            return Ok(path);
        }
        seen.push(format!("{} ({}, {})", path.display(), identity.card, identity.bus));
    }
    let seen = if seen.is_empty() { "no V4L2 devices present".to_string() } else { seen.join("; ") };
    Err(CameraError::Config {
        device: name.to_string(),
        setting: "device".into(),
        reason: format!("no device has bus id or name {wanted:?}; found: {seen}"),
    })
}

/// Opens, negotiates and starts streaming.
fn connect(
    name: &str,
    config: &V4l2Config,
    backend: &dyn V4l2Backend,
) -> Result<(Box<dyn V4l2Device>, Negotiated), CameraError> {
    let path = locate(name, &config.device, backend)?;
    let mut device = backend
        .open(&path)
        .map_err(|source| CameraError::Open { device: format!("{name} ({})", path.display()), source })?;
    let negotiated = negotiate(name, path, device.as_mut(), config)?;
    device.start(config.buffers).map_err(|source| CameraError::Io {
        device: name.to_string(),
        operation: "VIDIOC_REQBUFS/STREAMON",
        source,
    })?;
    Ok((device, negotiated))
}

/// Chooses and sets format, size and rate, and checks the driver kept them: drivers adjust
/// rather than refuse, so a silent substitution would otherwise go unnoticed.
pub fn negotiate(
    name: &str,
    path: PathBuf,
    device: &mut dyn V4l2Device,
    config: &V4l2Config,
) -> Result<Negotiated, CameraError> {
    let io = |operation: &'static str| {
        move |source: std::io::Error| CameraError::Io { device: name.to_string(), operation, source }
    };
    let bad = |setting: &str, reason: String| CameraError::Config {
        device: name.to_string(),
        setting: setting.into(),
        reason,
    };
    let identity = device.identity().map_err(io("VIDIOC_QUERYCAP"))?;
    if !identity.can_capture || !identity.can_stream {
        return Err(bad(
            "device",
            format!("{} ({}) is not a streaming video capture device", path.display(), identity.card),
        ));
    }
    let offered = device.formats().map_err(io("VIDIOC_ENUM_FMT"))?;
    let offered_names =
        || offered.iter().map(|f| String::from_utf8_lossy(f).into_owned()).collect::<Vec<_>>().join(", ");
    let format = match config.format {
        Some(format) if offered.contains(&format.fourcc()) => format,
        Some(format) => {
            return Err(bad("format", format!("{format} is not offered; the device offers {}", offered_names())))
        }
        None => PixelFormat::ALL.into_iter().find(|f| offered.contains(&f.fourcc())).ok_or_else(|| {
            bad("format", format!("the device offers only formats lcec cannot convert: {}", offered_names()))
        })?,
    };
    let sizes = device.frame_sizes(format.fourcc()).map_err(io("VIDIOC_ENUM_FRAMESIZES"))?;
    if !sizes.contains(config.width, config.height) {
        return Err(bad(
            "size",
            format!("{}x{} is not offered in {format}; offered: {sizes}", config.width, config.height),
        ));
    }
    let requested =
        V4l2Format { fourcc: format.fourcc(), width: config.width, height: config.height, stride: 0, size: 0 };
    let set = device.set_format(&requested).map_err(io("VIDIOC_S_FMT"))?;
    if set.fourcc != requested.fourcc || (set.width, set.height) != (config.width, config.height) {
        return Err(bad(
            "format",
            format!(
                "asked for {format} {}x{}, the driver set {} {}x{}",
                config.width,
                config.height,
                String::from_utf8_lossy(&set.fourcc),
                set.width,
                set.height
            ),
        ));
    }
    let min_stride = format.min_stride(set.width);
    let stride = if set.stride == 0 { min_stride } else { set.stride as usize };
    if stride < min_stride {
        return Err(bad(
            "format",
            format!("the driver reports {stride} bytes per line, below the {min_stride} needed"),
        ));
    }
    let fps = match config.fps {
        None => None,
        Some(wanted) => match device.set_frame_rate(wanted).map_err(io("VIDIOC_S_PARM"))? {
            Some(set) if (set - wanted).abs() <= 0.05 * wanted => Some(set),
            Some(set) => return Err(bad("fps", format!("asked for {wanted} fps, the driver set {set}"))),
            None => return Err(bad("fps", format!("the driver cannot set a frame rate (asked for {wanted})"))),
        },
    };
    Ok(Negotiated { path, identity, format, width: set.width, height: set.height, stride, fps })
}

/// Every V4L2 node that answers `VIDIOC_QUERYCAP`, with its identity.
pub fn list(backend: &dyn V4l2Backend) -> Vec<(PathBuf, DeviceIdentity)> {
    backend
        .device_paths()
        .into_iter()
        .filter_map(|path| {
            let identity = backend.open(&path).ok()?.identity().ok()?;
            Some((path, identity))
        })
        .collect()
}

#[cfg(test)]
mod tests;
