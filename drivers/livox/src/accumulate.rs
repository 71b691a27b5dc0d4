//! Builds clouds over a sensor-time window from decoded batches: a Livox
//! cloud needs ~0.1 s (drift score) to 0.5–2 s (calibration) to fill the
//! field of view. Time is the sensor's; a jump backwards (reboot, time-source
//! change) or a gap forward larger than the window closes the current window
//! and is reported rather than glued into one cloud.

use crate::points::{ImuSample, PointBatch};

/// A finished window.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    pub points: PointBatch,
    pub imu: Vec<ImuSample>,
    /// Sensor time of the first and last point (ns).
    pub start_ns: u64,
    pub end_ns: u64,
}

/// Why a window closed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowEnd {
    /// The window reached its length.
    Full,
    /// Sensor time went backwards by this much (ns).
    TimeJumpedBack(u64),
    /// Sensor time jumped forward by more than a window (ns): data was lost.
    TimeGap(u64),
}

/// Accumulates batches into windows of `window_ns`.
#[derive(Debug, Clone)]
pub struct Accumulator {
    window_ns: u64,
    current: PointBatch,
    imu: Vec<ImuSample>,
    start_ns: Option<u64>,
    last_ns: Option<u64>,
}

impl Accumulator {
    pub fn new(window_ns: u64) -> Self {
        Self {
            window_ns: window_ns.max(1),
            current: PointBatch::default(),
            imu: Vec::new(),
            start_ns: None,
            last_ns: None,
        }
    }

    fn take(&mut self) -> Option<Window> {
        let (start_ns, end_ns) = (self.start_ns.take()?, self.last_ns?);
        let points = std::mem::take(&mut self.current);
        let imu = std::mem::take(&mut self.imu);
        Some(Window { points, imu, start_ns, end_ns })
    }

    /// Adds IMU samples to the open window.
    pub fn push_imu(&mut self, samples: &[ImuSample]) {
        self.imu.extend_from_slice(samples);
    }

    /// Adds a batch; returns the windows it closed (at most one full window
    /// per call unless time jumped), in order.
    pub fn push(&mut self, batch: &PointBatch) -> Vec<(Window, WindowEnd)> {
        let mut closed = Vec::new();
        for i in 0..batch.len() {
            let t = batch.time_ns(i);
            if let Some(last) = self.last_ns {
                let end = if t < last {
                    Some(WindowEnd::TimeJumpedBack(last - t))
                } else if t - last > self.window_ns {
                    Some(WindowEnd::TimeGap(t - last))
                } else if self.start_ns.is_some_and(|s| t >= s + self.window_ns) {
                    Some(WindowEnd::Full)
                } else {
                    None
                };
                if let Some(end) = end {
                    if let Some(window) = self.take() {
                        closed.push((window, end));
                    }
                }
            }
            self.start_ns.get_or_insert(t);
            self.last_ns = Some(t);
            self.current.push([batch.x[i], batch.y[i], batch.z[i]], batch.reflectivity[i], batch.tag[i], t);
        }
        closed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(times: impl IntoIterator<Item = u64>) -> PointBatch {
        let mut b = PointBatch::default();
        for t in times {
            b.push([1.0, 0.0, 0.0], 10, 0, t);
        }
        b
    }

    #[test]
    fn closes_full_windows_of_sensor_time() {
        let mut acc = Accumulator::new(100);
        assert!(acc.push(&batch(0..100)).is_empty());
        let closed = acc.push(&batch(100..150));
        assert_eq!(closed.len(), 1);
        let (window, end) = &closed[0];
        assert_eq!((window.points.len(), window.start_ns, window.end_ns, *end), (100, 0, 99, WindowEnd::Full));
    }

    #[test]
    fn reports_time_jumps_and_gaps_instead_of_gluing() {
        let mut acc = Accumulator::new(100);
        acc.push(&batch(1_000..1_010));
        let closed = acc.push(&batch([5]));
        assert_eq!(closed[0].1, WindowEnd::TimeJumpedBack(1_004));
        let closed = acc.push(&batch([10_000]));
        assert_eq!(closed[0].1, WindowEnd::TimeGap(9_995));
        assert_eq!(closed[0].0.points.len(), 1);
    }

    #[test]
    fn keeps_imu_samples_with_their_window() {
        let mut acc = Accumulator::new(100);
        acc.push(&batch(0..10));
        acc.push_imu(&[ImuSample { time_ns: 5, gyro: [0.0; 3], acc: [0.0, 0.0, 1.0] }]);
        let closed = acc.push(&batch([150]));
        assert_eq!(closed[0].0.imu.len(), 1);
    }
}
