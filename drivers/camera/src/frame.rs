//! One camera frame as every source delivers it, and the clocks its times come from.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use image::RgbImage;
use rustix::time::{clock_gettime, ClockId};

/// The clock a frame's sensor timestamp counts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SensorClock {
    /// The host's `CLOCK_MONOTONIC` (V4L2 drivers with `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`).
    Monotonic,
    /// The camera's own counter in nanoseconds (GenICam `Timestamp`), epoch unknown to the host
    /// unless the camera is PTP-synchronised.
    Device,
    /// Wall-clock time written in a recording (replay sources).
    Recorded,
    /// The device gave no usable timestamp; only host times are known.
    None,
}

/// When a frame was taken and received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTime {
    /// The raw timestamp the device or recording attached, on `clock`.
    pub sensor: Option<Duration>,
    pub clock: SensorClock,
    /// Host wall-clock time when the buffer reached this process.
    pub received: SystemTime,
    /// Best estimate of the exposure time on the host wall clock: the sensor time
    /// converted from its clock where the conversion is known, otherwise `received`.
    /// This is the time frame synchronisation uses.
    pub capture: SystemTime,
}

/// An RGB frame plus what the device reported about it.
#[derive(Debug, Clone)]
pub struct Frame {
    pub image: RgbImage,
    /// Frames this source has delivered before this one (0-based, never reset by reconnects).
    pub sequence: u64,
    /// Frames lost so far, as the device's own sequence or frame-id gaps tell.
    pub dropped: u64,
    pub time: FrameTime,
    /// Exposure time in microseconds, where the device reports it.
    pub exposure_us: Option<f64>,
    /// Analogue gain in dB, where the device reports it.
    pub gain_db: Option<f64>,
}

fn duration_of(ts: rustix::time::Timespec) -> Duration {
    Duration::new(ts.tv_sec.max(0) as u64, ts.tv_nsec.clamp(0, 999_999_999) as u32)
}

/// `CLOCK_MONOTONIC` now, the clock V4L2 timestamps count on.
pub fn monotonic_now() -> Duration {
    duration_of(clock_gettime(ClockId::Monotonic))
}

/// A `CLOCK_MONOTONIC` time on the wall clock, through the current offset between the two
/// clocks. Read per frame, so an NTP step moves later frames with the wall clock, as the
/// LiDAR's host-stamped packets move too.
pub fn monotonic_to_wall(monotonic: Duration) -> SystemTime {
    let wall_now = duration_of(clock_gettime(ClockId::Realtime));
    let mono_now = monotonic_now();
    let wall = (wall_now + monotonic).checked_sub(mono_now).unwrap_or(Duration::ZERO);
    UNIX_EPOCH + wall
}

/// Maps a device clock (GenICam camera ticks) onto the host wall clock from the arrival
/// times of its frames.
///
/// Transport delay is never negative, so the smallest `received − device` seen is the
/// closest estimate of the clock offset (the minimum-delay filter NTP also uses); the
/// estimate only improves as frames arrive. A jump of more than `reset_after` (camera
/// restarted, clock reset) discards the old estimate.
#[derive(Debug, Clone)]
pub struct DeviceClockMap {
    offset_ns: Option<i128>,
    reset_after_ns: i128,
}

impl DeviceClockMap {
    pub fn new(reset_after: Duration) -> Self {
        Self { offset_ns: None, reset_after_ns: reset_after.as_nanos() as i128 }
    }

    /// Folds in one frame and returns its estimated capture time on the wall clock.
    pub fn capture_time(&mut self, device: Duration, received: SystemTime) -> SystemTime {
        let received_ns = received.duration_since(UNIX_EPOCH).unwrap_or_default().as_nanos() as i128;
        let sample = received_ns - device.as_nanos() as i128;
        let offset = match self.offset_ns {
            Some(best) if (sample - best).abs() <= self.reset_after_ns => best.min(sample),
            _ => sample,
        };
        self.offset_ns = Some(offset);
        Self::apply(device, offset)
    }

    /// `device` on the wall clock through the current estimate, without folding in a
    /// sample (`None` before the first one): for times inside data already seen.
    pub fn to_wall(&self, device: Duration) -> Option<SystemTime> {
        self.offset_ns.map(|offset| Self::apply(device, offset))
    }

    fn apply(device: Duration, offset_ns: i128) -> SystemTime {
        let capture_ns = (device.as_nanos() as i128 + offset_ns).clamp(0, u64::MAX as i128);
        UNIX_EPOCH + Duration::from_nanos(capture_ns as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_conversion_lands_near_now() {
        let wall = monotonic_to_wall(monotonic_now());
        let gap = SystemTime::now().duration_since(wall).unwrap_or_else(|e| e.duration());
        assert!(gap < Duration::from_millis(50), "{gap:?}");
        let earlier = monotonic_to_wall(monotonic_now() - Duration::from_secs(2));
        let age = SystemTime::now().duration_since(earlier).unwrap();
        assert!((age.as_secs_f64() - 2.0).abs() < 0.05, "{age:?}");
    }

    #[test]
    fn device_clock_offset_follows_the_least_delayed_frame() {
        let mut map = DeviceClockMap::new(Duration::from_secs(1));
        let epoch = UNIX_EPOCH + Duration::from_secs(1_000_000);
        let at = |ms: u64| epoch + Duration::from_millis(ms);
        // Device clock starts at 5 s; transport delays 7 ms, 2 ms, 9 ms. The constant part of
        // the delay is unknowable from arrivals alone; the jitter above it is removed.
        let device = |ms: u64| Duration::from_millis(5_000 + ms);
        assert_eq!(map.capture_time(device(0), at(7)), at(7));
        assert_eq!(map.capture_time(device(100), at(102)), at(102));
        // A later, slower frame does not spoil the estimate: 7 ms of its delay are jitter.
        assert_eq!(map.capture_time(device(200), at(209)), at(202));
        // Camera restarted: its clock begins again near zero; the estimate starts over.
        assert_eq!(map.capture_time(Duration::from_millis(10), at(5_000)), at(5_000));
    }
}
