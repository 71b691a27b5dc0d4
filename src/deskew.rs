//! Motion compensation ("deskewing") of a LiDAR window taken while the rig moves.
//!
//! A LiDAR measures its points one after another, each where the world was
//! relative to the sensor *when that point was measured*: over a 0.1 s
//! window at 10 m/s the rig moves a metre. The camera takes its picture at
//! one instant, so a window projected as it stands is a scene smeared along
//! the motion — a Livox window's points scattered ±5 % in depth about the
//! camera's instant at 10 m ahead, which moves a point 20° off the optical
//! axis by about a degree, and an accumulated window of a second by ten
//! times that. Deskewing moves every point into the LiDAR frame of one
//! instant (the camera's) under a constant velocity over the window, as
//! KISS-ICP does before it registers (Vizzo et al., RA-L 2023), with the
//! velocity the odometry measured between the windows before.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use thiserror::Error;

use crate::cloud::PointCloud;

/// The rig's constant velocity: a twist, the LiDAR frame's motion per
/// second, so that its pose `t` later is the exponential of `t` times it —
/// a screw motion, whose poses compose exactly (`pose_after(a) ·
/// pose_after(b) = pose_after(a + b)`) as a vehicle's on a steady turn do.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RigVelocity {
    /// Translational part of the twist (m/s; the velocity itself when not turning).
    pub linear: Vector3<f64>,
    /// Rotation per second as a scaled axis (rad/s).
    pub angular: Vector3<f64>,
}

/// SE(3)'s left Jacobian of SO(3) at `phi`: the matrix that takes a twist's
/// translational part, times the time, to the translation of its exponential.
fn left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let k = phi.cross_matrix();
    let (a, b) = if theta < 1e-6 {
        (0.5, 1.0 / 6.0)
    } else {
        ((1.0 - theta.cos()) / (theta * theta), (theta - theta.sin()) / (theta * theta * theta))
    };
    Matrix3::identity() + k * a + k * k * b
}

impl RigVelocity {
    /// The velocity that moves the rig by `motion` (its LiDAR pose at the
    /// later of two windows, in the frame of the earlier) in `period_s`;
    /// `None` unless the period is positive and finite.
    pub fn from_motion(motion: &Isometry3<f64>, period_s: f64) -> Option<Self> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return None;
        }
        let phi = motion.rotation.scaled_axis();
        let rho = left_jacobian(&phi).try_inverse()? * motion.translation.vector;
        Some(Self { linear: rho / period_s, angular: phi / period_s })
    }

    /// The velocity `ahead_s` after this one's instant, where it changes
    /// at the rate it changed from `earlier`, measured `apart_s` before
    /// (a constant acceleration, turning or along the way; each part of the
    /// twist extrapolated on its own, which is exact while the axis of turn
    /// holds, as a vehicle's does).
    pub fn extrapolated(&self, earlier: &Self, apart_s: f64, ahead_s: f64) -> Self {
        let k = ahead_s / apart_s;
        Self {
            linear: self.linear + (self.linear - earlier.linear) * k,
            angular: self.angular + (self.angular - earlier.angular) * k,
        }
    }

    /// Where the LiDAR frame is `dt_s` after the reference instant (before
    /// it for negative `dt_s`), in the reference's LiDAR frame.
    pub fn pose_after(&self, dt_s: f64) -> Isometry3<f64> {
        let phi = self.angular * dt_s;
        Isometry3::from_parts(
            Translation3::from(left_jacobian(&phi) * self.linear * dt_s),
            UnitQuaternion::from_scaled_axis(phi),
        )
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DeskewError {
    #[error("the cloud carries no per-point times, so its points cannot be placed in time")]
    NoTimes,
}

/// `cloud` with every point moved into the LiDAR frame of the instant
/// `at_s` (on the cloud's own time axis), the rig moving at `velocity`:
/// a point measured at time `t` is where the rig's pose `t − at_s` later
/// puts it. Every other channel is kept as it is.
pub fn deskew(cloud: &PointCloud, velocity: &RigVelocity, at_s: f64) -> Result<PointCloud, DeskewError> {
    let times = cloud.time.as_ref().ok_or(DeskewError::NoTimes)?;
    let points = cloud
        .points
        .iter()
        .zip(times)
        .map(|(p, &t)| (velocity.pose_after(t - at_s) * p.cast::<f64>()).cast::<f32>())
        .collect();
    Ok(PointCloud { points, ..cloud.clone() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;

    /// Static world points measured by a rig moving at `velocity`, each at its time.
    fn measured_while_moving(world: &[Point3<f64>], times: &[f64], velocity: &RigVelocity) -> PointCloud {
        PointCloud {
            points: world.iter().zip(times).map(|(w, &t)| (velocity.pose_after(t).inverse() * w).cast()).collect(),
            time: Some(times.to_vec()),
            ..PointCloud::default()
        }
    }

    #[test]
    fn a_moving_rigs_window_is_put_back_where_the_world_was_at_the_chosen_instant() {
        let velocity = RigVelocity { linear: Vector3::new(10.0, 0.5, 0.0), angular: Vector3::new(0.0, 0.0, 0.3) };
        let world: Vec<Point3<f64>> = (0..50).map(|i| Point3::new(5.0 + i as f64, (i % 7) as f64 - 3.0, 1.0)).collect();
        let times: Vec<f64> = (0..50).map(|i| i as f64 * 0.002).collect();
        let raw = measured_while_moving(&world, &times, &velocity);
        // The raw window is smeared by up to the 1 m the rig drove.
        let smear = raw.points.iter().zip(&world).map(|(p, w)| (p.cast::<f64>() - w).norm()).fold(0.0, f64::max);
        assert!(smear > 0.9, "{smear}");
        let fixed = deskew(&raw, &velocity, 0.0).unwrap();
        for (p, w) in fixed.points.iter().zip(&world) {
            assert_relative_eq!(p.cast::<f64>(), *w, epsilon = 1e-4);
        }
        // Into the frame of a later instant: the world as the rig saw it then.
        let later = deskew(&raw, &velocity, 0.05).unwrap();
        let then = velocity.pose_after(0.05).inverse();
        for (p, w) in later.points.iter().zip(&world) {
            assert_relative_eq!(p.cast::<f64>(), then * w, epsilon = 1e-4);
        }
        assert_eq!(fixed.time, raw.time);
    }

    #[test]
    fn the_velocity_of_a_measured_motion_moves_the_rig_by_it_in_the_period() {
        let motion = Isometry3::new(Vector3::new(1.0, -0.1, 0.02), Vector3::new(0.0, 0.01, 0.05));
        let velocity = RigVelocity::from_motion(&motion, 0.1).unwrap();
        assert_relative_eq!(velocity.pose_after(0.1), motion, epsilon = 1e-12);
        assert_relative_eq!(velocity.pose_after(0.05) * velocity.pose_after(0.05), motion, epsilon = 1e-12);
        // Without turning, the velocity is the displacement over the period.
        let straight = RigVelocity::from_motion(&Isometry3::translation(1.0, -0.1, 0.02), 0.1).unwrap();
        assert_relative_eq!(straight.linear, Vector3::new(10.0, -1.0, 0.2), epsilon = 1e-12);
        assert_eq!(straight.angular, Vector3::zeros());
        assert_eq!(RigVelocity::from_motion(&motion, 0.0), None);
        assert_eq!(RigVelocity::from_motion(&motion, f64::NAN), None);
    }

    #[test]
    fn a_velocity_changing_steadily_is_extrapolated_at_its_rate() {
        let earlier = RigVelocity { linear: Vector3::new(8.0, 0.0, 0.0), angular: Vector3::new(0.0, 0.0, 0.1) };
        let later = RigVelocity { linear: Vector3::new(9.0, 0.0, 0.0), angular: Vector3::new(0.0, 0.0, 0.3) };
        // 0.2 s apart, 0.1 s on: half the change again.
        let ahead = later.extrapolated(&earlier, 0.2, 0.1);
        assert!((ahead.linear - Vector3::new(9.5, 0.0, 0.0)).norm() < 1e-12, "{ahead:?}");
        assert!((ahead.angular - Vector3::new(0.0, 0.0, 0.4)).norm() < 1e-12, "{ahead:?}");
        // A steady velocity stays as it is.
        assert_eq!(later.extrapolated(&later, 0.1, 0.05), later);
    }

    #[test]
    fn a_cloud_without_times_is_refused() {
        let cloud = PointCloud { points: vec![Point3::new(1.0, 2.0, 3.0)], ..PointCloud::default() };
        assert_eq!(deskew(&cloud, &RigVelocity::default(), 0.0), Err(DeskewError::NoTimes));
    }
}
