//! Rigid transforms, camera models and projection.
//!
//! Frame convention (DESIGN.md): LiDAR x forward, y left, z up; camera x right,
//! y down, z forward. [`Extrinsic`] is `T_camera_lidar`, the paper's ^C_L T: it
//! maps a LiDAR point into the camera frame, `p_C = R p_L + t`. Metres and
//! radians everywhere inside the library.

use nalgebra::{Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};

/// `T_camera_lidar`: maps points from the **LiDAR** frame to the **camera** frame.
///
/// A plain alias rather than a newtype: every nalgebra operation (composition,
/// inverse, interpolation) applies unchanged, and the name carries the meaning.
pub type Extrinsic = Isometry3<f64>;

/// The paper's canonical LiDAR→virtual-camera rotation (eq. 3): a pure axis
/// permutation that makes a camera look along the LiDAR's x axis
/// (camera x = −LiDAR y, camera y = −LiDAR z, camera z = LiDAR x).
pub fn canonical_rotation() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        0.0, 0.0, -1.0, //
        1.0, 0.0, 0.0,
    ))
}

/// The canonical pose of eq. 3: the rotation of [`canonical_rotation`] with zero
/// translation. The default start of a first calibration.
pub fn canonical_extrinsic() -> Extrinsic {
    Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_rotation_matrix(&canonical_rotation()))
}

/// The rotation nearest (Frobenius norm) to a 3×3 matrix: U·Vᵀ of its SVD,
/// with the sign fixed so the result is proper (det = +1).
pub fn nearest_rotation(m: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.expect("requested U"), svd.v_t.expect("requested Vᵀ"));
    let mut correction = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        correction[(2, 2)] = -1.0;
    }
    Rotation3::from_matrix_unchecked(u * correction * v_t)
}

/// Builds an extrinsic from a 3×3 rotation and a translation, re-orthonormalising
/// the rotation (files carry 6–9 significant digits).
pub fn extrinsic_from_rt(rotation: &Matrix3<f64>, translation: &Vector3<f64>) -> Extrinsic {
    let rotation = nearest_rotation(rotation);
    Isometry3::from_parts(Translation3::from(*translation), UnitQuaternion::from_rotation_matrix(&rotation))
}

/// Lens distortion of a [`CameraModel`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distortion {
    /// An ideal pinhole (also what rectified images use).
    None,
    /// OpenCV `plumb_bob` / radial-tangential: k1, k2, p1, p2, k3.
    PlumbBob { k1: f64, k2: f64, p1: f64, p2: f64, k3: f64 },
    /// OpenCV fisheye (equidistant): θ_d = θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸).
    Equidistant { k1: f64, k2: f64, k3: f64, k4: f64 },
}

impl Distortion {
    /// True when the model leaves normalised coordinates unchanged.
    pub fn is_identity(&self) -> bool {
        match *self {
            Distortion::None => true,
            Distortion::PlumbBob { k1, k2, p1, p2, k3 } => [k1, k2, p1, p2, k3].iter().all(|&c| c == 0.0),
            Distortion::Equidistant { .. } => false,
        }
    }
}

/// A camera: image size, pinhole intrinsics and distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

/// The most pixels [`PoseProjector::project_in_batches`] hands over at once.
pub const PROJECTION_BATCH: usize = 64;

/// `camera.project(pose * p) · scale` for many LiDAR points `p` at one pose:
/// the dense scores project tens of thousands of points per pose tried, and
/// with the rotation as a matrix and one division per point an undistorted
/// projection costs about half of the general path.
#[derive(Debug, Clone, Copy)]
pub struct PoseProjector {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    camera: CameraModel,
    scale: f64,
}

impl PoseProjector {
    /// The (scaled) pixel of a LiDAR point; `None` at or behind the image plane.
    #[inline]
    pub fn pixel(&self, p_lidar: &Point3<f64>) -> Option<Point2<f64>> {
        self.pixel_and_depth(p_lidar).map(|(pixel, _)| pixel)
    }

    /// Hands `visit` the pixels of `points` that project (each with the
    /// value that came with it), in order, a batch of at most
    /// [`PROJECTION_BATCH`] at a time. A dense score reads an image larger
    /// than the cache at each pixel; given a batch, it can make all its
    /// reads first — independent loads close together, which the processor
    /// overlaps — instead of waiting out each one between two projections.
    #[inline]
    pub fn project_in_batches<'p, V>(
        &self,
        points: impl Iterator<Item = (&'p Point3<f64>, V)>,
        mut visit: impl FnMut(&[(Point2<f64>, V)]),
    ) {
        let mut landed = Vec::with_capacity(PROJECTION_BATCH);
        let mut points = points.peekable();
        while points.peek().is_some() {
            landed.clear();
            landed
                .extend(points.by_ref().take(PROJECTION_BATCH).filter_map(|(p, value)| Some((self.pixel(p)?, value))));
            visit(&landed);
        }
    }

    /// The (scaled) pixel of a LiDAR point and its depth (camera z, m).
    #[inline]
    pub fn pixel_and_depth(&self, p_lidar: &Point3<f64>) -> Option<(Point2<f64>, f64)> {
        let c = &self.camera;
        let q = self.rotation * p_lidar.coords + self.translation;
        if !matches!(c.distortion, Distortion::None) {
            return c.project(&Point3::from(q)).map(|px| (Point2::from(px.coords * self.scale), q.z));
        }
        if q.z <= MIN_DEPTH {
            return None;
        }
        let inverse_depth = self.scale / q.z;
        let pixel =
            Point2::new(c.fx * q.x * inverse_depth + c.cx * self.scale, c.fy * q.y * inverse_depth + c.cy * self.scale);
        Some((pixel, q.z))
    }
}

/// Iterations for the inverse distortion solvers; both converge quadratically,
/// so this bound is only reached for points far outside the valid lens field.
const UNDISTORT_MAX_ITERATIONS: usize = 30;

/// Points closer to the image plane than this (m) do not project.
const MIN_DEPTH: f64 = 1e-6;

impl CameraModel {
    /// An undistorted pinhole camera.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { width, height, fx, fy, cx, cy, distortion: Distortion::None }
    }

    /// The 3×3 camera matrix K.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The same intrinsics without distortion: the camera of an undistorted image.
    pub fn without_distortion(&self) -> Self {
        Self { distortion: Distortion::None, ..*self }
    }

    /// True when the pixel lies inside the image (pixel centres at integer + 0.5
    /// convention is not assumed: the image spans `[0, width) × [0, height)`).
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        pixel.x >= 0.0 && pixel.y >= 0.0 && pixel.x < self.width as f64 && pixel.y < self.height as f64
    }

    /// Projects a point given in the camera frame to a pixel, applying distortion.
    /// `None` for points at or behind the image plane. The pixel may fall outside
    /// the image; check with [`CameraModel::contains`].
    pub fn project(&self, p_camera: &Point3<f64>) -> Option<Point2<f64>> {
        if p_camera.z <= MIN_DEPTH {
            return None;
        }
        let normalised = Vector2::new(p_camera.x / p_camera.z, p_camera.y / p_camera.z);
        let distorted = self.distort(&normalised);
        Some(self.pixel_of(&distorted))
    }

    /// Projects many LiDAR points at one pose: see [`PoseProjector`].
    pub fn projector(&self, pose: &Extrinsic, scale: f64) -> PoseProjector {
        PoseProjector {
            rotation: pose.rotation.to_rotation_matrix().into_inner(),
            translation: pose.translation.vector,
            camera: *self,
            scale,
        }
    }

    /// The widest angle (rad) between the optical axis and the ray of any
    /// pixel: the half-angle of the cone that holds the whole view, measured
    /// through the lens model so that a fisheye's wide field is right too.
    pub fn half_field_of_view(&self) -> f64 {
        // The widest ray leaves through the border; 16 samples per side find
        // it to well under a degree for any realistic distortion.
        const PER_SIDE: usize = 16;
        let (w, h) = (self.width as f64, self.height as f64);
        let border = (0..=PER_SIDE).flat_map(|i| {
            let f = i as f64 / PER_SIDE as f64;
            [Point2::new(f * w, 0.0), Point2::new(f * w, h), Point2::new(0.0, f * h), Point2::new(w, f * h)]
        });
        border.map(|pixel| self.unproject(&pixel).angle(&Vector3::z())).fold(0.0, f64::max)
    }

    /// Unprojects a pixel to a unit-length viewing ray in the camera frame.
    pub fn unproject(&self, pixel: &Point2<f64>) -> Vector3<f64> {
        let normalised = self.undistort(&self.normalised_of(pixel));
        Vector3::new(normalised.x, normalised.y, 1.0).normalize()
    }

    /// Maps a pixel of the raw (distorted) image to where an ideal pinhole camera
    /// with the same K would have seen it.
    pub fn undistort_pixel(&self, pixel: &Point2<f64>) -> Point2<f64> {
        self.pixel_of(&self.undistort(&self.normalised_of(pixel)))
    }

    /// Inverse of [`CameraModel::undistort_pixel`].
    pub fn distort_pixel(&self, pixel: &Point2<f64>) -> Point2<f64> {
        self.pixel_of(&self.distort(&self.normalised_of(pixel)))
    }

    fn pixel_of(&self, normalised: &Vector2<f64>) -> Point2<f64> {
        Point2::new(self.fx * normalised.x + self.cx, self.fy * normalised.y + self.cy)
    }

    fn normalised_of(&self, pixel: &Point2<f64>) -> Vector2<f64> {
        Vector2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy)
    }

    /// Applies the distortion model to normalised image coordinates (x/z, y/z).
    pub fn distort(&self, xy: &Vector2<f64>) -> Vector2<f64> {
        match self.distortion {
            Distortion::None => *xy,
            Distortion::PlumbBob { k1, k2, p1, p2, k3 } => {
                let (x, y) = (xy.x, xy.y);
                let r2 = x * x + y * y;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                Vector2::new(
                    x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                    y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
                )
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let r = xy.norm();
                if r < 1e-12 {
                    return *xy;
                }
                let theta = r.atan();
                let t2 = theta * theta;
                let theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
                xy * (theta_d / r)
            }
        }
    }

    /// Inverts [`CameraModel::distort`]: Newton iterations (a 2×2 system for
    /// plumb_bob, a scalar one in θ for the equidistant model).
    pub fn undistort(&self, distorted: &Vector2<f64>) -> Vector2<f64> {
        match self.distortion {
            Distortion::None => *distorted,
            Distortion::PlumbBob { .. } => {
                let mut xy = *distorted;
                for _ in 0..UNDISTORT_MAX_ITERATIONS {
                    let residual = self.distort(&xy) - distorted;
                    if residual.norm_squared() < 1e-24 {
                        break;
                    }
                    let jacobian = self.distortion_jacobian(&xy);
                    match jacobian.try_inverse() {
                        Some(inverse) => xy -= inverse * residual,
                        None => break,
                    }
                }
                xy
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let theta_d = distorted.norm();
                if theta_d < 1e-12 {
                    return *distorted;
                }
                let mut theta = theta_d;
                for _ in 0..UNDISTORT_MAX_ITERATIONS {
                    let t2 = theta * theta;
                    let f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d;
                    let df = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
                    if df.abs() < 1e-12 {
                        break;
                    }
                    let step = f / df;
                    theta -= step;
                    if step.abs() < 1e-14 {
                        break;
                    }
                }
                distorted * (theta.tan() / theta_d)
            }
        }
    }

    /// ∂distort/∂(x, y) for the plumb_bob model.
    fn distortion_jacobian(&self, xy: &Vector2<f64>) -> nalgebra::Matrix2<f64> {
        let Distortion::PlumbBob { k1, k2, p1, p2, k3 } = self.distortion else {
            return nalgebra::Matrix2::identity();
        };
        let (x, y) = (xy.x, xy.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // d(radial)/d(r2)
        let dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        nalgebra::Matrix2::new(
            radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x,
            2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y,
            2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y,
            radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x,
        )
    }
}

/// Projects LiDAR points through an extrinsic and a camera; returns, per point,
/// its pixel when it lands inside the image in front of the camera.
pub fn project_points(
    camera: &CameraModel,
    t_camera_lidar: &Extrinsic,
    points_lidar: &[Point3<f32>],
) -> Vec<Option<Point2<f64>>> {
    points_lidar
        .iter()
        .map(|p| {
            let p_camera = t_camera_lidar * p.cast::<f64>();
            camera.project(&p_camera).filter(|px| camera.contains(px))
        })
        .collect()
}

/// Rotation by roll (x), pitch (y), yaw (z) in radians, composed as
/// R = Rz(yaw)·Ry(pitch)·Rx(roll) (the ZYX / URDF `rpy` convention).
pub fn rotation_from_rpy(roll: f64, pitch: f64, yaw: f64) -> Rotation3<f64> {
    Rotation3::from_euler_angles(roll, pitch, yaw)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn plumb_bob_camera() -> CameraModel {
        CameraModel {
            distortion: Distortion::PlumbBob { k1: -0.28, k2: 0.07, p1: 0.0002, p2: -0.0004, k3: 0.01 },
            ..CameraModel::pinhole(1200, 800, 900.0, 905.0, 600.0, 400.0)
        }
    }

    #[test]
    fn canonical_rotation_looks_along_lidar_x() {
        let r = canonical_rotation();
        // LiDAR forward is the camera's optical axis, LiDAR left is camera −x, LiDAR up is camera −y.
        assert_relative_eq!(r * Vector3::x(), Vector3::z());
        assert_relative_eq!(r * Vector3::y(), -Vector3::x());
        assert_relative_eq!(r * Vector3::z(), -Vector3::y());
        assert_relative_eq!(r.matrix().determinant(), 1.0);
    }

    #[test]
    fn pinhole_projects_hand_computed_pixel() {
        let camera = CameraModel::pinhole(640, 480, 500.0, 400.0, 320.0, 240.0);
        let px = camera.project(&Point3::new(1.0, -0.5, 4.0)).unwrap();
        // u = 500·0.25 + 320, v = 400·(−0.125) + 240
        assert_relative_eq!(px, Point2::new(445.0, 190.0));
        assert!(camera.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn lidar_point_ahead_projects_to_principal_point_under_canonical_pose() {
        let camera = CameraModel::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
        let projected = project_points(
            &camera,
            &canonical_extrinsic(),
            &[Point3::new(10.0, 0.0, 0.0), Point3::new(-10.0, 0.0, 0.0)],
        );
        assert_relative_eq!(projected[0].unwrap(), Point2::new(320.0, 240.0));
        assert!(projected[1].is_none());
        // 1 m to the left at 10 m: u = 320 − 500·0.1.
        let left = project_points(&camera, &canonical_extrinsic(), &[Point3::new(10.0, 1.0, 0.0)]);
        assert_relative_eq!(left[0].unwrap(), Point2::new(270.0, 240.0), epsilon = 1e-4);
    }

    #[test]
    fn plumb_bob_distorts_hand_computed_value() {
        let camera = CameraModel {
            distortion: Distortion::PlumbBob { k1: 0.1, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0 },
            ..CameraModel::pinhole(100, 100, 100.0, 100.0, 50.0, 50.0)
        };
        // x = 0.3, y = 0.4 ⇒ r² = 0.25, radial = 1.025 ⇒ (0.3075, 0.41)
        let d = camera.distort(&Vector2::new(0.3, 0.4));
        assert_relative_eq!(d, Vector2::new(0.3075, 0.41), epsilon = 1e-12);
    }

    #[test]
    fn plumb_bob_undistort_inverts_distort() {
        let camera = plumb_bob_camera();
        for &(u, v) in &[(10.0, 10.0), (600.0, 400.0), (1190.0, 20.0), (300.0, 700.0)] {
            let raw = Point2::new(u, v);
            let ideal = camera.undistort_pixel(&raw);
            assert_relative_eq!(camera.distort_pixel(&ideal), raw, epsilon = 1e-7);
        }
    }

    #[test]
    fn equidistant_round_trips_and_matches_hand_value() {
        let camera = CameraModel {
            distortion: Distortion::Equidistant { k1: 0.05, k2: -0.01, k3: 0.002, k4: -0.0001 },
            ..CameraModel::pinhole(1000, 1000, 300.0, 300.0, 500.0, 500.0)
        };
        // r = 1 ⇒ θ = π/4, θ_d = θ(1 + 0.05θ² − 0.01θ⁴ + 0.002θ⁶ − 0.0001θ⁸)
        let theta = std::f64::consts::FRAC_PI_4;
        let t2 = theta * theta;
        let theta_d = theta * (1.0 + 0.05 * t2 - 0.01 * t2 * t2 + 0.002 * t2.powi(3) - 0.0001 * t2.powi(4));
        let d = camera.distort(&Vector2::new(1.0, 0.0));
        assert_relative_eq!(d.x, theta_d, epsilon = 1e-12);
        let ray = camera.unproject(&camera.project(&Point3::new(0.7, -0.4, 1.0)).unwrap());
        assert_relative_eq!(ray, Vector3::new(0.7, -0.4, 1.0).normalize(), epsilon = 1e-9);
    }

    #[test]
    fn unproject_inverts_project_with_distortion() {
        let camera = plumb_bob_camera();
        let p = Point3::new(-0.8, 0.3, 2.5);
        let ray = camera.unproject(&camera.project(&p).unwrap());
        assert_relative_eq!(ray, p.coords.normalize(), epsilon = 1e-9);
    }

    #[test]
    fn half_field_of_view_is_the_corner_ray_of_a_pinhole_and_wider_through_a_fisheye() {
        let pinhole = CameraModel::pinhole(1200, 800, 900.0, 905.0, 600.0, 400.0);
        let corner = (600.0f64 / 900.0).hypot(400.0 / 905.0).atan();
        assert_relative_eq!(pinhole.half_field_of_view(), corner, epsilon = 1e-12);
        let fisheye =
            CameraModel { distortion: Distortion::Equidistant { k1: 0.0, k2: 0.0, k3: 0.0, k4: 0.0 }, ..pinhole };
        // Equidistant: the angle is the radius over the focal length.
        assert_relative_eq!(fisheye.half_field_of_view(), (600.0f64 / 900.0).hypot(400.0 / 905.0), epsilon = 1e-6);
    }

    #[test]
    fn projector_agrees_with_project_for_every_distortion() {
        let pose = Extrinsic::from_parts(
            Translation3::new(0.1, -0.2, 0.05),
            UnitQuaternion::from_euler_angles(0.03, -0.02, 0.05) * canonical_extrinsic().rotation,
        );
        let pinhole = CameraModel::pinhole(1200, 800, 900.0, 905.0, 600.0, 400.0);
        for camera in [pinhole, plumb_bob_camera()] {
            let projector = camera.projector(&pose, 0.5);
            for p in [Point3::new(5.0, 0.4, -0.3), Point3::new(12.0, -3.0, 1.5), Point3::new(2.0, 0.9, 0.6)] {
                let expected = camera.project(&(pose * p)).unwrap().coords * 0.5;
                let (pixel, depth) = projector.pixel_and_depth(&p).unwrap();
                assert_relative_eq!(pixel.coords, expected, epsilon = 1e-9);
                assert_relative_eq!(depth, (pose * p).z, epsilon = 1e-12);
            }
            // Behind the camera: no pixel, on either path.
            assert!(projector.pixel(&Point3::new(-5.0, 0.0, 0.0)).is_none());
        }
    }

    #[test]
    fn batches_hand_over_every_projecting_point_in_order_and_no_other() {
        let camera = CameraModel::pinhole(1200, 800, 900.0, 905.0, 600.0, 400.0);
        let projector = camera.projector(&canonical_extrinsic(), 1.0);
        // Three batches' worth, every third point behind the camera.
        let points: Vec<Point3<f64>> = (0..3 * PROJECTION_BATCH)
            .map(|i| Point3::new(if i % 3 == 0 { -4.0 } else { 4.0 + i as f64 * 0.01 }, i as f64 * 0.003, 0.2))
            .collect();
        let one_by_one: Vec<(Point2<f64>, usize)> =
            points.iter().enumerate().filter_map(|(i, p)| projector.pixel(p).map(|px| (px, i))).collect();
        let mut batched = Vec::new();
        let mut batches = 0;
        projector.project_in_batches(points.iter().zip(0..), |landed| {
            assert!(landed.len() <= PROJECTION_BATCH);
            batched.extend_from_slice(landed);
            batches += 1;
        });
        assert_eq!(batched, one_by_one);
        assert_eq!((batches, batched.len()), (3, 2 * PROJECTION_BATCH));
    }
    #[test]
    fn extrinsic_from_rt_reorthonormalises() {
        let mut r = *canonical_rotation().matrix();
        r[(0, 1)] += 1e-6;
        let t = extrinsic_from_rt(&r, &Vector3::new(0.1, 0.2, 0.3));
        let m = t.rotation.to_rotation_matrix();
        assert_relative_eq!(m.matrix().transpose() * m.matrix(), Matrix3::identity(), epsilon = 1e-12);
        assert_relative_eq!(t.translation.vector, Vector3::new(0.1, 0.2, 0.3));
    }
}
