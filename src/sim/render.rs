//! Camera rendering by ray casting: Lambertian shading under a sun and an
//! ambient term, then Gaussian sensor noise, then sRGB-ish gamma to 8 bit.
//! Box faces shade differently (as on a real camera), whereas the LiDAR's
//! reflectivity has no shading — the cross-modal gap the calibrator must bridge.

use super::scene::Scene;
use crate::geometry::{CameraModel, Extrinsic};
use image::RgbImage;
use nalgebra::Point2;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;

/// Camera rendering options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderParams {
    /// Standard deviation of additive sensor noise, in 8-bit grey levels.
    pub noise_sigma: f32,
    /// Sky colour for rays that hit nothing (linear RGB).
    pub sky: [f32; 3],
}

impl Default for RenderParams {
    fn default() -> Self {
        // σ = 2 DN is a typical automotive CMOS at daylight exposure.
        Self { noise_sigma: 2.0, sky: [0.55, 0.7, 0.9] }
    }
}

/// Renders what `camera`, mounted at `t_camera_lidar`, sees of `scene`.
/// Deterministic for a seed (each row has its own noise stream).
pub fn render_camera(
    scene: &Scene,
    camera: &CameraModel,
    t_camera_lidar: &Extrinsic,
    params: &RenderParams,
    seed: u64,
) -> RgbImage {
    let pose = t_camera_lidar.inverse(); // camera → LiDAR (world)
    let origin = pose.translation.vector.into();
    let (width, height) = (camera.width as usize, camera.height as usize);
    let mut pixels = vec![0u8; width * height * 3];
    pixels.par_chunks_mut(width * 3).enumerate().for_each(|(row, out)| {
        let mut rng = Pcg64Mcg::seed_from_u64(seed ^ (row as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let noise = Normal::new(0.0f32, params.noise_sigma.max(0.0)).expect("σ ≥ 0 is a valid normal");
        for col in 0..width {
            let ray = camera.unproject(&Point2::new(col as f64 + 0.5, row as f64 + 0.5));
            let direction = pose.rotation * ray;
            let linear = match scene.intersect(&origin, &direction) {
                Some(hit) => {
                    let albedo = scene.material(&hit).albedo(hit.uv[0], hit.uv[1]);
                    let diffuse = hit.normal.dot(&scene.sun).max(0.0) as f32;
                    let light = scene.ambient + (1.0 - scene.ambient) * diffuse;
                    albedo.map(|a| a * light)
                }
                None => params.sky,
            };
            for (channel, value) in linear.iter().enumerate() {
                let encoded = 255.0 * value.clamp(0.0, 1.0).powf(1.0 / 2.2) + noise.sample(&mut rng);
                out[col * 3 + channel] = encoded.round().clamp(0.0, 255.0) as u8;
            }
        }
    });
    RgbImage::from_raw(camera.width, camera.height, pixels).expect("buffer sized width × height × 3")
}
