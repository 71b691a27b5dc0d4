//! Calibration error metrics (paper, section IV-C) plus the geodesic angle.
//!
//! # Why the Euler angles are taken in the LiDAR frame
//!
//! The paper's rotation error is e_r = ‖r* − r‖₂ over Euler-angle vectors. Taken
//! of `R = ^C_L R` itself, this is meaningless for a forward-looking camera:
//! every such R sits at ZYX pitch −90° (gimbal lock), where yaw and roll trade
//! off freely, so an estimate 0.1° off can read 10°. We therefore take the ZYX
//! angles (yaw, pitch, roll) of `R_canonᵀ·R`, the rotation expressed relative to
//! the canonical axis permutation of eq. 3. For a camera looking roughly along
//! the LiDAR's x axis this is near the identity, far from any singularity, and
//! the angles read as the mounting's yaw, pitch and roll. Differences are wrapped
//! to ±180°. The geodesic angle ‖log(R*ᵀR)‖ is frame-free and is what success is
//! judged by; e_r is reported beside it for comparison with the paper.

use crate::geometry::{canonical_rotation, CameraModel, Extrinsic};
use nalgebra::{Matrix6, Point2, Point3, Rotation3, Unit, Vector3, Vector6};
use rand::Rng;
use serde::Serialize;

/// Errors of an estimated extrinsic against a reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ExtrinsicErrors {
    /// e_r (degrees): ‖r* − r‖₂ of ZYX Euler vectors of `R_canonᵀ·R`, wrapped.
    pub e_r_deg: f64,
    /// e_t (metres): ‖−R*⁻¹t* + R⁻¹t‖₂, the distance between camera centres in the LiDAR frame.
    pub e_t_m: f64,
    /// Geodesic rotation error (degrees): the angle of R*ᵀ·R.
    pub geodesic_deg: f64,
    /// Per-axis Euler differences (degrees): yaw, pitch, roll (estimate − truth).
    pub euler_delta_deg: [f64; 3],
    /// Camera-centre difference in the LiDAR frame (metres): x, y, z (estimate − truth).
    pub translation_delta_m: [f64; 3],
}

/// ZYX Euler angles (yaw, pitch, roll; radians) of the LiDAR-frame rotation
/// `R_canonᵀ·R` (see the module doc).
pub fn lidar_frame_euler(t_camera_lidar: &Extrinsic) -> Vector3<f64> {
    let relative = canonical_rotation().transpose() * t_camera_lidar.rotation.to_rotation_matrix();
    let (roll, pitch, yaw) = relative.euler_angles();
    Vector3::new(yaw, pitch, roll)
}

/// The camera centre expressed in the LiDAR frame: −R⁻¹t.
pub fn camera_centre_in_lidar(t_camera_lidar: &Extrinsic) -> Vector3<f64> {
    t_camera_lidar.inverse().translation.vector
}

/// The extrinsic of a camera turned by `rotation` (LiDAR → camera axes)
/// whose centre sits at `centre` in the LiDAR frame: p_C = R(p_L − c), so t = −R c.
pub fn extrinsic_from_rotation_and_centre(rotation: &Rotation3<f64>, centre: &Vector3<f64>) -> Extrinsic {
    crate::geometry::extrinsic_from_rt(rotation.matrix(), &-(rotation * centre))
}

/// Wraps an angle in radians to (−π, π].
fn wrap_angle(angle: f64) -> f64 {
    let wrapped = angle.rem_euclid(std::f64::consts::TAU);
    if wrapped > std::f64::consts::PI {
        wrapped - std::f64::consts::TAU
    } else {
        wrapped
    }
}

/// The angle (radians) of the rotation taking one orientation to the other.
pub fn geodesic_angle(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    a.angle_to(b)
}

/// Computes e_r, e_t and the geodesic angle of `estimate` against `truth`.
pub fn extrinsic_errors(estimate: &Extrinsic, truth: &Extrinsic) -> ExtrinsicErrors {
    let euler_delta = (lidar_frame_euler(estimate) - lidar_frame_euler(truth)).map(wrap_angle);
    let translation_delta = camera_centre_in_lidar(estimate) - camera_centre_in_lidar(truth);
    ExtrinsicErrors {
        e_r_deg: euler_delta.norm().to_degrees(),
        e_t_m: translation_delta.norm(),
        geodesic_deg: estimate.rotation.angle_to(&truth.rotation).to_degrees(),
        euler_delta_deg: [euler_delta.x.to_degrees(), euler_delta.y.to_degrees(), euler_delta.z.to_degrees()],
        translation_delta_m: [translation_delta.x, translation_delta.y, translation_delta.z],
    }
}

/// How many standard deviations `estimate` lies from `truth` under its
/// reported `covariance`: the squared Mahalanobis distance δᵀ Σ⁻¹ δ of the
/// left perturbation δ = (ω rad, v m) with truth = exp(δ)·estimate, in the
/// convention of [`crate::pnp::PnpSolution::covariance`]. A covariance that
/// describes its estimate's error gives values distributed as χ² with 6
/// degrees of freedom (mean 6, 95 % below 12.59). `None` when the covariance
/// is not finite or not invertible (no uncertainty was reported).
pub fn error_mahalanobis_squared(estimate: &Extrinsic, truth: &Extrinsic, covariance: &Matrix6<f64>) -> Option<f64> {
    if !covariance.iter().all(|v| v.is_finite()) {
        return None;
    }
    let step = truth * estimate.inverse();
    let (omega, v) = (step.rotation.scaled_axis(), step.translation.vector);
    let delta = Vector6::new(omega.x, omega.y, omega.z, v.x, v.y, v.z);
    let inverse = covariance.try_inverse()?;
    Some(delta.dot(&(inverse * delta)))
}

/// The 95 % quantile of χ² with 6 degrees of freedom: an estimate's true
/// error lies inside this [`error_mahalanobis_squared`] with probability 0.95
/// when its covariance is right.
pub const CHI2_6DOF_95: f64 = 12.592;

/// ε: mean pixel distance between projected LiDAR points and their image pixels
/// (paper, section IV-C). Pairs whose point lands behind the camera are counted
/// as missing and excluded; `None` when no pair projects.
pub fn reprojection_error(
    camera: &CameraModel,
    t_camera_lidar: &Extrinsic,
    points_lidar: &[Point3<f64>],
    pixels: &[Point2<f64>],
) -> Option<f64> {
    let (sum, count) = points_lidar
        .iter()
        .zip(pixels)
        .filter_map(|(p, px)| camera.project(&(t_camera_lidar * p)).map(|q| (q - px).norm()))
        .fold((0.0, 0usize), |(s, n), d| (s + d, n + 1));
    (count > 0).then(|| sum / count as f64)
}

/// Mean pixel displacement between the projections of the same cloud under two
/// extrinsics, over points that land inside the image under `truth`: the ε a
/// perfect correspondence set would give when no target is available.
pub fn projection_displacement(
    camera: &CameraModel,
    estimate: &Extrinsic,
    truth: &Extrinsic,
    points_lidar: &[Point3<f32>],
) -> Option<f64> {
    let (sum, count) = points_lidar
        .iter()
        .filter_map(|p| {
            let p = p.cast::<f64>();
            let reference = camera.project(&(truth * p)).filter(|px| camera.contains(px))?;
            let moved = camera.project(&(estimate * p))?;
            Some((moved - reference).norm())
        })
        .fold((0.0, 0usize), |(s, n), d| (s + d, n + 1));
    (count > 0).then(|| sum / count as f64)
}

/// Applies a perturbation expressed in the LiDAR frame — yaw/pitch/roll of the
/// LiDAR-frame rotation (degrees) and a camera-centre shift (metres) — so that
/// [`extrinsic_errors`] of the result against the input reports exactly it.
pub fn perturb_in_lidar_frame(t_camera_lidar: &Extrinsic, ypr_deg: [f64; 3], centre_shift_m: [f64; 3]) -> Extrinsic {
    let euler = lidar_frame_euler(t_camera_lidar);
    let yaw = euler.x + ypr_deg[0].to_radians();
    let pitch = euler.y + ypr_deg[1].to_radians();
    let roll = euler.z + ypr_deg[2].to_radians();
    let rotation = canonical_rotation() * Rotation3::from_euler_angles(roll, pitch, yaw);
    let centre = camera_centre_in_lidar(t_camera_lidar) + Vector3::from(centre_shift_m);
    extrinsic_from_rotation_and_centre(&rotation, &centre)
}

/// `t_camera_lidar` turned by exactly `angle_deg` about a random axis and
/// its camera centre moved by exactly `shift_m` in a random direction, both
/// in the LiDAR frame: the starts of `lcec bench accuracy`'s real frames
/// (3° / 0.15 m), drawn from a seeded `rng` so that a test can take the
/// same start as a bench row.
pub fn perturb_randomly(t_camera_lidar: &Extrinsic, angle_deg: f64, shift_m: f64, rng: &mut impl Rng) -> Extrinsic {
    let mut unit = || {
        Unit::new_normalize(Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ))
    };
    let (axis, direction) = (unit(), unit());
    let rotation =
        t_camera_lidar.rotation.to_rotation_matrix() * Rotation3::from_axis_angle(&axis, angle_deg.to_radians());
    let centre = camera_centre_in_lidar(t_camera_lidar) + direction.into_inner() * shift_m;
    extrinsic_from_rotation_and_centre(&rotation, &centre)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::canonical_extrinsic;
    use approx::assert_relative_eq;

    fn mounted() -> Extrinsic {
        perturb_in_lidar_frame(&canonical_extrinsic(), [3.0, -2.0, 1.0], [0.1, -0.2, 0.05])
    }

    #[test]
    fn the_mahalanobis_distance_counts_each_axis_in_its_own_sigma() {
        use nalgebra::{Isometry3, Translation3, UnitQuaternion};
        let estimate = mounted();
        // σ: 0.01 rad about every axis, 0.02 m along x, 0.1 m along y and z.
        let covariance = Matrix6::from_diagonal(&Vector6::new(1e-4, 1e-4, 1e-4, 4e-4, 1e-2, 1e-2));
        // The truth lies 2σ off about the camera's z axis and 3σ along its x axis.
        let step = Isometry3::from_parts(
            Translation3::new(0.06, 0.0, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.02)),
        );
        let d2 = error_mahalanobis_squared(&estimate, &(step * estimate), &covariance).unwrap();
        assert_relative_eq!(d2, 4.0 + 9.0, epsilon = 1e-9);
        assert_relative_eq!(error_mahalanobis_squared(&estimate, &estimate, &covariance).unwrap(), 0.0);
        // No uncertainty reported: no distance.
        let unknown = Matrix6::from_diagonal_element(f64::INFINITY);
        assert_eq!(error_mahalanobis_squared(&estimate, &(step * estimate), &unknown), None);
        assert_eq!(error_mahalanobis_squared(&estimate, &estimate, &Matrix6::zeros()), None);
    }

    #[test]
    fn identical_extrinsics_have_zero_errors() {
        let e = extrinsic_errors(&mounted(), &mounted());
        assert_relative_eq!(e.e_r_deg, 0.0, epsilon = 1e-9);
        assert_relative_eq!(e.e_t_m, 0.0, epsilon = 1e-12);
        assert_relative_eq!(e.geodesic_deg, 0.0, epsilon = 1e-6);
    }

    #[test]
    fn pure_yaw_offset_reports_that_angle_in_all_rotation_metrics() {
        let truth = mounted();
        let estimate = perturb_in_lidar_frame(&truth, [0.5, 0.0, 0.0], [0.0; 3]);
        let e = extrinsic_errors(&estimate, &truth);
        assert_relative_eq!(e.e_r_deg, 0.5, epsilon = 1e-9);
        assert_relative_eq!(e.euler_delta_deg[0], 0.5, epsilon = 1e-9);
        // Yaw here is about the LiDAR z axis, so the geodesic angle is the same 0.5°.
        assert_relative_eq!(e.geodesic_deg, 0.5, epsilon = 1e-6);
        assert_relative_eq!(e.e_t_m, 0.0, epsilon = 1e-12);
    }

    #[test]
    fn translation_error_is_camera_centre_distance() {
        // Hand-built: R = canonical, t = (0, 0, 0) vs t = (0.03, 0.04, 0) (camera frame)
        // ⇒ centres −Rᵀt differ by ‖(0.03, 0.04, 0)‖ = 0.05.
        let truth = canonical_extrinsic();
        let mut estimate = canonical_extrinsic();
        estimate.translation.vector = Vector3::new(0.03, 0.04, 0.0);
        let e = extrinsic_errors(&estimate, &truth);
        assert_relative_eq!(e.e_t_m, 0.05, epsilon = 1e-12);
        // camera x = −LiDAR y, camera y = −LiDAR z ⇒ centre shift (0, 0.03, 0.04).
        assert_relative_eq!(Vector3::from(e.translation_delta_m), Vector3::new(0.0, 0.03, 0.04), epsilon = 1e-12);
    }

    #[test]
    fn euler_error_is_well_conditioned_for_forward_camera() {
        // A 0.1° geodesic error must read ≈ 0.1° in e_r too: the gimbal-lock trap
        // the LiDAR-frame convention avoids.
        let truth = mounted();
        let estimate = perturb_in_lidar_frame(&truth, [0.0, 0.0, 0.1], [0.0; 3]);
        let e = extrinsic_errors(&estimate, &truth);
        assert_relative_eq!(e.e_r_deg, 0.1, epsilon = 1e-6);
        assert!((e.geodesic_deg - 0.1).abs() < 0.01, "{e:?}");
    }

    #[test]
    fn angle_differences_wrap_at_180_degrees() {
        assert_relative_eq!(wrap_angle(3.0 * std::f64::consts::PI / 2.0), -std::f64::consts::FRAC_PI_2);
        assert_relative_eq!(wrap_angle(-0.1), -0.1, epsilon = 1e-12);
        let truth = perturb_in_lidar_frame(&canonical_extrinsic(), [179.5, 0.0, 0.0], [0.0; 3]);
        let estimate = perturb_in_lidar_frame(&canonical_extrinsic(), [-179.5, 0.0, 0.0], [0.0; 3]);
        assert_relative_eq!(extrinsic_errors(&estimate, &truth).e_r_deg, 1.0, epsilon = 1e-6);
    }

    #[test]
    fn reprojection_error_of_exact_pairs_is_zero_and_of_shifted_pairs_is_the_shift() {
        let camera = CameraModel::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
        let t = canonical_extrinsic();
        let points = [Point3::new(10.0, 1.0, 0.5), Point3::new(5.0, -1.0, 0.2)];
        let pixels: Vec<_> = points.iter().map(|p| camera.project(&(t * p)).unwrap()).collect();
        assert_relative_eq!(reprojection_error(&camera, &t, &points, &pixels).unwrap(), 0.0);
        let shifted: Vec<_> = pixels.iter().map(|p| Point2::new(p.x + 3.0, p.y + 4.0)).collect();
        assert_relative_eq!(reprojection_error(&camera, &t, &points, &shifted).unwrap(), 5.0, epsilon = 1e-9);
        assert!(reprojection_error(&camera, &t, &[Point3::new(-1.0, 0.0, 0.0)], &pixels[..1]).is_none());
    }
}
