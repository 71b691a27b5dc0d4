//! A fake V4L2 camera that answers the ioctl seam like a real driver.
//!
//! No V4L2 node can exist on a machine without kernel modules (no `vivid`, no
//! CUSE), so the source's logic above [`V4l2Device`] is exercised against this.
//! It behaves as drivers do where it matters: `S_FMT` never fails but adjusts an
//! unsupported request to something it supports, lines may be padded, sequence
//! numbers skip when frames are lost, timestamps are `CLOCK_MONOTONIC`, and an
//! unplugged device answers `ENODEV` until it is plugged in again. Frames carry
//! real byte layouts: YUYV/UYVY/NV12 encoded with BT.601, Bayer mosaics, and MJPEG
//! without Huffman tables, as UVC cameras send it.
#![forbid(unsafe_code)]

use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use image::RgbImage;

use super::device::{Dequeued, DeviceIdentity, FrameSizes, V4l2Backend, V4l2Device, V4l2Format};
use crate::frame::monotonic_now;
use crate::pixel::PixelFormat;

/// What the fake camera offers and how it misbehaves.
#[derive(Debug, Clone)]
pub struct FakeSpec {
    pub path: PathBuf,
    pub card: String,
    pub bus: String,
    /// Formats in driver order, each with its discrete frame sizes.
    pub formats: Vec<(PixelFormat, Vec<(u32, u32)>)>,
    /// Bytes of padding the driver adds to every line.
    pub line_padding: u32,
    /// Frame rates `S_PARM` can set; empty for a driver without `V4L2_CAP_TIMEPERFRAME`.
    pub frame_rates: Vec<f64>,
    /// Driver sequence numbers that never arrive (frames the driver lost).
    pub lost_sequences: Vec<u32>,
    /// Unplug after delivering this many frames in one session.
    pub unplug_after: Option<u32>,
    /// Opens that fail with `ENOENT` after an unplug, before the device is back.
    pub absent_for_opens: u32,
    /// Dequeues that time out before each frame (a stalled camera).
    pub stall_dequeues: u32,
}

impl Default for FakeSpec {
    fn default() -> Self {
        Self {
            path: PathBuf::from("/dev/video0"),
            card: "Fake UVC Camera".into(),
            bus: "usb-fake-1".into(),
            formats: vec![
                (PixelFormat::Mjpeg, vec![(64, 48), (32, 24)]),
                (PixelFormat::Yuyv, vec![(64, 48), (32, 24)]),
            ],
            line_padding: 0,
            frame_rates: vec![30.0, 15.0],
            lost_sequences: Vec::new(),
            unplug_after: None,
            absent_for_opens: 0,
            stall_dequeues: 0,
        }
    }
}

/// What the fake saw, for tests to check.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct FakeLog {
    pub opens: u32,
    pub failed_opens: u32,
    pub formats_set: Vec<V4l2Format>,
    pub buffers_requested: Vec<u32>,
    pub frame_rate: Option<f64>,
}

#[derive(Debug)]
struct State {
    spec: FakeSpec,
    log: FakeLog,
    plugged: bool,
    absent_left: u32,
    /// Bumped on every unplug so a stale handle stays dead after a replug.
    generation: u32,
}

/// The fake's backend: hand it to `V4l2Source::open_with`.
#[derive(Debug, Clone)]
pub struct FakeBackend {
    state: Arc<Mutex<State>>,
}

impl FakeBackend {
    pub fn new(spec: FakeSpec) -> Self {
        Self {
            state: Arc::new(Mutex::new(State {
                spec,
                log: FakeLog::default(),
                plugged: true,
                absent_left: 0,
                generation: 0,
            })),
        }
    }

    pub fn log(&self) -> FakeLog {
        lock(&self.state).log.clone()
    }

    /// The frame the fake camera sees at driver sequence `n`: a gradient that moves.
    pub fn scene(width: u32, height: u32, n: u32) -> RgbImage {
        RgbImage::from_fn(width, height, |x, y| {
            image::Rgb([
                ((x * 255) / width.max(1)) as u8,
                ((y * 255) / height.max(1)) as u8,
                (n.wrapping_mul(16) % 256) as u8,
            ])
        })
    }
}

fn lock(state: &Mutex<State>) -> MutexGuard<'_, State> {
    state.lock().unwrap_or_else(|poison| poison.into_inner())
}

fn errno(errno: rustix::io::Errno) -> io::Error {
    io::Error::from_raw_os_error(errno.raw_os_error())
}

impl V4l2Backend for FakeBackend {
    fn open(&self, path: &Path) -> io::Result<Box<dyn V4l2Device>> {
        let mut state = lock(&self.state);
        if path != state.spec.path {
            return Err(errno(rustix::io::Errno::NOENT));
        }
        if !state.plugged {
            if state.absent_left > 0 {
                state.absent_left -= 1;
                state.log.failed_opens += 1;
                return Err(errno(rustix::io::Errno::NOENT));
            }
            state.plugged = true;
        }
        state.log.opens += 1;
        let generation = state.generation;
        Ok(Box::new(FakeDevice {
            state: Arc::clone(&self.state),
            generation,
            format: None,
            streaming: false,
            sequence: 0,
            delivered: 0,
            stalls_left: 0,
            frame: Vec::new(),
            base: monotonic_now(),
        }))
    }

    fn device_paths(&self) -> Vec<PathBuf> {
        let state = lock(&self.state);
        if state.plugged {
            vec![state.spec.path.clone()]
        } else {
            Vec::new()
        }
    }
}

struct FakeDevice {
    state: Arc<Mutex<State>>,
    generation: u32,
    format: Option<(PixelFormat, V4l2Format)>,
    streaming: bool,
    sequence: u32,
    delivered: u32,
    stalls_left: u32,
    frame: Vec<u8>,
    base: Duration,
}

impl FakeDevice {
    fn alive(&self) -> io::Result<MutexGuard<'_, State>> {
        alive(&self.state, self.generation)
    }
}

/// The state, unless the device behind this handle was unplugged since it was opened.
fn alive(state: &Mutex<State>, generation: u32) -> io::Result<MutexGuard<'_, State>> {
    let state = lock(state);
    if state.plugged && state.generation == generation {
        Ok(state)
    } else {
        Err(errno(rustix::io::Errno::NODEV))
    }
}

impl V4l2Device for FakeDevice {
    fn identity(&self) -> io::Result<DeviceIdentity> {
        let state = self.alive()?;
        Ok(DeviceIdentity {
            driver: "uvcvideo".into(),
            card: state.spec.card.clone(),
            bus: state.spec.bus.clone(),
            can_capture: true,
            can_stream: true,
        })
    }

    fn formats(&self) -> io::Result<Vec<[u8; 4]>> {
        Ok(self.alive()?.spec.formats.iter().map(|(format, _)| format.fourcc()).collect())
    }

    fn frame_sizes(&self, fourcc: [u8; 4]) -> io::Result<FrameSizes> {
        let state = self.alive()?;
        let sizes = state.spec.formats.iter().find(|(format, _)| format.fourcc() == fourcc).map(|(_, sizes)| sizes);
        sizes.map(|sizes| FrameSizes::Discrete(sizes.clone())).ok_or_else(|| errno(rustix::io::Errno::INVAL))
    }

    /// Like a driver: an unknown FourCC becomes the first format, an unknown size the nearest one.
    fn set_format(&mut self, requested: &V4l2Format) -> io::Result<V4l2Format> {
        let mut state = self.alive()?;
        let (format, sizes) = state
            .spec
            .formats
            .iter()
            .find(|(format, _)| format.fourcc() == requested.fourcc)
            .or(state.spec.formats.first())
            .cloned()
            .ok_or_else(|| errno(rustix::io::Errno::INVAL))?;
        let distance = |&(w, h): &(u32, u32)| w.abs_diff(requested.width) + h.abs_diff(requested.height);
        let (width, height) =
            sizes.iter().copied().min_by_key(distance).ok_or_else(|| errno(rustix::io::Errno::INVAL))?;
        let stride = match format {
            PixelFormat::Mjpeg => 0,
            _ => format.min_stride(width) as u32 + state.spec.line_padding,
        };
        let size = match format {
            PixelFormat::Mjpeg => width * height * 2,
            _ => format.frame_bytes(height, stride as usize) as u32,
        };
        let set = V4l2Format { fourcc: format.fourcc(), width, height, stride, size };
        state.log.formats_set.push(set);
        drop(state);
        self.format = Some((format, set));
        Ok(set)
    }

    fn set_frame_rate(&mut self, fps: f64) -> io::Result<Option<f64>> {
        let mut state = self.alive()?;
        let nearest = state.spec.frame_rates.iter().copied().min_by(|a, b| (a - fps).abs().total_cmp(&(b - fps).abs()));
        state.log.frame_rate = nearest;
        Ok(nearest)
    }

    fn start(&mut self, buffers: u32) -> io::Result<()> {
        let mut state = alive(&self.state, self.generation)?;
        if self.format.is_none() {
            return Err(errno(rustix::io::Errno::INVAL));
        }
        state.log.buffers_requested.push(buffers);
        self.stalls_left = state.spec.stall_dequeues;
        self.streaming = true;
        Ok(())
    }

    fn dequeue(&mut self, timeout: Duration) -> io::Result<Dequeued<'_>> {
        let mut state = alive(&self.state, self.generation)?;
        let Some((format, set)) = self.format.filter(|_| self.streaming) else {
            return Err(errno(rustix::io::Errno::INVAL));
        };
        if state.spec.unplug_after == Some(self.delivered) {
            state.plugged = false;
            state.generation += 1;
            state.absent_left = state.spec.absent_for_opens;
            return Err(errno(rustix::io::Errno::NODEV));
        }
        if self.stalls_left > 0 {
            self.stalls_left -= 1;
            drop(state);
            std::thread::sleep(timeout.min(Duration::from_millis(5)));
            return Err(io::Error::new(io::ErrorKind::TimedOut, "VIDIOC_DQBUF"));
        }
        while state.spec.lost_sequences.contains(&self.sequence) {
            self.sequence += 1;
        }
        let scene = FakeBackend::scene(set.width, set.height, self.sequence);
        drop(state);
        self.frame = encode(&scene, format, set.stride as usize);
        let sequence = self.sequence;
        self.sequence += 1;
        self.delivered += 1;
        Ok(Dequeued {
            data: &self.frame,
            sequence,
            timestamp: self.base + Duration::from_millis(33) * sequence,
            monotonic: true,
            corrupt: false,
        })
    }
}

/// BT.601 limited-range R'G'B' to Y'CbCr, the inverse of [`crate::pixel::ycbcr_to_rgb`].
pub fn rgb_to_ycbcr([r, g, b]: [u8; 3]) -> [u8; 3] {
    let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
    let y = ((66 * r + 129 * g + 25 * b + 128) >> 8) + 16;
    let cb = ((-38 * r - 74 * g + 112 * b + 128) >> 8) + 128;
    let cr = ((112 * r - 94 * g - 18 * b + 128) >> 8) + 128;
    [y as u8, cb as u8, cr as u8]
}

/// The bytes a camera sends for `image` in `format`, lines `stride` bytes apart.
pub fn encode(image: &RgbImage, format: PixelFormat, stride: usize) -> Vec<u8> {
    let (width, height) = (image.width() as usize, image.height() as usize);
    let px = |x: usize, y: usize| image.get_pixel(x as u32, y as u32).0;
    let rows = if format == PixelFormat::Nv12 { height + height.div_ceil(2) } else { height };
    let mut out = vec![0u8; stride * rows];
    match format {
        PixelFormat::Mjpeg => return encode_uvc_mjpeg(image),
        PixelFormat::Rgb24 | PixelFormat::Bgr24 => {
            for y in 0..height {
                for x in 0..width {
                    let [r, g, b] = px(x, y);
                    let bytes = if format == PixelFormat::Rgb24 { [r, g, b] } else { [b, g, r] };
                    out[y * stride + 3 * x..][..3].copy_from_slice(&bytes);
                }
            }
        }
        PixelFormat::Grey => {
            for y in 0..height {
                for x in 0..width {
                    out[y * stride + x] = rgb_to_ycbcr(px(x, y))[0];
                }
            }
        }
        PixelFormat::Yuyv | PixelFormat::Uyvy => {
            for y in 0..height {
                for pair in 0..width / 2 {
                    let [y0, cb, cr] = rgb_to_ycbcr(px(2 * pair, y));
                    let [y1, ..] = rgb_to_ycbcr(px(2 * pair + 1, y));
                    let group = if format == PixelFormat::Yuyv { [y0, cb, y1, cr] } else { [cb, y0, cr, y1] };
                    out[y * stride + 4 * pair..][..4].copy_from_slice(&group);
                }
            }
        }
        PixelFormat::Nv12 => {
            for y in 0..height {
                for x in 0..width {
                    let [l, cb, cr] = rgb_to_ycbcr(px(x, y));
                    out[y * stride + x] = l;
                    if y % 2 == 0 && x % 2 == 0 {
                        let chroma = stride * height + (y / 2) * stride + x;
                        out[chroma] = cb;
                        out[chroma + 1] = cr;
                    }
                }
            }
        }
        PixelFormat::Bayer(pattern) => {
            for y in 0..height {
                for x in 0..width {
                    out[y * stride + x] = px(x, y)[pattern.channel_at(x, y)];
                }
            }
        }
    }
    out
}

/// A JPEG of `image` with its DHT segments removed, as UVC cameras send MJPEG.
pub fn encode_uvc_mjpeg(image: &RgbImage) -> Vec<u8> {
    let mut jpeg = Vec::new();
    if image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90).encode_image(image).is_err() {
        return jpeg;
    }
    let mut out = jpeg[..2].to_vec();
    let mut offset = 2;
    while offset + 4 <= jpeg.len() && jpeg[offset + 1] != 0xDA {
        let len = usize::from(u16::from_be_bytes([jpeg[offset + 2], jpeg[offset + 3]]));
        if jpeg[offset + 1] != 0xC4 {
            out.extend_from_slice(&jpeg[offset..offset + 2 + len]);
        }
        offset += 2 + len;
    }
    out.extend_from_slice(&jpeg[offset..]);
    out
}
