//! Livox Viewer recordings (LIVOX.md C): LVX v0/v1 (SDK1 packets) and LVX2
//! (SDK2 packets), read into the same wire packets the live decoders take, so
//! replay and live data share one path. Writers exist for v1 and LVX2 (tests
//! and the emulator's recordings).

use crate::error::{DecodeError, Reader};
use crate::sdk1;
use crate::sdk2;

const SIGNATURE: &[u8; 10] = b"livox_tech";
const MAGIC: u32 = 0xAC0E_A767;

/// Which protocol the recorded packets speak.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    Sdk1,
    Sdk2,
}

/// A recording read into wire packets.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub protocol: Protocol,
    /// Format version as stored (v0: `1,0,0,0`, v1: `1,1,0,0`, LVX2: `2,0,0,0`).
    pub version: [u8; 4],
    pub device_count: usize,
    /// Wire packets, each decodable by `sdk1::decode_points` or
    /// `sdk2::decode_points` according to `protocol`.
    pub packets: Vec<Vec<u8>>,
}

fn check_signature(r: &Reader<'_>) -> Result<[u8; 4], DecodeError> {
    let signature = r.need(0, 16)?;
    if &signature[..10] != SIGNATURE {
        return Err(DecodeError::BadField { offset: 0, field: "signature", value: 0, expected: "\"livox_tech\"" });
    }
    let mut version = [0u8; 4];
    version.copy_from_slice(r.need(16, 4)?);
    Ok(version)
}

/// Reads an LVX (v0 or v1) or LVX2 file.
pub fn read_recording(bytes: &[u8]) -> Result<Recording, DecodeError> {
    let r = Reader::new(bytes);
    let version = check_signature(&r)?;
    match version {
        [2, ..] => read_lvx2(bytes, version),
        [1, 0, ..] => read_lvx(bytes, version, false),
        [1, 1, ..] => read_lvx(bytes, version, true),
        _ => Err(DecodeError::BadField {
            offset: 16,
            field: "version",
            value: u32::from_le_bytes(version) as u64,
            expected: "1.0, 1.1 (LVX) or 2.0 (LVX2)",
        }),
    }
}

/// Walks the frames of a recording: each frame header starts with
/// `current_offset u64, next_offset u64` (absolute); `body` gets each frame's
/// package area.
fn frames<'a>(
    bytes: &'a [u8],
    start: usize,
    header_len: usize,
    mut body: impl FnMut(&'a [u8], usize) -> Result<(), DecodeError>,
) -> Result<(), DecodeError> {
    let r = Reader::new(bytes);
    let mut o = start;
    while o < bytes.len() {
        let current = r.u64(o)? as usize;
        let next = r.u64(o + 8)? as usize;
        if current != o {
            return Err(DecodeError::BadField {
                offset: o,
                field: "frame current_offset",
                value: current as u64,
                expected: "the frame's own offset",
            });
        }
        if next <= o + header_len || next > bytes.len() {
            return Err(DecodeError::BadField {
                offset: o + 8,
                field: "frame next_offset",
                value: next as u64,
                expected: "after this frame, within the file",
            });
        }
        body(&bytes[o + header_len..next], o + header_len)?;
        o = next;
    }
    Ok(())
}

fn read_lvx(bytes: &[u8], version: [u8; 4], v1: bool) -> Result<Recording, DecodeError> {
    let r = Reader::new(bytes);
    if r.u32(20)? != MAGIC {
        // ROS1 does not check the magic; neither do we beyond reporting it, so
        // a file with a zero magic still plays. Only garbage is refused.
        if r.u32(20)? != 0 {
            return Err(DecodeError::BadField {
                offset: 20,
                field: "magic",
                value: r.u32(20)? as u64,
                expected: "0xAC0EA767",
            });
        }
    }
    let (count_at, info_len, frame_header) = if v1 { (28, 59, 24) } else { (24, 58, 32) };
    let device_count = r.u8(count_at)? as usize;
    let data_start = count_at + 1 + device_count * info_len;
    r.need(count_at + 1, device_count * info_len)?;
    let mut packets = Vec::new();
    frames(bytes, data_start, frame_header, |area, base| {
        let a = Reader::new(area);
        let mut o = 0;
        while o < area.len() {
            if v1 {
                // device_index u8 + a verbatim SDK1 packet whose length follows from its data type.
                let raw_type = a.u8(o + 10).map_err(|e| offset_by(e, base))?;
                let data_type = sdk1::DataType::from_u8(raw_type).ok_or(DecodeError::UnknownDataType {
                    offset: base + o + 10,
                    protocol: "LVX",
                    data_type: raw_type,
                })?;
                let len = sdk1::POINT_HEADER_LEN + data_type.points_per_packet() * data_type.point_size();
                packets.push(a.need(o + 1, len).map_err(|e| offset_by(e, base))?.to_vec());
                o += 1 + len;
            } else {
                // v0: device_index + 18-byte header + 100 × (f32 x, y, z m, refl u8).
                const LEN: usize = 19 + 100 * 13;
                let package = a.need(o, LEN).map_err(|e| offset_by(e, base))?;
                packets.push(lvx0_to_sdk1(package));
                o += LEN;
            }
        }
        Ok(())
    })?;
    Ok(Recording { protocol: Protocol::Sdk1, version, device_count, packets })
}

fn offset_by(e: DecodeError, base: usize) -> DecodeError {
    match e {
        DecodeError::Truncated { offset, needed, available } => {
            DecodeError::Truncated { offset: offset + base, needed, available }
        }
        DecodeError::BadField { offset, field, value, expected } => {
            DecodeError::BadField { offset: offset + base, field, value, expected }
        }
        other => other,
    }
}

/// An LVX v0 package (float metres) as an SDK1 type-0 packet (integer mm).
fn lvx0_to_sdk1(package: &[u8]) -> Vec<u8> {
    let mut out = package[1..19].to_vec();
    out[9] = sdk1::DataType::Cartesian as u8;
    for point in package[19..].chunks_exact(13) {
        for axis in 0..3 {
            let v =
                f32::from_le_bytes([point[4 * axis], point[4 * axis + 1], point[4 * axis + 2], point[4 * axis + 3]]);
            out.extend_from_slice(&((v * 1000.0).round() as i32).to_le_bytes());
        }
        out.push(point[12]);
    }
    out
}

fn read_lvx2(bytes: &[u8], version: [u8; 4]) -> Result<Recording, DecodeError> {
    let r = Reader::new(bytes);
    if r.u32(20)? != MAGIC {
        return Err(DecodeError::BadField {
            offset: 20,
            field: "magic",
            value: r.u32(20)? as u64,
            expected: "0xAC0EA767",
        });
    }
    let device_count = r.u8(28)? as usize;
    r.need(29, device_count * 63)?;
    let mut packets = Vec::new();
    frames(bytes, 29 + device_count * 63, 24, |area, base| {
        let a = Reader::new(area);
        let mut o = 0;
        while o < area.len() {
            let timestamp_type = a.u8(o + 6).map_err(|e| offset_by(e, base))?;
            let timestamp_ns = a.u64(o + 7).map_err(|e| offset_by(e, base))?;
            let udp_cnt = a.u16(o + 15).map_err(|e| offset_by(e, base))?;
            let raw_type = a.u8(o + 17).map_err(|e| offset_by(e, base))?;
            let length = a.u32(o + 18).map_err(|e| offset_by(e, base))? as usize;
            let frame_cnt = a.u8(o + 22).map_err(|e| offset_by(e, base))?;
            let data_type = match sdk2::DataType::from_u8(raw_type) {
                Some(t @ (sdk2::DataType::CartesianHigh | sdk2::DataType::CartesianLow)) => t,
                _ => {
                    return Err(DecodeError::UnknownDataType {
                        offset: base + o + 17,
                        protocol: "LVX2",
                        data_type: raw_type,
                    })
                }
            };
            if length % data_type.point_size() != 0 {
                return Err(DecodeError::BadField {
                    offset: base + o + 18,
                    field: "package length",
                    value: length as u64,
                    expected: "a whole number of points",
                });
            }
            let points = a.need(o + 27, length).map_err(|e| offset_by(e, base))?;
            // Rebuild the wire packet; time_interval is not recorded (0: all points share the package time).
            let header = sdk2::PointHeader {
                version: 0,
                length: 0,
                time_interval: 0,
                dot_num: (length / data_type.point_size()) as u16,
                udp_cnt,
                frame_cnt,
                data_type,
                time_type: timestamp_type,
                crc32: 0,
                timestamp_ns,
            };
            let mut packet = Vec::with_capacity(sdk2::POINT_HEADER_LEN + length);
            sdk2::encode_points(&header, points, false, &mut packet);
            packets.push(packet);
            o += 27 + length;
        }
        Ok(())
    })?;
    Ok(Recording { protocol: Protocol::Sdk2, version, device_count, packets })
}

fn header(version: [u8; 4], device_info: &[u8], device_count: u8, frame_duration: bool) -> Vec<u8> {
    let mut out = SIGNATURE.to_vec();
    out.resize(16, 0);
    out.extend_from_slice(&version);
    out.extend_from_slice(&MAGIC.to_le_bytes());
    if frame_duration {
        out.extend_from_slice(&50u32.to_le_bytes());
    }
    out.push(device_count);
    out.extend_from_slice(device_info);
    out
}

fn push_frames(out: &mut Vec<u8>, frames: &[Vec<u8>]) {
    for (index, body) in frames.iter().enumerate() {
        let current = out.len() as u64;
        let next = current + 24 + body.len() as u64;
        out.extend_from_slice(&current.to_le_bytes());
        out.extend_from_slice(&next.to_le_bytes());
        out.extend_from_slice(&(index as u64).to_le_bytes());
        out.extend_from_slice(body);
    }
}

/// Writes an LVX v1 file of one Mid-70 device; each inner slice is one frame of SDK1 packets.
pub fn write_lvx_v1(frames: &[Vec<Vec<u8>>]) -> Vec<u8> {
    let mut info = vec![0u8; 59];
    info[..14].copy_from_slice(b"3GGDJ6K0010019");
    info[33] = 6; // device_type Mid-70
    let mut out = header([1, 1, 0, 0], &info, 1, true);
    let bodies: Vec<Vec<u8>> = frames
        .iter()
        .map(|packets| packets.iter().flat_map(|p| std::iter::once(0u8).chain(p.iter().copied())).collect())
        .collect();
    push_frames(&mut out, &bodies);
    out
}

/// Writes an LVX2 file of one Mid-360 device from SDK2 point packets (types 1/2).
pub fn write_lvx2(frames: &[Vec<Vec<u8>>]) -> Result<Vec<u8>, DecodeError> {
    let mut info = vec![0u8; 63];
    info[..14].copy_from_slice(b"47MDL9F0050B16");
    info[37] = 9; // device_type Mid-360
    let mut out = header([2, 0, 0, 0], &info, 1, true);
    let mut bodies = Vec::new();
    for packets in frames {
        let mut body = Vec::new();
        for packet in packets {
            let mut scratch = crate::points::PointBatch::default();
            let mut imu = Vec::new();
            let h = sdk2::decode_points(packet, &mut scratch, &mut imu)?.header;
            let points = &packet[sdk2::POINT_HEADER_LEN..];
            body.push(0);
            body.extend_from_slice(&0u32.to_le_bytes());
            body.push(0);
            body.push(h.time_type);
            body.extend_from_slice(&h.timestamp_ns.to_le_bytes());
            body.extend_from_slice(&h.udp_cnt.to_le_bytes());
            body.push(h.data_type as u8);
            body.extend_from_slice(&(points.len() as u32).to_le_bytes());
            body.push(h.frame_cnt);
            body.extend_from_slice(&[0; 4]);
            body.extend_from_slice(points);
        }
        bodies.push(body);
    }
    push_frames(&mut out, &bodies);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::points::{PointBatch, RawReturn};

    fn returns() -> Vec<RawReturn> {
        (0..96).map(|i| RawReturn { xyz_mm: [5000 + i, 0, 100], reflectivity: 10, ..Default::default() }).collect()
    }

    fn sdk1_packet(t: u64) -> Vec<u8> {
        let mut out = Vec::new();
        sdk1::encode_points(&sdk1::PointHeader::extended_cartesian(t), &returns(), &[], &mut out);
        out
    }

    fn sdk2_packet(t: u64) -> Vec<u8> {
        let mut header = sdk2::PointHeader::cartesian_high(t as u16, t);
        header.time_interval = 0; // LVX2 does not record it
        let mut out = Vec::new();
        sdk2::encode_points(&header, &sdk2::cartesian_high_records(&returns()), false, &mut out);
        out
    }

    #[test]
    fn lvx_v1_round_trips_verbatim_packets() {
        let frames = vec![vec![sdk1_packet(1), sdk1_packet(2)], vec![sdk1_packet(3)]];
        let recording = read_recording(&write_lvx_v1(&frames)).unwrap();
        assert_eq!((recording.protocol, recording.device_count), (Protocol::Sdk1, 1));
        assert_eq!(recording.packets, frames.concat());
    }

    #[test]
    fn lvx2_round_trips_into_decodable_sdk2_packets() {
        let frames = vec![vec![sdk2_packet(10), sdk2_packet(11)]];
        let recording = read_recording(&write_lvx2(&frames).unwrap()).unwrap();
        assert_eq!(recording.protocol, Protocol::Sdk2);
        assert_eq!(recording.packets, frames.concat());
        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
        sdk2::decode_points(&recording.packets[1], &mut batch, &mut imu).unwrap();
        assert_eq!((batch.len(), batch.time_ns(0)), (96, 11));
    }

    #[test]
    fn lvx_v0_packages_become_sdk1_cartesian_packets() {
        let mut info = vec![0u8; 58];
        info[33] = 1;
        let mut out = header([1, 0, 0, 0], &info, 1, false);
        let mut package = vec![0u8, 5, 1, 1, 0, 0, 0, 0, 0, 0, 0, 9, 0, 0, 0, 0, 0, 0, 0];
        for i in 0..100 {
            for v in [1.5f32 + i as f32 * 0.001, -0.25, 2.0] {
                package.extend_from_slice(&v.to_le_bytes());
            }
            package.push(33);
        }
        let current = out.len() as u64;
        out.extend_from_slice(&current.to_le_bytes());
        out.extend_from_slice(&(current + 32 + package.len() as u64).to_le_bytes());
        out.extend_from_slice(&[0; 16]); // frame_index, packet_count
        out.extend_from_slice(&package);
        let recording = read_recording(&out).unwrap();
        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
        sdk1::decode_points(&recording.packets[0], 10_000, &mut batch, &mut imu).unwrap();
        assert_eq!(
            (batch.len(), batch.x[0], batch.y[0], batch.z[0], batch.reflectivity[0]),
            (100, 1.5, -0.25, 2.0, 33)
        );
    }

    #[test]
    fn rejects_broken_recordings_naming_the_offset() {
        let good = write_lvx_v1(&[vec![sdk1_packet(1)]]);
        assert!(matches!(
            read_recording(b"not a recording at all"),
            Err(DecodeError::Truncated { .. }) | Err(DecodeError::BadField { .. })
        ));
        let mut bad = good.clone();
        bad[0] = b'X';
        assert!(matches!(read_recording(&bad), Err(DecodeError::BadField { offset: 0, .. })));
        let frame_at = 29 + 59;
        let mut bad = good.clone();
        bad[frame_at + 10] = 0x7F; // next_offset beyond the file
        assert!(matches!(read_recording(&bad), Err(DecodeError::BadField { offset, .. }) if offset == frame_at + 8));
        assert!(matches!(read_recording(&good[..good.len() - 10]), Err(DecodeError::BadField { .. })));
    }
}
