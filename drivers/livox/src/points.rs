//! Caller-owned output buffers: decoders append to them, so a receive loop
//! that clears and reuses one batch allocates nothing in steady state.

/// Decoded points (LiDAR frame, metres) with per-point sensor time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointBatch {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub z: Vec<f32>,
    /// Livox reflectivity: 0–150 diffuse, 151–255 retro-reflective.
    pub reflectivity: Vec<u8>,
    /// Livox tag byte (noise confidences, return number); 0 where the type has none.
    pub tag: Vec<u8>,
    /// Sensor time of the point (ns, the packet's time base; see [`SensorTime`]).
    pub time_ns: Vec<u64>,
}

impl PointBatch {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Empties the batch, keeping its capacity.
    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.reflectivity.clear();
        self.tag.clear();
        self.time_ns.clear();
    }

    /// Makes room for `n` more points (no allocation once the batch has grown).
    pub(crate) fn reserve(&mut self, n: usize) {
        self.x.reserve(n);
        self.y.reserve(n);
        self.z.reserve(n);
        self.reflectivity.reserve(n);
        self.tag.reserve(n);
        self.time_ns.reserve(n);
    }

    /// Appends the cartesian records (x, y, z i32 mm, reflectivity, tag; `stride`
    /// bytes apart, one return each) spaced `step_ns` apart from `t0`; returns
    /// (points appended, zero points skipped). The hot path of both protocols:
    /// fixed-size records, no per-field bounds checks.
    pub(crate) fn extend_cartesian_mm(
        &mut self,
        records: &[u8],
        stride: usize,
        t0: u64,
        step_ns: u64,
    ) -> (usize, usize) {
        let n = records.len() / stride;
        self.reserve(n);
        let field = |rec: &[u8], at: usize| i32::from_le_bytes([rec[at], rec[at + 1], rec[at + 2], rec[at + 3]]);
        let is_zero = |rec: &[u8]| field(rec, 0) == 0 && field(rec, 4) == 0 && field(rec, 8) == 0;
        let records = || records.chunks_exact(stride).map(|rec| &rec[..14]);
        if !records().any(is_zero) {
            // The common case, no missing returns: one exact-size pass per column, which
            // the compiler turns into tight loops without per-point capacity checks.
            self.x.extend(records().map(|r| field(r, 0) as f32 / 1000.0));
            self.y.extend(records().map(|r| field(r, 4) as f32 / 1000.0));
            self.z.extend(records().map(|r| field(r, 8) as f32 / 1000.0));
            self.reflectivity.extend(records().map(|r| r[12]));
            self.tag.extend(records().map(|r| r[13]));
            self.time_ns.extend((0..n as u64).map(|k| t0 + k * step_ns));
            return (n, 0);
        }
        let (mut kept, mut zero) = (0, 0);
        for (k, rec) in records().enumerate() {
            if is_zero(rec) {
                zero += 1;
                continue;
            }
            self.push(
                [field(rec, 0) as f32 / 1000.0, field(rec, 4) as f32 / 1000.0, field(rec, 8) as f32 / 1000.0],
                rec[12],
                rec[13],
                t0 + k as u64 * step_ns,
            );
            kept += 1;
        }
        (kept, zero)
    }

    pub(crate) fn push(&mut self, xyz: [f32; 3], reflectivity: u8, tag: u8, time_ns: u64) {
        self.x.push(xyz[0]);
        self.y.push(xyz[1]);
        self.z.push(xyz[2]);
        self.reflectivity.push(reflectivity);
        self.tag.push(tag);
        self.time_ns.push(time_ns);
    }
}

/// One IMU sample: angular rate (rad/s) and acceleration (g).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    pub time_ns: u64,
    pub gyro: [f32; 3],
    pub acc: [f32; 3],
}

/// Which clock a packet's timestamp is on. Decoders never substitute host
/// time; consumers decide how to relate clocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeBase {
    /// Nanoseconds since the sensor powered on.
    NoSync,
    /// IEEE 1588 / gPTP master time.
    Ptp,
    /// GPS/UTC (SDK1 type 3 is decoded from its calendar struct to Unix ns).
    Gps,
    /// Nanoseconds since the last PPS edge (SDK1 type 4).
    PpsOnly,
    /// A value the protocol reserves or does not define.
    Unknown(u8),
}

/// A packet's decoded timestamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SensorTime {
    pub base: TimeBase,
    pub ns: u64,
}

/// One return in the integer units of the wire, for the encoders (`sdk1::encode_points`,
/// `sdk2::cartesian_high_records`):
/// cartesian types use `xyz_mm`, spherical ones `depth_mm`, `theta`, `phi`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RawReturn {
    pub xyz_mm: [i32; 3],
    pub depth_mm: u32,
    /// Zenith angle, 0.01°.
    pub theta: u16,
    /// Azimuth, 0.01°.
    pub phi: u16,
    pub reflectivity: u8,
    pub tag: u8,
}

/// Decoded points with where their time comes from, as every source delivers them.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedBatch {
    pub points: PointBatch,
    /// The packet's timestamp and its clock.
    pub time: SensorTime,
    /// A discontinuity of the sensor clock just before this batch.
    pub jump: Option<TimeJump>,
}

/// A discontinuity of a sensor's clock between consecutive packets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeJump {
    /// Time went back by this much (ns): the sensor restarted, or its time source was reset.
    Backwards(u64),
    /// Time leapt forward by more than the tracker's gap (ns): data was lost or the clock stepped.
    Forward(u64),
    /// The clock itself changed (e.g. PTP lock gained or lost).
    BaseChanged { from: TimeBase, to: TimeBase },
}

/// Watches one sensor's packet times for jumps, resets and clock changes.
#[derive(Debug, Clone)]
pub struct TimeTracker {
    last: Option<SensorTime>,
    gap_ns: u64,
}

/// Packets may arrive this much out of order (ns) without being a jump.
const REORDER_TOLERANCE_NS: u64 = 1_000_000;

impl TimeTracker {
    /// A tracker calling a forward step of more than `gap_ns` a jump.
    pub fn new(gap_ns: u64) -> Self {
        Self { last: None, gap_ns }
    }

    /// Folds in the next packet's time; returns the jump before it, if any.
    pub fn observe(&mut self, time: SensorTime) -> Option<TimeJump> {
        let jump = self.last.and_then(|last| {
            if last.base != time.base {
                Some(TimeJump::BaseChanged { from: last.base, to: time.base })
            } else if time.ns + REORDER_TOLERANCE_NS < last.ns {
                Some(TimeJump::Backwards(last.ns - time.ns))
            } else if time.ns > last.ns.saturating_add(self.gap_ns) {
                Some(TimeJump::Forward(time.ns - last.ns))
            } else {
                None
            }
        });
        self.last = Some(time);
        jump
    }
}

impl Default for TimeTracker {
    /// A one-second gap: a Livox sensor sends packets every 0.5–1 ms.
    fn default() -> Self {
        Self::new(1_000_000_000)
    }
}

#[cfg(test)]
mod time_tests {
    use super::*;

    fn at(ns: u64) -> SensorTime {
        SensorTime { base: TimeBase::NoSync, ns }
    }

    #[test]
    fn jumps_resets_and_clock_changes_are_reported() {
        let mut tracker = TimeTracker::default();
        assert_eq!(tracker.observe(at(5_000_000_000)), None);
        assert_eq!(tracker.observe(at(5_000_960_000)), None);
        assert_eq!(tracker.observe(at(5_000_500_000)), None, "reordering within 1 ms");
        assert_eq!(tracker.observe(at(100_000)), Some(TimeJump::Backwards(5_000_400_000)), "sensor restarted");
        assert_eq!(tracker.observe(at(3_000_100_000)), Some(TimeJump::Forward(3_000_000_000)));
        let ptp = SensorTime { base: TimeBase::Ptp, ns: 1_700_000_000_000_000_000 };
        assert_eq!(tracker.observe(ptp), Some(TimeJump::BaseChanged { from: TimeBase::NoSync, to: TimeBase::Ptp }));
    }
}
