//! Camera sources for lcec: V4L2, GenICam (aravis) and file replay behind one trait.
//!
//! Every source implements [`CameraSource`] and delivers [`Frame`]s: an RGB8 image,
//! the device's timestamp and the host's receive time, a sequence number, the count
//! of frames lost, and exposure/gain where the device reports them.
//! [`FrameStream`] turns any source into a bounded async stream for the daemon.
//!
//! - [`v4l2`]: USB/UVC and MIPI cameras through the kernel's V4L2 API;
//! - [`genicam`] (feature `genicam`): GigE Vision and USB3 Vision cameras through libaravis;
//! - [`replay`]: a directory of images or in-memory frames, at recorded pace or as fast
//!   as possible;
//! - [`pixel`]: the native formats (YUYV, UYVY, NV12, Bayer, grey, RGB/BGR, MJPEG) and
//!   their conversion to RGB.
//!
//! [`spec::open`] builds a source from the `KIND:ADDRESS` strings the CLI and the daemon's
//! configuration use (`v4l2:/dev/video0`, `genicam:Fake_1`, `dir:/data/run1`).

pub mod error;
pub mod frame;
#[cfg(feature = "genicam")]
pub mod genicam;
mod mjpeg;
pub mod pixel;
pub mod reconnect;
pub mod replay;
pub mod source;
pub mod spec;
pub mod v4l2;

pub use error::{CameraError, PixelError};
pub use frame::{Frame, FrameTime, SensorClock};
pub use pixel::{BayerPattern, PixelFormat, RawImage};
pub use source::{CameraSource, FrameStream};
pub use spec::{SourceSettings, SourceSpec};
