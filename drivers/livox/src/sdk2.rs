//! SDK2 (Mid-360, HAP, Avia2): point/IMU packets (LIVOX.md B.3), `udp_cnt`
//! gap tracking, and control frames with discovery and the key-value
//! configuration commands (B.4).

use crate::crc::{sdk2_crc16, sdk2_crc32};
use crate::error::{DecodeError, Reader};
use crate::points::{mm_to_m, ImuSample, PointBatch, RawReturn, SensorTime, TimeBase};

pub const POINT_HEADER_LEN: usize = 36;

/// SDK2 data types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    Imu = 0x00,
    /// x, y, z i32 mm, reflectivity, tag (14 B).
    CartesianHigh = 0x01,
    /// x, y, z i16 cm, reflectivity, tag (8 B).
    CartesianLow = 0x02,
    /// depth u32 mm, θ u16, φ u16 (0.01°), reflectivity, tag (10 B).
    Spherical = 0x03,
    /// Avia2 dual echo: 2 × (x, y, z i32 mm, reflectivity, tag) (28 B).
    DualCartesian = 0x11,
}

impl DataType {
    pub fn from_u8(value: u8) -> Option<Self> {
        Some(match value {
            0x00 => DataType::Imu,
            0x01 => DataType::CartesianHigh,
            0x02 => DataType::CartesianLow,
            0x03 => DataType::Spherical,
            0x11 => DataType::DualCartesian,
            _ => return None,
        })
    }

    pub fn point_size(self) -> usize {
        match self {
            DataType::Imu => 24,
            DataType::CartesianHigh => 14,
            DataType::CartesianLow => 8,
            DataType::Spherical => 10,
            DataType::DualCartesian => 28,
        }
    }
}

/// An SDK2 point/IMU packet header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PointHeader {
    pub version: u8,
    pub length: u16,
    /// Last point's time minus the first's, in 0.1 µs.
    pub time_interval: u16,
    pub dot_num: u16,
    pub udp_cnt: u16,
    pub frame_cnt: u8,
    pub data_type: DataType,
    pub time_type: u8,
    /// CRC-32 of timestamp + data; real Mid-360 point packets carry 0.
    pub crc32: u32,
    pub timestamp_ns: u64,
}

impl PointHeader {
    /// A Mid-360 type-1 packet header: 96 points over 475 µs, no time sync.
    pub fn cartesian_high(udp_cnt: u16, timestamp_ns: u64) -> Self {
        Self {
            version: 0,
            length: 0,
            time_interval: 4750,
            dot_num: 96,
            udp_cnt,
            frame_cnt: 0,
            data_type: DataType::CartesianHigh,
            time_type: 0,
            crc32: 0,
            timestamp_ns,
        }
    }

    pub fn time(&self) -> SensorTime {
        let base = match self.time_type {
            0 => TimeBase::NoSync,
            1 => TimeBase::Ptp,
            2 => TimeBase::Gps,
            other => TimeBase::Unknown(other),
        };
        SensorTime { base, ns: self.timestamp_ns }
    }
}

/// What a decoded packet held.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacketSummary {
    pub header: PointHeader,
    pub points: usize,
    pub zero_points: usize,
    pub imu_samples: usize,
}

/// Decodes one SDK2 datagram, appending points or IMU samples. Per-point time
/// is `timestamp + i · time_interval · 100 / dot_num` ns (as livox_ros_driver2).
/// A non-zero crc32 is verified; zero is accepted, as the real Mid-360 sends it.
pub fn decode_points(
    datagram: &[u8],
    points: &mut PointBatch,
    imu: &mut Vec<ImuSample>,
) -> Result<PacketSummary, DecodeError> {
    let r = Reader::new(datagram);
    r.need(0, POINT_HEADER_LEN)?;
    let version = r.u8(0)?;
    if version != 0 {
        return Err(DecodeError::BadField { offset: 0, field: "version", value: version as u64, expected: "0" });
    }
    let length = r.u16(1)?;
    if length as usize != datagram.len() {
        return Err(DecodeError::LengthMismatch { offset: 1, declared: length as usize, actual: datagram.len() });
    }
    let raw_type = r.u8(10)?;
    let data_type = DataType::from_u8(raw_type).ok_or(DecodeError::UnknownDataType {
        offset: 10,
        protocol: "SDK2",
        data_type: raw_type,
    })?;
    let header = PointHeader {
        version,
        length,
        time_interval: r.u16(3)?,
        dot_num: r.u16(5)?,
        udp_cnt: r.u16(7)?,
        frame_cnt: r.u8(9)?,
        data_type,
        time_type: r.u8(11)?,
        crc32: r.u32(24)?,
        timestamp_ns: r.u64(28)?,
    };
    let size = data_type.point_size();
    let expected = POINT_HEADER_LEN + header.dot_num as usize * size;
    if expected != datagram.len() {
        return Err(DecodeError::LengthMismatch { offset: 5, declared: expected, actual: datagram.len() });
    }
    if header.crc32 != 0 {
        let computed = sdk2_crc32(&datagram[28..]);
        if computed != header.crc32 {
            return Err(DecodeError::Checksum { offset: 24, which: "CRC32", computed, stored: header.crc32 });
        }
    }
    let mut summary = PacketSummary { header, points: 0, zero_points: 0, imu_samples: 0 };
    let n = header.dot_num as usize;
    if data_type == DataType::Imu {
        for k in 0..n {
            let o = POINT_HEADER_LEN + k * size;
            let f = |i: usize| r.f32(o + 4 * i);
            imu.push(ImuSample {
                time_ns: header.timestamp_ns,
                gyro: [f(0)?, f(1)?, f(2)?],
                acc: [f(3)?, f(4)?, f(5)?],
            });
        }
        summary.imu_samples = n;
        return Ok(summary);
    }
    let step_ns = if n > 0 { header.time_interval as u64 * 100 / n as u64 } else { 0 };
    if data_type == DataType::CartesianHigh {
        debug_assert_eq!(size, crate::points::CARTESIAN_RECORD);
        let (kept, zero) = points.extend_cartesian_mm(&datagram[POINT_HEADER_LEN..], header.timestamp_ns, step_ns);
        summary.points = kept;
        summary.zero_points = zero;
        return Ok(summary);
    }
    for k in 0..n {
        let o = POINT_HEADER_LEN + k * size;
        let t = header.timestamp_ns + k as u64 * step_ns;
        let mut emit = |xyz: [f32; 3], refl: u8, tag: u8| {
            if xyz == [0.0; 3] {
                summary.zero_points += 1;
            } else {
                points.push(xyz, refl, tag, t);
                summary.points += 1;
            }
        };
        match data_type {
            DataType::CartesianHigh | DataType::DualCartesian => {
                for ret in 0..(size / 14) {
                    let ro = o + ret * 14;
                    let xyz = [r.i32(ro)?, r.i32(ro + 4)?, r.i32(ro + 8)?].map(mm_to_m);
                    emit(xyz, r.u8(ro + 12)?, r.u8(ro + 13)?);
                }
            }
            DataType::CartesianLow => {
                let xyz = [r.i16(o)?, r.i16(o + 2)?, r.i16(o + 4)?].map(|v| v as f32 / 100.0);
                emit(xyz, r.u8(o + 6)?, r.u8(o + 7)?);
            }
            DataType::Spherical => {
                let (depth, theta, phi) = (r.u32(o)?, r.u16(o + 4)?, r.u16(o + 6)?);
                let (th, ph) = ((theta as f64 / 100.0).to_radians(), (phi as f64 / 100.0).to_radians());
                let d = depth as f64 / 1000.0;
                let xyz = if depth == 0 {
                    [0.0; 3]
                } else {
                    [(d * th.sin() * ph.cos()) as f32, (d * th.sin() * ph.sin()) as f32, (d * th.cos()) as f32]
                };
                emit(xyz, r.u8(o + 8)?, r.u8(o + 9)?);
            }
            DataType::Imu => unreachable!("handled above"),
        }
    }
    Ok(summary)
}

/// Type-1 wire records (x, y, z i32 mm, reflectivity, tag) of `returns`.
pub fn cartesian_high_records(returns: &[RawReturn]) -> Vec<u8> {
    let mut records = Vec::with_capacity(returns.len() * 14);
    for r in returns {
        for v in r.xyz_mm {
            records.extend_from_slice(&v.to_le_bytes());
        }
        records.extend_from_slice(&[r.reflectivity, r.tag]);
    }
    records
}

/// Encodes a point packet from raw wire records (`records` holds `dot_num`
/// records of the type's size); `with_crc` fills the crc32 field as IMU
/// packets do (point packets of a real Mid-360 leave it 0).
pub fn encode_points(header: &PointHeader, records: &[u8], with_crc: bool, out: &mut Vec<u8>) {
    out.clear();
    let length = (POINT_HEADER_LEN + records.len()) as u16;
    out.push(0);
    out.extend_from_slice(&length.to_le_bytes());
    out.extend_from_slice(&header.time_interval.to_le_bytes());
    out.extend_from_slice(&header.dot_num.to_le_bytes());
    out.extend_from_slice(&header.udp_cnt.to_le_bytes());
    out.push(header.frame_cnt);
    out.push(header.data_type as u8);
    out.push(header.time_type);
    out.extend_from_slice(&[0; 12]);
    out.extend_from_slice(&[0; 4]); // crc32, filled below
    out.extend_from_slice(&header.timestamp_ns.to_le_bytes());
    out.extend_from_slice(records);
    if with_crc {
        let crc = sdk2_crc32(&out[28..]);
        out[24..28].copy_from_slice(&crc.to_le_bytes());
    }
}

/// Counts datagrams lost between consecutive `udp_cnt` values (wrapping at
/// 65536). A counter that jumps backwards by more than half the range is
/// taken as a device restart, not a loss of 60 000 packets.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct UdpCounter {
    last: Option<u16>,
    pub received: u64,
    pub lost: u64,
    pub restarts: u64,
}

impl UdpCounter {
    /// Records one packet's counter; returns how many were lost before it.
    pub fn observe(&mut self, udp_cnt: u16) -> u64 {
        self.received += 1;
        let lost = match self.last {
            None => 0,
            Some(last) => {
                let gap = udp_cnt.wrapping_sub(last).wrapping_sub(1);
                if gap >= 0x8000 {
                    // Backwards (reboot or duplicate): not counted as loss.
                    self.restarts += 1;
                    0
                } else {
                    gap as u64
                }
            }
        };
        self.lost += lost;
        self.last = Some(udp_cnt);
        lost
    }
}

/// Control frame header length.
pub const FRAME_HEADER_LEN: usize = 24;

/// A control frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    pub seq: u32,
    pub cmd_id: u16,
    /// 0 request, 1 acknowledgement.
    pub cmd_type: u8,
    /// 0 host, 1 LiDAR.
    pub sender_type: u8,
    pub data: &'a [u8],
}

pub const CMD_DISCOVERY: u16 = 0x0000;
pub const CMD_SET_PARAMS: u16 = 0x0100;
pub const CMD_INQUIRE_PARAMS: u16 = 0x0101;
pub const CMD_PUSH: u16 = 0x0102;

/// Encodes a control frame with its CRC16 (header) and CRC32 (data; 0 when empty).
pub fn encode_frame(frame: &Frame<'_>, out: &mut Vec<u8>) {
    out.clear();
    out.push(0xAA);
    out.push(0);
    out.extend_from_slice(&((FRAME_HEADER_LEN + frame.data.len()) as u16).to_le_bytes());
    out.extend_from_slice(&frame.seq.to_le_bytes());
    out.extend_from_slice(&frame.cmd_id.to_le_bytes());
    out.push(frame.cmd_type);
    out.push(frame.sender_type);
    out.extend_from_slice(&[0; 6]);
    let crc16 = sdk2_crc16(&out[..18]);
    out.extend_from_slice(&crc16.to_le_bytes());
    let crc32 = if frame.data.is_empty() { 0 } else { sdk2_crc32(frame.data) };
    out.extend_from_slice(&crc32.to_le_bytes());
    out.extend_from_slice(frame.data);
}

/// Decodes and verifies a control frame.
pub fn decode_frame(bytes: &[u8]) -> Result<Frame<'_>, DecodeError> {
    let r = Reader::new(bytes);
    r.need(0, FRAME_HEADER_LEN)?;
    if bytes[0] != 0xAA {
        return Err(DecodeError::BadField { offset: 0, field: "sof", value: bytes[0] as u64, expected: "0xAA" });
    }
    if bytes[1] != 0 {
        return Err(DecodeError::BadField { offset: 1, field: "version", value: bytes[1] as u64, expected: "0" });
    }
    let length = r.u16(2)? as usize;
    if length != bytes.len() {
        return Err(DecodeError::LengthMismatch { offset: 2, declared: length, actual: bytes.len() });
    }
    let (computed, stored) = (sdk2_crc16(&bytes[..18]), r.u16(18)?);
    if computed != stored {
        return Err(DecodeError::Checksum {
            offset: 18,
            which: "CRC16",
            computed: computed as u32,
            stored: stored as u32,
        });
    }
    let data = &bytes[FRAME_HEADER_LEN..];
    let stored = r.u32(20)?;
    let computed = if data.is_empty() { 0 } else { sdk2_crc32(data) };
    if computed != stored {
        return Err(DecodeError::Checksum { offset: 20, which: "CRC32", computed, stored });
    }
    Ok(Frame { seq: r.u32(4)?, cmd_id: r.u16(8)?, cmd_type: bytes[10], sender_type: bytes[11], data })
}

/// Parameter keys the driver writes (B.4 key table).
pub mod key {
    pub const PCL_DATA_TYPE: u16 = 0x0000;
    pub const PATTERN_MODE: u16 = 0x0001;
    pub const POINT_SEND_EN: u16 = 0x0003;
    pub const STATE_INFO_HOST: u16 = 0x0005;
    pub const POINT_CLOUD_HOST: u16 = 0x0006;
    pub const IMU_HOST: u16 = 0x0007;
    pub const WORK_TARGET_MODE: u16 = 0x001A;
    pub const IMU_DATA_EN: u16 = 0x001C;
    pub const CURRENT_WORK_STATE: u16 = 0x8006;
}

/// One key-value entry of 0x0100 / 0x0101 / 0x0102.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyValue {
    pub key: u16,
    pub value: Vec<u8>,
}

impl KeyValue {
    /// A host destination (keys 0x0005–0x0007): IP, host port, LiDAR port.
    pub fn host_destination(key: u16, ip: [u8; 4], host_port: u16, lidar_port: u16) -> Self {
        let mut value = ip.to_vec();
        value.extend_from_slice(&host_port.to_le_bytes());
        value.extend_from_slice(&lidar_port.to_le_bytes());
        Self { key, value }
    }

    pub fn byte(key: u16, value: u8) -> Self {
        Self { key, value: vec![value] }
    }
}

fn encode_kv(entries: &[KeyValue], out: &mut Vec<u8>) {
    for e in entries {
        out.extend_from_slice(&e.key.to_le_bytes());
        out.extend_from_slice(&(e.value.len() as u16).to_le_bytes());
        out.extend_from_slice(&e.value);
    }
}

/// Parses `count` key-value entries starting at `offset` of `data`; offsets
/// in errors are relative to the frame (data begins at byte 24).
fn parse_kv(data: &[u8], offset: usize, count: usize) -> Result<Vec<KeyValue>, DecodeError> {
    let r = Reader::new(data);
    let frame_offset = |e: DecodeError| match e {
        DecodeError::Truncated { offset, needed, available } => {
            DecodeError::Truncated { offset: offset + FRAME_HEADER_LEN, needed, available }
        }
        other => other,
    };
    let mut entries = Vec::with_capacity(count.min(256));
    let mut o = offset;
    for _ in 0..count {
        let key = r.u16(o).map_err(frame_offset)?;
        let len = r.u16(o + 2).map_err(frame_offset)? as usize;
        let value = r.need(o + 4, len).map_err(frame_offset)?.to_vec();
        entries.push(KeyValue { key, value });
        o += 4 + len;
    }
    Ok(entries)
}

/// 0x0100 request data: `key_num u16, rsvd u16`, then the entries.
pub fn set_params_request(entries: &[KeyValue]) -> Vec<u8> {
    let mut data = (entries.len() as u16).to_le_bytes().to_vec();
    data.extend_from_slice(&[0, 0]);
    encode_kv(entries, &mut data);
    data
}

pub fn parse_set_params_request(data: &[u8]) -> Result<Vec<KeyValue>, DecodeError> {
    let count = Reader::new(data).u16(0).map_err(|_| DecodeError::Truncated {
        offset: FRAME_HEADER_LEN,
        needed: 4,
        available: data.len(),
    })? as usize;
    parse_kv(data, 4, count)
}

/// 0x0100 acknowledgement: `ret_code u8, error_key u16`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SetParamsAck {
    pub ret_code: u8,
    pub error_key: u16,
}

impl SetParamsAck {
    pub fn parse(data: &[u8]) -> Result<Self, DecodeError> {
        let r = Reader::new(data);
        Ok(Self { ret_code: r.u8(0)?, error_key: r.u16(1)? })
    }

    pub fn payload(&self) -> Vec<u8> {
        let mut v = vec![self.ret_code];
        v.extend_from_slice(&self.error_key.to_le_bytes());
        v
    }
}

/// 0x0101 request data: `key_num u16, rsvd u16, keys u16…`.
pub fn inquire_request(keys: &[u16]) -> Vec<u8> {
    let mut data = (keys.len() as u16).to_le_bytes().to_vec();
    data.extend_from_slice(&[0, 0]);
    for k in keys {
        data.extend_from_slice(&k.to_le_bytes());
    }
    data
}

/// 0x0101 acknowledgement data: `ret_code u8, key_num u16`, then entries at
/// offset 3 (unaligned). 0x0102 push data is parsed the same way: LIVOX.md
/// gives no separate table for it, so a push that does not parse is an error
/// to report, not to guess around.
pub fn parse_inquire_ack(data: &[u8]) -> Result<(u8, Vec<KeyValue>), DecodeError> {
    let r = Reader::new(data);
    let truncated = |_| DecodeError::Truncated { offset: FRAME_HEADER_LEN, needed: 3, available: data.len() };
    let ret_code = r.u8(0).map_err(truncated)?;
    let count = r.u16(1).map_err(truncated)? as usize;
    Ok((ret_code, parse_kv(data, 3, count)?))
}

pub fn inquire_ack(ret_code: u8, entries: &[KeyValue]) -> Vec<u8> {
    let mut data = vec![ret_code];
    data.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    encode_kv(entries, &mut data);
    data
}

/// Discovery acknowledgement (24 B): `ret_code, dev_type, sn[16], lidar_ip[4], cmd_port u16`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DiscoveryAck {
    pub ret_code: u8,
    pub device_type: u8,
    pub serial: [u8; 16],
    pub lidar_ip: [u8; 4],
    pub cmd_port: u16,
}

impl DiscoveryAck {
    pub fn parse(data: &[u8]) -> Result<Self, DecodeError> {
        let r = Reader::new(data);
        let shift = |e: DecodeError| match e {
            DecodeError::Truncated { offset, needed, available } => {
                DecodeError::Truncated { offset: offset + FRAME_HEADER_LEN, needed, available }
            }
            other => other,
        };
        let mut serial = [0u8; 16];
        serial.copy_from_slice(r.need(2, 16).map_err(shift)?);
        let mut lidar_ip = [0u8; 4];
        lidar_ip.copy_from_slice(r.need(18, 4).map_err(shift)?);
        Ok(Self {
            ret_code: r.u8(0).map_err(shift)?,
            device_type: r.u8(1).map_err(shift)?,
            serial,
            lidar_ip,
            cmd_port: r.u16(22).map_err(shift)?,
        })
    }

    pub fn payload(&self) -> Vec<u8> {
        let mut v = vec![self.ret_code, self.device_type];
        v.extend_from_slice(&self.serial);
        v.extend_from_slice(&self.lidar_ip);
        v.extend_from_slice(&self.cmd_port.to_le_bytes());
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::hex;

    fn header(data_type: DataType, dot_num: u16, udp_cnt: u16) -> PointHeader {
        PointHeader {
            version: 0,
            length: 0,
            time_interval: 4750,
            dot_num,
            udp_cnt,
            frame_cnt: 0,
            data_type,
            time_type: 1,
            crc32: 0,
            timestamp_ns: 5_000_000,
        }
    }

    #[test]
    fn discovery_request_matches_the_golden_vector() {
        let mut out = Vec::new();
        encode_frame(&Frame { seq: 1, cmd_id: CMD_DISCOVERY, cmd_type: 0, sender_type: 0, data: &[] }, &mut out);
        assert_eq!(out, hex("aa0018000100000000000000000000000000a91f00000000"));
        assert_eq!(decode_frame(&out).unwrap().seq, 1);
    }

    #[test]
    fn configuration_frames_round_trip() {
        let entries = vec![
            KeyValue::host_destination(key::STATE_INFO_HOST, [192, 168, 1, 50], 56201, 56200),
            KeyValue::host_destination(key::POINT_CLOUD_HOST, [192, 168, 1, 50], 56301, 56300),
            KeyValue::host_destination(key::IMU_HOST, [192, 168, 1, 50], 56401, 56400),
            KeyValue::byte(key::WORK_TARGET_MODE, 1),
        ];
        let data = set_params_request(&entries);
        let mut out = Vec::new();
        encode_frame(&Frame { seq: 7, cmd_id: CMD_SET_PARAMS, cmd_type: 0, sender_type: 0, data: &data }, &mut out);
        let frame = decode_frame(&out).unwrap();
        assert_eq!((frame.cmd_id, frame.seq), (CMD_SET_PARAMS, 7));
        assert_eq!(parse_set_params_request(frame.data).unwrap(), entries);
        let ack = SetParamsAck { ret_code: 0x21, error_key: 0x0004 };
        assert_eq!(SetParamsAck::parse(&ack.payload()).unwrap(), ack);
        let reply = inquire_ack(0, &[KeyValue::byte(key::CURRENT_WORK_STATE, 1)]);
        assert_eq!(parse_inquire_ack(&reply).unwrap(), (0, vec![KeyValue::byte(key::CURRENT_WORK_STATE, 1)]));
        assert_eq!(inquire_request(&[0x8006]), vec![1, 0, 0, 0, 0x06, 0x80]);
        let discovery = DiscoveryAck {
            ret_code: 0,
            device_type: 9,
            serial: *b"47MDL9F0050B16\0\0",
            lidar_ip: [192, 168, 1, 116],
            cmd_port: 56100,
        };
        assert_eq!(DiscoveryAck::parse(&discovery.payload()).unwrap(), discovery);
    }

    #[test]
    fn rejects_corrupt_control_frames() {
        let data = set_params_request(&[KeyValue::byte(key::PCL_DATA_TYPE, 1)]);
        let mut out = Vec::new();
        encode_frame(&Frame { seq: 1, cmd_id: CMD_SET_PARAMS, cmd_type: 0, sender_type: 0, data: &data }, &mut out);
        let mut bad = out.clone();
        bad[9] ^= 1;
        assert!(matches!(decode_frame(&bad), Err(DecodeError::Checksum { offset: 18, .. })));
        let mut bad = out.clone();
        *bad.last_mut().unwrap() ^= 1;
        assert!(matches!(decode_frame(&bad), Err(DecodeError::Checksum { offset: 20, .. })));
        assert!(matches!(decode_frame(&out[..out.len() - 1]), Err(DecodeError::LengthMismatch { offset: 2, .. })));
        // A key-value list that claims more entries than it holds.
        let mut lying = data.clone();
        lying[0] = 3;
        assert!(matches!(parse_set_params_request(&lying), Err(DecodeError::Truncated { .. })));
    }

    fn records(data_type: DataType, n: usize) -> Vec<u8> {
        let mut bytes = Vec::new();
        for i in 0..n {
            match data_type {
                DataType::CartesianHigh | DataType::DualCartesian => {
                    for _ in 0..(data_type.point_size() / 14) {
                        for v in [1000 + i as i32, -500, 250] {
                            bytes.extend_from_slice(&v.to_le_bytes());
                        }
                        bytes.extend_from_slice(&[(i % 256) as u8, 0x20]);
                    }
                }
                DataType::CartesianLow => {
                    for v in [100 + i as i16, -50, 25] {
                        bytes.extend_from_slice(&v.to_le_bytes());
                    }
                    bytes.extend_from_slice(&[7, 0x20]);
                }
                DataType::Spherical => {
                    bytes.extend_from_slice(&(1000 + i as u32).to_le_bytes());
                    bytes.extend_from_slice(&9000u16.to_le_bytes());
                    bytes.extend_from_slice(&0u16.to_le_bytes());
                    bytes.extend_from_slice(&[7, 0x20]);
                }
                DataType::Imu => {
                    for v in [0.5f32, 0.0, -0.5, 0.0, 0.0, 1.0] {
                        bytes.extend_from_slice(&v.to_le_bytes());
                    }
                }
            }
        }
        bytes
    }

    #[test]
    fn every_point_type_round_trips_with_exact_sizes_and_times() {
        for (data_type, n, size) in [
            (DataType::CartesianHigh, 96, 1380),
            (DataType::CartesianLow, 96, 804),
            (DataType::Spherical, 96, 996),
            (DataType::Imu, 1, 60),
            (DataType::DualCartesian, 48, 36 + 48 * 28),
        ] {
            let mut bytes = Vec::new();
            encode_points(
                &header(data_type, n as u16, 3),
                &records(data_type, n),
                data_type == DataType::Imu,
                &mut bytes,
            );
            assert_eq!(bytes.len(), size, "{data_type:?}");
            let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
            let summary = decode_points(&bytes, &mut batch, &mut imu).unwrap();
            assert_eq!(summary.header.time().base, TimeBase::Ptp);
            match data_type {
                DataType::Imu => assert_eq!(imu[0].acc, [0.0, 0.0, 1.0]),
                _ => {
                    let returns = if data_type == DataType::DualCartesian { 2 } else { 1 };
                    assert_eq!(summary.points, n * returns);
                    assert!((batch.x[0] - 1.0).abs() < 1e-5, "{data_type:?}: {}", batch.x[0]);
                    // 4750 × 0.1 µs over 96 points: 4948 ns apart.
                    assert_eq!(batch.time_ns(returns), 5_000_000 + 4750 * 100 / n as u64);
                }
            }
        }
    }

    /// A full type-1 packet of the test records, with or without its crc32.
    fn type1_packet(with_crc: bool) -> Vec<u8> {
        let mut bytes = Vec::new();
        encode_points(
            &header(DataType::CartesianHigh, 96, 0),
            &records(DataType::CartesianHigh, 96),
            with_crc,
            &mut bytes,
        );
        bytes
    }

    #[test]
    fn accepts_zero_crc_and_rejects_a_wrong_one() {
        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
        assert!(
            decode_points(&type1_packet(false), &mut batch, &mut imu).is_ok(),
            "crc32 = 0 as a real Mid-360 sends it"
        );
        let mut bytes = type1_packet(true);
        assert!(decode_points(&bytes, &mut batch, &mut imu).is_ok());
        bytes[40] ^= 1;
        assert!(matches!(decode_points(&bytes, &mut batch, &mut imu), Err(DecodeError::Checksum { offset: 24, .. })));
        bytes[40] ^= 1;
        bytes[10] = 0x42;
        assert_eq!(
            decode_points(&bytes, &mut batch, &mut imu),
            Err(DecodeError::UnknownDataType { offset: 10, protocol: "SDK2", data_type: 0x42 })
        );
        assert!(matches!(
            decode_points(&bytes[..30], &mut batch, &mut imu),
            Err(DecodeError::Truncated { offset: 0, .. })
        ));
        assert!(matches!(
            decode_points(&bytes[..100], &mut batch, &mut imu),
            Err(DecodeError::LengthMismatch { offset: 1, .. })
        ));
    }

    #[test]
    fn udp_counter_tracks_gaps_wraps_and_restarts() {
        let mut counter = UdpCounter::default();
        for c in [65533u16, 65534, 65535, 0, 1] {
            assert_eq!(counter.observe(c), 0);
        }
        assert_eq!(counter.observe(5), 3);
        assert_eq!(counter.observe(0), 0, "a reboot restarts at 0");
        assert_eq!((counter.received, counter.lost, counter.restarts), (7, 3, 1));
    }

    #[test]
    fn reused_batch_does_not_grow_its_capacity() {
        let bytes = type1_packet(false);
        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
        decode_points(&bytes, &mut batch, &mut imu).unwrap();
        let capacity = batch.x.capacity();
        for _ in 0..100 {
            batch.clear();
            decode_points(&bytes, &mut batch, &mut imu).unwrap();
        }
        assert_eq!(batch.x.capacity(), capacity);
    }
}
