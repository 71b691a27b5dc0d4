//! Caller-owned output buffers: decoders append to them, so a receive loop
//! that clears and reuses one batch allocates nothing in steady state.

/// Decoded points (LiDAR frame, metres) with per-point sensor time.
///
/// Times are stored as runs of evenly spaced points ([`TimeRun`]), not one
/// `u64` per point: a Livox packet's points are `point interval` apart, so a
/// packet is one run, and not writing 8 bytes per point is a third of the
/// decoder's work. [`PointBatch::time_ns`] and [`PointBatch::times`] give every
/// point's time exactly as decoded.
#[derive(Debug, Clone, Default)]
pub struct PointBatch {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub z: Vec<f32>,
    /// Livox reflectivity: 0–150 diffuse, 151–255 retro-reflective.
    pub reflectivity: Vec<u8>,
    /// Livox tag byte (noise confidences, return number); 0 where the type has none.
    pub tag: Vec<u8>,
    /// Sensor time (ns, the packet's time base; see [`SensorTime`]), by run;
    /// the first run starts at point 0 and runs are in point order.
    runs: Vec<TimeRun>,
}

/// Points `first..` (up to the next run) are at `t0_ns + k * step_ns`, k = 0, 1, …
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimeRun {
    pub first: usize,
    pub t0_ns: u64,
    pub step_ns: u64,
}

impl PartialEq for PointBatch {
    /// Same points at the same times, however the times are split into runs.
    fn eq(&self, other: &Self) -> bool {
        self.x == other.x
            && self.y == other.y
            && self.z == other.z
            && self.reflectivity == other.reflectivity
            && self.tag == other.tag
            && self.times().eq(other.times())
    }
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
        self.runs.clear();
    }

    /// Sensor time of point `i` (ns); panics when `i >= len()`, like indexing.
    pub fn time_ns(&self, i: usize) -> u64 {
        assert!(i < self.len(), "point {i} of {}", self.len());
        let run = &self.runs[self.runs.partition_point(|r| r.first <= i) - 1];
        run.t0_ns + (i - run.first) as u64 * run.step_ns
    }

    /// Every point's sensor time (ns), in point order.
    pub fn times(&self) -> impl Iterator<Item = u64> + '_ {
        self.runs.iter().enumerate().flat_map(move |(r, run)| {
            let end = self.runs.get(r + 1).map_or(self.len(), |next| next.first);
            (0..(end - run.first) as u64).map(move |k| run.t0_ns + k * run.step_ns)
        })
    }

    /// Time of the last point, if any.
    pub fn last_time_ns(&self) -> Option<u64> {
        (!self.is_empty()).then(|| self.time_ns(self.len() - 1))
    }

    /// Moves every point's time `ns` later: a looped replay's later passes,
    /// whose sensor time runs on.
    pub fn delay(&mut self, ns: u64) {
        for run in &mut self.runs {
            run.t0_ns += ns;
        }
    }

    /// The time runs (for consumers that want packet-level timing).
    pub fn time_runs(&self) -> &[TimeRun] {
        &self.runs
    }

    /// Records the time of point `index`, the one after the last timed point:
    /// extends the last run when the time continues it, else starts a run.
    fn push_time(&mut self, index: usize, time_ns: u64) {
        if let Some(run) = self.runs.last_mut() {
            let count = (index - run.first) as u64;
            if count == 1 && time_ns >= run.t0_ns {
                run.step_ns = time_ns - run.t0_ns;
                return;
            }
            if count > 1 && run.t0_ns.checked_add(count * run.step_ns) == Some(time_ns) {
                return;
            }
        }
        self.runs.push(TimeRun { first: index, t0_ns: time_ns, step_ns: 0 });
    }

    /// Appends the cartesian records (x, y, z i32 mm, reflectivity, tag: SDK1
    /// type 2 and SDK2 type 1 alike, [`CARTESIAN_RECORD`] bytes each) spaced
    /// `step_ns` apart from `t0`; returns (points appended, zero points
    /// skipped). The hot path of both protocols: a record size known at
    /// compile time, no per-field bounds checks.
    pub(crate) fn extend_cartesian_mm(&mut self, records: &[u8], t0: u64, step_ns: u64) -> (usize, usize) {
        let n = records.len() / CARTESIAN_RECORD;
        let start = self.len();
        self.x.resize(start + n, 0.0);
        self.y.resize(start + n, 0.0);
        self.z.resize(start + n, 0.0);
        self.reflectivity.resize(start + n, 0);
        self.tag.resize(start + n, 0);
        let field = |rec: &[u8], at: usize| i32::from_le_bytes([rec[at], rec[at + 1], rec[at + 2], rec[at + 3]]);
        let columns = self.x[start..]
            .iter_mut()
            .zip(&mut self.y[start..])
            .zip(&mut self.z[start..])
            .zip(&mut self.reflectivity[start..])
            .zip(&mut self.tag[start..]);
        for (rec, ((((x, y), z), refl), tag)) in records.chunks_exact(CARTESIAN_RECORD).zip(columns) {
            let (xi, yi, zi) = (field(rec, 0), field(rec, 4), field(rec, 8));
            *x = mm_to_m(xi);
            *y = mm_to_m(yi);
            *z = mm_to_m(zi);
            *refl = rec[12];
            *tag = rec[13];
        }
        // Zero returns found in a contiguous pass over the new columns (SIMD),
        // not per record in the loop above.
        let columns = self.x[start..].iter().zip(&self.y[start..]).zip(&self.z[start..]);
        if columns.fold(false, |any, ((&x, &y), &z)| any | at_origin(x, y, z)) {
            let kept = self.drop_zero_points(start, t0, step_ns);
            return (kept, n - kept);
        }
        if n > 0 {
            self.runs.push(TimeRun { first: start, t0_ns: t0, step_ns });
        }
        (n, 0)
    }

    /// Removes the points from `start` on that sit exactly at the origin (the
    /// wire's "no return" marker), timing the kept ones as record k at
    /// `t0 + k * step_ns`; returns how many points it kept. Rare, so kept
    /// off the hot path.
    fn drop_zero_points(&mut self, start: usize, t0: u64, step_ns: u64) -> usize {
        let mut write = start;
        for read in start..self.x.len() {
            if at_origin(self.x[read], self.y[read], self.z[read]) {
                continue;
            }
            self.push_time(write, t0 + (read - start) as u64 * step_ns);
            self.x[write] = self.x[read];
            self.y[write] = self.y[read];
            self.z[write] = self.z[read];
            self.reflectivity[write] = self.reflectivity[read];
            self.tag[write] = self.tag[read];
            write += 1;
        }
        self.x.truncate(write);
        self.y.truncate(write);
        self.z.truncate(write);
        self.reflectivity.truncate(write);
        self.tag.truncate(write);
        write - start
    }

    pub(crate) fn push(&mut self, xyz: [f32; 3], reflectivity: u8, tag: u8, time_ns: u64) {
        self.push_time(self.len(), time_ns);
        self.x.push(xyz[0]);
        self.y.push(xyz[1]);
        self.z.push(xyz[2]);
        self.reflectivity.push(reflectivity);
        self.tag.push(tag);
    }
}

/// A point exactly at the origin: the wire's "no return" (0 mm is exactly 0.0 m).
/// Non-short-circuiting, so the scan over whole columns vectorises.
#[inline]
fn at_origin(x: f32, y: f32, z: f32) -> bool {
    (x == 0.0) & (y == 0.0) & (z == 0.0)
}

/// Bytes of one cartesian record: x, y, z (i32 mm), reflectivity, tag.
pub(crate) const CARTESIAN_RECORD: usize = 14;

/// Millimetres on the wire to metres. Multiplying in f64 and rounding once
/// gives the same f32 as `v as f32 / 1000.0` over the whole range a Livox
/// measures (tested to ±1 km), without the f32 division that otherwise bounds
/// the decoder at a third of its speed.
#[inline]
pub(crate) fn mm_to_m(v: i32) -> f32 {
    (v as f64 * 1e-3) as f32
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
mod unit_tests {
    #[test]
    fn millimetres_convert_as_exactly_as_dividing() {
        for v in -1_000_000..=1_000_000 {
            assert_eq!(super::mm_to_m(v), v as f32 / 1000.0, "{v} mm");
        }
    }
}

#[cfg(test)]
mod time_tests {
    use super::*;

    #[test]
    fn pushed_times_come_back_exactly_in_few_runs() {
        let times = [10, 20, 30, 40, 7, 7, 7, 100, 1_000, 1_001];
        let mut batch = PointBatch::default();
        for &t in &times {
            batch.push([1.0, 2.0, 3.0], 5, 0, t);
        }
        assert_eq!(batch.times().collect::<Vec<_>>(), times);
        assert_eq!((0..times.len()).map(|i| batch.time_ns(i)).collect::<Vec<_>>(), times);
        assert_eq!(batch.last_time_ns(), Some(1_001));
        assert_eq!(batch.time_runs().len(), 4, "{:?}", batch.time_runs());
    }

    #[test]
    fn dropped_zero_returns_keep_their_neighbours_times() {
        let mut records = Vec::new();
        for k in 0..6i32 {
            let xyz = if k == 2 || k == 3 { [0; 3] } else { [1000 * (k + 1), 0, 0] };
            xyz.iter().for_each(|v| records.extend_from_slice(&v.to_le_bytes()));
            records.extend_from_slice(&[k as u8, 0]);
        }
        let mut batch = PointBatch::default();
        batch.push([9.0, 9.0, 9.0], 1, 0, 50);
        assert_eq!(batch.extend_cartesian_mm(&records, 100, 10), (4, 2));
        assert_eq!(batch.x, [9.0, 1.0, 2.0, 5.0, 6.0]);
        assert_eq!(batch.reflectivity, [1, 0, 1, 4, 5]);
        assert_eq!(batch.times().collect::<Vec<_>>(), [50, 100, 110, 140, 150]);
        let mut pushed = PointBatch::default();
        for (i, t) in batch.times().enumerate() {
            pushed.push([batch.x[i], batch.y[i], batch.z[i]], batch.reflectivity[i], batch.tag[i], t);
        }
        assert_eq!(pushed, batch, "equality ignores how times are split into runs");
    }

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
