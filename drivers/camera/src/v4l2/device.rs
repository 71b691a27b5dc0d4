//! The narrow seam between the V4L2 source and the kernel.
//!
//! Everything the source needs from a V4L2 node fits in these few calls —
//! `VIDIOC_QUERYCAP`, `ENUM_FMT`, `ENUM_FRAMESIZES`, `S_FMT`, `S_PARM`,
//! `REQBUFS`/`STREAMON` and `DQBUF`/`QBUF` — so format negotiation, buffer
//! handling and reconnects above it are tested against [`super::fake`], which
//! answers these calls the way real drivers do, with real byte layouts.

use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `VIDIOC_QUERYCAP`: who the device is and whether it can stream video in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceIdentity {
    pub driver: String,
    /// The product name (`HD Pro Webcam C920`).
    pub card: String,
    /// Where it is attached (`usb-0000:00:14.0-1`): stable across reboots, unlike `/dev/videoN`.
    pub bus: String,
    pub can_capture: bool,
    pub can_stream: bool,
}

/// A format as `VIDIOC_S_FMT` takes and returns it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct V4l2Format {
    pub fourcc: [u8; 4],
    pub width: u32,
    pub height: u32,
    /// Bytes per line of the first plane (0 when the driver leaves it to us, as for MJPEG).
    pub stride: u32,
    /// Bytes of one frame (the upper bound for compressed formats).
    pub size: u32,
}

/// `VIDIOC_ENUM_FRAMESIZES` for one format.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameSizes {
    Discrete(Vec<(u32, u32)>),
    /// Any size from `min` to `max` in multiples of `step` (continuous devices report step 1).
    Stepwise {
        min: (u32, u32),
        max: (u32, u32),
        step: (u32, u32),
    },
}

impl FrameSizes {
    pub fn contains(&self, width: u32, height: u32) -> bool {
        match self {
            Self::Discrete(sizes) => sizes.contains(&(width, height)),
            Self::Stepwise { min, max, step } => {
                let fits = |value: u32, min: u32, max: u32, step: u32| {
                    (min..=max).contains(&value) && (value - min) % step.max(1) == 0
                };
                fits(width, min.0, max.0, step.0) && fits(height, min.1, max.1, step.1)
            }
        }
    }
}

impl std::fmt::Display for FrameSizes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Discrete(sizes) => {
                let sizes: Vec<String> = sizes.iter().map(|(w, h)| format!("{w}x{h}")).collect();
                f.write_str(&sizes.join(", "))
            }
            Self::Stepwise { min, max, step } => {
                write!(f, "{}x{} to {}x{} in steps of {}x{}", min.0, min.1, max.0, max.1, step.0, step.1)
            }
        }
    }
}

/// One filled buffer from `VIDIOC_DQBUF`, valid until the next dequeue.
#[derive(Debug)]
pub struct Dequeued<'a> {
    /// The `bytesused` bytes of the buffer.
    pub data: &'a [u8],
    /// The driver's frame counter; gaps are frames the driver dropped.
    pub sequence: u32,
    pub timestamp: Duration,
    /// `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`: `timestamp` is on `CLOCK_MONOTONIC`.
    pub monotonic: bool,
    /// `V4L2_BUF_FLAG_ERROR`: the driver says the data is corrupt.
    pub corrupt: bool,
}

/// An open V4L2 capture node.
pub trait V4l2Device: Send {
    fn identity(&self) -> io::Result<DeviceIdentity>;
    /// FourCCs of `VIDIOC_ENUM_FMT`, in the driver's order.
    fn formats(&self) -> io::Result<Vec<[u8; 4]>>;
    fn frame_sizes(&self, fourcc: [u8; 4]) -> io::Result<FrameSizes>;
    /// Requests a format; like the ioctl, returns what the driver actually set.
    fn set_format(&mut self, requested: &V4l2Format) -> io::Result<V4l2Format>;
    /// Requests a frame rate; returns the rate set, or `None` when the driver has no
    /// `V4L2_CAP_TIMEPERFRAME`.
    fn set_frame_rate(&mut self, fps: f64) -> io::Result<Option<f64>>;
    /// Allocates and memory-maps `buffers` buffers and starts streaming.
    fn start(&mut self, buffers: u32) -> io::Result<()>;
    /// Waits up to `timeout` for the next filled buffer (an `ErrorKind::TimedOut` error
    /// when none came) and re-queues the previous one.
    fn dequeue(&mut self, timeout: Duration) -> io::Result<Dequeued<'_>>;
}

/// Opens V4L2 nodes: the kernel, or a fake.
pub trait V4l2Backend: Send {
    fn open(&self, path: &Path) -> io::Result<Box<dyn V4l2Device>>;
    /// The capture nodes present now (`/dev/video*`), in number order.
    fn device_paths(&self) -> Vec<PathBuf>;
}

/// Errors after which the node is gone and must be reopened: `ENODEV` (unplugged),
/// `ENXIO`, and `EIO`, which UVC reports when the device stops answering.
pub fn means_unplugged(err: &io::Error) -> bool {
    use rustix::io::Errno;
    let code = err.raw_os_error();
    [Errno::NODEV, Errno::NXIO, Errno::IO].iter().any(|errno| code == Some(errno.raw_os_error()))
}
