#![forbid(unsafe_code)]
//! Livox LiDAR driver — the sans-IO protocol core.
//!
//! Pure encode/decode over byte slices, in the manner of quinn-proto: no
//! sockets, clocks or threads. Decoders append to caller-owned buffers
//! ([`PointBatch`], `Vec<ImuSample>`) so a receive loop allocates nothing in
//! steady state, and every malformed input is a [`DecodeError`] naming its byte
//! offset. `shared/LIVOX.md` is the reference for every table implemented here.
//!
//! - [`sdk1`]: Mid-40/70-class point packets (data types 0–8, every timestamp
//!   type) and control frames (CRC-16/MCRF4XX seed 0x4C49, CRC-32 seed 0x564F580A).
//! - [`sdk2`]: Mid-360-class point/IMU packets (types 0, 1, 2, 3, 0x11),
//!   `udp_cnt` gap tracking, control frames (CRC-16/IBM-3740, CRC-32/ISO-HDLC)
//!   with discovery and the 0x0100/0x0101/0x0102 key-value commands.
//! - [`capture`]: pcap/pcapng captures in, pcap out; [`lvx`]: LVX v0/v1 and
//!   LVX2 recordings, replayed as the same wire packets; [`classify`] tells
//!   which protocol a datagram speaks from its own bytes.

pub mod accumulate;
pub mod capture;
pub mod crc;
pub mod emulator;
mod error;
pub mod lvx;
pub mod net;
mod points;
pub mod record;
pub mod replay;
pub mod sdk1;
pub mod sdk2;
pub mod session;

pub use error::DecodeError;

/// What a UDP payload is, judged from its own bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PacketKind {
    Sdk1Points(sdk1::DataType),
    Sdk2Points(sdk2::DataType),
    Sdk1Control,
    Sdk2Control,
    Unknown,
}

/// Classifies a datagram: SDK2 point packets carry version 0 and their own
/// length; SDK1 point packets version 5 and a whole number of points of their
/// type; control frames start with 0xAA and their protocol version (1 or 0).
pub fn classify(payload: &[u8]) -> PacketKind {
    let length_matches = |declared: usize| declared == payload.len();
    match payload {
        [0xAA, 1, a, b, ..] if length_matches(u16::from_le_bytes([*a, *b]) as usize) => PacketKind::Sdk1Control,
        [0xAA, 0, a, b, ..] if length_matches(u16::from_le_bytes([*a, *b]) as usize) => PacketKind::Sdk2Control,
        [0, a, b, ..]
            if payload.len() >= sdk2::POINT_HEADER_LEN && length_matches(u16::from_le_bytes([*a, *b]) as usize) =>
        {
            sdk2::DataType::from_u8(payload[10]).map_or(PacketKind::Unknown, PacketKind::Sdk2Points)
        }
        [sdk1::POINT_PACKET_VERSION, ..] if payload.len() > sdk1::POINT_HEADER_LEN => {
            match sdk1::DataType::from_u8(payload[9]) {
                Some(t) if (payload.len() - sdk1::POINT_HEADER_LEN) % t.point_size() == 0 => PacketKind::Sdk1Points(t),
                _ => PacketKind::Unknown,
            }
        }
        _ => PacketKind::Unknown,
    }
}
pub use points::{ImuSample, PointBatch, RawReturn, SensorTime, TimeBase, TimeJump, TimeTracker, TimedBatch};

#[cfg(test)]
pub(crate) mod tests {
    /// Bytes from a hex string as LIVOX.md writes frames.
    pub fn hex(s: &str) -> Vec<u8> {
        (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex")).collect()
    }
}
