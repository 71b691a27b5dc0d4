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

pub mod crc;
mod error;
mod points;
pub mod sdk1;
pub mod sdk2;

pub use error::DecodeError;
pub use points::{ImuSample, PointBatch, SensorTime, TimeBase};

#[cfg(test)]
pub(crate) mod tests {
    /// Bytes from a hex string as LIVOX.md writes frames.
    pub fn hex(s: &str) -> Vec<u8> {
        (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex")).collect()
    }
}
