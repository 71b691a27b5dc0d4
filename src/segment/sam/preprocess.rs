//! MobileSAM's input: resize the longest side to 1024 with PIL's bilinear
//! filter, normalise per channel, pad bottom/right with zeros (MOBILESAM.md 7.2).
//!
//! The resize is PIL's `Image.resize(..., BILINEAR)` re-implemented to the bit:
//! a separable triangle filter whose support widens with the downscale factor
//! (antialiasing), fixed-point coefficients with 22 fractional bits, the
//! horizontal pass first and an 8-bit intermediate. Other bilinear samplers
//! (OpenCV's, `image`'s) differ by a grey level here and there, which SAM
//! turns into a different mask for thin or ambiguous prompts.

use image::RgbImage;

/// Side of the square the encoder sees.
pub const ENCODER_SIDE: usize = 1024;
const MEAN: [f32; 3] = [123.675, 116.28, 103.53];
const STD: [f32; 3] = [58.395, 57.12, 57.375];
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Size of the image after `ResizeLongestSide(side)`: `int(x * scale + 0.5)`.
pub fn resized_size(width: u32, height: u32, side: usize) -> (u32, u32) {
    let scale = side as f64 / width.max(height) as f64;
    ((width as f64 * scale + 0.5) as u32, (height as f64 * scale + 0.5) as u32)
}

/// One output sample's taps: first input index and fixed-point weights.
struct Taps {
    first: usize,
    weights: Vec<i32>,
}

/// PIL's `precompute_coeffs` + `normalize_coeffs_8bpc` for the bilinear filter.
fn coefficients(in_size: usize, out_size: usize) -> Vec<Taps> {
    let scale = in_size as f64 / out_size as f64;
    let filter_scale = scale.max(1.0);
    let support = filter_scale; // the triangle's support is 1 input pixel, widened on downscale
    (0..out_size)
        .map(|xx| {
            let centre = (xx as f64 + 0.5) * scale;
            let first = ((centre - support + 0.5) as i64).max(0) as usize;
            let last = ((centre + support + 0.5) as i64).min(in_size as i64) as usize;
            let raw: Vec<f64> = (first..last)
                .map(|x| {
                    let t = ((x as f64 - centre + 0.5) / filter_scale).abs();
                    if t < 1.0 {
                        1.0 - t
                    } else {
                        0.0
                    }
                })
                .collect();
            let total: f64 = raw.iter().sum();
            let weights = raw
                .iter()
                .map(|w| {
                    let w = if total != 0.0 { w / total } else { 0.0 } * (1u64 << PRECISION_BITS) as f64;
                    if w < 0.0 {
                        (w - 0.5) as i32
                    } else {
                        (w + 0.5) as i32
                    }
                })
                .collect();
            Taps { first, weights }
        })
        .collect()
}

fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resamples interleaved 8-bit rows (`channels` per pixel) along x.
fn resample_rows(src: &[u8], width: usize, height: usize, channels: usize, out_width: usize) -> Vec<u8> {
    let taps = coefficients(width, out_width);
    let mut out = vec![0u8; out_width * height * channels];
    for y in 0..height {
        let row = &src[y * width * channels..(y + 1) * width * channels];
        for (xx, tap) in taps.iter().enumerate() {
            for c in 0..channels {
                let mut acc: i64 = 1 << (PRECISION_BITS - 1);
                for (k, &w) in tap.weights.iter().enumerate() {
                    acc += row[(tap.first + k) * channels + c] as i64 * w as i64;
                }
                out[(y * out_width + xx) * channels + c] = clip8(acc);
            }
        }
    }
    out
}

/// Resamples interleaved 8-bit columns along y.
fn resample_columns(src: &[u8], width: usize, height: usize, channels: usize, out_height: usize) -> Vec<u8> {
    let taps = coefficients(height, out_height);
    let stride = width * channels;
    let mut out = vec![0u8; stride * out_height];
    for (yy, tap) in taps.iter().enumerate() {
        for i in 0..stride {
            let mut acc: i64 = 1 << (PRECISION_BITS - 1);
            for (k, &w) in tap.weights.iter().enumerate() {
                acc += src[(tap.first + k) * stride + i] as i64 * w as i64;
            }
            out[yy * stride + i] = clip8(acc);
        }
    }
    out
}

/// `image` resized to `width × height` exactly as PIL's bilinear `resize` does.
pub fn resize_bilinear_pil(image: &RgbImage, width: u32, height: u32) -> RgbImage {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let (ow, oh) = (width as usize, height as usize);
    let mut pixels = image.as_raw().clone();
    let mut current_w = w;
    if ow != w {
        pixels = resample_rows(&pixels, w, h, 3, ow);
        current_w = ow;
    }
    if oh != h {
        pixels = resample_columns(&pixels, current_w, h, 3, oh);
    }
    RgbImage::from_raw(width, height, pixels).expect("resampled buffer has the output size")
}

/// The encoder input for `image`: float32 1×3×1024×1024, normalised, zero
/// padded; with the resized size (width, height) the prompts must be scaled to.
pub fn encoder_input(image: &RgbImage) -> (Vec<f32>, (u32, u32)) {
    let (nw, nh) = resized_size(image.width(), image.height(), ENCODER_SIDE);
    let resized = resize_bilinear_pil(image, nw, nh);
    let plane = ENCODER_SIDE * ENCODER_SIDE;
    let mut tensor = vec![0f32; 3 * plane];
    for (x, y, pixel) in resized.enumerate_pixels() {
        for c in 0..3 {
            tensor[c * plane + y as usize * ENCODER_SIDE + x as usize] = (pixel[c] as f32 - MEAN[c]) / STD[c];
        }
    }
    (tensor, (nw, nh))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn longest_side_rounds_like_the_reference() {
        assert_eq!(resized_size(1200, 800, 1024), (1024, 683));
        assert_eq!(resized_size(1242, 375, 1024), (1024, 309));
        assert_eq!(resized_size(640, 640, 1024), (1024, 1024));
    }

    #[test]
    fn weights_sum_to_one_and_flat_images_stay_flat() {
        for (i, o) in [(1200, 1024), (800, 683), (300, 1024), (7, 3)] {
            for tap in coefficients(i, o) {
                let sum: i64 = tap.weights.iter().map(|&w| w as i64).sum();
                assert!((sum - (1 << PRECISION_BITS)).abs() <= tap.weights.len() as i64, "{i}->{o}: {sum}");
            }
        }
        let flat = RgbImage::from_pixel(37, 23, image::Rgb([200, 10, 99]));
        let resized = resize_bilinear_pil(&flat, 64, 40);
        assert!(resized.pixels().all(|p| p.0 == [200, 10, 99]));
    }

    #[test]
    fn pads_with_the_mean_colour() {
        let image = RgbImage::from_pixel(100, 50, image::Rgb([124, 116, 104]));
        let (tensor, (w, h)) = encoder_input(&image);
        assert_eq!((w, h), (1024, 512));
        assert!(tensor[0].abs() < 0.01, "inside: {}", tensor[0]);
        assert_eq!(tensor[600 * 1024], 0.0, "padding row");
    }
}
