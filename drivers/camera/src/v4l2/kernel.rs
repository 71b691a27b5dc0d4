//! The real [`V4l2Backend`]: kernel V4L2 nodes through the `v4l` crate.
//!
//! The `v4l` crate (raymanfx, bindgen over the kernel headers) covers the ioctls
//! and the `mmap` streaming I/O this source needs; its buffer arena lives as long
//! as the stream, so the dequeued slice is handed out without a copy.

use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use v4l::buffer::{Flags, Type};
use v4l::capability::Flags as CapabilityFlags;
use v4l::framesize::FrameSizeEnum;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Format, FourCC, Fraction};

use super::device::{Dequeued, DeviceIdentity, FrameSizes, V4l2Backend, V4l2Device, V4l2Format};

/// Kernel V4L2 devices.
#[derive(Debug, Default, Clone, Copy)]
pub struct KernelBackend;

impl V4l2Backend for KernelBackend {
    fn open(&self, path: &Path) -> io::Result<Box<dyn V4l2Device>> {
        Ok(Box::new(KernelDevice { device: v4l::Device::with_path(path)?, stream: None }))
    }

    fn device_paths(&self) -> Vec<PathBuf> {
        let mut nodes: Vec<(usize, PathBuf)> =
            v4l::context::enum_devices().into_iter().map(|node| (node.index(), node.path().to_path_buf())).collect();
        nodes.sort();
        nodes.into_iter().map(|(_, path)| path).collect()
    }
}

struct KernelDevice {
    device: v4l::Device,
    stream: Option<Stream<'static>>,
}

impl V4l2Device for KernelDevice {
    fn identity(&self) -> io::Result<DeviceIdentity> {
        let caps = self.device.query_caps()?;
        Ok(DeviceIdentity {
            driver: caps.driver,
            card: caps.card,
            bus: caps.bus,
            can_capture: caps.capabilities.contains(CapabilityFlags::VIDEO_CAPTURE),
            can_stream: caps.capabilities.contains(CapabilityFlags::STREAMING),
        })
    }

    fn formats(&self) -> io::Result<Vec<[u8; 4]>> {
        Ok(self.device.enum_formats()?.into_iter().map(|desc| desc.fourcc.repr).collect())
    }

    fn frame_sizes(&self, fourcc: [u8; 4]) -> io::Result<FrameSizes> {
        let mut discrete = Vec::new();
        for size in self.device.enum_framesizes(FourCC::new(&fourcc))? {
            match size.size {
                FrameSizeEnum::Discrete(d) => discrete.push((d.width, d.height)),
                FrameSizeEnum::Stepwise(s) => {
                    return Ok(FrameSizes::Stepwise {
                        min: (s.min_width, s.min_height),
                        max: (s.max_width, s.max_height),
                        step: (s.step_width, s.step_height),
                    })
                }
            }
        }
        Ok(FrameSizes::Discrete(discrete))
    }

    fn set_format(&mut self, requested: &V4l2Format) -> io::Result<V4l2Format> {
        let wanted = Format::new(requested.width, requested.height, FourCC::new(&requested.fourcc));
        let set = Capture::set_format(&self.device, &wanted)?;
        Ok(V4l2Format {
            fourcc: set.fourcc.repr,
            width: set.width,
            height: set.height,
            stride: set.stride,
            size: set.size,
        })
    }

    fn set_frame_rate(&mut self, fps: f64) -> io::Result<Option<f64>> {
        let current = Capture::params(&self.device)?;
        if !current.capabilities.contains(v4l::parameters::Capabilities::TIME_PER_FRAME) {
            return Ok(None);
        }
        let wanted = v4l::video::capture::Parameters::new(Fraction::new(1000, (fps * 1000.0).round() as u32));
        let set = Capture::set_params(&self.device, &wanted)?;
        let interval = set.interval;
        Ok((interval.numerator > 0).then(|| f64::from(interval.denominator) / f64::from(interval.numerator)))
    }

    fn start(&mut self, buffers: u32) -> io::Result<()> {
        self.stream = Some(Stream::with_buffers(&self.device, Type::VideoCapture, buffers)?);
        Ok(())
    }

    fn dequeue(&mut self, timeout: Duration) -> io::Result<Dequeued<'_>> {
        let stream = self.stream.as_mut().ok_or_else(|| io::Error::other("streaming was not started"))?;
        stream.set_timeout(timeout);
        let (data, meta) = CaptureStream::next(stream)?;
        let used = match meta.bytesused as usize {
            0 => data.len(),
            n => n.min(data.len()),
        };
        let timestamp = Duration::new(meta.timestamp.sec.max(0) as u64, (meta.timestamp.usec.max(0) as u32) * 1000);
        Ok(Dequeued {
            data: &data[..used],
            sequence: meta.sequence,
            timestamp,
            monotonic: meta.flags.contains(Flags::TIMESTAMP_MONOTONIC),
            corrupt: meta.flags.contains(Flags::ERROR),
        })
    }
}
