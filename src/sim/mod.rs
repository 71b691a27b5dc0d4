//! Synthetic scenes with exact ground truth, for tests, benchmarks and the demo.
//!
//! A seed fixes everything: the world ([`Scene::generate`]), the rig's true
//! extrinsic (canonical pose of eq. 3 offset by up to ±8° yaw, ±5° pitch and
//! roll, ±0.25 m), the camera's sensor noise and the LiDAR's noise and dropouts.

pub mod lidar;
pub mod render;
pub mod scene;
pub mod texture;

pub use lidar::{LidarModel, LidarNoise};
pub use render::RenderParams;
pub use scene::Scene;

use crate::cloud::PointCloud;
use crate::geometry::{canonical_extrinsic, CameraModel, Extrinsic};
use crate::metrics::perturb_in_lidar_frame;
use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Largest true mounting offsets from the canonical pose: yaw, pitch, roll (°)
/// and camera-centre shift per axis (m).
pub const MAX_MOUNT_OFFSET_DEG: [f64; 3] = [8.0, 5.0, 5.0];
pub const MAX_MOUNT_OFFSET_M: f64 = 0.25;

/// What to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    pub seed: u64,
    pub lidar: LidarModel,
    /// LiDAR accumulation window (s); `None` uses the model's default.
    pub seconds: Option<f64>,
    pub camera: CameraModel,
    /// The rig's extrinsic; `None` draws one from the seed.
    pub extrinsic: Option<Extrinsic>,
    pub lidar_noise: LidarNoise,
    pub render: RenderParams,
    /// The rig drives forward (along LiDAR x) at this speed while the LiDAR
    /// accumulates (m/s); the camera takes its picture at the window's
    /// centre, and the truth is the extrinsic at that instant. The cloud
    /// is as measured, each point in the LiDAR frame of its own time (see
    /// [`crate::deskew`]); 0 for a rig standing still. A driving rig's
    /// scene has a road cleared along its drive ([`Scene::with_road`]).
    pub speed_mps: f64,
    /// How long the rig drove the same road before its capture began (s):
    /// the road is cleared so far back too, for a caller that scans that
    /// drive (`lcec bench accuracy` leads its odometry in so). 0 by default.
    pub driven_before_s: f64,
}

impl SimParams {
    /// The LiDAR accumulation window (s): `seconds`, or the model's default.
    pub fn capture_seconds(&self) -> f64 {
        self.seconds.unwrap_or_else(|| self.lidar.default_seconds())
    }
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            seed: 0,
            lidar: LidarModel::Mid70,
            seconds: None,
            camera: default_camera(),
            extrinsic: None,
            lidar_noise: LidarNoise::default(),
            render: RenderParams::default(),
            speed_mps: 0.0,
            driven_before_s: 0.0,
        }
    }
}

/// The simulator's default camera: 1200×800, 67° horizontal field of view
/// (inside the Mid-70's 70.4° cone), no distortion.
pub fn default_camera() -> CameraModel {
    CameraModel::pinhole(1200, 800, 900.0, 900.0, 600.0, 400.0)
}

/// A simulated frame pair with its ground truth.
#[derive(Debug, Clone)]
pub struct SimFrame {
    pub cloud: PointCloud,
    pub image: RgbImage,
    pub camera: CameraModel,
    pub truth: Extrinsic,
    pub scene: Scene,
}

/// A mounting drawn uniformly within the offsets above, deterministic per seed.
pub fn random_mounting(seed: u64) -> Extrinsic {
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x5eed_0fe4_7215);
    let mut draw = |limit: f64| rng.random_range(-limit..=limit);
    let ypr = MAX_MOUNT_OFFSET_DEG.map(&mut draw);
    let shift = [MAX_MOUNT_OFFSET_M; 3].map(&mut draw);
    perturb_in_lidar_frame(&canonical_extrinsic(), ypr, shift)
}

/// Renders the camera image and scans the LiDAR cloud of one scene.
pub fn simulate(params: &SimParams) -> SimFrame {
    let seconds = params.capture_seconds();
    let scene = Scene::generate(params.seed)
        .with_road_driven(-params.speed_mps * params.driven_before_s, params.speed_mps * seconds);
    let truth = params.extrinsic.unwrap_or_else(|| random_mounting(params.seed));
    let at_picture = scene.driven(params.speed_mps * seconds / 2.0);
    let image = render::render_camera(&at_picture, &params.camera, &truth, &params.render, params.seed);
    let cloud =
        lidar::scan_driving(&scene, params.lidar, 0.0, seconds, &params.lidar_noise, params.seed, params.speed_mps);
    SimFrame { cloud, image, camera: params.camera, truth, scene }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::project_points;
    use crate::metrics::extrinsic_errors;

    fn small(lidar: LidarModel, seed: u64) -> SimParams {
        SimParams {
            seed,
            lidar,
            seconds: Some(0.2),
            camera: CameraModel::pinhole(240, 160, 180.0, 180.0, 120.0, 80.0),
            ..Default::default()
        }
    }

    #[test]
    fn simulation_is_deterministic_for_a_seed() {
        let (a, b) = (simulate(&small(LidarModel::Mid70, 5)), simulate(&small(LidarModel::Mid70, 5)));
        assert_eq!(a.cloud, b.cloud);
        assert_eq!(a.image, b.image);
        assert_eq!(a.truth, b.truth);
        assert_ne!(simulate(&small(LidarModel::Mid70, 6)).cloud, a.cloud);
    }

    #[test]
    fn mounting_offsets_stay_within_limits() {
        for seed in 0..50 {
            let e = extrinsic_errors(&random_mounting(seed), &canonical_extrinsic());
            for (delta, limit) in e.euler_delta_deg.iter().zip(MAX_MOUNT_OFFSET_DEG) {
                assert!(delta.abs() <= limit + 1e-9, "seed {seed}: {e:?}");
            }
            assert!(e.translation_delta_m.iter().all(|d| d.abs() <= MAX_MOUNT_OFFSET_M + 1e-12));
        }
    }

    #[test]
    fn clouds_have_the_models_density_and_land_in_the_image() {
        for (model, shots) in [(LidarModel::Mid70, 20_000), (LidarModel::Mid360, 40_000), (LidarModel::Spin64, 256_000)]
        {
            let frame = simulate(&small(model, 2));
            let n = frame.cloud.len() as f64;
            // Shots into the sky return nothing; of the rest a few percent drop out.
            let hits = (0..shots)
                .filter(|&i| {
                    frame.scene.intersect(&nalgebra::Point3::origin(), &lidar::shot(model, i).direction).is_some()
                })
                .count() as f64;
            assert!(hits > 0.3 * shots as f64, "{model}: {hits} of {shots} shots hit the scene");
            assert!(n > 0.95 * hits && n <= hits, "{model}: {n} returns of {hits} hits");
            let intensity = frame.cloud.intensity.as_ref().unwrap();
            assert!(intensity.iter().all(|&i| (0.0..=255.0).contains(&i)));
            let inside = project_points(&frame.camera, &frame.truth, &frame.cloud.points).iter().flatten().count();
            assert!(inside as f64 > 0.05 * n, "{model}: only {inside} points in the image");
        }
    }

    #[test]
    fn camera_and_lidar_see_the_same_geometry() {
        // A LiDAR point projected into the image lands on the object the camera saw there.
        let frame = simulate(&small(LidarModel::Mid70, 9));
        let pose = frame.truth.inverse();
        let origin = pose.translation.vector.into();
        let projected = project_points(&frame.camera, &frame.truth, &frame.cloud.points);
        let mut agree = 0;
        let mut total = 0;
        for (p, px) in frame.cloud.points.iter().zip(&projected) {
            let Some(px) = px else { continue };
            let ray = pose.rotation * frame.camera.unproject(px);
            let seen = frame.scene.intersect(&origin, &ray).map(|h| h.distance);
            let expected = (pose.inverse() * p.cast::<f64>()).coords.norm();
            total += 1;
            if seen.is_some_and(|d| (d - expected).abs() < 0.2) {
                agree += 1;
            }
        }
        // Disagreements are occlusions (the LiDAR and camera centres differ) and noise.
        assert!(agree as f64 > 0.9 * total as f64, "{agree} of {total}");
    }
}
