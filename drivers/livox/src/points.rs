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
