//! Typed errors: [`PixelError`] for a buffer that cannot be converted,
//! [`CameraError`] for everything a source can report, each naming the device.

use std::io;
use std::time::Duration;

/// A native buffer that cannot be turned into RGB.
#[derive(Debug, thiserror::Error)]
pub enum PixelError {
    #[error("{format} {width}x{height} needs {needed} bytes, the buffer has {got}")]
    BufferTooShort { format: String, width: u32, height: u32, needed: usize, got: usize },
    #[error("{format}: line stride {stride} is below the {min} bytes a {width}-pixel line needs")]
    StrideTooSmall { format: String, width: u32, stride: usize, min: usize },
    #[error("{format} needs an even {axis}, got {value}")]
    OddDimension { format: String, axis: &'static str, value: u32 },
    #[error("MJPEG frame: {0}")]
    Mjpeg(String),
    #[error("MJPEG frame decodes to {got_width}x{got_height}, the negotiated size is {width}x{height}")]
    SizeMismatch { width: u32, height: u32, got_width: u32, got_height: u32 },
}

/// What a camera source reports. Every variant names the device (`v4l2:/dev/video0`,
/// `genicam:Fake_1`, `dir:/data/run1`) so a log line alone says which camera misbehaved.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A setting the device or the recording cannot honour; names the setting.
    #[error("{device}: {setting}: {reason}")]
    Config { device: String, setting: String, reason: String },
    /// The device could not be opened at all.
    #[error("{device}: cannot open: {source}")]
    Open {
        device: String,
        #[source]
        source: io::Error,
    },
    /// A driver call failed for a reason other than unplugging.
    #[error("{device}: {operation} failed: {source}")]
    Io {
        device: String,
        operation: &'static str,
        #[source]
        source: io::Error,
    },
    /// The device went away (unplugged, control lost); the source reconnects on the next call.
    #[error("{device}: disconnected ({reason}); reconnecting")]
    Disconnected { device: String, reason: String },
    /// A reconnect attempt failed; the source tries again after `retry_in`.
    #[error("{device}: reconnect attempt {attempt} failed ({reason}); next try in {retry_in:?}")]
    Reconnecting { device: String, attempt: u32, reason: String, retry_in: Duration },
    /// The device is open but delivered nothing in time (stalled camera, missing trigger).
    #[error("{device}: no frame within {waited:?}")]
    Timeout { device: String, waited: Duration },
    /// One frame's bytes could not be converted; the stream goes on.
    #[error("{device}: frame {sequence}: {source}")]
    Frame {
        device: String,
        sequence: u64,
        #[source]
        source: PixelError,
    },
    /// A GenICam (aravis) call failed.
    #[error("{device}: {operation}: {reason}")]
    Genicam { device: String, operation: &'static str, reason: String },
    /// A replay source reached its end (and does not loop).
    #[error("{device}: end of recording")]
    Ended { device: String },
}

impl CameraError {
    /// True for errors after which the same source can deliver frames again: the stream
    /// reports them and keeps pulling. Anything else ends the stream.
    pub fn is_transient(&self) -> bool {
        matches!(
            self,
            Self::Disconnected { .. } | Self::Reconnecting { .. } | Self::Timeout { .. } | Self::Frame { .. }
        )
    }
}
