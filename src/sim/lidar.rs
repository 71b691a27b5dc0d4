//! LiDAR scan patterns and scanning: Livox Mid-70 (non-repetitive rosette),
//! Livox Mid-360 (360° × −7°..52°, non-repetitive) and a 64-beam spinning
//! LiDAR, with range noise, intensity noise and dropouts.

use super::scene::Scene;
use crate::cloud::PointCloud;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64Mcg;
use std::f64::consts::TAU;
use std::fmt;
use std::str::FromStr;

/// The LiDARs the simulator models.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LidarModel {
    /// Livox Mid-70: 70.4° circular FoV, rosette from two counter-rotating
    /// prisms, 100 k points/s.
    Mid70,
    /// Livox Mid-360: 360° × (−7°..52°), 200 k points/s, non-repetitive.
    Mid360,
    /// A 64-beam spinning LiDAR (HDL-64E-like): −24.9°..+2°, 0.18° azimuth
    /// steps, 10 Hz.
    Spin64,
}

impl LidarModel {
    /// Points per second.
    pub fn point_rate(self) -> f64 {
        match self {
            LidarModel::Mid70 => 100_000.0,
            LidarModel::Mid360 => 200_000.0,
            LidarModel::Spin64 => SPIN_BEAMS as f64 * SPIN_STEPS_PER_REV as f64 * SPIN_HZ,
        }
    }

    /// A sensible accumulation window: a Livox needs ~1 s to fill its FoV for
    /// calibration; a spinning LiDAR gives one sweep per revolution.
    pub fn default_seconds(self) -> f64 {
        match self {
            LidarModel::Mid70 | LidarModel::Mid360 => 1.0,
            LidarModel::Spin64 => 1.0 / SPIN_HZ,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            LidarModel::Mid70 => "mid70",
            LidarModel::Mid360 => "mid360",
            LidarModel::Spin64 => "spin64",
        }
    }
}

impl fmt::Display for LidarModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for LidarModel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "mid70" | "mid-70" => Ok(LidarModel::Mid70),
            "mid360" | "mid-360" => Ok(LidarModel::Mid360),
            "spin64" => Ok(LidarModel::Spin64),
            other => Err(format!("unknown LiDAR model `{other}` (expected mid70, mid360 or spin64)")),
        }
    }
}

const MID70_FOV_DEG: f64 = 70.4;
/// Prism rotation rates (Hz). The deflection sum sweeps a petal through the
/// centre every 1/(f₁ − f₂) s while the pattern turns at (f₁ + f₂)/2; with
/// (f₁ + f₂)/(f₁ − f₂) the golden ratio's fractional part, successive petals
/// fall at golden-angle steps, so the rosette never repeats and coverage grows
/// with integration time, as on the real sensor. The petal rate (403.7 Hz) is
/// no divisor of the point rate, so samples do not line up into rings.
const MID70_PRISM_HZ: [f64; 2] = [326.600_16, -77.099_84];
const MID360_ELEVATION_DEG: (f64, f64) = (-7.0, 52.0);
const MID360_AZIMUTH_HZ: f64 = 10.0 * 1.003_141;
const MID360_NOD_HZ: f64 = 1523.7 * 1.000_577;
const SPIN_BEAMS: usize = 64;
const SPIN_STEPS_PER_REV: usize = 2000;
const SPIN_HZ: f64 = 10.0;
const SPIN_ELEVATION_DEG: (f64, f64) = (-24.9, 2.0);

/// One laser shot: when, where to, which beam.
#[derive(Debug, Clone, Copy)]
pub struct Shot {
    pub time: f64,
    pub direction: Vector3<f64>,
    pub ring: u16,
}

/// The `index`-th shot of a model's scan pattern.
pub fn shot(model: LidarModel, index: u64) -> Shot {
    let time = index as f64 / model.point_rate();
    match model {
        LidarModel::Mid70 => {
            // Sum of two prism deflections of half the FoV radius each.
            let half = (MID70_FOV_DEG / 4.0).to_radians();
            let (a, b) = (TAU * MID70_PRISM_HZ[0] * time, TAU * MID70_PRISM_HZ[1] * time);
            let (dy, dz) = (half * (a.cos() + b.cos()), half * (a.sin() + b.sin()));
            let deviation = (dy * dy + dz * dz).sqrt();
            let azimuth = dz.atan2(dy);
            let direction =
                Vector3::new(deviation.cos(), deviation.sin() * azimuth.cos(), deviation.sin() * azimuth.sin());
            Shot { time, direction, ring: 0 }
        }
        LidarModel::Mid360 => {
            let (low, high) = (MID360_ELEVATION_DEG.0.to_radians(), MID360_ELEVATION_DEG.1.to_radians());
            let nod = 0.5 + 0.5 * (TAU * MID360_NOD_HZ * time).sin();
            let elevation = low + (high - low) * nod;
            let azimuth = TAU * MID360_AZIMUTH_HZ * time;
            Shot { time, direction: spherical(azimuth, elevation), ring: 0 }
        }
        LidarModel::Spin64 => {
            let step = index / SPIN_BEAMS as u64;
            let beam = (index % SPIN_BEAMS as u64) as usize;
            let time = step as f64 / (SPIN_STEPS_PER_REV as f64 * SPIN_HZ);
            let azimuth = TAU * (step % SPIN_STEPS_PER_REV as u64) as f64 / SPIN_STEPS_PER_REV as f64;
            let (low, high) = SPIN_ELEVATION_DEG;
            let elevation = (low + (high - low) * beam as f64 / (SPIN_BEAMS - 1) as f64).to_radians();
            Shot { time, direction: spherical(azimuth, elevation), ring: beam as u16 }
        }
    }
}

fn spherical(azimuth: f64, elevation: f64) -> Vector3<f64> {
    Vector3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin())
}

/// Sensor imperfections.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarNoise {
    /// Range noise σ (m); Livox specifies ≈ 2 cm.
    pub range_sigma: f64,
    /// Intensity noise σ (0–255 units).
    pub intensity_sigma: f64,
    /// Base probability that a shot returns nothing.
    pub dropout: f64,
    /// Returns beyond this range (m) are lost.
    pub max_range: f64,
}

impl Default for LidarNoise {
    fn default() -> Self {
        Self { range_sigma: 0.02, intensity_sigma: 3.0, dropout: 0.01, max_range: 200.0 }
    }
}

/// Scans `scene` for `seconds` from `start_s` into the model's pattern, from
/// the LiDAR origin: windows at different starts are different shots of one
/// scene, as from a LiDAR standing still. Intensity is Livox-style
/// reflectivity 0–255: the surface's reflectivity with a mild incidence-angle
/// fall-off (no shading, unlike the camera).
pub fn scan(scene: &Scene, model: LidarModel, start_s: f64, seconds: f64, noise: &LidarNoise, seed: u64) -> PointCloud {
    scan_driving(scene, model, start_s, seconds, noise, seed, 0.0)
}

/// [`scan`] from a rig driving forward (along LiDAR x) at `speed_mps`
/// while it scans: the shot at time `t` leaves from `speed_mps · t` ahead
/// of where `scene` has the rig, and its point is in the LiDAR frame of
/// that moment, as a LiDAR on a moving vehicle measures (`crate::deskew`).
pub fn scan_driving(
    scene: &Scene,
    model: LidarModel,
    start_s: f64,
    seconds: f64,
    noise: &LidarNoise,
    seed: u64,
    speed_mps: f64,
) -> PointCloud {
    scan_from(scene, model, start_s, seconds, noise, seed, |t| Isometry3::translation(speed_mps * t, 0.0, 0.0))
}

/// One window of [`scan_from`], `window_s` from `start_s`, as a LiDAR
/// driver hands it on: its points timed in seconds from the window's
/// centre; and that centre (ns).
pub fn timed_window(
    scene: &Scene,
    model: LidarModel,
    start_s: f64,
    window_s: f64,
    noise: &LidarNoise,
    seed: u64,
    rig: impl Fn(f64) -> Isometry3<f64>,
) -> (PointCloud, u64) {
    let centre_s = start_s + window_s / 2.0;
    let mut cloud = scan_from(scene, model, start_s, window_s, noise, seed, rig);
    cloud.time.iter_mut().flatten().for_each(|t| *t -= centre_s);
    (cloud, (centre_s * 1e9).round() as u64)
}

/// [`scan`] from a rig whose LiDAR frame lies at `rig(t)` at time `t`, in
/// the frame `scene` has the rig in (x forward: a drive is a translation
/// along x, a turn a rotation about z; [`shuttle`], [`weaving_shuttle`]).
/// Each shot leaves from where the rig then is, in the direction its
/// pattern then points, and each point is in the LiDAR frame of its own
/// shot's moment.
pub fn scan_from(
    scene: &Scene,
    model: LidarModel,
    start_s: f64,
    seconds: f64,
    noise: &LidarNoise,
    seed: u64,
    rig: impl Fn(f64) -> Isometry3<f64>,
) -> PointCloud {
    let first = (start_s.max(0.0) * model.point_rate()).round() as u64;
    let shots = (seconds.max(0.0) * model.point_rate()).round() as u64;
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x01d4_a50f_5ca9 ^ first);
    let range_noise = Normal::new(0.0, noise.range_sigma.max(0.0)).expect("σ ≥ 0");
    let intensity_noise = Normal::new(0.0, noise.intensity_sigma.max(0.0)).expect("σ ≥ 0");
    let spinning = model == LidarModel::Spin64;
    let mut cloud = PointCloud {
        points: Vec::with_capacity(shots as usize),
        intensity: Some(Vec::with_capacity(shots as usize)),
        ring: spinning.then(Vec::new),
        time: Some(Vec::with_capacity(shots as usize)),
        tag: None,
    };
    for index in first..first + shots {
        let shot = shot(model, index);
        let pose = rig(shot.time);
        let (origin, direction) = (Point3::from(pose.translation.vector), pose.rotation * shot.direction);
        let Some(hit) = scene.intersect(&origin, &direction) else { continue };
        if hit.distance > noise.max_range {
            continue;
        }
        let reflectivity = scene.material(&hit).reflectivity(hit.uv[0], hit.uv[1]) as f64;
        // Dark surfaces return less often.
        if rng.random::<f64>() < noise.dropout * (1.0 + 4.0 * (1.0 - reflectivity).powi(3)) {
            continue;
        }
        let range = hit.distance + range_noise.sample(&mut rng);
        let point = shot.direction * range;
        let incidence = hit.normal.dot(&-direction).clamp(0.0, 1.0);
        let intensity =
            (255.0 * reflectivity * (0.75 + 0.25 * incidence) + intensity_noise.sample(&mut rng)).clamp(0.0, 255.0);
        cloud.points.push(Point3::new(point.x as f32, point.y as f32, point.z as f32));
        cloud.intensity.as_mut().expect("created with intensity").push(intensity.round() as f32);
        cloud.time.as_mut().expect("created with time").push(shot.time);
        if let Some(ring) = cloud.ring.as_mut() {
            ring.push(shot.ring);
        }
    }
    cloud
}

/// A rig driving `length_m` forward and back again in `period_s`, smoothly
/// (x = L/2 · (1 − cos 2πt/T): at rest at both ends, π·L/T at the middle),
/// and again every period: a drive that stays in a bounded scene for as
/// long as it lasts, and whose recording loops without a seam.
pub fn shuttle(length_m: f64, period_s: f64) -> impl Fn(f64) -> f64 {
    move |t| length_m / 2.0 * (1.0 - (TAU * t / period_s).cos())
}

/// A [`shuttle`] along a path that curves to the left and back
/// (y = w · (1 − cos 2πx/L), w = `weave_m`: 2w out mid-way, on the line
/// again at either end), the rig heading along it (ψ = atan(2πw/L ·
/// sin 2πx/L)) — forward, then reversing over the same path: its turn rate
/// changes all the time, and reverses with the drive. The rig's pose at `t`
/// for [`scan_from`].
pub fn weaving_shuttle(length_m: f64, weave_m: f64, period_s: f64) -> impl Fn(f64) -> Isometry3<f64> {
    let travel = shuttle(length_m, period_s);
    move |t| {
        let x = travel(t);
        let phase = TAU * x / length_m;
        let heading = (TAU * weave_m / length_m * phase.sin()).atan();
        Isometry3::from_parts(
            Translation3::new(x, weave_m * (1.0 - phase.cos()), 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_weaving_shuttle_heads_along_its_path_and_loops_seamlessly() {
        let (length, weave, period) = (3.0, 0.1, 4.8);
        let rig = weaving_shuttle(length, weave, period);
        let straight = shuttle(length, period);
        for i in 0..48 {
            let t = 0.1 * i as f64 + 0.01;
            let pose = rig(t);
            // Along the shuttle as it goes, out to the side as the path curves.
            assert!((pose.translation.x - straight(t)).abs() < 1e-12);
            assert!((0.0..=2.0 * weave + 1e-12).contains(&pose.translation.y));
            // Heading along the path, forward or reversing: the tangent of a small step.
            let ahead = rig(t + 1e-6).translation.vector - pose.translation.vector;
            if ahead.norm() > 1e-9 {
                let along = pose.rotation * Vector3::x();
                assert!(along.cross(&ahead.normalize()).norm() < 1e-4, "t {t}: heading {along:?}, moving {ahead:?}");
            }
        }
        let end = rig(period);
        assert!((end.translation.vector - rig(0.0).translation.vector).norm() < 1e-9 && end.rotation.angle() < 1e-9);
        // The steepest heading: atan(2πw/L), a quarter of the way along.
        let steepest = rig(period / 6.0).rotation.angle();
        assert!((steepest - (TAU * weave / length).atan()).abs() < 1e-9, "{steepest}");
        // No weave: the straight shuttle.
        let flat = weaving_shuttle(length, 0.0, period)(1.3);
        assert_eq!(flat, Isometry3::translation(straight(1.3), 0.0, 0.0));
    }

    fn angles(model: LidarModel, n: u64) -> Vec<(f64, f64)> {
        (0..n)
            .map(|i| {
                let d = shot(model, i).direction;
                (d.y.atan2(d.x).to_degrees(), d.z.asin().to_degrees())
            })
            .collect()
    }

    #[test]
    fn mid70_stays_inside_its_circular_fov_and_fills_it() {
        let mut max_off_axis: f64 = 0.0;
        let mut quadrants = [0usize; 4];
        for i in 0..100_000 {
            let d = shot(LidarModel::Mid70, i).direction;
            max_off_axis = max_off_axis.max(d.x.acos().to_degrees());
            quadrants[(d.y > 0.0) as usize * 2 + (d.z > 0.0) as usize] += 1;
        }
        assert!(max_off_axis <= 35.2 + 1e-9 && max_off_axis > 34.0, "{max_off_axis}");
        assert!(quadrants.iter().all(|&q| q > 20_000), "{quadrants:?}");
    }

    #[test]
    fn mid70_pattern_does_not_repeat() {
        // Petals pass through the centre at golden-angle steps: no two of the
        // first thousand petals share a direction.
        let petal_period = 1.0 / (MID70_PRISM_HZ[0] - MID70_PRISM_HZ[1]);
        let mut angles: Vec<f64> = (0..1000)
            .map(|k| {
                let d = shot(LidarModel::Mid70, ((k as f64 + 0.25) * petal_period * 100_000.0) as u64).direction;
                d.z.atan2(d.y).rem_euclid(std::f64::consts::PI)
            })
            .collect();
        angles.sort_by(f64::total_cmp);
        let closest = angles.windows(2).map(|w| w[1] - w[0]).fold(f64::MAX, f64::min);
        assert!(closest > 1e-5, "two petals coincide ({closest} rad apart)");
    }

    #[test]
    fn mid360_covers_its_elevation_band_all_around() {
        let a = angles(LidarModel::Mid360, 200_000);
        let (low, high) = a.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &(_, e)| (lo.min(e), hi.max(e)));
        assert!((low - -7.0).abs() < 0.1 && (high - 52.0).abs() < 0.1, "{low} {high}");
        let mut sectors = [false; 36];
        a.iter().for_each(|&(az, _)| sectors[((az + 180.0) / 10.0) as usize % 36] = true);
        assert!(sectors.iter().all(|&s| s));
    }

    #[test]
    fn spin64_fires_64_rings_per_step() {
        let shots: Vec<Shot> = (0..128).map(|i| shot(LidarModel::Spin64, i)).collect();
        assert_eq!(shots[63].ring, 63);
        assert_eq!(shots[64].ring, 0);
        assert_eq!(shots[0].time, shots[63].time);
        assert!((shots[0].direction.z.asin().to_degrees() - -24.9).abs() < 1e-9);
        assert!((shots[63].direction.z.asin().to_degrees() - 2.0).abs() < 1e-9);
        assert!((LidarModel::Spin64.point_rate() * LidarModel::Spin64.default_seconds() - 128_000.0).abs() < 1e-6);
    }

    #[test]
    fn a_later_window_scans_other_shots_of_the_same_scene() {
        let scene = Scene::generate(4);
        let noise = LidarNoise::default();
        let (first, later) = (
            scan(&scene, LidarModel::Mid360, 0.0, 0.05, &noise, 4),
            scan(&scene, LidarModel::Mid360, 0.1, 0.05, &noise, 4),
        );
        let times = later.time.as_ref().unwrap();
        assert!(times.iter().all(|&t| (0.1..0.15).contains(&t)), "{:?}", times.first());
        assert!(first.time.as_ref().unwrap().iter().all(|&t| t < 0.05));
        // Other directions, the same world: both see it out to similar ranges.
        assert_ne!(first.points[..100], later.points[..100]);
        let median_range = |cloud: &PointCloud| {
            let mut r: Vec<f32> = cloud.points.iter().map(|p| p.coords.norm()).collect();
            r.sort_by(f32::total_cmp);
            r[r.len() / 2]
        };
        let (a, b) = (median_range(&first), median_range(&later));
        assert!((a - b).abs() < 0.25 * a, "median ranges {a} and {b} m");
    }

    #[test]
    fn model_names_parse() {
        for model in [LidarModel::Mid70, LidarModel::Mid360, LidarModel::Spin64] {
            assert_eq!(model.name().parse::<LidarModel>().unwrap(), model);
        }
        assert!("hdl32".parse::<LidarModel>().unwrap_err().contains("hdl32"));
    }
}
