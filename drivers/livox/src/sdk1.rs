//! SDK1 (Mid-40/70, Horizon, Tele-15, Avia): point packets (LIVOX.md A.5–A.7)
//! and control frames (A.3–A.4).

use crate::crc::{sdk1_crc16, sdk1_crc32};
use crate::error::{DecodeError, Reader};
use crate::points::{mm_to_m, ImuSample, PointBatch, SensorTime, TimeBase};

/// Header bytes before the points.
pub const POINT_HEADER_LEN: usize = 18;
/// The only point-packet version on the wire.
pub const POINT_PACKET_VERSION: u8 = 5;
/// Mid-40/Mid-70 point spacing: 100 k points/s.
pub const MID70_POINT_INTERVAL_NS: u64 = 10_000;

/// SDK1 point data types 0–8 (A.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    Cartesian = 0,
    Spherical = 1,
    ExtendedCartesian = 2,
    ExtendedSpherical = 3,
    DualExtendedCartesian = 4,
    DualExtendedSpherical = 5,
    Imu = 6,
    TripleExtendedCartesian = 7,
    TripleExtendedSpherical = 8,
}

impl DataType {
    pub fn from_u8(value: u8) -> Option<Self> {
        use DataType::*;
        Some(match value {
            0 => Cartesian,
            1 => Spherical,
            2 => ExtendedCartesian,
            3 => ExtendedSpherical,
            4 => DualExtendedCartesian,
            5 => DualExtendedSpherical,
            6 => Imu,
            7 => TripleExtendedCartesian,
            8 => TripleExtendedSpherical,
            _ => return None,
        })
    }

    /// Bytes per raw point (all returns of one direction).
    pub fn point_size(self) -> usize {
        use DataType::*;
        match self {
            Cartesian => 13,
            Spherical => 9,
            ExtendedCartesian => 14,
            ExtendedSpherical => 10,
            DualExtendedCartesian => 28,
            DualExtendedSpherical => 16,
            Imu => 24,
            TripleExtendedCartesian => 42,
            TripleExtendedSpherical => 22,
        }
    }

    /// Raw points per packet as the sensors send them.
    pub fn points_per_packet(self) -> usize {
        use DataType::*;
        match self {
            Cartesian | Spherical => 100,
            ExtendedCartesian | ExtendedSpherical => 96,
            DualExtendedCartesian | DualExtendedSpherical => 48,
            Imu => 1,
            TripleExtendedCartesian | TripleExtendedSpherical => 30,
        }
    }

    fn returns(self) -> usize {
        use DataType::*;
        match self {
            DualExtendedCartesian | DualExtendedSpherical => 2,
            TripleExtendedCartesian | TripleExtendedSpherical => 3,
            _ => 1,
        }
    }

    fn spherical(self) -> bool {
        use DataType::*;
        matches!(self, Spherical | ExtendedSpherical | DualExtendedSpherical | TripleExtendedSpherical)
    }

    fn has_tag(self) -> bool {
        !matches!(self, DataType::Cartesian | DataType::Spherical)
    }
}

/// The fixed part of an SDK1 point packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PointHeader {
    pub slot: u8,
    pub id: u8,
    /// `LidarErrorCode` status bits (A.4).
    pub status: u32,
    pub timestamp_type: u8,
    pub data_type: DataType,
    pub timestamp: [u8; 8],
}

impl PointHeader {
    /// A direct LiDAR's (slot 1, id 1) type-2 packet header at a power-on time.
    pub fn extended_cartesian(timestamp_ns: u64) -> Self {
        Self {
            slot: 1,
            id: 1,
            status: 0,
            timestamp_type: 0,
            data_type: DataType::ExtendedCartesian,
            timestamp: timestamp_ns.to_le_bytes(),
        }
    }
}

/// What a decoded packet held.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacketSummary {
    pub header: PointHeader,
    pub time: SensorTime,
    /// Points appended to the batch (all returns, zero points excluded).
    pub points: usize,
    /// Returns at (0, 0, 0) — no echo — that were skipped.
    pub zero_points: usize,
    pub imu_samples: usize,
}

/// Decodes the 8 timestamp bytes per timestamp type (A.7).
pub fn decode_time(timestamp_type: u8, raw: [u8; 8]) -> SensorTime {
    let ns = u64::from_le_bytes(raw);
    match timestamp_type {
        0 => SensorTime { base: TimeBase::NoSync, ns },
        1 => SensorTime { base: TimeBase::Ptp, ns },
        3 => {
            let (year, month, day, hour) = (2000 + raw[0] as i64, raw[1] as i64, raw[2] as i64, raw[3] as i64);
            let micros = u32::from_le_bytes([raw[4], raw[5], raw[6], raw[7]]) as u64;
            let seconds = days_from_civil(year, month, day) * 86_400 + hour * 3_600;
            SensorTime { base: TimeBase::Gps, ns: (seconds.max(0) as u64) * 1_000_000_000 + micros * 1_000 }
        }
        4 => SensorTime { base: TimeBase::PpsOnly, ns },
        other => SensorTime { base: TimeBase::Unknown(other), ns },
    }
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm).
fn days_from_civil(year: i64, month: i64, day: i64) -> i64 {
    let y = if month <= 2 { year - 1 } else { year };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (month + 9) % 12;
    let doy = (153 * mp + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Decodes one SDK1 point/IMU datagram, appending to `points` or `imu`.
/// `point_interval_ns` spaces the points in time (10 µs for a Mid-70).
pub fn decode_points(
    datagram: &[u8],
    point_interval_ns: u64,
    points: &mut PointBatch,
    imu: &mut Vec<ImuSample>,
) -> Result<PacketSummary, DecodeError> {
    let r = Reader::new(datagram);
    r.need(0, POINT_HEADER_LEN)?;
    let version = r.u8(0)?;
    if version != POINT_PACKET_VERSION {
        return Err(DecodeError::BadField { offset: 0, field: "version", value: version as u64, expected: "5" });
    }
    let raw_type = r.u8(9)?;
    let data_type = DataType::from_u8(raw_type).ok_or(DecodeError::UnknownDataType {
        offset: 9,
        protocol: "SDK1",
        data_type: raw_type,
    })?;
    let mut timestamp = [0u8; 8];
    timestamp.copy_from_slice(r.need(10, 8)?);
    let header =
        PointHeader { slot: r.u8(1)?, id: r.u8(2)?, status: r.u32(4)?, timestamp_type: r.u8(8)?, data_type, timestamp };
    let time = decode_time(header.timestamp_type, timestamp);
    let body = datagram.len() - POINT_HEADER_LEN;
    let size = data_type.point_size();
    if body == 0 || body % size != 0 {
        return Err(DecodeError::LengthMismatch {
            offset: POINT_HEADER_LEN,
            declared: POINT_HEADER_LEN + size * (body / size).max(1),
            actual: datagram.len(),
        });
    }
    let count = body / size;
    let mut summary = PacketSummary { header, time, points: 0, zero_points: 0, imu_samples: 0 };
    if data_type == DataType::Imu {
        for k in 0..count {
            let o = POINT_HEADER_LEN + k * size;
            let f = |i: usize| r.f32(o + 4 * i);
            imu.push(ImuSample { time_ns: time.ns, gyro: [f(0)?, f(1)?, f(2)?], acc: [f(3)?, f(4)?, f(5)?] });
        }
        summary.imu_samples = count;
        return Ok(summary);
    }
    if data_type == DataType::ExtendedCartesian {
        debug_assert_eq!(size, crate::points::CARTESIAN_RECORD);
        let (kept, zero) = points.extend_cartesian_mm(&datagram[POINT_HEADER_LEN..], time.ns, point_interval_ns);
        summary.points = kept;
        summary.zero_points = zero;
        return Ok(summary);
    }
    for k in 0..count {
        let o = POINT_HEADER_LEN + k * size;
        let t = time.ns + k as u64 * point_interval_ns;
        for ret in 0..data_type.returns() {
            let (xyz, refl, tag) = if data_type.spherical() {
                // Multi-return spherical: θ, φ first, then (depth, refl, tag) per return.
                let (theta, phi, depth, rest) = if data_type.returns() > 1 {
                    let ro = o + 4 + ret * 6;
                    (r.u16(o)?, r.u16(o + 2)?, r.u32(ro)?, ro + 4)
                } else {
                    (r.u16(o + 4)?, r.u16(o + 6)?, r.u32(o)?, o + 8)
                };
                let (th, ph) = ((theta as f64 / 100.0).to_radians(), (phi as f64 / 100.0).to_radians());
                let d = depth as f64 / 1000.0;
                let xyz = [(d * th.sin() * ph.cos()) as f32, (d * th.sin() * ph.sin()) as f32, (d * th.cos()) as f32];
                let tag = if data_type.has_tag() { r.u8(rest + 1)? } else { 0 };
                (if depth == 0 { [0.0; 3] } else { xyz }, r.u8(rest)?, tag)
            } else {
                let ro = o + ret * 14;
                let mm = [r.i32(ro)?, r.i32(ro + 4)?, r.i32(ro + 8)?];
                let tag = if data_type.has_tag() { r.u8(ro + 13)? } else { 0 };
                (mm.map(mm_to_m), r.u8(ro + 12)?, tag)
            };
            if xyz == [0.0; 3] {
                summary.zero_points += 1;
            } else {
                points.push(xyz, refl, tag, t);
                summary.points += 1;
            }
        }
    }
    Ok(summary)
}

pub use crate::points::RawReturn;

/// Encodes a point packet; for dual/triple types consecutive returns form one
/// point (the first return's θ/φ is the point's direction). `imu` is used for
/// [`DataType::Imu`].
pub fn encode_points(header: &PointHeader, returns: &[RawReturn], imu: &[ImuSample], out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&[POINT_PACKET_VERSION, header.slot, header.id, 0]);
    out.extend_from_slice(&header.status.to_le_bytes());
    out.push(header.timestamp_type);
    out.push(header.data_type as u8);
    out.extend_from_slice(&header.timestamp);
    let t = header.data_type;
    if t == DataType::Imu {
        for s in imu {
            for v in s.gyro.iter().chain(&s.acc) {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        return;
    }
    for point in returns.chunks(t.returns()) {
        if t.spherical() && t.returns() > 1 {
            out.extend_from_slice(&point[0].theta.to_le_bytes());
            out.extend_from_slice(&point[0].phi.to_le_bytes());
        }
        for r in point {
            if t.spherical() {
                out.extend_from_slice(&r.depth_mm.to_le_bytes());
                if t.returns() == 1 {
                    out.extend_from_slice(&r.theta.to_le_bytes());
                    out.extend_from_slice(&r.phi.to_le_bytes());
                }
            } else {
                for v in r.xyz_mm {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
            out.push(r.reflectivity);
            if t.has_tag() {
                out.push(r.tag);
            }
        }
    }
}

/// Control frame kinds (A.3 `cmd_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameKind {
    Command = 0,
    Ack = 1,
    Message = 2,
}

/// A control frame: header fields and the command payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    pub kind: FrameKind,
    pub seq: u16,
    pub cmd_set: u8,
    pub cmd_id: u8,
    pub data: &'a [u8],
}

/// The smallest frame: 11-byte header and the CRC32.
pub const FRAME_MIN_LEN: usize = 15;

/// Encodes a control frame with both checksums.
pub fn encode_frame(frame: &Frame<'_>, out: &mut Vec<u8>) {
    out.clear();
    let length = (FRAME_MIN_LEN + frame.data.len()) as u16;
    out.push(0xAA);
    out.push(1);
    out.extend_from_slice(&length.to_le_bytes());
    out.push(frame.kind as u8);
    out.extend_from_slice(&frame.seq.to_le_bytes());
    let crc16 = sdk1_crc16(&out[..7]);
    out.extend_from_slice(&crc16.to_le_bytes());
    out.push(frame.cmd_set);
    out.push(frame.cmd_id);
    out.extend_from_slice(frame.data);
    let crc32 = sdk1_crc32(out);
    out.extend_from_slice(&crc32.to_le_bytes());
}

/// Decodes and verifies a control frame.
pub fn decode_frame(bytes: &[u8]) -> Result<Frame<'_>, DecodeError> {
    let r = Reader::new(bytes);
    r.need(0, FRAME_MIN_LEN)?;
    if bytes[0] != 0xAA {
        return Err(DecodeError::BadField { offset: 0, field: "sof", value: bytes[0] as u64, expected: "0xAA" });
    }
    if bytes[1] != 1 {
        return Err(DecodeError::BadField { offset: 1, field: "version", value: bytes[1] as u64, expected: "1" });
    }
    let length = r.u16(2)? as usize;
    if length != bytes.len() || length < FRAME_MIN_LEN {
        return Err(DecodeError::LengthMismatch { offset: 2, declared: length, actual: bytes.len() });
    }
    let (computed, stored) = (sdk1_crc16(&bytes[..7]), r.u16(7)?);
    if computed != stored {
        return Err(DecodeError::Checksum {
            offset: 7,
            which: "CRC16",
            computed: computed as u32,
            stored: stored as u32,
        });
    }
    let (computed, stored) = (sdk1_crc32(&bytes[..length - 4]), r.u32(length - 4)?);
    if computed != stored {
        return Err(DecodeError::Checksum { offset: length - 4, which: "CRC32", computed, stored });
    }
    let kind = match bytes[4] {
        0 => FrameKind::Command,
        1 => FrameKind::Ack,
        2 => FrameKind::Message,
        other => {
            return Err(DecodeError::BadField {
                offset: 4,
                field: "cmd_type",
                value: other as u64,
                expected: "0, 1 or 2",
            })
        }
    };
    Ok(Frame { kind, seq: r.u16(5)?, cmd_set: bytes[9], cmd_id: bytes[10], data: &bytes[11..length - 4] })
}

/// The SDK1 commands the driver speaks (A.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// LiDAR → host:55000 once a second.
    Broadcast {
        broadcast_code: [u8; 16],
        device_type: u8,
    },
    /// Host → LiDAR:65000: where to send commands, points and IMU.
    Handshake {
        host_ip: [u8; 4],
        data_port: u16,
        cmd_port: u16,
        imu_port: u16,
    },
    Heartbeat,
    /// `true` starts sampling (the official document had the byte reversed).
    Sampling(bool),
    /// 0 first, 1 strongest, 2 dual, 3 triple.
    SetReturnMode(u8),
    /// IMU push at 200 Hz on or off.
    SetImuPush(bool),
    Disconnect,
}

impl Command {
    /// (cmd_set, cmd_id) of the command.
    pub fn ids(&self) -> (u8, u8) {
        match self {
            Command::Broadcast { .. } => (0, 0x00),
            Command::Handshake { .. } => (0, 0x01),
            Command::Heartbeat => (0, 0x03),
            Command::Sampling(_) => (0, 0x04),
            Command::Disconnect => (0, 0x06),
            Command::SetReturnMode(_) => (1, 0x06),
            Command::SetImuPush(_) => (1, 0x08),
        }
    }

    /// The command's payload bytes.
    pub fn payload(&self) -> Vec<u8> {
        match *self {
            Command::Broadcast { broadcast_code, device_type } => {
                let mut v = broadcast_code.to_vec();
                v.extend_from_slice(&[device_type, 0, 0]);
                v
            }
            Command::Handshake { host_ip, data_port, cmd_port, imu_port } => {
                let mut v = host_ip.to_vec();
                for port in [data_port, cmd_port, imu_port] {
                    v.extend_from_slice(&port.to_le_bytes());
                }
                v
            }
            Command::Heartbeat | Command::Disconnect => Vec::new(),
            Command::Sampling(on) | Command::SetImuPush(on) => vec![on as u8],
            Command::SetReturnMode(mode) => vec![mode],
        }
    }

    /// Encodes the command as a frame (broadcasts are messages, the rest commands).
    pub fn encode(&self, seq: u16, out: &mut Vec<u8>) {
        let (cmd_set, cmd_id) = self.ids();
        let kind = if matches!(self, Command::Broadcast { .. }) { FrameKind::Message } else { FrameKind::Command };
        encode_frame(&Frame { kind, seq, cmd_set, cmd_id, data: &self.payload() }, out);
    }

    /// Parses a command or message frame's payload.
    pub fn parse(frame: &Frame<'_>) -> Result<Self, DecodeError> {
        let r = Reader::new(frame.data);
        // Payload offsets are reported relative to the frame (payload starts at 11).
        let shift = |e: DecodeError| match e {
            DecodeError::Truncated { offset, needed, available } => {
                DecodeError::Truncated { offset: offset + 11, needed, available }
            }
            other => other,
        };
        match (frame.cmd_set, frame.cmd_id) {
            (0, 0x00) => {
                let mut broadcast_code = [0u8; 16];
                broadcast_code.copy_from_slice(r.need(0, 16).map_err(shift)?);
                Ok(Command::Broadcast { broadcast_code, device_type: r.u8(16).map_err(shift)? })
            }
            (0, 0x01) => {
                let mut host_ip = [0u8; 4];
                host_ip.copy_from_slice(r.need(0, 4).map_err(shift)?);
                // Older Mid-40 firmware sends 8 bytes without the IMU port.
                let imu_port = if frame.data.len() >= 10 { r.u16(8).map_err(shift)? } else { 0 };
                Ok(Command::Handshake {
                    host_ip,
                    data_port: r.u16(4).map_err(shift)?,
                    cmd_port: r.u16(6).map_err(shift)?,
                    imu_port,
                })
            }
            (0, 0x03) => Ok(Command::Heartbeat),
            (0, 0x04) => Ok(Command::Sampling(r.u8(0).map_err(shift)? == 1)),
            (0, 0x06) => Ok(Command::Disconnect),
            (1, 0x06) => Ok(Command::SetReturnMode(r.u8(0).map_err(shift)?)),
            (1, 0x08) => Ok(Command::SetImuPush(r.u8(0).map_err(shift)? == 1)),
            (set, id) => Err(DecodeError::BadField {
                offset: 9,
                field: "cmd_set/cmd_id",
                value: ((set as u64) << 8) | id as u64,
                expected: "a supported SDK1 command",
            }),
        }
    }
}

/// A heartbeat ACK's payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeartbeatAck {
    pub ret_code: u8,
    pub work_state: u8,
    pub feature: u8,
    pub status: u32,
}

impl HeartbeatAck {
    pub fn parse(data: &[u8]) -> Result<Self, DecodeError> {
        let r = Reader::new(data);
        Ok(Self { ret_code: r.u8(0)?, work_state: r.u8(1)?, feature: r.u8(2)?, status: r.u32(3)? })
    }

    pub fn payload(&self) -> Vec<u8> {
        let mut v = vec![self.ret_code, self.work_state, self.feature];
        v.extend_from_slice(&self.status.to_le_bytes());
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::hex;

    #[test]
    fn encodes_the_golden_frames_byte_for_byte() {
        let mut out = Vec::new();
        Command::Heartbeat.encode(1, &mut out);
        assert_eq!(out, hex("aa010f00000100dcce00031460c637"));
        Command::Sampling(true).encode(2, &mut out);
        assert_eq!(out, hex("aa011000000200083a00040150c39562"));
        Command::SetReturnMode(0).encode(0, &mut out);
        assert_eq!(out, hex("AA011000000000B80901060001B5A043"));
    }

    #[test]
    fn commands_round_trip_through_frames() {
        let commands = [
            Command::Broadcast { broadcast_code: *b"3GGDJ6K00100191\0", device_type: 6 },
            Command::Handshake { host_ip: [192, 168, 1, 50], data_port: 56001, cmd_port: 55501, imu_port: 56001 },
            Command::Heartbeat,
            Command::Sampling(false),
            Command::SetReturnMode(2),
            Command::SetImuPush(true),
            Command::Disconnect,
        ];
        let mut out = Vec::new();
        for (seq, command) in commands.iter().enumerate() {
            command.encode(seq as u16, &mut out);
            let frame = decode_frame(&out).unwrap();
            assert_eq!(frame.seq, seq as u16);
            assert_eq!(Command::parse(&frame).unwrap(), *command);
        }
        Command::Broadcast { broadcast_code: [b'A'; 16], device_type: 6 }.encode(0, &mut out);
        assert_eq!(out.len(), 34, "a broadcast frame is 34 bytes");
    }

    #[test]
    fn rejects_corrupt_frames_naming_the_offset() {
        let mut frame = hex("aa010f00000100dcce00031460c637");
        assert!(matches!(decode_frame(&frame[..10]), Err(DecodeError::Truncated { offset: 0, .. })));
        frame[6] ^= 1;
        assert!(matches!(decode_frame(&frame), Err(DecodeError::Checksum { offset: 7, which: "CRC16", .. })));
        frame[6] ^= 1;
        frame[10] ^= 1;
        assert!(matches!(decode_frame(&frame), Err(DecodeError::Checksum { offset: 11, which: "CRC32", .. })));
        frame[10] ^= 1;
        frame[2] = 0x20;
        assert!(matches!(
            decode_frame(&frame),
            Err(DecodeError::LengthMismatch { offset: 2, declared: 32, actual: 15 })
        ));
    }

    fn header(data_type: DataType, timestamp_type: u8, timestamp: [u8; 8]) -> PointHeader {
        PointHeader { slot: 1, id: 1, status: 0x4000_0000, timestamp_type, data_type, timestamp }
    }

    fn returns(n: usize) -> Vec<RawReturn> {
        (0..n)
            .map(|i| RawReturn {
                xyz_mm: [10_000 + i as i32, -2_000, 500 - i as i32],
                depth_mm: 10_000 + i as u32,
                theta: 9_000,
                phi: (i * 10) as u16,
                reflectivity: (i % 200) as u8,
                tag: 0x10,
            })
            .collect()
    }

    #[test]
    fn every_point_type_round_trips_with_per_point_time() {
        for raw in [0u8, 1, 2, 3, 4, 5, 7, 8] {
            let t = DataType::from_u8(raw).unwrap();
            let n = t.points_per_packet() * t.returns();
            let header = header(t, 0, 1_000_000u64.to_le_bytes());
            let mut bytes = Vec::new();
            encode_points(&header, &returns(n), &[], &mut bytes);
            assert_eq!(bytes.len(), POINT_HEADER_LEN + t.point_size() * t.points_per_packet(), "{t:?}");
            let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
            let summary = decode_points(&bytes, MID70_POINT_INTERVAL_NS, &mut batch, &mut imu).unwrap();
            assert_eq!((summary.points, summary.header), (n, header), "{t:?}");
            assert_eq!(batch.time_ns(0), 1_000_000);
            assert_eq!(batch.last_time_ns().unwrap(), 1_000_000 + (t.points_per_packet() as u64 - 1) * 10_000);
            if t.spherical() {
                // θ = 90°, φ = 0 → along +x at the depth.
                assert!(
                    (batch.x[0] - 10.0).abs() < 1e-5 && batch.y[0].abs() < 1e-5 && batch.z[0].abs() < 1e-4,
                    "{t:?}"
                );
            } else {
                assert_eq!((batch.x[0], batch.y[0], batch.z[0]), (10.0, -2.0, 0.5));
            }
            assert_eq!(batch.tag[0], if t.has_tag() { 0x10 } else { 0 });
        }
    }

    #[test]
    fn imu_packets_decode_into_samples() {
        let sample = ImuSample { time_ns: 77, gyro: [0.1, -0.2, 0.3], acc: [0.0, 0.0, 1.0] };
        let mut bytes = Vec::new();
        encode_points(&header(DataType::Imu, 1, 77u64.to_le_bytes()), &[], &[sample], &mut bytes);
        assert_eq!(bytes.len(), 42);
        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
        let summary = decode_points(&bytes, 0, &mut batch, &mut imu).unwrap();
        assert_eq!((summary.imu_samples, summary.time.base), (1, TimeBase::Ptp));
        assert_eq!(imu, vec![sample]);
    }

    #[test]
    fn zero_points_are_skipped_and_counted() {
        let mut raw = returns(96);
        raw[3].xyz_mm = [0; 3];
        let mut bytes = Vec::new();
        encode_points(&header(DataType::ExtendedCartesian, 0, [0; 8]), &raw, &[], &mut bytes);
        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
        let summary = decode_points(&bytes, 10_000, &mut batch, &mut imu).unwrap();
        assert_eq!((summary.points, summary.zero_points), (95, 1));
    }

    #[test]
    fn decodes_utc_timestamps() {
        // 2024-02-29 13:00 + 1.5 s
        let mut raw = [24u8, 2, 29, 13, 0, 0, 0, 0];
        raw[4..].copy_from_slice(&1_500_000u32.to_le_bytes());
        let t = decode_time(3, raw);
        assert_eq!(t.base, TimeBase::Gps);
        assert_eq!(t.ns, 1_709_211_600_000_000_000 + 1_500_000_000);
        assert_eq!(decode_time(5, [0; 8]).base, TimeBase::Unknown(5));
    }

    #[test]
    fn rejects_bad_point_packets_naming_the_offset() {
        let mut bytes = Vec::new();
        encode_points(&header(DataType::ExtendedCartesian, 0, [0; 8]), &returns(96), &[], &mut bytes);
        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
        assert!(matches!(
            decode_points(&bytes[..10], 0, &mut batch, &mut imu),
            Err(DecodeError::Truncated { offset: 0, .. })
        ));
        assert!(matches!(
            decode_points(&bytes[..100], 0, &mut batch, &mut imu),
            Err(DecodeError::LengthMismatch { offset: 18, .. })
        ));
        let mut bad = bytes.clone();
        bad[9] = 9;
        assert_eq!(
            decode_points(&bad, 0, &mut batch, &mut imu),
            Err(DecodeError::UnknownDataType { offset: 9, protocol: "SDK1", data_type: 9 })
        );
        bad[9] = 2;
        bad[0] = 4;
        assert!(matches!(decode_points(&bad, 0, &mut batch, &mut imu), Err(DecodeError::BadField { offset: 0, .. })));
    }
}
