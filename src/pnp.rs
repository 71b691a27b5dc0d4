//! Robust Perspective-n-Point: EPnP (Lepetit, Moreno-Noguer & Fua, IJCV 2009)
//! inside RANSAC, then Levenberg–Marquardt on the inliers minimising the
//! reprojection error through the full camera model (distortion included),
//! with a covariance from the final Jacobian.
//!
//! Written here with nalgebra rather than taken from a crate: the maintained
//! Rust option (kornia-pnp) is f32-only and brings a second nalgebra and
//! glam; calibration wants f64, the project's distortion models inside the
//! refinement, and the prior pose (the virtual camera) as a hypothesis.

use crate::geometry::{CameraModel, Extrinsic};
use nalgebra::{
    DMatrix, Isometry3, Matrix3, Matrix6, Point2, Point3, SymmetricEigen, Translation3, UnitQuaternion, Vector2,
    Vector3, Vector6,
};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

/// Why a pose could not be estimated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PnpError {
    #[error("PnP needs at least {required} correspondences, got {actual}")]
    InsufficientCorrespondences { required: usize, actual: usize },
    #[error("{points} points but {pixels} pixels")]
    MismatchedLengths { points: usize, pixels: usize },
    #[error("no pose hypothesis had {required} inliers (best had {best})")]
    NoConsensus { required: usize, best: usize },
}

/// RANSAC and refinement parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpParams {
    /// A correspondence is an inlier when it reprojects within this many pixels.
    /// Mask corners are located to a few pixels; 6 px keeps them and rejects mismatches.
    pub inlier_threshold_px: f64,
    pub max_iterations: usize,
    /// Stop early once this confidence of having drawn an outlier-free sample is reached.
    pub confidence: f64,
    /// Points per EPnP hypothesis (6: stable for EPnP, small enough for RANSAC).
    pub sample_size: usize,
    pub min_inliers: usize,
    pub lm_iterations: usize,
    pub seed: u64,
}

impl Default for PnpParams {
    fn default() -> Self {
        Self {
            inlier_threshold_px: 6.0,
            max_iterations: 500,
            confidence: 0.999,
            sample_size: 6,
            min_inliers: 6,
            lm_iterations: 30,
            seed: 0x9e37,
        }
    }
}

/// A robust pose estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct PnpSolution {
    /// Maps the points' frame (LiDAR) into the camera frame.
    pub pose: Extrinsic,
    /// Indices of the inlier correspondences.
    pub inliers: Vec<usize>,
    /// Mean reprojection error over the inliers (px) — the paper's ε (eq. 9).
    pub mean_error_px: f64,
    /// 6×6 covariance of the left perturbation (ω [rad], v [m]) of `pose`.
    pub covariance: Matrix6<f64>,
}

/// 1-σ rotation uncertainty per axis (degrees) of a pose covariance (ω rad, v m).
pub fn rotation_sigma_deg(covariance: &Matrix6<f64>) -> [f64; 3] {
    [0, 1, 2].map(|i| covariance[(i, i)].max(0.0).sqrt().to_degrees())
}

/// 1-σ translation uncertainty per axis (metres) of a pose covariance (ω rad, v m).
pub fn translation_sigma_m(covariance: &Matrix6<f64>) -> [f64; 3] {
    [3, 4, 5].map(|i| covariance[(i, i)].max(0.0).sqrt())
}

fn reprojection_error(camera: &CameraModel, pose: &Extrinsic, point: &Point3<f64>, pixel: &Point2<f64>) -> f64 {
    camera.project(&(pose * point)).map_or(f64::INFINITY, |q| (q - pixel).norm())
}

/// EPnP on normalised, undistorted image coordinates. `None` for degenerate
/// (e.g. planar or collinear) configurations.
pub fn epnp(points: &[Point3<f64>], normalised: &[Vector2<f64>]) -> Option<Extrinsic> {
    let n = points.len();
    if n < 4 || normalised.len() != n {
        return None;
    }
    // Control points: centroid plus the principal axes scaled by their spread.
    let centroid = points.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords) / n as f64;
    let mut covariance = Matrix3::zeros();
    for p in points {
        let d = p.coords - centroid;
        covariance += d * d.transpose();
    }
    covariance /= n as f64;
    let eigen = SymmetricEigen::new(covariance);
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    if eigen.eigenvalues[order[2]] < 1e-10 * eigen.eigenvalues[order[0]].max(1e-300) {
        return None;
    }
    let mut controls = [centroid; 4];
    for (k, &axis) in order.iter().enumerate() {
        controls[k + 1] = centroid + eigen.eigenvectors.column(axis) * eigen.eigenvalues[axis].sqrt();
    }
    // Barycentric coordinates of every point.
    let basis =
        Matrix3::from_columns(&[controls[1] - controls[0], controls[2] - controls[0], controls[3] - controls[0]]);
    let inverse = basis.try_inverse()?;
    let alphas: Vec<[f64; 4]> = points
        .iter()
        .map(|p| {
            let a = inverse * (p.coords - controls[0]);
            [1.0 - a.x - a.y - a.z, a.x, a.y, a.z]
        })
        .collect();
    // M x = 0 with x the camera-frame control points (12 unknowns).
    let mut m = DMatrix::zeros(2 * n, 12);
    for (i, (alpha, uv)) in alphas.iter().zip(normalised).enumerate() {
        for j in 0..4 {
            m[(2 * i, 3 * j)] = alpha[j];
            m[(2 * i, 3 * j + 2)] = -alpha[j] * uv.x;
            m[(2 * i + 1, 3 * j + 1)] = alpha[j];
            m[(2 * i + 1, 3 * j + 2)] = -alpha[j] * uv.y;
        }
    }
    let mtm = m.transpose() * &m;
    let eigen = SymmetricEigen::new(mtm);
    let mut order: Vec<usize> = (0..12).collect();
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    let kernel: Vec<nalgebra::DVector<f64>> =
        order[..4].iter().map(|&c| eigen.eigenvectors.column(c).into_owned()).collect();

    // Distance constraints between control points: L β = ρ.
    const PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];
    let diff = |v: &nalgebra::DVector<f64>, a: usize, b: usize| {
        Vector3::new(v[3 * a] - v[3 * b], v[3 * a + 1] - v[3 * b + 1], v[3 * a + 2] - v[3 * b + 2])
    };
    let mut l = nalgebra::SMatrix::<f64, 6, 10>::zeros();
    let mut rho = nalgebra::SVector::<f64, 6>::zeros();
    for (row, &(a, b)) in PAIRS.iter().enumerate() {
        let d: Vec<Vector3<f64>> = kernel.iter().map(|v| diff(v, a, b)).collect();
        let terms = [
            d[0].dot(&d[0]),
            2.0 * d[0].dot(&d[1]),
            d[1].dot(&d[1]),
            2.0 * d[0].dot(&d[2]),
            2.0 * d[1].dot(&d[2]),
            d[2].dot(&d[2]),
            2.0 * d[0].dot(&d[3]),
            2.0 * d[1].dot(&d[3]),
            2.0 * d[2].dot(&d[3]),
            d[3].dot(&d[3]),
        ];
        for (c, t) in terms.iter().enumerate() {
            l[(row, c)] = *t;
        }
        rho[row] = (controls[a] - controls[b]).norm_squared();
    }
    let solve = |columns: &[usize]| -> Option<nalgebra::DVector<f64>> {
        let sub = DMatrix::from_fn(6, columns.len(), |r, c| l[(r, columns[c])]);
        let rhs = nalgebra::DVector::from_column_slice(rho.as_slice());
        sub.svd(true, true).solve(&rhs, 1e-12).ok()
    };
    let mut candidates: Vec<[f64; 4]> = Vec::new();
    if let Some(b) = solve(&[0, 1, 3, 6]) {
        // β11 = β1² may come out negative: then the solution is −b (as OpenCV does).
        let (b1, sign) = (b[0].abs().sqrt(), b[0].signum());
        if b1 > 0.0 {
            candidates.push([b1, sign * b[1] / b1, sign * b[2] / b1, sign * b[3] / b1]);
        }
    }
    if let Some(b) = solve(&[0, 1, 2]) {
        let (b1, b2) = (b[0].abs().sqrt(), b[2].abs().sqrt());
        if b1 > 0.0 {
            candidates.push([b1, if b[1] < 0.0 { -b2 } else { b2 }, 0.0, 0.0]);
        }
    }
    if let Some(b) = solve(&[0, 1, 2, 3, 4]) {
        let (b1, b2) = (b[0].abs().sqrt(), b[2].abs().sqrt());
        if b1 > 0.0 {
            candidates.push([b1, if b[1] < 0.0 { -b2 } else { b2 }, b[3] / b1, 0.0]);
        }
    }
    let mut best: Option<(f64, Extrinsic)> = None;
    for beta in candidates {
        let beta = gauss_newton_betas(&l, &rho, beta);
        let mut camera_controls = [Vector3::zeros(); 4];
        for (j, control) in camera_controls.iter_mut().enumerate() {
            for (k, v) in kernel.iter().enumerate() {
                *control += Vector3::new(v[3 * j], v[3 * j + 1], v[3 * j + 2]) * beta[k];
            }
        }
        let mut camera_points: Vec<Vector3<f64>> =
            alphas.iter().map(|a| (0..4).map(|j| camera_controls[j] * a[j]).sum()).collect();
        if camera_points.iter().map(|p| p.z).sum::<f64>() < 0.0 {
            camera_points.iter_mut().for_each(|p| *p = -*p);
        }
        let Some(pose) = absolute_orientation(points, &camera_points) else { continue };
        let error: f64 = points
            .iter()
            .zip(normalised)
            .map(|(p, uv)| {
                let q = pose * p;
                if q.z <= 0.0 {
                    1e6
                } else {
                    (Vector2::new(q.x / q.z, q.y / q.z) - uv).norm_squared()
                }
            })
            .sum();
        if best.as_ref().is_none_or(|(e, _)| error < *e) {
            best = Some((error, pose));
        }
    }
    best.map(|(_, pose)| pose)
}

/// Gauss–Newton on the four β of EPnP against the six distance constraints.
fn gauss_newton_betas(
    l: &nalgebra::SMatrix<f64, 6, 10>,
    rho: &nalgebra::SVector<f64, 6>,
    mut beta: [f64; 4],
) -> [f64; 4] {
    for _ in 0..5 {
        let mut jacobian = nalgebra::SMatrix::<f64, 6, 4>::zeros();
        let mut residual = nalgebra::SVector::<f64, 6>::zeros();
        let [b1, b2, b3, b4] = beta;
        let products = [b1 * b1, b1 * b2, b2 * b2, b1 * b3, b2 * b3, b3 * b3, b1 * b4, b2 * b4, b3 * b4, b4 * b4];
        for r in 0..6 {
            let row = l.row(r);
            jacobian[(r, 0)] = 2.0 * row[0] * b1 + row[1] * b2 + row[3] * b3 + row[6] * b4;
            jacobian[(r, 1)] = row[1] * b1 + 2.0 * row[2] * b2 + row[4] * b3 + row[7] * b4;
            jacobian[(r, 2)] = row[3] * b1 + row[4] * b2 + 2.0 * row[5] * b3 + row[8] * b4;
            jacobian[(r, 3)] = row[6] * b1 + row[7] * b2 + row[8] * b3 + 2.0 * row[9] * b4;
            residual[r] = rho[r] - (0..10).map(|c| row[c] * products[c]).sum::<f64>();
        }
        let Some(step) =
            (jacobian.transpose() * jacobian).try_inverse().map(|inv| inv * jacobian.transpose() * residual)
        else {
            break;
        };
        for (b, s) in beta.iter_mut().zip(step.iter()) {
            *b += s;
        }
    }
    beta
}

/// The rigid transform taking `world` points onto `camera` points (Kabsch).
fn absolute_orientation(world: &[Point3<f64>], camera: &[Vector3<f64>]) -> Option<Extrinsic> {
    let n = world.len() as f64;
    let cw = world.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let cc = camera.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let mut h = Matrix3::zeros();
    for (w, c) in world.iter().zip(camera) {
        h += (c - cc) * (w.coords - cw).transpose();
    }
    let rotation = crate::geometry::nearest_rotation(&h);
    if !rotation.matrix().iter().all(|v| v.is_finite()) {
        return None;
    }
    let translation = cc - rotation * cw;
    Some(Isometry3::from_parts(Translation3::from(translation), UnitQuaternion::from_rotation_matrix(&rotation)))
}

/// Robust PnP: EPnP hypotheses from random samples (plus `prior`, when
/// given, as one more hypothesis), the largest consensus set, then LM on it.
pub fn solve_pnp_ransac(
    camera: &CameraModel,
    points: &[Point3<f64>],
    pixels: &[Point2<f64>],
    prior: Option<&Extrinsic>,
    params: &PnpParams,
) -> Result<PnpSolution, PnpError> {
    if points.len() != pixels.len() {
        return Err(PnpError::MismatchedLengths { points: points.len(), pixels: pixels.len() });
    }
    let required = params.sample_size.max(params.min_inliers).max(4);
    if points.len() < required {
        return Err(PnpError::InsufficientCorrespondences { required, actual: points.len() });
    }
    let normalised: Vec<Vector2<f64>> = pixels
        .iter()
        .map(|px| {
            let ray = camera.unproject(px);
            Vector2::new(ray.x / ray.z, ray.y / ray.z)
        })
        .collect();
    let inliers_of = |pose: &Extrinsic| -> Vec<usize> {
        (0..points.len())
            .filter(|&i| reprojection_error(camera, pose, &points[i], &pixels[i]) < params.inlier_threshold_px)
            .collect()
    };
    let mut best: Vec<usize> = prior.map(&inliers_of).unwrap_or_default();
    let mut best_pose = prior.copied();
    let mut rng = Pcg64Mcg::seed_from_u64(params.seed);
    let mut iterations = params.max_iterations;
    let mut i = 0;
    while i < iterations {
        i += 1;
        let sample = sample(&mut rng, points.len(), params.sample_size);
        let sample_points: Vec<Point3<f64>> = sample.iter().map(|k| points[k]).collect();
        let sample_normalised: Vec<Vector2<f64>> = sample.iter().map(|k| normalised[k]).collect();
        let Some(pose) = epnp(&sample_points, &sample_normalised) else { continue };
        let inliers = inliers_of(&pose);
        if inliers.len() > best.len() {
            best = inliers;
            best_pose = Some(pose);
            // Adaptive bound: iterations needed to draw one all-inlier sample with the wanted confidence.
            let ratio = best.len() as f64 / points.len() as f64;
            let p_good = ratio.powi(params.sample_size as i32);
            if p_good > 0.0 && p_good < 1.0 {
                let needed = ((1.0 - params.confidence).ln() / (1.0 - p_good).ln()).ceil();
                iterations = iterations.min(needed.max(1.0) as usize);
            } else if p_good >= 1.0 {
                break;
            }
        }
    }
    let pose = match best_pose {
        Some(pose) if best.len() >= params.min_inliers => pose,
        _ => return Err(PnpError::NoConsensus { required: params.min_inliers, best: best.len() }),
    };
    // Refine on the consensus set, re-select inliers, refine once more.
    let mut refined = refine_lm(camera, points, pixels, &best, &pose, params.lm_iterations);
    let inliers = inliers_of(&refined);
    if inliers.len() >= params.min_inliers {
        refined = refine_lm(camera, points, pixels, &inliers, &refined, params.lm_iterations);
        best = inliers_of(&refined);
    }
    if best.len() < params.min_inliers {
        return Err(PnpError::NoConsensus { required: params.min_inliers, best: best.len() });
    }
    let mean_error_px = best.iter().map(|&k| reprojection_error(camera, &refined, &points[k], &pixels[k])).sum::<f64>()
        / best.len() as f64;
    let covariance = pose_covariance(camera, points, pixels, &best, &refined);
    Ok(PnpSolution { pose: refined, inliers: best, mean_error_px, covariance })
}

/// Applies the left perturbation exp(δ)·T with δ = (ω, v).
pub(crate) fn perturb(pose: &Extrinsic, delta: &Vector6<f64>) -> Extrinsic {
    let step = Isometry3::from_parts(
        Translation3::new(delta[3], delta[4], delta[5]),
        UnitQuaternion::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2])),
    );
    step * pose
}

/// Residuals (projected − observed, px) and their numerical Jacobian w.r.t. δ.
fn residuals_and_jacobian(
    camera: &CameraModel,
    points: &[Point3<f64>],
    pixels: &[Point2<f64>],
    subset: &[usize],
    pose: &Extrinsic,
) -> (nalgebra::DVector<f64>, DMatrix<f64>) {
    const STEP: f64 = 1e-6;
    let residual = |pose: &Extrinsic| -> nalgebra::DVector<f64> {
        let mut r = nalgebra::DVector::zeros(2 * subset.len());
        for (row, &k) in subset.iter().enumerate() {
            // Points behind the camera contribute a large, constant residual.
            let q = camera.project(&(pose * points[k])).unwrap_or(Point2::new(1e4, 1e4));
            r[2 * row] = q.x - pixels[k].x;
            r[2 * row + 1] = q.y - pixels[k].y;
        }
        r
    };
    let r0 = residual(pose);
    let mut jacobian = DMatrix::zeros(r0.len(), 6);
    for c in 0..6 {
        let mut delta = Vector6::zeros();
        delta[c] = STEP;
        let plus = residual(&perturb(pose, &delta));
        delta[c] = -STEP;
        let minus = residual(&perturb(pose, &delta));
        jacobian.set_column(c, &((plus - minus) / (2.0 * STEP)));
    }
    (r0, jacobian)
}

/// Levenberg–Marquardt on the reprojection error of `subset` (eq. 9's ε, squared).
pub fn refine_lm(
    camera: &CameraModel,
    points: &[Point3<f64>],
    pixels: &[Point2<f64>],
    subset: &[usize],
    start: &Extrinsic,
    iterations: usize,
) -> Extrinsic {
    let mut pose = *start;
    let mut lambda = 1e-3;
    let (mut r, mut j) = residuals_and_jacobian(camera, points, pixels, subset, &pose);
    let mut cost = r.norm_squared();
    for _ in 0..iterations {
        let jtj = j.transpose() * &j;
        let jtr = j.transpose() * &r;
        let mut damped = Matrix6::from_fn(|a, b| jtj[(a, b)]);
        for d in 0..6 {
            damped[(d, d)] *= 1.0 + lambda;
        }
        let Some(step) = damped.try_inverse().map(|inv| -(inv * Vector6::from_fn(|a, _| jtr[a]))) else { break };
        let candidate = perturb(&pose, &step);
        let (rc, jc) = residuals_and_jacobian(camera, points, pixels, subset, &candidate);
        let candidate_cost = rc.norm_squared();
        if candidate_cost < cost {
            let converged = (cost - candidate_cost) < 1e-12 * cost.max(1e-12) || step.norm() < 1e-12;
            pose = candidate;
            r = rc;
            j = jc;
            cost = candidate_cost;
            lambda = (lambda * 0.3).max(1e-9);
            if converged {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    pose
}

/// σ²·(JᵀJ)⁻¹ at `pose` over the correspondences `subset`, σ² their
/// residual variance under `pose` (2N − 6 degrees of freedom).
pub fn pose_covariance(
    camera: &CameraModel,
    points: &[Point3<f64>],
    pixels: &[Point2<f64>],
    subset: &[usize],
    pose: &Extrinsic,
) -> Matrix6<f64> {
    let (r, j) = residuals_and_jacobian(camera, points, pixels, subset, pose);
    let dof = (r.len() as f64 - 6.0).max(1.0);
    let sigma2 = r.norm_squared() / dof;
    let jtj = j.transpose() * &j;
    Matrix6::from_fn(|a, b| jtj[(a, b)])
        .try_inverse()
        .map_or(Matrix6::from_diagonal_element(f64::INFINITY), |inv| inv * sigma2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::canonical_extrinsic;
    use crate::metrics::{extrinsic_errors, perturb_in_lidar_frame};
    use rand::Rng;

    fn scene(n: usize, seed: u64) -> (CameraModel, Extrinsic, Vec<Point3<f64>>, Vec<Point2<f64>>) {
        let camera = CameraModel {
            distortion: crate::geometry::Distortion::PlumbBob { k1: -0.1, k2: 0.02, p1: 0.0, p2: 0.0, k3: 0.0 },
            ..CameraModel::pinhole(1200, 800, 900.0, 900.0, 600.0, 400.0)
        };
        let truth = perturb_in_lidar_frame(&canonical_extrinsic(), [4.0, -3.0, 2.0], [0.1, -0.2, 0.15]);
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut points = Vec::new();
        let mut pixels = Vec::new();
        while points.len() < n {
            let p =
                Point3::new(rng.random_range(4.0..30.0), rng.random_range(-10.0..10.0), rng.random_range(-2.0..5.0));
            if let Some(px) = camera.project(&(truth * p)).filter(|px| camera.contains(px)) {
                points.push(p);
                pixels.push(px);
            }
        }
        (camera, truth, points, pixels)
    }

    #[test]
    fn epnp_recovers_noise_free_pose_exactly() {
        let (camera, truth, points, pixels) = scene(20, 1);
        let normalised: Vec<Vector2<f64>> = pixels
            .iter()
            .map(|px| {
                let r = camera.unproject(px);
                Vector2::new(r.x / r.z, r.y / r.z)
            })
            .collect();
        let pose = epnp(&points, &normalised).expect("non-degenerate");
        let e = extrinsic_errors(&pose, &truth);
        assert!(e.geodesic_deg < 1e-6 && e.e_t_m < 1e-6, "{e:?}");
    }

    #[test]
    fn ransac_rejects_outliers_and_lm_refines_noisy_pairs() {
        let (camera, truth, points, mut pixels) = scene(120, 2);
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let normal = rand_distr::Normal::new(0.0, 1.0).unwrap();
        for (i, px) in pixels.iter_mut().enumerate() {
            if i % 4 == 0 {
                // 25 % gross outliers
                *px = Point2::new(rng.random_range(0.0..1200.0), rng.random_range(0.0..800.0));
            } else {
                px.x += rand_distr::Distribution::sample(&normal, &mut rng);
                px.y += rand_distr::Distribution::sample(&normal, &mut rng);
            }
        }
        let solution = solve_pnp_ransac(&camera, &points, &pixels, None, &PnpParams::default()).unwrap();
        let e = extrinsic_errors(&solution.pose, &truth);
        assert!(e.geodesic_deg < 0.05 && e.e_t_m < 0.02, "{e:?}");
        assert!(solution.inliers.iter().all(|i| i % 4 != 0), "an outlier was kept");
        assert!(solution.inliers.len() >= 85, "{}", solution.inliers.len());
        assert!(solution.mean_error_px < 2.0);
        let sigma = rotation_sigma_deg(&solution.covariance);
        assert!(sigma.iter().all(|s| *s > 0.0 && *s < 0.1), "{sigma:?}");
        // At a pose the inliers disagree with (1° and 5 cm off), their
        // residuals widen the covariance: it is that pose's, not the solution's.
        let off = perturb_in_lidar_frame(&solution.pose, [1.0, 0.0, 0.0], [0.05, 0.0, 0.0]);
        let at_off = pose_covariance(&camera, &points, &pixels, &solution.inliers, &off);
        assert_eq!(pose_covariance(&camera, &points, &pixels, &solution.inliers, &solution.pose), solution.covariance);
        let (wide, narrow) = (rotation_sigma_deg(&at_off), sigma);
        assert!(wide.iter().zip(narrow).all(|(w, n)| *w > 3.0 * n), "{wide:?} vs {narrow:?}");
        assert!(translation_sigma_m(&at_off)[0] > 3.0 * translation_sigma_m(&solution.covariance)[0]);
    }

    #[test]
    fn rejects_too_few_and_mismatched_inputs() {
        let (camera, _, points, pixels) = scene(5, 4);
        assert_eq!(
            solve_pnp_ransac(&camera, &points, &pixels, None, &PnpParams::default()),
            Err(PnpError::InsufficientCorrespondences { required: 6, actual: 5 })
        );
        assert_eq!(
            solve_pnp_ransac(&camera, &points, &pixels[..4], None, &PnpParams::default()),
            Err(PnpError::MismatchedLengths { points: 5, pixels: 4 })
        );
    }

    #[test]
    fn coplanar_points_are_solved_from_a_prior() {
        let (camera, truth, mut points, _) = scene(40, 5);
        points.iter_mut().for_each(|p| p.x = 12.0); // all on one wall
        let pixels: Vec<Point2<f64>> = points.iter().map(|p| camera.project(&(truth * p)).unwrap()).collect();
        let prior = perturb_in_lidar_frame(&truth, [1.0, 1.0, -0.5], [0.05, 0.05, 0.0]);
        let solution = solve_pnp_ransac(
            &camera,
            &points,
            &pixels,
            Some(&prior),
            &PnpParams { inlier_threshold_px: 200.0, ..Default::default() },
        )
        .unwrap();
        let e = extrinsic_errors(&solution.pose, &truth);
        assert!(e.geodesic_deg < 1e-3 && e.e_t_m < 1e-3, "{e:?}");
    }
}
