//! The four checksums of the Livox control protocols (LIVOX.md A.3, B.4),
//! as `crc` crate algorithms so they are table-driven and shared.

use crc::{Algorithm, Crc, CRC_16_IBM_3740, CRC_32_ISO_HDLC};

/// SDK1 header checksum: CRC-16/MCRF4XX (reflected poly 0x1021, xorout 0)
/// with the Livox register seed 0x4C49. The `crc` crate takes `init` in
/// unreflected form, so the seed is given bit-reversed.
pub const SDK1_CRC16: Algorithm<u16> = Algorithm {
    width: 16,
    poly: 0x1021,
    init: 0x4C49u16.reverse_bits(),
    refin: true,
    refout: true,
    xorout: 0x0000,
    check: 0,
    residue: 0x0000,
};

/// SDK1 frame checksum: reflected CRC-32 (poly 0x04C11DB7, xorout 0xFFFFFFFF)
/// whose register starts at seed 0x564F580A ^ 0xFFFFFFFF (crcmod's
/// `initCrc = 0x564F580A`), again bit-reversed for the `crc` crate.
pub const SDK1_CRC32: Algorithm<u32> = Algorithm {
    width: 32,
    poly: 0x04C1_1DB7,
    init: (0x564F_580Au32 ^ 0xFFFF_FFFF).reverse_bits(),
    refin: true,
    refout: true,
    xorout: 0xFFFF_FFFF,
    check: 0,
    residue: 0x0000_0000,
};

static SDK1_16: Crc<u16> = Crc::<u16>::new(&SDK1_CRC16);
static SDK1_32: Crc<u32> = Crc::<u32>::new(&SDK1_CRC32);
/// SDK2: CRC-16/CCITT-FALSE (IBM-3740) over the header, zlib CRC-32 over the data.
static SDK2_16: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);
static SDK2_32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

pub fn sdk1_crc16(bytes: &[u8]) -> u16 {
    SDK1_16.checksum(bytes)
}

pub fn sdk1_crc32(bytes: &[u8]) -> u32 {
    SDK1_32.checksum(bytes)
}

pub fn sdk2_crc16(bytes: &[u8]) -> u16 {
    SDK2_16.checksum(bytes)
}

pub fn sdk2_crc32(bytes: &[u8]) -> u32 {
    SDK2_32.checksum(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::hex;

    /// Checks both CRCs of an SDK1 frame as LIVOX.md quotes it.
    fn check_sdk1(frame: &str) {
        let bytes = hex(frame);
        let n = bytes.len();
        assert_eq!(sdk1_crc16(&bytes[..7]).to_le_bytes(), [bytes[7], bytes[8]], "crc16 of {frame}");
        assert_eq!(sdk1_crc32(&bytes[..n - 4]).to_le_bytes(), bytes[n - 4..], "crc32 of {frame}");
    }

    #[test]
    fn sdk1_vectors_match_livox_md() {
        check_sdk1("AA011000000000B80901060001B5A043"); // real frame: set return mode
        check_sdk1("aa010f00000100dcce00031460c637"); // heartbeat seq 1
        check_sdk1("aa011000000200083a00040150c39562"); // start sampling seq 2
    }

    #[test]
    fn sdk2_vectors_match_livox_md() {
        assert_eq!(sdk2_crc16(b"123456789"), 0x29B1);
        let discovery = hex("aa0018000100000000000000000000000000a91f00000000");
        assert_eq!(sdk2_crc16(&discovery[..18]).to_le_bytes(), [discovery[18], discovery[19]]);
    }
}
