//! Precomputed undistortion: a remap table from a distorted camera (plumb_bob or
//! equidistant) to an ideal pinhole view, applied to every frame with bilinear
//! sampling.
//!
//! The calibration works on raw images with the full camera model (projection
//! applies the distortion), so rectifying is optional; it is what a deployment
//! chooses when perception consumes rectified images and the overlay should match
//! them. The table costs one inverse-free pass per pixel at construction (each
//! target pixel is *distorted* into the source, never undistorted), after which a
//! frame costs four taps per pixel.
//!
//! Pixel convention: pixel `(i, j)` covers `[i, i+1) × [j, j+1)` like everywhere
//! in lcec, so its centre is at `(i + 0.5, j + 0.5)`.

use image::RgbImage;
use nalgebra::Vector2;
use rayon::prelude::*;

use crate::geometry::CameraModel;

/// An image whose size is not the camera's.
#[derive(Debug, thiserror::Error)]
#[error("image is {got_width}x{got_height}, the camera model is {width}x{height}")]
pub struct SizeMismatch {
    pub width: u32,
    pub height: u32,
    pub got_width: u32,
    pub got_height: u32,
}

/// A remap from a distorted camera to a pinhole target camera.
#[derive(Debug, Clone)]
pub struct Undistorter {
    source: CameraModel,
    target: CameraModel,
    /// For each target pixel, the source position in index space (centre-relative), or
    /// `None` where it falls outside the source image.
    map: Vec<Option<[f32; 2]>>,
}

impl Undistorter {
    /// Rectifies to the same K and size without distortion: the camera the
    /// calibration assumes when it is told the images are rectified.
    pub fn new(camera: &CameraModel) -> Self {
        Self::with_target(camera, camera.without_distortion())
    }

    /// Rectifies to any pinhole `target` (its distortion is ignored): a smaller focal
    /// length keeps more of a fisheye's field of view, for instance.
    pub fn with_target(camera: &CameraModel, target: CameraModel) -> Self {
        let target = target.without_distortion();
        let (width, height) = (target.width as usize, target.height as usize);
        let mut map = vec![None; width * height];
        map.par_chunks_mut(width.max(1)).enumerate().for_each(|(v, row)| {
            for (u, slot) in row.iter_mut().enumerate() {
                let normalised =
                    Vector2::new((u as f64 + 0.5 - target.cx) / target.fx, (v as f64 + 0.5 - target.cy) / target.fy);
                let distorted = camera.distort(&normalised);
                let (x, y) = (camera.fx * distorted.x + camera.cx, camera.fy * distorted.y + camera.cy);
                let inside = x >= 0.0 && y >= 0.0 && x <= camera.width as f64 && y <= camera.height as f64;
                *slot = (inside && x.is_finite() && y.is_finite()).then_some([(x - 0.5) as f32, (y - 0.5) as f32]);
            }
        });
        Self { source: *camera, target, map }
    }

    /// The camera of the rectified images.
    pub fn target(&self) -> &CameraModel {
        &self.target
    }

    /// The rectified image; pixels that see outside the source are black.
    pub fn apply(&self, image: &RgbImage) -> Result<RgbImage, SizeMismatch> {
        if image.dimensions() != (self.source.width, self.source.height) {
            return Err(SizeMismatch {
                width: self.source.width,
                height: self.source.height,
                got_width: image.width(),
                got_height: image.height(),
            });
        }
        let (width, height) = (self.target.width, self.target.height);
        let (src_w, src_h) = (image.width() as i64, image.height() as i64);
        let src = image.as_raw();
        let mut out = vec![0u8; width as usize * height as usize * 3];
        out.par_chunks_mut(width as usize * 3).enumerate().for_each(|(v, row)| {
            for (u, pixel) in row.chunks_exact_mut(3).enumerate() {
                let Some([x, y]) = self.map[v * width as usize + u] else { continue };
                let (x0, y0) = (x.floor() as i64, y.floor() as i64);
                let (fx, fy) = (x - x0 as f32, y - y0 as f32);
                let tap = |xi: i64, yi: i64, c: usize| {
                    let (xi, yi) = (xi.clamp(0, src_w - 1), yi.clamp(0, src_h - 1));
                    f32::from(src[((yi * src_w + xi) * 3) as usize + c])
                };
                for (c, value) in pixel.iter_mut().enumerate() {
                    let top = tap(x0, y0, c) * (1.0 - fx) + tap(x0 + 1, y0, c) * fx;
                    let bottom = tap(x0, y0 + 1, c) * (1.0 - fx) + tap(x0 + 1, y0 + 1, c) * fx;
                    *value = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
                }
            }
        });
        Ok(RgbImage::from_raw(width, height, out).unwrap_or_else(|| RgbImage::new(width, height)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Distortion;
    use nalgebra::Point2;

    /// A smooth pattern over normalised (undistorted) coordinates.
    fn pattern(n: Vector2<f64>) -> [u8; 3] {
        let wave = |v: f64| (127.5 + 120.0 * v.sin()) as u8;
        [wave(9.0 * n.x), wave(7.0 * n.y), wave(5.0 * (n.x + n.y))]
    }

    /// What the distorted camera records when looking at `pattern`.
    fn raw_view(camera: &CameraModel) -> RgbImage {
        RgbImage::from_fn(camera.width, camera.height, |u, v| {
            let ray = camera.unproject(&Point2::new(u as f64 + 0.5, v as f64 + 0.5));
            image::Rgb(pattern(Vector2::new(ray.x / ray.z, ray.y / ray.z)))
        })
    }

    fn rectification_error(camera: &CameraModel) -> (f64, usize) {
        let undistorter = Undistorter::new(camera);
        let rectified = undistorter.apply(&raw_view(camera)).unwrap();
        let target = undistorter.target();
        let (mut worst, mut compared) = (0.0f64, 0);
        // Away from the borders, where the source covers the target.
        for v in (20..target.height - 20).step_by(7) {
            for u in (20..target.width - 20).step_by(7) {
                if undistorter.map[(v * target.width + u) as usize].is_none() {
                    continue;
                }
                let n =
                    Vector2::new((u as f64 + 0.5 - target.cx) / target.fx, (v as f64 + 0.5 - target.cy) / target.fy);
                let expected = pattern(n);
                let got = rectified.get_pixel(u, v).0;
                for c in 0..3 {
                    worst = worst.max((f64::from(got[c]) - f64::from(expected[c])).abs());
                }
                compared += 1;
            }
        }
        (worst, compared)
    }

    #[test]
    fn plumb_bob_images_rectify_to_the_pinhole_view() {
        let camera = CameraModel {
            distortion: Distortion::PlumbBob { k1: -0.28, k2: 0.07, p1: 0.001, p2: -0.0005, k3: 0.0 },
            ..CameraModel::pinhole(320, 240, 260.0, 260.0, 161.0, 119.0)
        };
        let (worst, compared) = rectification_error(&camera);
        assert!(compared > 1000);
        assert!(worst <= 8.0, "worst channel error {worst}");
        // Without rectification the raw view is far from the pinhole one.
        let raw = raw_view(&camera);
        let corner = raw.get_pixel(25, 25).0;
        let n = Vector2::new((25.5 - camera.cx) / camera.fx, (25.5 - camera.cy) / camera.fy);
        assert!(corner.iter().zip(pattern(n)).any(|(a, b)| a.abs_diff(b) > 30));
    }

    #[test]
    fn equidistant_fisheye_rectifies_to_the_pinhole_view() {
        let camera = CameraModel {
            distortion: Distortion::Equidistant { k1: 0.05, k2: -0.01, k3: 0.002, k4: 0.0 },
            ..CameraModel::pinhole(320, 240, 180.0, 180.0, 160.0, 120.0)
        };
        let (worst, compared) = rectification_error(&camera);
        assert!(compared > 1000);
        assert!(worst <= 8.0, "worst channel error {worst}");
    }

    #[test]
    fn no_distortion_is_an_exact_copy_and_sizes_must_match() {
        let camera = CameraModel::pinhole(40, 30, 50.0, 50.0, 20.0, 15.0);
        let image = RgbImage::from_fn(40, 30, |u, v| image::Rgb([u as u8, v as u8, (u * v) as u8]));
        assert_eq!(Undistorter::new(&camera).apply(&image).unwrap(), image);
        let err = Undistorter::new(&camera).apply(&RgbImage::new(41, 30)).unwrap_err();
        assert_eq!(err.to_string(), "image is 41x30, the camera model is 40x30");
    }
}
