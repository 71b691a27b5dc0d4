//! Typed decode errors: every one names the byte offset it was found at.

/// A malformed Livox datagram or recording.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("byte offset {offset}: truncated: {needed} bytes needed, {available} present")]
    Truncated { offset: usize, needed: usize, available: usize },
    #[error("byte offset {offset}: {field} is {value}, expected {expected}")]
    BadField { offset: usize, field: &'static str, value: u64, expected: &'static str },
    #[error("byte offset {offset}: unknown {protocol} data type {data_type}")]
    UnknownDataType { offset: usize, protocol: &'static str, data_type: u8 },
    #[error("byte offset {offset}: the length field says {declared} bytes, the datagram has {actual}")]
    LengthMismatch { offset: usize, declared: usize, actual: usize },
    #[error("byte offset {offset}: {which} mismatch: computed {computed:#x}, stored {stored:#x}")]
    Checksum { offset: usize, which: &'static str, computed: u32, stored: u32 },
}

/// Bounds-checked little-endian reads over a datagram; every failure is a
/// [`DecodeError::Truncated`] at the offset of the field.
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Self { bytes }
    }

    pub(crate) fn need(&self, offset: usize, len: usize) -> Result<&'a [u8], DecodeError> {
        self.bytes.get(offset..offset.saturating_add(len)).ok_or(DecodeError::Truncated {
            offset,
            needed: len,
            available: self.bytes.len().saturating_sub(offset),
        })
    }

    pub(crate) fn u8(&self, offset: usize) -> Result<u8, DecodeError> {
        Ok(self.need(offset, 1)?[0])
    }

    pub(crate) fn u16(&self, offset: usize) -> Result<u16, DecodeError> {
        let b = self.need(offset, 2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    pub(crate) fn u32(&self, offset: usize) -> Result<u32, DecodeError> {
        let b = self.need(offset, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    pub(crate) fn i32(&self, offset: usize) -> Result<i32, DecodeError> {
        Ok(self.u32(offset)? as i32)
    }

    pub(crate) fn i16(&self, offset: usize) -> Result<i16, DecodeError> {
        Ok(self.u16(offset)? as i16)
    }

    pub(crate) fn u64(&self, offset: usize) -> Result<u64, DecodeError> {
        let b = self.need(offset, 8)?;
        Ok(u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
    }

    pub(crate) fn f32(&self, offset: usize) -> Result<f32, DecodeError> {
        Ok(f32::from_bits(self.u32(offset)?))
    }
}
