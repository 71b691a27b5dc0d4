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
    let pass = |src: &[f32], horizontal: bool| -> Vec<f32> {
        let mut out = vec![0.0f32; w * h];
        out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, value) in row.iter_mut().enumerate() {
                let mut acc = 0.0;
                for (k, weight) in kernel.iter().enumerate() {
                    let o = k as i64 - radius;
                    let (sx, sy) = if horizontal {
                        ((x as i64 + o).clamp(0, w as i64 - 1), y as i64)
                    } else {
                        (x as i64, (y as i64 + o).clamp(0, h as i64 - 1))
                    };
                    acc += weight * src[sy as usize * w + sx as usize];
                }
                *value = acc;
            }
        });
        out
    };
    pass(&pass(values, true), false)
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
}
