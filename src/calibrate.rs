//! The iterative coarse-to-fine calibration of MIAS-LCEC (paper, section III-A).
//!
//! Iteration k renders the LIP at the virtual pose ^V_L T_k, segments it (the
//! RGB masks are computed once), matches masks with C3M, and solves robust PnP
//! over the resulting 2D–3D pairs for ^C_L T̂_k; the virtual camera then moves
//! there (^V_L T_{k+1} = ^C_L T̂_k). Following the paper, iteration stops when
//! ε_{k+1} > ε_k and the best iteration's estimate is kept; it also stops when
//! the pose no longer moves. Several frames of one rig are solved jointly by
//! pooling their correspondences into one PnP.
//!
//! Wall-clock times are measured for diagnostics only; they never steer the result.

use crate::c3m::{match_masks, C3mParams, Correspondence, MaskMatch};
use crate::cloud::PointCloud;
use crate::geometry::{CameraModel, Extrinsic};
use crate::lip::{render_lip, LipImage, LipParams};
use crate::pnp::{solve_pnp_ransac, PnpError, PnpParams};
use crate::segment::{GraphSegmenter, Mask, SegmentInput, Segmenter};
use image::RgbImage;
use nalgebra::{Matrix3, Matrix6, Point2, Point3, SymmetricEigen, Vector3};
use std::time::{Duration, Instant};

/// One synchronised frame pair of the rig being calibrated.
#[derive(Debug, Clone, Copy)]
pub struct FrameInput<'a> {
    pub cloud: &'a PointCloud,
    pub image: &'a RgbImage,
    pub camera: &'a CameraModel,
}

/// Calibration parameters; every stage's own parameters are inside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrateParams {
    pub lip: LipParams,
    pub c3m: C3mParams,
    pub pnp: PnpParams,
    /// Upper bound on virtual-camera updates.
    pub max_iterations: usize,
    /// Fewer pooled correspondences than this end an iteration without a pose.
    pub min_correspondences: usize,
    /// Keep LIPs, masks and matches of every iteration (for `--debug-dir` and the UI).
    pub keep_debug: bool,
}

impl Default for CalibrateParams {
    fn default() -> Self {
        Self {
            lip: LipParams::default(),
            c3m: C3mParams::default(),
            pnp: PnpParams::default(),
            max_iterations: 5,
            min_correspondences: 8,
            keep_debug: false,
        }
    }
}

/// Why calibration produced no result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("no frames given")]
    NoFrames,
    #[error("frame {frame}: the point cloud is empty")]
    EmptyCloud { frame: usize },
    #[error("frame {frame}: all frames of one calibration must share the camera intrinsics")]
    MixedCameras { frame: usize },
    #[error("frame {frame}: no LiDAR point projects into the image from the initial extrinsic — check the initial guess (--initial) and that the LiDAR and camera overlap")]
    NoOverlap { frame: usize },
    #[error("no usable masks: {lip} in the LIP, {rgb} in the image — the view may be filled by one near object, or be featureless")]
    NoMasks { lip: usize, rgb: usize },
    #[error("only {found} correspondences ({required} needed): the LIP and the image share too few recognisable objects from this start — try a closer initial guess or more frames")]
    TooFewCorrespondences { found: usize, required: usize },
    #[error("PnP failed: {0}")]
    Pnp(#[from] PnpError),
}

/// Wall time per stage, summed over iterations and frames.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    pub lip: Duration,
    pub segment: Duration,
    pub c3m: Duration,
    pub pnp: Duration,
    pub total: Duration,
}

/// What one iteration did.
#[derive(Debug, Clone, PartialEq)]
pub struct IterationReport {
    /// The virtual camera pose ^V_L T_k this iteration rendered from.
    pub virtual_pose: Extrinsic,
    pub lip_masks: usize,
    pub rgb_masks: usize,
    pub references: usize,
    pub mask_matches: usize,
    pub correspondences: usize,
    pub inliers: usize,
    /// ε_k (px); `None` when no pose was solved.
    pub mean_error_px: Option<f64>,
    pub pose: Option<Extrinsic>,
}

/// Per-iteration pictures and matches (with `keep_debug`), first frame only.
#[derive(Debug, Clone)]
pub struct IterationDebug {
    pub lip: LipImage,
    pub lip_masks: Vec<Mask>,
    pub rgb_masks: Vec<Mask>,
    pub matches: Vec<MaskMatch>,
    pub correspondences: Vec<Correspondence>,
}

/// Conditions under which a result is numerically fine but weakly constrained.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationWarning {
    FewInliers { inliers: usize },
    PointsNearlyPlanar { thickness_ratio: f64 },
    PointsNearlyCollinear { width_ratio: f64 },
    PixelsInOneRegion { spread_x: f64, spread_y: f64 },
    HighUncertainty { rotation_deg: f64, translation_m: f64 },
}

impl std::fmt::Display for CalibrationWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::FewInliers { inliers } => write!(f, "only {inliers} inlier correspondences"),
            Self::PointsNearlyPlanar { thickness_ratio } => {
                write!(f, "inlier points lie nearly on one plane (thickness ratio {thickness_ratio:.3})")
            }
            Self::PointsNearlyCollinear { width_ratio } => {
                write!(f, "inlier points lie nearly on one line (width ratio {width_ratio:.3})")
            }
            Self::PixelsInOneRegion { spread_x, spread_y } => write!(
                f,
                "inlier pixels cover one image region (spread {:.0}% × {:.0}% of the image)",
                100.0 * spread_x,
                100.0 * spread_y
            ),
            Self::HighUncertainty { rotation_deg, translation_m } => {
                write!(f, "high uncertainty: {rotation_deg:.2}° / {translation_m:.3} m (1σ)")
            }
        }
    }
}

/// A calibration result with its evidence.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub t_camera_lidar: Extrinsic,
    pub iterations: Vec<IterationReport>,
    /// Index into `iterations` of the kept estimate.
    pub best_iteration: usize,
    pub inliers: usize,
    pub correspondences: usize,
    /// ε of the kept estimate (px).
    pub mean_error_px: f64,
    /// 6×6 covariance of the left perturbation (ω rad, v m).
    pub covariance: Matrix6<f64>,
    pub rotation_sigma_deg: [f64; 3],
    pub translation_sigma_m: [f64; 3],
    pub warnings: Vec<CalibrationWarning>,
    pub times: StageTimes,
    pub debug: Vec<IterationDebug>,
}

/// The calibration pipeline: a segmenter plus parameters. Shared by the CLI,
/// the daemon and the UI.
pub struct Calibrator {
    pub params: CalibrateParams,
    segmenter: Box<dyn Segmenter>,
}

impl Default for Calibrator {
    fn default() -> Self {
        Self::new(CalibrateParams::default(), Box::new(GraphSegmenter::default()))
    }
}

impl Calibrator {
    pub fn new(params: CalibrateParams, segmenter: Box<dyn Segmenter>) -> Self {
        Self { params, segmenter }
    }

    /// Calibrates from `initial` (the canonical pose of eq. 3 for a first
    /// calibration, the extrinsic in service for a recalibration).
    pub fn calibrate(&self, frames: &[FrameInput<'_>], initial: &Extrinsic) -> Result<Calibration, CalibrationError> {
        let started = Instant::now();
        let first = frames.first().ok_or(CalibrationError::NoFrames)?;
        for (i, frame) in frames.iter().enumerate() {
            if frame.cloud.is_empty() {
                return Err(CalibrationError::EmptyCloud { frame: i });
            }
            if frame.camera != first.camera {
                return Err(CalibrationError::MixedCameras { frame: i });
            }
        }
        let camera = first.camera;
        let mut times = StageTimes::default();

        let t = Instant::now();
        let rgb_masks: Vec<Vec<Mask>> =
            frames.iter().map(|f| self.segmenter.segment(&SegmentInput::rgb(f.image))).collect();
        times.segment += t.elapsed();

        let mut iterations: Vec<IterationReport> = Vec::new();
        let mut debug = Vec::new();
        let mut best: Option<(usize, crate::pnp::PnpSolution, Vec<Correspondence>)> = None;
        let mut virtual_pose = *initial;
        let mut last_error: Option<(CalibrationError, usize)> = None;
        for k in 0..self.params.max_iterations.max(1) {
            let mut pooled: Vec<Correspondence> = Vec::new();
            let (mut lip_count, mut rgb_count, mut reference_count, mut match_count) = (0, 0, 0, 0);
            for (f, frame) in frames.iter().enumerate() {
                let t = Instant::now();
                let lip = render_lip(frame.cloud, camera, &virtual_pose, &self.params.lip);
                times.lip += t.elapsed();
                if lip.direct_points == 0 {
                    return Err(CalibrationError::NoOverlap { frame: f });
                }
                let t = Instant::now();
                let valid = lip.valid_mask();
                let lip_masks = self.segmenter.segment(&SegmentInput::lip(&lip, &valid));
                times.segment += t.elapsed();
                let t = Instant::now();
                let result = match_masks(&lip_masks, &rgb_masks[f], &lip, frame.cloud, &self.params.c3m);
                times.c3m += t.elapsed();
                lip_count += lip_masks.len();
                rgb_count += rgb_masks[f].len();
                reference_count += result.references.len();
                match_count += result.matches.len();
                pooled.extend(&result.correspondences);
                if self.params.keep_debug && f == 0 {
                    debug.push(IterationDebug {
                        lip,
                        lip_masks,
                        rgb_masks: rgb_masks[f].clone(),
                        matches: result.matches,
                        correspondences: result.correspondences,
                    });
                }
            }
            let mut report = IterationReport {
                virtual_pose,
                lip_masks: lip_count,
                rgb_masks: rgb_count,
                references: reference_count,
                mask_matches: match_count,
                correspondences: pooled.len(),
                inliers: 0,
                mean_error_px: None,
                pose: None,
            };
            if lip_count == 0 || rgb_count == 0 {
                last_error = Some((CalibrationError::NoMasks { lip: lip_count, rgb: rgb_count }, k));
                iterations.push(report);
                break;
            }
            if pooled.len() < self.params.min_correspondences {
                last_error = Some((
                    CalibrationError::TooFewCorrespondences {
                        found: pooled.len(),
                        required: self.params.min_correspondences,
                    },
                    k,
                ));
                iterations.push(report);
                break;
            }
            let points: Vec<Point3<f64>> = pooled.iter().map(|c| c.point).collect();
            let pixels: Vec<Point2<f64>> = pooled.iter().map(|c| c.pixel).collect();
            let t = Instant::now();
            let solved = solve_pnp_ransac(camera, &points, &pixels, Some(&virtual_pose), &self.params.pnp);
            times.pnp += t.elapsed();
            let solution = match solved {
                Ok(solution) => solution,
                Err(e) => {
                    last_error = Some((e.into(), k));
                    iterations.push(report);
                    break;
                }
            };
            report.inliers = solution.inliers.len();
            report.mean_error_px = Some(solution.mean_error_px);
            report.pose = Some(solution.pose);
            iterations.push(report);
            let moved = virtual_pose.rotation.angle_to(&solution.pose.rotation).to_degrees() > 0.005
                || (virtual_pose.translation.vector - solution.pose.translation.vector).norm() > 5e-4;
            // Paper's rule: stop once ε rises, keeping the best iteration.
            let improved = best.as_ref().is_none_or(|(_, b, _)| solution.mean_error_px <= b.mean_error_px);
            virtual_pose = solution.pose;
            if improved {
                best = Some((k, solution, pooled));
            } else {
                break;
            }
            if !moved {
                break;
            }
        }
        let Some((best_iteration, solution, pooled)) = best else {
            let (error, _) = last_error.unwrap_or((
                CalibrationError::TooFewCorrespondences { found: 0, required: self.params.min_correspondences },
                0,
            ));
            return Err(error);
        };
        let warnings = assess(&solution, &pooled, camera);
        times.total = started.elapsed();
        Ok(Calibration {
            t_camera_lidar: solution.pose,
            best_iteration,
            inliers: solution.inliers.len(),
            correspondences: pooled.len(),
            mean_error_px: solution.mean_error_px,
            covariance: solution.covariance,
            rotation_sigma_deg: solution.rotation_sigma_deg(),
            translation_sigma_m: solution.translation_sigma_m(),
            warnings,
            iterations,
            times,
            debug,
        })
    }
}

/// Warns when the inliers constrain the pose poorly: too few, all on one
/// plane or line in 3D, one region of the image, or a wide covariance.
fn assess(
    solution: &crate::pnp::PnpSolution,
    pooled: &[Correspondence],
    camera: &CameraModel,
) -> Vec<CalibrationWarning> {
    let mut warnings = Vec::new();
    let n = solution.inliers.len();
    if n < 20 {
        warnings.push(CalibrationWarning::FewInliers { inliers: n });
    }
    let points: Vec<Vector3<f64>> = solution.inliers.iter().map(|&i| pooled[i].point.coords).collect();
    let [largest, middle, smallest] = spread_eigenvalues(&points);
    if largest > 0.0 {
        let width_ratio = (middle / largest).sqrt();
        let thickness_ratio = (smallest / largest).sqrt();
        if width_ratio < 0.05 {
            warnings.push(CalibrationWarning::PointsNearlyCollinear { width_ratio });
        } else if thickness_ratio < 0.05 {
            warnings.push(CalibrationWarning::PointsNearlyPlanar { thickness_ratio });
        }
    }
    let std = |values: Vec<f64>| {
        let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len().max(1) as f64).sqrt()
    };
    // A uniform spread over the image has σ = side/√12 ≈ 0.29·side.
    let spread_x =
        std(solution.inliers.iter().map(|&i| pooled[i].pixel.x).collect()) * 12f64.sqrt() / camera.width as f64;
    let spread_y =
        std(solution.inliers.iter().map(|&i| pooled[i].pixel.y).collect()) * 12f64.sqrt() / camera.height as f64;
    if spread_x < 0.25 || spread_y < 0.15 {
        warnings.push(CalibrationWarning::PixelsInOneRegion { spread_x, spread_y });
    }
    let rotation = solution.rotation_sigma_deg().iter().map(|s| s * s).sum::<f64>().sqrt();
    let translation = solution.translation_sigma_m().iter().map(|s| s * s).sum::<f64>().sqrt();
    if rotation > 0.5 || translation > 0.1 {
        warnings.push(CalibrationWarning::HighUncertainty { rotation_deg: rotation, translation_m: translation });
    }
    warnings
}

/// Shape of a point set: eigenvalues of its covariance, largest first.
pub fn spread_eigenvalues(points: &[Vector3<f64>]) -> [f64; 3] {
    let n = points.len().max(1) as f64;
    let mean = points.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let mut covariance = Matrix3::zeros();
    for p in points {
        let d = p - mean;
        covariance += d * d.transpose();
    }
    let mut values: Vec<f64> = SymmetricEigen::new(covariance / n).eigenvalues.iter().copied().collect();
    values.sort_by(|a, b| b.total_cmp(a));
    [values[0], values[1], values[2]]
}
