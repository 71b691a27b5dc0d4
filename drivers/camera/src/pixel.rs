//! Native pixel formats and their conversion to RGB8.
//!
//! Cameras deliver what their sensor pipeline makes: packed 4:2:2 YUV (YUYV,
//! UYVY), planar 4:2:0 (NV12), raw Bayer mosaics, grey, packed RGB/BGR, or
//! Motion-JPEG. Everything downstream (the LIP comparison, segmentation) wants
//! RGB8, so each source converts once, right after the driver hands over a buffer.
//!
//! YUV is ITU-R BT.601 limited range ("studio swing", Y 16–235, Cb/Cr 16–240),
//! the encoding UVC cameras and V4L2's default `V4L2_YCBCR_ENC_601` use, in the
//! usual 8-bit fixed-point form. Bayer mosaics are demosaiced bilinearly: each
//! missing channel is the mean of the 3×3 neighbours that carry it, which is
//! exactly the classic bilinear kernel and degrades gracefully at the borders.
#![forbid(unsafe_code)]

use std::fmt;
use std::str::FromStr;

use image::RgbImage;

use crate::error::PixelError;
use crate::mjpeg;

/// The colour filter layout of a Bayer sensor, named by its top-left 2×2 block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BayerPattern {
    Rggb,
    Bggr,
    Grbg,
    Gbrg,
}

impl BayerPattern {
    /// The channel (0 = R, 1 = G, 2 = B) sampled at pixel (x, y).
    pub fn channel_at(self, x: usize, y: usize) -> usize {
        let block = match self {
            Self::Rggb => [[0, 1], [1, 2]],
            Self::Bggr => [[2, 1], [1, 0]],
            Self::Grbg => [[1, 0], [2, 1]],
            Self::Gbrg => [[1, 2], [0, 1]],
        };
        block[y % 2][x % 2]
    }
}

/// A native pixel format, as V4L2 (by FourCC) and GenICam (by PFNC name) report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    /// Packed R, G, B (V4L2 `RGB3`, GenICam `RGB8`).
    Rgb24,
    /// Packed B, G, R (V4L2 `BGR3`, GenICam `BGR8`).
    Bgr24,
    /// 8-bit luminance (V4L2 `GREY`, GenICam `Mono8`).
    Grey,
    /// Packed 4:2:2, Y0 Cb Y1 Cr (V4L2 `YUYV`, GenICam `YUV422_8`).
    Yuyv,
    /// Packed 4:2:2, Cb Y0 Cr Y1 (V4L2 `UYVY`, GenICam `YUV422_8_UYVY`).
    Uyvy,
    /// Planar 4:2:0: a Y plane, then one interleaved Cb Cr plane at half resolution.
    Nv12,
    /// 8-bit raw Bayer mosaic.
    Bayer(BayerPattern),
    /// Motion-JPEG, one baseline JPEG per frame.
    Mjpeg,
}

impl PixelFormat {
    /// Every format the converters handle, in the order a V4L2 source prefers them:
    /// cheap, lossless conversions first, MJPEG (lossy, costly to decode) last.
    pub const ALL: [PixelFormat; 11] = [
        Self::Rgb24,
        Self::Bgr24,
        Self::Yuyv,
        Self::Uyvy,
        Self::Nv12,
        Self::Bayer(BayerPattern::Rggb),
        Self::Bayer(BayerPattern::Bggr),
        Self::Bayer(BayerPattern::Grbg),
        Self::Bayer(BayerPattern::Gbrg),
        Self::Grey,
        Self::Mjpeg,
    ];

    /// The V4L2 FourCC.
    pub fn fourcc(self) -> [u8; 4] {
        *match self {
            Self::Rgb24 => b"RGB3",
            Self::Bgr24 => b"BGR3",
            Self::Grey => b"GREY",
            Self::Yuyv => b"YUYV",
            Self::Uyvy => b"UYVY",
            Self::Nv12 => b"NV12",
            Self::Bayer(BayerPattern::Rggb) => b"RGGB",
            Self::Bayer(BayerPattern::Bggr) => b"BA81",
            Self::Bayer(BayerPattern::Grbg) => b"GRBG",
            Self::Bayer(BayerPattern::Gbrg) => b"GBRG",
            Self::Mjpeg => b"MJPG",
        }
    }

    /// The format behind a V4L2 FourCC, if the converters handle it.
    pub fn from_fourcc(fourcc: [u8; 4]) -> Option<Self> {
        Self::ALL.into_iter().find(|format| format.fourcc() == fourcc)
    }

    /// The GenICam PFNC name.
    pub fn genicam_name(self) -> &'static str {
        match self {
            Self::Rgb24 => "RGB8",
            Self::Bgr24 => "BGR8",
            Self::Grey => "Mono8",
            Self::Yuyv => "YUV422_8",
            Self::Uyvy => "YUV422_8_UYVY",
            Self::Nv12 => "YCbCr420_8_YY_CbCr_Semiplanar",
            Self::Bayer(BayerPattern::Rggb) => "BayerRG8",
            Self::Bayer(BayerPattern::Bggr) => "BayerBG8",
            Self::Bayer(BayerPattern::Grbg) => "BayerGR8",
            Self::Bayer(BayerPattern::Gbrg) => "BayerGB8",
            Self::Mjpeg => "JPEG",
        }
    }

    /// The format behind a GenICam PFNC name (`RGB8Packed` and `YUV422Packed`,
    /// the pre-PFNC names older cameras use, included).
    pub fn from_genicam_name(name: &str) -> Option<Self> {
        match name {
            "RGB8Packed" => return Some(Self::Rgb24),
            "BGR8Packed" => return Some(Self::Bgr24),
            "YUV422Packed" => return Some(Self::Uyvy),
            "YUV422_YUYV_Packed" => return Some(Self::Yuyv),
            _ => {}
        }
        Self::ALL.into_iter().find(|format| format.genicam_name() == name)
    }

    /// Minimum bytes per line of the first plane.
    pub fn min_stride(self, width: u32) -> usize {
        let width = width as usize;
        match self {
            Self::Rgb24 | Self::Bgr24 => 3 * width,
            Self::Yuyv | Self::Uyvy => 2 * width,
            Self::Grey | Self::Nv12 | Self::Bayer(_) => width,
            Self::Mjpeg => 0,
        }
    }

    /// Bytes a frame needs at the given line stride (for MJPEG: none known in advance).
    pub fn frame_bytes(self, height: u32, stride: usize) -> usize {
        let height = height as usize;
        match self {
            Self::Nv12 => stride * height + stride * height.div_ceil(2),
            Self::Mjpeg => 0,
            _ => stride * height,
        }
    }
}

impl fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&String::from_utf8_lossy(&self.fourcc()))
    }
}

impl FromStr for PixelFormat {
    type Err = String;

    /// Accepts a V4L2 FourCC (`YUYV`, `MJPG`, `BA81`), a GenICam name (`Mono8`,
    /// `BayerRG8`) or a plain word (`mjpeg`, `rgb24`, `grey`, `bayer_rggb`), any case.
    fn from_str(text: &str) -> Result<Self, String> {
        let upper = text.to_ascii_uppercase();
        if let Ok(fourcc) = <[u8; 4]>::try_from(upper.as_bytes()) {
            if let Some(format) = Self::from_fourcc(fourcc) {
                return Ok(format);
            }
        }
        if let Some(format) = Self::ALL.into_iter().find(|f| f.genicam_name().eq_ignore_ascii_case(text)) {
            return Ok(format);
        }
        let format = match upper.replace(['-', '_'], "").as_str() {
            "RGB" | "RGB24" => Self::Rgb24,
            "BGR" | "BGR24" => Self::Bgr24,
            "GRAY" | "MONO" | "MONO8" => Self::Grey,
            "MJPEG" | "JPEG" => Self::Mjpeg,
            "BAYERRGGB" => Self::Bayer(BayerPattern::Rggb),
            "BAYERBGGR" => Self::Bayer(BayerPattern::Bggr),
            "BAYERGRBG" => Self::Bayer(BayerPattern::Grbg),
            "BAYERGBRG" => Self::Bayer(BayerPattern::Gbrg),
            _ => {
                let known: Vec<String> = Self::ALL.iter().map(ToString::to_string).collect();
                return Err(format!("unknown pixel format {text:?} (known: {})", known.join(", ")));
            }
        };
        Ok(format)
    }
}

/// One native buffer as a driver hands it over: borrowed bytes plus their layout.
#[derive(Debug, Clone, Copy)]
pub struct RawImage<'a> {
    pub format: PixelFormat,
    pub width: u32,
    pub height: u32,
    /// Bytes per line of the first plane; drivers pad lines for DMA alignment.
    pub stride: usize,
    pub data: &'a [u8],
}

impl<'a> RawImage<'a> {
    /// A buffer with tightly packed lines.
    pub fn packed(format: PixelFormat, width: u32, height: u32, data: &'a [u8]) -> Self {
        Self { format, width, height, stride: format.min_stride(width), data }
    }

    /// Converts to RGB8, checking the layout against the buffer first.
    pub fn to_rgb(&self) -> Result<RgbImage, PixelError> {
        if self.format == PixelFormat::Mjpeg {
            let image = mjpeg::decode(self.data)?;
            if image.dimensions() != (self.width, self.height) {
                return Err(PixelError::SizeMismatch {
                    width: self.width,
                    height: self.height,
                    got_width: image.width(),
                    got_height: image.height(),
                });
            }
            return Ok(image);
        }
        self.check_layout()?;
        let mut out = RgbImage::new(self.width, self.height);
        match self.format {
            PixelFormat::Rgb24 => self.packed_rgb(&mut out, [0, 1, 2]),
            PixelFormat::Bgr24 => self.packed_rgb(&mut out, [2, 1, 0]),
            PixelFormat::Grey => self.grey(&mut out),
            PixelFormat::Yuyv => self.packed_yuv422(&mut out, [0, 1, 2, 3]),
            PixelFormat::Uyvy => self.packed_yuv422(&mut out, [1, 0, 3, 2]),
            PixelFormat::Nv12 => self.nv12(&mut out),
            PixelFormat::Bayer(pattern) => self.bayer(&mut out, pattern),
            PixelFormat::Mjpeg => unreachable!("handled above"),
        }
        Ok(out)
    }

    fn check_layout(&self) -> Result<(), PixelError> {
        let format = self.format.to_string();
        let min = self.format.min_stride(self.width);
        if self.stride < min {
            return Err(PixelError::StrideTooSmall { format, width: self.width, stride: self.stride, min });
        }
        let even_width = matches!(self.format, PixelFormat::Yuyv | PixelFormat::Uyvy | PixelFormat::Nv12);
        if even_width && self.width % 2 == 1 {
            return Err(PixelError::OddDimension { format, axis: "width", value: self.width });
        }
        if self.format == PixelFormat::Nv12 && self.height % 2 == 1 {
            return Err(PixelError::OddDimension { format, axis: "height", value: self.height });
        }
        // The last line needs only its pixels, not its padding.
        let needed = self.format.frame_bytes(self.height, self.stride).saturating_sub(self.stride - min);
        if self.data.len() < needed {
            return Err(PixelError::BufferTooShort {
                format,
                width: self.width,
                height: self.height,
                needed,
                got: self.data.len(),
            });
        }
        Ok(())
    }

    fn line(&self, y: usize) -> &[u8] {
        let start = y * self.stride;
        &self.data[start..start + self.format.min_stride(self.width)]
    }

    fn packed_rgb(&self, out: &mut RgbImage, order: [usize; 3]) {
        for (y, row) in out.rows_mut().enumerate() {
            for (pixel, src) in row.zip(self.line(y).chunks_exact(3)) {
                pixel.0 = [src[order[0]], src[order[1]], src[order[2]]];
            }
        }
    }

    fn grey(&self, out: &mut RgbImage) {
        for (y, row) in out.rows_mut().enumerate() {
            for (pixel, &v) in row.zip(self.line(y)) {
                pixel.0 = [v, v, v];
            }
        }
    }

    /// `order` gives the byte offsets of Y0, Cb, Y1, Cr inside each 4-byte group.
    fn packed_yuv422(&self, out: &mut RgbImage, order: [usize; 4]) {
        let width = self.width as usize;
        for y in 0..self.height as usize {
            for (pair, group) in self.line(y).chunks_exact(4).enumerate() {
                let (cb, cr) = (group[order[1]], group[order[3]]);
                out.put_pixel((2 * pair) as u32, y as u32, image::Rgb(ycbcr_to_rgb(group[order[0]], cb, cr)));
                if 2 * pair + 1 < width {
                    out.put_pixel((2 * pair + 1) as u32, y as u32, image::Rgb(ycbcr_to_rgb(group[order[2]], cb, cr)));
                }
            }
        }
    }

    fn nv12(&self, out: &mut RgbImage) {
        let chroma = &self.data[self.stride * self.height as usize..];
        for y in 0..self.height as usize {
            let luma = self.line(y);
            let cbcr = &chroma[(y / 2) * self.stride..];
            for (x, &l) in luma.iter().enumerate() {
                let pair = (x / 2) * 2;
                out.put_pixel(x as u32, y as u32, image::Rgb(ycbcr_to_rgb(l, cbcr[pair], cbcr[pair + 1])));
            }
        }
    }

    fn bayer(&self, out: &mut RgbImage, pattern: BayerPattern) {
        let (width, height) = (self.width as usize, self.height as usize);
        for y in 0..height {
            for x in 0..width {
                let mut sum = [0u32; 3];
                let mut count = [0u32; 3];
                for ny in y.saturating_sub(1)..(y + 2).min(height) {
                    for nx in x.saturating_sub(1)..(x + 2).min(width) {
                        let channel = pattern.channel_at(nx, ny);
                        sum[channel] += u32::from(self.data[ny * self.stride + nx]);
                        count[channel] += 1;
                    }
                }
                let own = pattern.channel_at(x, y);
                let mut rgb = [0u8; 3];
                for channel in 0..3 {
                    rgb[channel] = if channel == own {
                        self.data[y * self.stride + x]
                    } else {
                        (sum[channel] + count[channel] / 2).checked_div(count[channel]).map_or(0, |mean| mean as u8)
                    };
                }
                out.put_pixel(x as u32, y as u32, image::Rgb(rgb));
            }
        }
    }
}

/// BT.601 limited-range Y'CbCr to R'G'B', 8-bit fixed point (coefficients × 256).
pub fn ycbcr_to_rgb(y: u8, cb: u8, cr: u8) -> [u8; 3] {
    let c = i32::from(y) - 16;
    let d = i32::from(cb) - 128;
    let e = i32::from(cr) - 128;
    let clamp = |v: i32| (v >> 8).clamp(0, 255) as u8;
    [clamp(298 * c + 409 * e + 128), clamp(298 * c - 100 * d - 208 * e + 128), clamp(298 * c + 516 * d + 128)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rgb(image: &RgbImage, x: u32, y: u32) -> [u8; 3] {
        image.get_pixel(x, y).0
    }

    #[test]
    fn yuv_reference_colours_by_hand() {
        // Worked with C = Y-16, D = Cb-128, E = Cr-128:
        // black: C=0 → 128>>8 = 0; white: C=219 → 298·219+128 = 65390 → 255.
        assert_eq!(ycbcr_to_rgb(16, 128, 128), [0, 0, 0]);
        assert_eq!(ycbcr_to_rgb(235, 128, 128), [255, 255, 255]);
        // mid grey: C=110 → (32780+128)>>8 = 128.
        assert_eq!(ycbcr_to_rgb(126, 128, 128), [128, 128, 128]);
        // BT.601 red (81, 90, 240): R = (19370+45808+128)>>8 = 255, G = (19370+3800-23296+128)>>8 = 0,
        // B = (19370-19608+128)>>8 < 0 → 0.
        assert_eq!(ycbcr_to_rgb(81, 90, 240), [255, 0, 0]);
        // A mixed colour: Y=100, Cb=150, Cr=90 → C=84, D=22, E=-38:
        // R = (25032-15542+128)>>8 = 37, G = (25032-2200+7904+128)>>8 = 120, B = (25032+11352+128)>>8 = 142.
        assert_eq!(ycbcr_to_rgb(100, 150, 90), [37, 120, 142]);
    }

    #[test]
    fn yuyv_and_uyvy_share_chroma_across_a_pixel_pair() {
        // Two pixels: Y0 = 81 (red with the chroma), Y1 = 235; Cb = 90, Cr = 240.
        let yuyv = [81, 90, 235, 240];
        let uyvy = [90, 81, 240, 235];
        for (format, data) in [(PixelFormat::Yuyv, &yuyv), (PixelFormat::Uyvy, &uyvy)] {
            let image = RawImage::packed(format, 2, 1, data).to_rgb().unwrap();
            assert_eq!(rgb(&image, 0, 0), [255, 0, 0], "{format}");
            assert_eq!(rgb(&image, 1, 0), ycbcr_to_rgb(235, 90, 240), "{format}");
        }
    }

    #[test]
    fn padded_lines_are_skipped() {
        // 2x2 YUYV with a stride of 8 (4 bytes of padding per line, set to junk).
        let data = [16, 128, 16, 128, 9, 9, 9, 9, 235, 128, 235, 128];
        let image =
            RawImage { format: PixelFormat::Yuyv, width: 2, height: 2, stride: 8, data: &data }.to_rgb().unwrap();
        assert_eq!(rgb(&image, 1, 0), [0, 0, 0]);
        assert_eq!(rgb(&image, 0, 1), [255, 255, 255]);
    }

    #[test]
    fn nv12_chroma_covers_two_by_two_blocks() {
        // 4x2 luma, one chroma line with two Cb Cr pairs.
        let mut data = vec![81, 81, 126, 126, 81, 81, 126, 126];
        data.extend_from_slice(&[90, 240, 128, 128]);
        let image = RawImage::packed(PixelFormat::Nv12, 4, 2, &data).to_rgb().unwrap();
        for y in 0..2 {
            assert_eq!(rgb(&image, 0, y), [255, 0, 0]);
            assert_eq!(rgb(&image, 1, y), [255, 0, 0]);
            assert_eq!(rgb(&image, 3, y), [128, 128, 128]);
        }
    }

    #[test]
    fn bayer_bilinear_by_hand() {
        // RGGB 4x4, each site holding a distinct value:
        //   y0: R10 G20 R30 G40
        //   y1: G50 B60 G70 B80
        //   y2: R90 G100 R110 G120
        //   y3: G130 B140 G150 B160
        let data: Vec<u8> = (1..=16).map(|v| v * 10).collect();
        let image = RawImage::packed(PixelFormat::Bayer(BayerPattern::Rggb), 4, 4, &data).to_rgb().unwrap();
        // (1,1) is a B site: R = mean of the diagonals (10+30+90+110)/4 = 60, G = cross (20+50+70+100)/4 = 60.
        assert_eq!(rgb(&image, 1, 1), [60, 60, 60]);
        // (2,1) is a G site on a B row: R from above/below (30+110)/2 = 70, B from left/right (60+80)/2 = 70.
        assert_eq!(rgb(&image, 2, 1), [70, 70, 70]);
        // (2,2) is an R site: G cross (70+100+120+150)/4 = 110, B diagonals (60+80+140+160)/4 = 110.
        assert_eq!(rgb(&image, 2, 2), [110, 110, 110]);
        // Corner (0,0), R site: G from (1,0),(0,1) = (20+50)/2 = 35, B from (1,1) = 60.
        assert_eq!(rgb(&image, 0, 0), [10, 35, 60]);
    }

    #[test]
    fn every_bayer_layout_reconstructs_a_flat_colour() {
        for pattern in [BayerPattern::Rggb, BayerPattern::Bggr, BayerPattern::Grbg, BayerPattern::Gbrg] {
            let colour = [200u8, 100, 50];
            let data: Vec<u8> = (0..6 * 4).map(|i| colour[pattern.channel_at(i % 6, i / 6)]).collect();
            let image = RawImage::packed(PixelFormat::Bayer(pattern), 6, 4, &data).to_rgb().unwrap();
            assert!(image.pixels().all(|p| p.0 == colour), "{pattern:?}");
        }
    }

    #[test]
    fn packed_rgb_bgr_and_grey() {
        let data = [1, 2, 3, 4, 5, 6];
        let image = RawImage::packed(PixelFormat::Rgb24, 2, 1, &data).to_rgb().unwrap();
        assert_eq!((rgb(&image, 0, 0), rgb(&image, 1, 0)), ([1, 2, 3], [4, 5, 6]));
        let image = RawImage::packed(PixelFormat::Bgr24, 2, 1, &data).to_rgb().unwrap();
        assert_eq!((rgb(&image, 0, 0), rgb(&image, 1, 0)), ([3, 2, 1], [6, 5, 4]));
        let image = RawImage::packed(PixelFormat::Grey, 3, 2, &data).to_rgb().unwrap();
        assert_eq!(rgb(&image, 2, 1), [6, 6, 6]);
    }

    #[test]
    fn mjpeg_frames_decode_and_must_match_the_negotiated_size() {
        let source = RgbImage::from_fn(32, 16, |x, _| image::Rgb([(x * 8) as u8, 90, 30]));
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95).encode_image(&source).unwrap();
        let decoded = RawImage::packed(PixelFormat::Mjpeg, 32, 16, &jpeg).to_rgb().unwrap();
        assert!(rgb(&decoded, 20, 8).iter().zip([160, 90, 30]).all(|(a, b)| a.abs_diff(b) <= 8));
        let err = RawImage::packed(PixelFormat::Mjpeg, 64, 16, &jpeg).to_rgb().unwrap_err();
        assert!(err.to_string().contains("64x16"), "{err}");
    }

    #[test]
    fn short_buffers_and_bad_layouts_are_errors() {
        let err = RawImage::packed(PixelFormat::Yuyv, 4, 2, &[0; 15]).to_rgb().unwrap_err();
        assert_eq!(err.to_string(), "YUYV 4x2 needs 16 bytes, the buffer has 15");
        let err = RawImage::packed(PixelFormat::Nv12, 4, 2, &[0; 11]).to_rgb().unwrap_err();
        assert!(err.to_string().contains("needs 12 bytes"), "{err}");
        let err = RawImage { format: PixelFormat::Rgb24, width: 4, height: 1, stride: 6, data: &[0; 12] }.to_rgb();
        assert!(err.unwrap_err().to_string().contains("stride 6"));
        let err = RawImage::packed(PixelFormat::Yuyv, 3, 1, &[0; 8]).to_rgb().unwrap_err();
        assert!(err.to_string().contains("even width"), "{err}");
    }

    #[test]
    fn names_parse_from_fourcc_genicam_and_words() {
        assert_eq!("yuyv".parse::<PixelFormat>().unwrap(), PixelFormat::Yuyv);
        assert_eq!("MJPG".parse::<PixelFormat>().unwrap(), PixelFormat::Mjpeg);
        assert_eq!("mjpeg".parse::<PixelFormat>().unwrap(), PixelFormat::Mjpeg);
        assert_eq!("BA81".parse::<PixelFormat>().unwrap(), PixelFormat::Bayer(BayerPattern::Bggr));
        assert_eq!("BayerRG8".parse::<PixelFormat>().unwrap(), PixelFormat::Bayer(BayerPattern::Rggb));
        assert_eq!("Mono8".parse::<PixelFormat>().unwrap(), PixelFormat::Grey);
        assert_eq!(PixelFormat::from_genicam_name("RGB8Packed"), Some(PixelFormat::Rgb24));
        let err = "H264".parse::<PixelFormat>().unwrap_err();
        assert!(err.contains("H264") && err.contains("YUYV"), "{err}");
        for format in PixelFormat::ALL {
            assert_eq!(PixelFormat::from_fourcc(format.fourcc()), Some(format));
            assert_eq!(PixelFormat::from_genicam_name(format.genicam_name()), Some(format));
        }
    }
}
