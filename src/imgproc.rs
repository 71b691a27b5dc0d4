//! Small image-processing kernels shared by the segmenter and the NID score.

use rayon::prelude::*;

/// Separable Gaussian blur of a single-channel image (`w × h`, row-major) with
/// clamped borders; σ ≤ 0 returns the input unchanged. Rows run in parallel.
pub fn gaussian_blur(values: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    if sigma <= 0.0 || w == 0 || h == 0 {
        return values.to_vec();
    }
    let radius = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-radius..=radius).map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let norm: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / norm).collect();
    // Both passes accumulate the taps in the same order as a plain per-pixel
    // loop would, but over contiguous runs of memory (a border-padded row; whole
    // rows for the vertical pass), so the inner loops vectorise.
    let r = radius as usize;
    let mut horizontal = vec![0.0f32; w * h];
    horizontal.par_chunks_mut(w).zip(values.par_chunks(w)).for_each(|(out, row)| {
        let padded: Vec<f32> = (0..w + 2 * r).map(|i| row[i.saturating_sub(r).min(w - 1)]).collect();
        for (k, weight) in kernel.iter().enumerate() {
            for (o, v) in out.iter_mut().zip(&padded[k..k + w]) {
                *o += weight * v;
            }
        }
    });
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        for (k, weight) in kernel.iter().enumerate() {
            let sy = (y + k).saturating_sub(r).min(h - 1);
            for (o, v) in out.iter_mut().zip(&horizontal[sy * w..(sy + 1) * w]) {
                *o += weight * v;
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_keeps_constants_and_mass_and_spreads_an_impulse() {
        let flat = vec![3.0f32; 40];
        assert!(gaussian_blur(&flat, 8, 5, 1.0).iter().all(|v| (v - 3.0).abs() < 1e-5));
        let mut impulse = vec![0.0f32; 11 * 11];
        impulse[5 * 11 + 5] = 1.0;
        let blurred = gaussian_blur(&impulse, 11, 11, 1.0);
        assert!((blurred.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        assert!(blurred[5 * 11 + 5] < 0.2 && blurred[5 * 11 + 6] > 0.05);
        assert_eq!(gaussian_blur(&impulse, 11, 11, 0.0), impulse);
    }

    #[test]
    fn blur_equals_a_direct_convolution_with_clamped_borders() {
        let (w, h, sigma) = (13usize, 9usize, 1.3f32);
        let values: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 101) as f32).collect();
        let radius = (3.0 * sigma).ceil() as i64;
        let kernel: Vec<f32> = (-radius..=radius).map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp()).collect();
        let norm: f32 = kernel.iter().sum();
        let at =
            |v: &[f32], x: i64, y: i64| v[y.clamp(0, h as i64 - 1) as usize * w + x.clamp(0, w as i64 - 1) as usize];
        let convolve = |v: &[f32], horizontal: bool| -> Vec<f32> {
            (0..w * h)
                .map(|p| {
                    let (x, y) = ((p % w) as i64, (p / w) as i64);
                    let taps = kernel.iter().zip(-radius..=radius);
                    taps.map(|(k, o)| k / norm * if horizontal { at(v, x + o, y) } else { at(v, x, y + o) })
                        .fold(0.0, |acc, t| acc + t)
                })
                .collect()
        };
        let expected = convolve(&convolve(&values, true), false);
        assert_eq!(gaussian_blur(&values, w, h, sigma), expected);
    }
}
