//! Captures of Livox UDP traffic: classic pcap and pcapng (a `tcpdump` of the
//! sensor), read into UDP datagrams with their capture time; and a classic pcap
//! writer for recording. Link types: Ethernet (optionally 802.1Q-tagged),
//! raw IPv4, Linux cooked (SLL, SLL2). IPv4 only (Livox sensors speak IPv4);
//! IP fragments are skipped and counted.

use crate::error::{DecodeError, Reader};

/// One UDP datagram from a capture.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Datagram {
    /// Capture time (ns since the Unix epoch, the capturing host's clock).
    pub capture_ns: u64,
    pub source: ([u8; 4], u16),
    pub destination: ([u8; 4], u16),
    pub payload: Vec<u8>,
}

/// What a capture held besides its UDP datagrams.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CaptureStats {
    pub frames: usize,
    pub udp: usize,
    /// Frames that were not IPv4/UDP, or were IP fragments.
    pub skipped: usize,
}

const LINK_ETHERNET: u32 = 1;
const LINK_RAW: u32 = 101;
const LINK_LINUX_SLL: u32 = 113;
const LINK_RAW_IPV4: u32 = 228;
const LINK_LINUX_SLL2: u32 = 276;

/// Reads a classic pcap or pcapng capture.
pub fn read_capture(bytes: &[u8]) -> Result<(Vec<Datagram>, CaptureStats), DecodeError> {
    let r = Reader::new(bytes);
    match r.u32(0)? {
        0xA1B2_C3D4 | 0xA1B2_3C4D => read_pcap(bytes),
        0x0A0D_0D0A => read_pcapng(bytes),
        0xD4C3_B2A1 | 0x4D3C_B2A1 => Err(DecodeError::BadField {
            offset: 0,
            field: "pcap magic",
            value: 0xD4C3_B2A1,
            expected: "a little-endian capture (big-endian pcap is not supported)",
        }),
        other => Err(DecodeError::BadField {
            offset: 0,
            field: "capture magic",
            value: other as u64,
            expected: "pcap (a1b2c3d4 / a1b23c4d) or pcapng (0a0d0d0a)",
        }),
    }
}

fn read_pcap(bytes: &[u8]) -> Result<(Vec<Datagram>, CaptureStats), DecodeError> {
    let r = Reader::new(bytes);
    let nanosecond = r.u32(0)? == 0xA1B2_3C4D;
    let link = r.u32(20)?;
    let mut out = Vec::new();
    let mut stats = CaptureStats::default();
    let mut o = 24;
    while o < bytes.len() {
        let (seconds, fraction, captured) = (r.u32(o)? as u64, r.u32(o + 4)? as u64, r.u32(o + 8)? as usize);
        let frame = r.need(o + 16, captured)?;
        let capture_ns = seconds * 1_000_000_000 + if nanosecond { fraction } else { fraction * 1_000 };
        stats.frames += 1;
        push_frame(link, frame, capture_ns, &mut out, &mut stats);
        o += 16 + captured;
    }
    Ok((out, stats))
}

fn read_pcapng(bytes: &[u8]) -> Result<(Vec<Datagram>, CaptureStats), DecodeError> {
    let r = Reader::new(bytes);
    let mut out = Vec::new();
    let mut stats = CaptureStats::default();
    let mut links: Vec<(u32, u64)> = Vec::new(); // link type, ticks per second
    let mut o = 0;
    while o < bytes.len() {
        let (kind, length) = (r.u32(o)?, r.u32(o + 4)? as usize);
        if length < 12 || length % 4 != 0 {
            return Err(DecodeError::BadField {
                offset: o + 4,
                field: "pcapng block length",
                value: length as u64,
                expected: "a multiple of 4, at least 12",
            });
        }
        let block = r.need(o, length)?;
        match kind {
            0x0A0D_0D0A => {
                if Reader::new(block).u32(8)? != 0x1A2B_3C4D {
                    return Err(DecodeError::BadField {
                        offset: o + 8,
                        field: "byte-order magic",
                        value: 0,
                        expected: "little-endian 1a2b3c4d",
                    });
                }
                links.clear();
            }
            0x0000_0001 => {
                let b = Reader::new(block);
                links.push((b.u16(8)? as u32, interface_resolution(block)));
            }
            0x0000_0006 => {
                let b = Reader::new(block);
                let interface = b.u32(8)? as usize;
                let &(link, per_second) = links.get(interface).ok_or(DecodeError::BadField {
                    offset: o + 8,
                    field: "interface id",
                    value: interface as u64,
                    expected: "a declared interface",
                })?;
                let ticks = ((b.u32(12)? as u64) << 32) | b.u32(16)? as u64;
                let captured = b.u32(20)? as usize;
                let frame = b.need(28, captured).map_err(|_| DecodeError::Truncated {
                    offset: o + 28,
                    needed: captured,
                    available: length.saturating_sub(28),
                })?;
                let capture_ns = (ticks as u128 * 1_000_000_000 / per_second.max(1) as u128) as u64;
                stats.frames += 1;
                push_frame(link, frame, capture_ns, &mut out, &mut stats);
            }
            _ => {}
        }
        o += length;
    }
    Ok((out, stats))
}

/// Ticks per second of an interface (option `if_tsresol`, default µs).
fn interface_resolution(block: &[u8]) -> u64 {
    let r = Reader::new(block);
    let mut o = 16;
    while o + 4 <= block.len().saturating_sub(4) {
        let (Ok(code), Ok(len)) = (r.u16(o), r.u16(o + 2)) else { break };
        if code == 0 {
            break;
        }
        if code == 9 && len >= 1 {
            if let Ok(v) = r.u8(o + 4) {
                return if v & 0x80 == 0 { 10u64.saturating_pow(v as u32) } else { 1u64 << (v & 0x7F).min(63) };
            }
        }
        o += 4 + (len as usize).div_ceil(4) * 4;
    }
    1_000_000
}

/// Unwraps link, IPv4 and UDP; anything else is counted as skipped.
fn push_frame(link: u32, frame: &[u8], capture_ns: u64, out: &mut Vec<Datagram>, stats: &mut CaptureStats) {
    let ip = match link {
        LINK_ETHERNET => {
            let mut o = 12;
            let mut ethertype = frame.get(12..14).map(|b| u16::from_be_bytes([b[0], b[1]]));
            if ethertype == Some(0x8100) {
                o = 16;
                ethertype = frame.get(16..18).map(|b| u16::from_be_bytes([b[0], b[1]]));
            }
            (ethertype == Some(0x0800)).then(|| frame.get(o + 2..)).flatten()
        }
        LINK_RAW | LINK_RAW_IPV4 => Some(frame),
        LINK_LINUX_SLL => (frame.get(14..16) == Some(&[0x08, 0x00])).then(|| frame.get(16..)).flatten(),
        LINK_LINUX_SLL2 => (frame.get(0..2) == Some(&[0x08, 0x00])).then(|| frame.get(20..)).flatten(),
        _ => None,
    };
    match ip.and_then(udp_in_ipv4) {
        Some((source, destination, payload)) => {
            stats.udp += 1;
            out.push(Datagram { capture_ns, source, destination, payload: payload.to_vec() });
        }
        None => stats.skipped += 1,
    }
}

type Endpoint = ([u8; 4], u16);

fn udp_in_ipv4(ip: &[u8]) -> Option<(Endpoint, Endpoint, &[u8])> {
    let (&first, _) = ip.split_first()?;
    if first >> 4 != 4 || *ip.get(9)? != 17 {
        return None;
    }
    let flags_fragment = u16::from_be_bytes([*ip.get(6)?, *ip.get(7)?]);
    if flags_fragment & 0x3FFF != 0 {
        return None; // a fragment (more-fragments bit or non-zero offset)
    }
    let header = ((first & 0x0F) as usize) * 4;
    let total = (u16::from_be_bytes([*ip.get(2)?, *ip.get(3)?]) as usize).min(ip.len());
    let udp = ip.get(header..total)?;
    let udp_len = u16::from_be_bytes([*udp.get(4)?, *udp.get(5)?]) as usize;
    let payload = udp.get(8..udp_len.min(udp.len()))?;
    let addr = |o: usize| -> Option<[u8; 4]> { Some([*ip.get(o)?, *ip.get(o + 1)?, *ip.get(o + 2)?, *ip.get(o + 3)?]) };
    let source = (addr(12)?, u16::from_be_bytes([udp[0], udp[1]]));
    let destination = (addr(16)?, u16::from_be_bytes([udp[2], udp[3]]));
    Some((source, destination, payload))
}

/// Writes datagrams as a classic nanosecond pcap of raw IPv4 (link type 228),
/// as the recorder stores live traffic.
pub fn write_pcap(datagrams: &[Datagram]) -> Vec<u8> {
    let mut out = pcap_header();
    for d in datagrams {
        append_pcap_record(d, &mut out);
    }
    out
}

/// The global header of [`write_pcap`]'s format: a recorder writes it once, then records.
pub fn pcap_header() -> Vec<u8> {
    let mut out = 0xA1B2_3C4Du32.to_le_bytes().to_vec();
    out.extend_from_slice(&2u16.to_le_bytes());
    out.extend_from_slice(&4u16.to_le_bytes());
    out.extend_from_slice(&[0; 8]);
    out.extend_from_slice(&65_535u32.to_le_bytes());
    out.extend_from_slice(&LINK_RAW_IPV4.to_le_bytes());
    out
}

/// Appends one datagram as a pcap record (an IPv4 + UDP packet).
pub fn append_pcap_record(d: &Datagram, out: &mut Vec<u8>) {
    let udp_len = 8 + d.payload.len();
    let total = 20 + udp_len;
    let mut ip = vec![0x45, 0, 0, 0, 0, 0, 0x40, 0, 64, 17, 0, 0];
    ip[2..4].copy_from_slice(&(total as u16).to_be_bytes());
    ip.extend_from_slice(&d.source.0);
    ip.extend_from_slice(&d.destination.0);
    let checksum = ipv4_checksum(&ip);
    ip[10..12].copy_from_slice(&checksum.to_be_bytes());
    ip.extend_from_slice(&d.source.1.to_be_bytes());
    ip.extend_from_slice(&d.destination.1.to_be_bytes());
    ip.extend_from_slice(&(udp_len as u16).to_be_bytes());
    ip.extend_from_slice(&[0, 0]); // UDP checksum optional in IPv4
    ip.extend_from_slice(&d.payload);
    out.extend_from_slice(&((d.capture_ns / 1_000_000_000) as u32).to_le_bytes());
    out.extend_from_slice(&((d.capture_ns % 1_000_000_000) as u32).to_le_bytes());
    out.extend_from_slice(&(ip.len() as u32).to_le_bytes());
    out.extend_from_slice(&(ip.len() as u32).to_le_bytes());
    out.extend_from_slice(&ip);
}

fn ipv4_checksum(header: &[u8]) -> u16 {
    let mut sum: u32 = header.chunks(2).map(|c| u16::from_be_bytes([c[0], *c.get(1).unwrap_or(&0)]) as u32).sum();
    while sum > 0xFFFF {
        sum = (sum & 0xFFFF) + (sum >> 16);
    }
    !(sum as u16)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<Datagram> {
        (0..3)
            .map(|i| Datagram {
                capture_ns: 1_700_000_000_123_456_789 + i * 480_000,
                source: ([192, 168, 1, 116], 56300),
                destination: ([192, 168, 1, 50], 56301),
                payload: vec![i as u8; 40 + i as usize],
            })
            .collect()
    }

    #[test]
    fn pcap_round_trips() {
        let (read, stats) = read_capture(&write_pcap(&sample())).unwrap();
        assert_eq!(read, sample());
        assert_eq!(stats, CaptureStats { frames: 3, udp: 3, skipped: 0 });
    }

    #[test]
    fn reads_ethernet_and_vlan_frames_and_microsecond_pcap() {
        // Re-wrap the raw-IP records of the nanosecond pcap into an Ethernet µs pcap.
        let raw = write_pcap(&sample());
        let mut out = Vec::new();
        out.extend_from_slice(&0xA1B2_C3D4u32.to_le_bytes());
        out.extend_from_slice(&raw[4..20]);
        out.extend_from_slice(&LINK_ETHERNET.to_le_bytes());
        let mut o = 24;
        let mut vlan = false;
        while o < raw.len() {
            let len = u32::from_le_bytes(raw[o + 8..o + 12].try_into().unwrap()) as usize;
            let mut frame = vec![0u8; 12];
            if vlan {
                frame.extend_from_slice(&[0x81, 0x00, 0x00, 0x05]);
            }
            frame.extend_from_slice(&[0x08, 0x00]);
            frame.extend_from_slice(&raw[o + 16..o + 16 + len]);
            let ns = u32::from_le_bytes(raw[o + 4..o + 8].try_into().unwrap());
            out.extend_from_slice(&raw[o..o + 4]);
            out.extend_from_slice(&(ns / 1000).to_le_bytes());
            out.extend_from_slice(&(frame.len() as u32).to_le_bytes());
            out.extend_from_slice(&(frame.len() as u32).to_le_bytes());
            out.extend_from_slice(&frame);
            o += 16 + len;
            vlan = !vlan;
        }
        let (read, stats) = read_capture(&out).unwrap();
        assert_eq!(stats.udp, 3);
        assert_eq!(read[1].payload, sample()[1].payload);
        assert_eq!(read[0].capture_ns, sample()[0].capture_ns / 1000 * 1000);
    }

    #[test]
    fn reads_pcapng() {
        let mut out = Vec::new();
        let block = |kind: u32, body: &[u8], out: &mut Vec<u8>| {
            let len = 12 + body.len().div_ceil(4) * 4;
            out.extend_from_slice(&kind.to_le_bytes());
            out.extend_from_slice(&(len as u32).to_le_bytes());
            out.extend_from_slice(body);
            out.resize(out.len() + (len - 12 - body.len()), 0);
            out.extend_from_slice(&(len as u32).to_le_bytes());
        };
        let mut shb = 0x1A2B_3C4Du32.to_le_bytes().to_vec();
        shb.extend_from_slice(&[1, 0, 0, 0]);
        shb.extend_from_slice(&u64::MAX.to_le_bytes());
        block(0x0A0D_0D0A, &shb, &mut out);
        let mut idb = (LINK_RAW_IPV4 as u16).to_le_bytes().to_vec();
        idb.extend_from_slice(&[0, 0, 0, 0, 0, 0]);
        idb.extend_from_slice(&[9, 0, 1, 0, 9, 0, 0, 0, 0, 0, 0, 0]); // if_tsresol = 10^-9, end of options
        block(1, &idb, &mut out);
        let raw = write_pcap(&sample()[..1]);
        let packet = &raw[40..];
        let ns = sample()[0].capture_ns;
        let mut epb = 0u32.to_le_bytes().to_vec();
        epb.extend_from_slice(&((ns >> 32) as u32).to_le_bytes());
        epb.extend_from_slice(&(ns as u32).to_le_bytes());
        epb.extend_from_slice(&(packet.len() as u32).to_le_bytes());
        epb.extend_from_slice(&(packet.len() as u32).to_le_bytes());
        epb.extend_from_slice(packet);
        block(6, &epb, &mut out);
        let (read, _) = read_capture(&out).unwrap();
        assert_eq!(read, sample()[..1].to_vec());
    }

    #[test]
    fn rejects_truncated_and_unknown_captures() {
        let bytes = write_pcap(&sample());
        assert!(matches!(read_capture(&bytes[..bytes.len() - 3]), Err(DecodeError::Truncated { .. })));
        assert!(matches!(read_capture(b"GIF89a.."), Err(DecodeError::BadField { offset: 0, .. })));
        assert!(
            matches!(read_capture(&[0xA1, 0xB2, 0xC3, 0xD4]), Err(DecodeError::BadField { offset: 0, .. })),
            "big-endian pcap"
        );
    }
}
