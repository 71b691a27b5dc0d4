//! Motion-JPEG frames as UVC cameras send them.
//!
//! A UVC camera's MJPEG frame is a baseline JPEG that usually leaves out its
//! Huffman tables (DHT): the USB video class specifies that the tables of
//! ITU-T T.81 Annex K are implied. General JPEG decoders (zune-jpeg inside the
//! `image` crate among them) refuse such a frame, so before decoding we insert
//! the Annex K tables when the frame defines none, the same repair ffmpeg and
//! libjpeg-turbo's MJPEG paths make.
#![forbid(unsafe_code)]

use crate::error::PixelError;
use image::RgbImage;

/// Decodes one MJPEG frame to RGB, supplying the implied Huffman tables if absent.
pub fn decode(data: &[u8]) -> Result<RgbImage, PixelError> {
    let repaired;
    let bytes = if defines_huffman_tables(data)? {
        data
    } else {
        repaired = with_default_huffman_tables(data)?;
        &repaired
    };
    image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
        .map(|image| image.to_rgb8())
        .map_err(|err| PixelError::Mjpeg(err.to_string()))
}

/// Walks the marker segments up to the start of scan; true when a DHT is among them.
fn defines_huffman_tables(data: &[u8]) -> Result<bool, PixelError> {
    Ok(scan_start(data)?.1)
}

/// Byte offset of the SOS marker, and whether a DHT segment came before it.
fn scan_start(data: &[u8]) -> Result<(usize, bool), PixelError> {
    if data.len() < 4 || data[0] != 0xFF || data[1] != 0xD8 {
        return Err(PixelError::Mjpeg("frame does not start with a JPEG SOI marker (FF D8)".into()));
    }
    let mut offset = 2;
    let mut has_dht = false;
    loop {
        let (Some(&ff), Some(&marker)) = (data.get(offset), data.get(offset + 1)) else {
            return Err(PixelError::Mjpeg(format!("frame ends at byte {offset} before its start of scan")));
        };
        if ff != 0xFF {
            return Err(PixelError::Mjpeg(format!("expected a marker at byte {offset}, found {ff:#04x}")));
        }
        match marker {
            0xDA => return Ok((offset, has_dht)),
            // Fill bytes and parameterless markers carry no length.
            0xFF => offset += 1,
            0x01 | 0xD0..=0xD7 => offset += 2,
            _ => {
                let Some(len) = data.get(offset + 2..offset + 4).map(|b| usize::from(u16::from_be_bytes([b[0], b[1]])))
                else {
                    return Err(PixelError::Mjpeg(format!("segment at byte {offset} is cut short")));
                };
                if len < 2 {
                    return Err(PixelError::Mjpeg(format!("segment at byte {offset} declares length {len}")));
                }
                has_dht |= marker == 0xC4;
                offset += 2 + len;
            }
        }
    }
}

/// A copy of `data` with the Annex K DHT segment inserted right before the scan.
fn with_default_huffman_tables(data: &[u8]) -> Result<Vec<u8>, PixelError> {
    let (sos, _) = scan_start(data)?;
    let tables = [
        (0x00, &LUMA_DC_CODE_LENGTHS, &LUMA_DC_VALUES[..]),
        (0x10, &LUMA_AC_CODE_LENGTHS, &LUMA_AC_VALUES[..]),
        (0x01, &CHROMA_DC_CODE_LENGTHS, &CHROMA_DC_VALUES[..]),
        (0x11, &CHROMA_AC_CODE_LENGTHS, &CHROMA_AC_VALUES[..]),
    ];
    let body: usize = tables.iter().map(|(_, lengths, values)| 1 + lengths.len() + values.len()).sum();
    let mut out = Vec::with_capacity(data.len() + body + 4);
    out.extend_from_slice(&data[..sos]);
    out.extend_from_slice(&[0xFF, 0xC4]);
    out.extend_from_slice(&u16::try_from(body + 2).unwrap_or(u16::MAX).to_be_bytes());
    for (class_and_id, lengths, values) in tables {
        out.push(class_and_id);
        out.extend_from_slice(lengths);
        out.extend_from_slice(values);
    }
    out.extend_from_slice(&data[sos..]);
    Ok(out)
}

// ITU-T T.81 Annex K.3 tables (K.3–K.6), the ones UVC MJPEG implies.
const LUMA_DC_CODE_LENGTHS: [u8; 16] = [
    0x00, 0x01, 0x05, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
];
const LUMA_DC_VALUES: [u8; 12] = [
    0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0B,
];
const CHROMA_DC_CODE_LENGTHS: [u8; 16] = [
    0x00, 0x03, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00,
];
const CHROMA_DC_VALUES: [u8; 12] = [
    0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0B,
];
const LUMA_AC_CODE_LENGTHS: [u8; 16] = [
    0x00, 0x02, 0x01, 0x03, 0x03, 0x02, 0x04, 0x03, 0x05, 0x05, 0x04, 0x04, 0x00, 0x00, 0x01, 0x7D,
];
const LUMA_AC_VALUES: [u8; 162] = [
    0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61, 0x07,
    0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xA1, 0x08, 0x23, 0x42, 0xB1, 0xC1, 0x15, 0x52, 0xD1, 0xF0,
    0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0A, 0x16, 0x17, 0x18, 0x19, 0x1A, 0x25, 0x26, 0x27, 0x28,
    0x29, 0x2A, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49,
    0x4A, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5A, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69,
    0x6A, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7A, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89,
    0x8A, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9A, 0xA2, 0xA3, 0xA4, 0xA5, 0xA6, 0xA7,
    0xA8, 0xA9, 0xAA, 0xB2, 0xB3, 0xB4, 0xB5, 0xB6, 0xB7, 0xB8, 0xB9, 0xBA, 0xC2, 0xC3, 0xC4, 0xC5,
    0xC6, 0xC7, 0xC8, 0xC9, 0xCA, 0xD2, 0xD3, 0xD4, 0xD5, 0xD6, 0xD7, 0xD8, 0xD9, 0xDA, 0xE1, 0xE2,
    0xE3, 0xE4, 0xE5, 0xE6, 0xE7, 0xE8, 0xE9, 0xEA, 0xF1, 0xF2, 0xF3, 0xF4, 0xF5, 0xF6, 0xF7, 0xF8,
    0xF9, 0xFA,
];
const CHROMA_AC_CODE_LENGTHS: [u8; 16] = [
    0x00, 0x02, 0x01, 0x02, 0x04, 0x04, 0x03, 0x04, 0x07, 0x05, 0x04, 0x04, 0x00, 0x01, 0x02, 0x77,
];
const CHROMA_AC_VALUES: [u8; 162] = [
    0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61, 0x71,
    0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xA1, 0xB1, 0xC1, 0x09, 0x23, 0x33, 0x52, 0xF0,
    0x15, 0x62, 0x72, 0xD1, 0x0A, 0x16, 0x24, 0x34, 0xE1, 0x25, 0xF1, 0x17, 0x18, 0x19, 0x1A, 0x26,
    0x27, 0x28, 0x29, 0x2A, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48,
    0x49, 0x4A, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5A, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68,
    0x69, 0x6A, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7A, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87,
    0x88, 0x89, 0x8A, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9A, 0xA2, 0xA3, 0xA4, 0xA5,
    0xA6, 0xA7, 0xA8, 0xA9, 0xAA, 0xB2, 0xB3, 0xB4, 0xB5, 0xB6, 0xB7, 0xB8, 0xB9, 0xBA, 0xC2, 0xC3,
    0xC4, 0xC5, 0xC6, 0xC7, 0xC8, 0xC9, 0xCA, 0xD2, 0xD3, 0xD4, 0xD5, 0xD6, 0xD7, 0xD8, 0xD9, 0xDA,
    0xE2, 0xE3, 0xE4, 0xE5, 0xE6, 0xE7, 0xE8, 0xE9, 0xEA, 0xF2, 0xF3, 0xF4, 0xF5, 0xF6, 0xF7, 0xF8,
    0xF9, 0xFA,
];

#[cfg(test)]
mod tests {
    use super::*;

    fn encoded(image: &RgbImage) -> Vec<u8> {
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90).encode_image(image).unwrap();
        jpeg
    }

    fn pattern() -> RgbImage {
        RgbImage::from_fn(64, 48, |x, y| image::Rgb([(x * 4) as u8, (y * 5) as u8, 128]))
    }

    #[test]
    fn frame_without_huffman_tables_decodes_like_the_complete_one() {
        let full = encoded(&pattern());
        let uvc = crate::v4l2::fake::encode_uvc_mjpeg(&pattern());
        assert!(!defines_huffman_tables(&uvc).unwrap());
        // The `image` crate alone refuses the UVC frame: the repair is needed.
        assert!(image::load_from_memory_with_format(&uvc, image::ImageFormat::Jpeg).is_err());
        let reference = image::load_from_memory_with_format(&full, image::ImageFormat::Jpeg).unwrap().to_rgb8();
        assert_eq!(decode(&uvc).unwrap(), reference);
        assert_eq!(decode(&full).unwrap(), reference);
    }

    #[test]
    fn decoded_frame_is_close_to_the_source() {
        let source = pattern();
        let decoded = decode(&encoded(&source)).unwrap();
        let worst = source.as_raw().iter().zip(decoded.as_raw()).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
        assert!(worst <= 12, "JPEG at quality 90 differs by {worst}");
    }

    #[test]
    fn broken_frames_are_errors_naming_the_offset() {
        assert!(decode(b"not a jpeg").unwrap_err().to_string().contains("SOI"));
        let full = encoded(&pattern());
        let err = decode(&full[..40]).unwrap_err().to_string();
        assert!(err.contains("byte"), "{err}");
        let mut bad = full.clone();
        bad[2] = 0x12;
        assert!(decode(&bad).unwrap_err().to_string().contains("byte 2"));
    }
}
