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
//! Beyond the paper: a coarse yaw × pitch grid gives the first LIP a start
//! close to the truth, keeping its three best distinct cells as competing
//! hypotheses; the kept iteration is chosen by NID (see [`crate::refine`]),
//! which every iteration is scored on with the same points; a final dense
//! refinement from the C3M estimate, the start and the grid hypotheses
//! polishes the result, the winner picked by a judge that weighs NID, the
//! edge score ([`crate::edges`]) and the segment consistency
//! ([`crate::consistency`]) together (each is fooled alone); and a
//! result is refused unless held-out points show it lowers the NID of the
//! start, or show no loss where the judge scores it decisively better
//! ([`Refusal::NoImprovement`], or [`Refusal::Unverifiable`] when too
//! few of them are in view) and the edge alignment does not get worse
//! ([`Refusal::ScoresDisagree`]); a refusal ([`CalibrationError::Refused`])
//! still carries what was found.
//! The dense scores use only the points the camera can see from somewhere in
//! the trust region ([`crate::refine::points_in_reach`]).
//!
//! Wall-clock times are measured for diagnostics only; they never steer the result.

use crate::c3m::{match_masks, points_and_pixels, C3mParams, Correspondence, MaskMatch};
use crate::cloud::PointCloud;
use crate::edges::EdgeParams;
use crate::geometry::{CameraModel, Extrinsic};
use crate::judge::{standard_deviation, Judge, JudgeWeights, Scorer, Scores};
use crate::lip::{render_lip, LipImage, LipParams};
use crate::local_covariance::local_covariance;
use crate::metrics::perturb_in_lidar_frame;
use crate::pnp::{
    pose_covariance, rotation_sigma_deg, solve_pnp_ransac, translation_sigma_m, PnpError, PnpParams, PnpSolution,
};
use crate::refine::{distance_between, pattern_search_levels, rotate_about_pivot, NidParams, Refinement};
use crate::segment::{GraphSegmenter, GraphSegmenterParams, Mask, SegmentInput, Segmenter};
use image::RgbImage;
use nalgebra::{Matrix3, Matrix6, SymmetricEigen, Vector3};
use rayon::prelude::*;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One synchronised frame pair of the rig being calibrated.
#[derive(Debug, Clone, Copy)]
pub struct FrameInput<'a> {
    pub cloud: &'a PointCloud,
    pub image: &'a RgbImage,
    pub camera: &'a CameraModel,
    /// `None`: a frame of the camera being calibrated (the *primary* one).
    /// `Some(T_camera_primary)`: a frame of another camera of the rig, posed
    /// by `T_camera_primary` relative to the primary camera, so that its
    /// extrinsic is `T_camera_primary · T_primary_lidar`. The camera rig is
    /// taken as known (a camera–camera calibration is far more precise than
    /// a LiDAR–camera one); only the LiDAR's mounting is solved, and such a
    /// frame joins the dense scores, where cameras looking other ways tell
    /// apart what one camera confuses (a lateral shift and a yaw).
    pub from_primary: Option<Extrinsic>,
}

impl<'a> FrameInput<'a> {
    /// A frame of the primary camera.
    pub fn new(cloud: &'a PointCloud, image: &'a RgbImage, camera: &'a CameraModel) -> Self {
        Self { cloud, image, camera, from_primary: None }
    }

    /// This frame's extrinsic when the primary camera's is `primary`.
    pub fn pose(&self, primary: &Extrinsic) -> Extrinsic {
        pose_in_rig(self.from_primary.as_ref(), primary)
    }

    /// The frames of a camera rig, each given with its own LiDAR → camera
    /// extrinsic (a dataset's references): the first is the primary camera,
    /// and every other is placed `T_k · T_0⁻¹` from it — only the cameras'
    /// poses relative to each other are kept, the LiDAR's mounting is what
    /// a calibration solves.
    pub fn rig_placed_by(frames: impl IntoIterator<Item = (Self, Extrinsic)>) -> Vec<Self> {
        let mut primary_inverse = None;
        frames
            .into_iter()
            .map(|(frame, t_camera_lidar)| match primary_inverse {
                None => {
                    primary_inverse = Some(t_camera_lidar.inverse());
                    Self { from_primary: None, ..frame }
                }
                Some(inverse) => Self { from_primary: Some(t_camera_lidar * inverse), ..frame },
            })
            .collect()
    }
}

/// The extrinsic of a camera posed `from_primary` relative to the primary
/// camera (`None`: the primary itself) when the primary's is `primary`.
pub fn pose_in_rig(from_primary: Option<&Extrinsic>, primary: &Extrinsic) -> Extrinsic {
    from_primary.map_or(*primary, |from_primary| from_primary * primary)
}

/// Calibration parameters; every stage's own parameters are inside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrateParams {
    pub lip: LipParams,
    pub c3m: C3mParams,
    pub pnp: PnpParams,
    /// Search rounds when cameras of a rig take part, each from the answer
    /// before (1: one, as for a single camera). On 24 nuScenes starts of
    /// 3° / 0.15 m (guards off), two rounds brought 15 within 1° / 0.1 m
    /// instead of 11, at about 1.7 times the time.
    pub rig_rounds: usize,
    /// Upper bound on virtual-camera updates.
    pub max_iterations: usize,
    /// Fewer pooled correspondences than this end an iteration without a pose.
    pub min_correspondences: usize,
    /// Which iteration to keep, and when to stop iterating.
    pub stop: StopRule,
    /// Finish with the dense NID refinement from the kept iteration.
    pub refine: bool,
    pub nid: NidParams,
    /// The edge score that, beside NID, judges poses far apart (see [`Judge`]).
    pub edges: EdgeParams,
    /// The whole-image segmentation the consistency score explains LiDAR
    /// reflectivity by (the weight-free segmenter, whatever segments C3M's masks).
    pub segments: GraphSegmenterParams,
    /// A result must lower the NID of the start by at least this much on each
    /// validation quarter, or it is reported as no improvement. Real sweeps
    /// show NID differences of a few 0.001 between unrelated poses, so 0.005
    /// is the margin that noise alone rarely clears; a genuine correction of
    /// a few degrees on a structured scene gains 0.03–0.1.
    pub min_nid_gain: f64,
    /// The other way past `min_nid_gain`: a result the judge scores at least
    /// this much better than the start on the full-resolution image, in its
    /// standardised units (each score's spread over the first round's coarse
    /// grid, see [`Judge`]), with no validation quarter's NID worse than at
    /// the start. A rig's NID, one histogram over all its cameras, moves
    /// about half as much between two poses as one camera's, so the absolute
    /// NID margin, set on single frames, refused most good rig answers; the
    /// judge's gain is in the landscape's own units. 10 was chosen on 32
    /// starts of the nuScenes rig (docs/measurements/calibration.md, *What
    /// the guard refused*): its answers within 1° / 0.1 m gained 7.4–15.8,
    /// the others at most 8.7; on 32 starts more it returned 15 answers, all
    /// within, where the NID margin alone returned 6.
    pub min_judged_gain: f64,
    /// How far (m) the final NID polish may move the judged result on NID
    /// alone. The polish is there for the last digits; a longer walk is kept
    /// only where the judge, which placed the result, scores it no worse.
    /// NID on its own can follow a shallow valley a decimetre or more to a
    /// biased minimum (synthetic Mid-70 seed 16: 0.058° / 0.030 m after the
    /// judged finish, 0.22° / 0.115 m after a 0.14 m polish the judge scored
    /// 0.87 worse), while the long walks that help are ones the judge
    /// prefers too (Mid-360 seed 20: 0.18 m, 0.64° / 0.25 m → 0.30° /
    /// 0.075 m, judged 0.94 better). On the 120 scenes of `bench accuracy
    /// --seeds 40` every other polish walked at most 0.08 m
    /// (docs/measurements/calibration.md, *The NID polish's reach*).
    pub polish_free_walk_m: f64,
    /// Coarse grid over yaw and pitch before the first LIP, scored by NID and
    /// edges (`None`: start the virtual camera exactly at the initial
    /// extrinsic, as the paper does).
    pub coarse_search: Option<CoarseSearch>,
    /// Whole-degree swings along the valley of a sideways shift and a yaw
    /// after the judged finishes (`None`: none).
    pub valley_scan: Option<ValleyScan>,
    /// Clip RGB masks to the LIP's coverage before matching, dropping those
    /// with less than this fraction covered (`None`: match whole masks, as the
    /// paper does). Off by default: on the 20-seed suites it measured no gain
    /// (Mid-70 85 % → 75–80 % within 1°/0.1 m at 0.5/0.3; Mid-360 45 % → 45–50 %, fewer answers).
    pub clip_rgb_to_lip: Option<f64>,
    /// Keep LIPs, masks and matches of every iteration (for `--debug-dir` and the UI).
    pub keep_debug: bool,
    /// Also measure the answer's local precision from the curvature of the
    /// judge's cost around it ([`crate::local_covariance`]; 73 judged
    /// scorings, a few percent of a calibration): what `lcecd`'s gate bounds
    /// (`daemon::gate::recalibration_params`). Off by default.
    pub local_covariance: bool,
}

/// Douglas–Peucker tolerance for the corners of clipped masks (px), as the segmenter's.
const CLIP_CORNER_TOLERANCE: f64 = 4.0;

/// The coarse pre-alignment grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoarseSearch {
    /// Half-width of the yaw/pitch grid (°): 10 covers the mounting tolerance
    /// the synthetic suite draws (±8° yaw, ±5° pitch) with margin.
    pub half_range_deg: f64,
    /// Grid spacing (°): 2° is ~30 px at fx = 900, inside the basin of the
    /// coarsest pyramid level.
    pub step_deg: f64,
    /// Half-width of the roll range (°, same spacing) when cameras of a rig
    /// take part: their cameras look several ways, so the primary camera's
    /// roll is another's pitch. On the six nuScenes cameras from six 3° /
    /// 0.15 m starts (guards off), 4° (605 cells instead of 121) took the
    /// answers within 0.5° / 0.1 m from 1 to 3. One camera's grid keeps its
    /// start's roll.
    pub rig_roll_half_range_deg: f64,
    /// Pyramid level the grid is scored on.
    pub level: usize,
    /// Distinct grid minima kept as start hypotheses: NID and the edge score
    /// are each fooled now and then by a pose several degrees off, so the best
    /// cell alone is the truth's basin only most of the time.
    pub hypotheses: usize,
    /// Minimum angle (°) between two kept minima.
    pub separation_deg: f64,
    /// How the [`Judge`] weighs the edge score and the segment consistency
    /// ([`crate::consistency`]) against NID.
    pub judge: JudgeWeights,
}

impl Default for CoarseSearch {
    fn default() -> Self {
        Self {
            half_range_deg: 10.0,
            step_deg: 2.0,
            rig_roll_half_range_deg: 4.0,
            level: 1,
            hypotheses: 3,
            separation_deg: 4.0,
            judge: JudgeWeights::default(),
        }
    }
}

/// Swings of the judged result along the valley that a sideways shift of
/// the camera and a yaw make together (see [`scan_the_valley`]).
///
/// Chosen on `lcec bench accuracy --seeds 80`
/// (docs/measurements/calibration.md, *The valley scan*): the scenes a
/// search had left 1.8–3.2° and 0.16–0.38 m along that valley (Mid-70 seed
/// 31, spin64 seeds 11, 58 and 74) came within, and no other synthetic
/// answer moved; vertical swings and a 21 m pivot as well (2.5 times the
/// scorings) solved none more. On seeds 80–119, never seen while choosing,
/// it moved one answer (spin64 seed 113: 1.33° / 0.22 m → 0.46° / 0.20 m)
/// and no within-count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValleyScan {
    /// Turns (°), each tried both ways.
    pub angles_deg: [f64; 3],
    /// Depths (m) of the points swung about: near objects of a street scene,
    /// in steps of about 1.6×.
    pub pivots_m: [f64; 4],
    /// Pyramid level the swings are scored on: the coarse levels' basins
    /// are wide enough for a swing that lands a few pixels off the valley's floor.
    pub level: usize,
}

impl Default for ValleyScan {
    fn default() -> Self {
        Self { angles_deg: [1.0, 2.0, 3.0], pivots_m: [3.0, 5.0, 8.0, 13.0], level: 1 }
    }
}

/// The rule that picks the kept iteration and ends the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopRule {
    /// The paper's: stop when ε_{k+1} > ε_k and keep iteration k. ε is measured
    /// on each iteration's own correspondences, so it often keeps iteration 1
    /// although iteration 2 has twice the inliers.
    ReprojectionError,
    /// Stop when the NID of the new estimate (on all points, the same data for
    /// every iteration) stops falling; keep the lowest.
    Nid,
}

impl Default for CalibrateParams {
    fn default() -> Self {
        Self {
            lip: LipParams::default(),
            c3m: C3mParams::default(),
            pnp: PnpParams::default(),
            rig_rounds: 2,
            max_iterations: 5,
            min_correspondences: 8,
            stop: StopRule::Nid,
            refine: true,
            nid: NidParams::default(),
            edges: EdgeParams::default(),
            segments: GraphSegmenterParams::default(),
            min_nid_gain: 0.005,
            min_judged_gain: 10.0,
            polish_free_walk_m: 0.1,
            coarse_search: Some(CoarseSearch::default()),
            valley_scan: Some(ValleyScan::default()),
            clip_rgb_to_lip: None,
            keep_debug: false,
            local_covariance: false,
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
    #[error("frame {frame}: all frames of the primary camera must share its intrinsics")]
    MixedCameras { frame: usize },
    #[error("frame 0 is of another camera of the rig: the first frame must be of the camera being calibrated")]
    NoPrimaryFrame,
    #[error("frame {frame}: no LiDAR point projects into the image from the initial extrinsic — check the initial guess (--initial) and that the LiDAR and camera overlap")]
    NoOverlap { frame: usize },
    #[error("no usable masks: {lip} in the LIP, {rgb} in the image — the view may be filled by one near object, or be featureless")]
    NoMasks { lip: usize, rgb: usize },
    #[error("only {found} correspondences ({required} needed): the LIP and the image share too few recognisable objects from this start — try a closer initial guess or more frames")]
    TooFewCorrespondences { found: usize, required: usize },
    #[error("PnP failed: {0}")]
    Pnp(#[from] PnpError),
    #[error(transparent)]
    Segment(#[from] crate::segment::SegmentError),
    /// The search found `candidate`, and the guard does not believe it. The
    /// candidate is kept for whoever wants to see what was refused (an
    /// overlay, or `lcec bench accuracy`, which counts how often the guard
    /// refuses a good answer); it is never the result.
    #[error("{reason}")]
    Refused { reason: Refusal, candidate: Extrinsic },
}

/// Why the guard refused the result the search found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("the result does not improve on the initial extrinsic (NID {start_nid:.4} → {result_nid:.4}{}){}: keeping the start is safer", judged_gain.map(|g| format!(", judged {g:.1} better")).unwrap_or_default(), failure.as_ref().map(|f| format!("; matching: {f}")).unwrap_or_default())]
    NoImprovement { start_nid: f64, result_nid: f64, judged_gain: Option<f64>, failure: Option<String> },
    #[error("fewer than {min_points} validation points land in the image at the start or at the result, so the result cannot be shown to beat the start: accumulate a longer cloud or pass several frame pairs")]
    Unverifiable { min_points: usize },
    #[error("NID improves but the edge alignment gets worse ({start_edge:.3} → {result_edge:.3}): the scores disagree, so the result is not trusted — keeping the start is safer")]
    ScoresDisagree { start_edge: f64, result_edge: f64 },
    #[error("the result lies {rotation_deg:.1}° / {translation_m:.2} m from the initial extrinsic, beyond the plausible {max_rotation_deg}° / {max_translation_m} m: most likely a mismatch — check the initial guess")]
    Implausible { rotation_deg: f64, translation_m: f64, max_rotation_deg: f64, max_translation_m: f64 },
}

/// Wall time per stage, summed over iterations and frames. The RGB
/// segmentation runs beside the scorer set-up and the coarse search, so the
/// stages can add up to more than `total`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    pub lip: Duration,
    pub segment: Duration,
    pub c3m: Duration,
    pub pnp: Duration,
    pub refine: Duration,
    pub total: Duration,
}

/// What one iteration did.
#[derive(Debug, Clone, PartialEq, Default)]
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
    /// NID of `pose` over all frames.
    pub nid: Option<f64>,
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
    FewInliers {
        inliers: usize,
    },
    PointsNearlyPlanar {
        thickness_ratio: f64,
    },
    PointsNearlyCollinear {
        width_ratio: f64,
    },
    PixelsInOneRegion {
        spread_x: f64,
        spread_y: f64,
    },
    HighUncertainty {
        rotation_deg: f64,
        translation_m: f64,
    },
    /// C3M gave no pose; the result comes from the dense refinement alone.
    DenseOnly {
        reason: String,
    },
    /// The dense refinement from the start (or a coarse-grid hypothesis)
    /// scored better than from the C3M estimate, so the result rests on NID
    /// and edges alone.
    StartHypothesisWon,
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
            Self::DenseOnly { reason } => {
                write!(f, "mask matching gave no pose ({reason}); the result is from the dense NID refinement alone")
            }
            Self::StartHypothesisWon => {
                write!(f, "the dense refinement from the start scored better than from the mask-matching estimate; the result rests on NID and edges alone")
            }
        }
    }
}

/// A calibration result with its evidence.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub t_camera_lidar: Extrinsic,
    pub iterations: Vec<IterationReport>,
    /// Index into `iterations` of the kept C3M estimate (`None`: dense refinement only).
    pub best_iteration: Option<usize>,
    pub inliers: usize,
    pub correspondences: usize,
    /// ε of the kept C3M estimate (px; NaN when there is none).
    pub mean_error_px: f64,
    /// 6×6 covariance of the left perturbation (ω rad, v m) of
    /// `t_camera_lidar`: σ²(JᵀJ)⁻¹ of the kept C3M estimate's inlier
    /// correspondences, evaluated at the result with σ² their residual
    /// variance there (infinite when C3M gave no estimate).
    pub covariance: Matrix6<f64>,
    pub rotation_sigma_deg: [f64; 3],
    pub translation_sigma_m: [f64; 3],
    /// The result's local precision by the dense scores' curvature, in the
    /// same convention (`Some` with [`CalibrateParams::local_covariance`]).
    pub local_covariance: Option<Matrix6<f64>>,
    /// NID at the initial extrinsic and at the result.
    pub start_nid: Option<f64>,
    pub final_nid: Option<f64>,
    /// Whether the dense refinement moved the C3M estimate.
    pub refined: bool,
    pub warnings: Vec<CalibrationWarning>,
    pub times: StageTimes,
    pub debug: Vec<IterationDebug>,
}

/// The calibration pipeline: a segmenter plus parameters. Shared by the CLI,
/// the daemon and the UI.
pub struct Calibrator {
    pub params: CalibrateParams,
    /// Shared, so a loaded model (MobileSAM) serves many calibrators.
    segmenter: Arc<dyn Segmenter>,
}

impl Default for Calibrator {
    fn default() -> Self {
        Self::new(CalibrateParams::default(), Box::new(GraphSegmenter::default()))
    }
}

impl Calibrator {
    pub fn new(params: CalibrateParams, segmenter: Box<dyn Segmenter>) -> Self {
        Self::with_shared_segmenter(params, segmenter.into())
    }

    /// A calibrator using a segmenter others hold too.
    pub fn with_shared_segmenter(params: CalibrateParams, segmenter: Arc<dyn Segmenter>) -> Self {
        Self { params, segmenter }
    }

    /// Calibrates from `initial` (the canonical pose of eq. 3 for a first
    /// calibration, the extrinsic in service for a recalibration).
    pub fn calibrate(&self, frames: &[FrameInput<'_>], initial: &Extrinsic) -> Result<Calibration, CalibrationError> {
        let started = Instant::now();
        let first = frames.first().ok_or(CalibrationError::NoFrames)?;
        if first.from_primary.is_some() {
            return Err(CalibrationError::NoPrimaryFrame);
        }
        for (i, frame) in frames.iter().enumerate() {
            if frame.cloud.is_empty() {
                return Err(CalibrationError::EmptyCloud { frame: i });
            }
            if frame.from_primary.is_none() && frame.camera != first.camera {
                return Err(CalibrationError::MixedCameras { frame: i });
            }
        }
        let camera = first.camera;
        // The mask-matching loop solves the primary camera's PnP from its own
        // frames; the other cameras of a rig join the dense scores.
        let primary: Vec<usize> = (0..frames.len()).filter(|&i| frames[i].from_primary.is_none()).collect();
        let params = &self.params;
        let mut times = StageTimes::default();

        // The scorer segments each image as a whole (its consistency score
        // needs the partition); the RGB masks are cut from that partition when
        // the segmenter can, beside the coarse search.
        let t = Instant::now();
        let scorer = Scorer::new(frames, initial, &params.nid, &params.edges, &params.segments);
        times.refine += t.elapsed();
        let mut found = self.search(frames, &primary, &scorer, initial, &mut times)?;
        // A rig's pooled scores have a wide basin that a search from several
        // degrees off often misses by stopping short
        // (docs/measurements/calibration.md, *Cameras of one rig*): later
        // rounds start again, coarse grid and all, from the answer before, and
        // replace it when the held-out NID and the edges are no worse there.
        // What the scores say of the answer kept, for the rounds and the guard.
        let judge = found.judge;
        let mut evidence = Evidence::of(&scorer, &judge, &found.t_camera_lidar);
        let rig = primary.len() < frames.len();
        for _ in 1..if rig { params.rig_rounds.max(1) } else { 1 } {
            let Ok(next) = self.search(frames, &primary, &scorer, &found.t_camera_lidar, &mut times) else { break };
            let no_worse = CalibrateParams { min_nid_gain: 0.0, ..*params };
            let after = Evidence::of(&scorer, &judge, &next.t_camera_lidar);
            if check_improvement(&evidence, &after, &no_worse, None).is_err() {
                break;
            }
            found = found.then(next);
            evidence = after;
        }
        let t_camera_lidar = found.t_camera_lidar;
        // Never return something implausibly far from the start: the NID search
        // is bounded by this region, and a C3M estimate beyond it is a mismatch.
        let refused = |reason| CalibrationError::Refused { reason, candidate: t_camera_lidar };
        let (moved_deg, moved_m) = distance_between(initial, &t_camera_lidar);
        if moved_deg > params.nid.max_rotation_deg || moved_m > params.nid.max_translation_m {
            return Err(refused(Refusal::Implausible {
                rotation_deg: moved_deg,
                translation_m: moved_m,
                max_rotation_deg: params.nid.max_rotation_deg,
                max_translation_m: params.nid.max_translation_m,
            }));
        }
        check_improvement(&Evidence::of(&scorer, &judge, initial), &evidence, params, found.failure.as_ref())
            .map_err(refused)?;
        // The returned pose's uncertainty: the kept estimate's inlier
        // correspondences, their residuals taken under the result, which the
        // dense refinement usually moved — so a result they disagree with
        // reports a wide one. At the estimate instead, the true error lay
        // inside the 95 % ellipsoid on 14 of 20 scenes of each synthetic
        // suite; here on 17–18 of 20 (`lcec bench accuracy`,
        // docs/measurements/calibration.md).
        let (solution, pooled) = (&found.solution, &found.pooled);
        let covariance = match solution {
            Some(s) => {
                let (points, pixels) = points_and_pixels(pooled);
                pose_covariance(camera, &points, &pixels, &s.inliers, &t_camera_lidar)
            }
            None => Matrix6::from_diagonal_element(f64::INFINITY),
        };
        let local_covariance = params.local_covariance.then(|| local_covariance(&scorer, &judge, &t_camera_lidar));
        let mut warnings = match solution {
            Some(solution) => assess(solution, &covariance, pooled, camera),
            None => {
                let reason = found.failure.as_ref().map(|f| f.to_string()).unwrap_or_default();
                vec![CalibrationWarning::DenseOnly { reason }]
            }
        };
        warnings.extend(found.warnings);
        times.total = started.elapsed();
        let (inliers, mean_error_px) = solution.as_ref().map_or((0, f64::NAN), |s| (s.inliers.len(), s.mean_error_px));
        Ok(Calibration {
            t_camera_lidar,
            best_iteration: found.best_iteration,
            inliers,
            correspondences: pooled.len(),
            mean_error_px,
            covariance,
            rotation_sigma_deg: rotation_sigma_deg(&covariance),
            translation_sigma_m: translation_sigma_m(&covariance),
            local_covariance,
            start_nid: found.start_nid,
            final_nid: found.final_nid,
            refined: found.refined,
            warnings,
            iterations: found.iterations,
            times,
            debug: found.debug,
        })
    }

    /// The search from `start`: RGB masks beside the coarse grid, the
    /// virtual-camera loop beside the dense searches from the start and the
    /// grid's minima, and the judged finishes; no guard (the caller's).
    fn search(
        &self,
        frames: &[FrameInput<'_>],
        primary: &[usize],
        scorer: &Scorer<'_>,
        start: &Extrinsic,
        times: &mut StageTimes,
    ) -> Result<Found, CalibrationError> {
        let params = &self.params;
        let primary_frames: Vec<FrameInput<'_>> = primary.iter().map(|&i| frames[i]).collect();
        let segment_rgb = || {
            let t = Instant::now();
            let masks: Result<Vec<Vec<Mask>>, _> = primary
                .iter()
                .map(|&i| self.segmenter.segment_partitioned(&SegmentInput::rgb(frames[i].image), scorer.partition(i)))
                .collect();
            (masks, t.elapsed())
        };
        let search = || {
            let t = Instant::now();
            let start_nid = scorer.nid(start);
            // Beyond the paper: a cheap coarse NID search for yaw and pitch around
            // the start gives the virtual camera a first pose closer to the real
            // one, so the first LIP already resembles the image and C3M's strict
            // stage 1 finds references even from a start several degrees off.
            let (hypotheses, judge) = match params.coarse_search {
                Some(search) => {
                    // Frames beyond the primary camera's make a rig, whose grid searches roll too.
                    let roll_half_range_deg =
                        if primary.len() < frames.len() { search.rig_roll_half_range_deg } else { 0.0 };
                    coarse_align(scorer, start, &search, &params.nid, roll_half_range_deg)
                }
                None => (Vec::new(), Judge::typical(JudgeWeights::default())),
            };
            (start_nid, hypotheses, judge, t.elapsed())
        };
        let ((rgb_masks, segment_time), (start_nid, hypotheses, judge, refine_time)) = rayon::join(segment_rgb, search);
        let rgb_masks = rgb_masks?;
        times.segment += segment_time;
        times.refine += refine_time;
        let coarse_start = hypotheses.first().copied().unwrap_or(*start);

        // The hypotheses of the final refinement (`refine_answer`) that do not depend on
        // the loop — the dense search from the start itself, and the coarse
        // grid's minima — are searched beside it on the other core, and the
        // best of them is finished on the full-resolution image there too:
        // the loop is mostly sequential (the LIP's segmentation), and that
        // finish is one of the two the refinement needs on most scenes.
        let levels = params.nid.pyramid_levels;
        let judged = |p: &Extrinsic, l: usize| judge.cost_at(scorer, p, l);
        // The judged finishes also swing the camera about the scene's median
        // depth (`refine::Move`), to follow the valley that a lateral shift
        // and a yaw make together, where axis moves stop short. The other
        // searches keep to axis moves: with swings in the coarse-level
        // searches, real frames' searches reached the scores' false minima
        // further out (Pandar64 ours_1 was returned 3.7° off, worse than its
        // 3° start), and in the NID polish, meant for the last digits, NID
        // alone carried some Mid-360 scenes 3–7 cm along the valley to where
        // it is biased (docs/measurements/calibration.md, *Accuracy: how
        // each choice was made*).
        let pivot = params.refine.then(|| scorer.median_depth(start)).flatten();
        let beside_loop = || {
            if !params.refine {
                return BesideLoop::default();
            }
            let from_start = pattern_search_levels(start, &params.nid, levels, 1, None, judged);
            let independent: Vec<Candidate> = from_start
                .iter()
                .map(|r| (r.pose, r.final_score, true))
                .chain(hypotheses.iter().filter_map(|h| Some((*h, judged(h, 1)?, true))))
                .collect();
            let best = independent.iter().min_by(|a, b| a.1.total_cmp(&b.1));
            let early_finish = best.map(|(coarse, _, _)| (*coarse, judged_finish(coarse, &params.nid, pivot, &judged)));
            BesideLoop { from_start, independent, early_finish }
        };
        let (outcome, beside) =
            rayon::join(|| self.iterate(&primary_frames, &rgb_masks, scorer, &coarse_start, times), beside_loop);
        let mut outcome = outcome?;
        // The coarse pre-alignment can pick a false minimum: when the loop from
        // it finds nothing clearly better than the start, run it from the start too.
        let clearly_better = |o: &LoopOutcome| match (&o.best, start_nid) {
            (Some((_, _, _, Some(n))), Some(s)) => *n < s - params.min_nid_gain,
            (Some(_), None) => true,
            _ => false,
        };
        if coarse_start != *start && !clearly_better(&outcome) {
            outcome = outcome.or_better(self.iterate(&primary_frames, &rgb_masks, scorer, start, times)?);
        }
        let LoopOutcome { iterations, debug, best, failure } = outcome;
        let (best_iteration, pose, solution, pooled, final_nid) = match best {
            Some((k, solution, pooled, nid)) => (Some(k), solution.pose, Some(solution), pooled, nid),
            // C3M found nothing usable: the dense refinement alone may still
            // improve on the start, and the guard below decides.
            None if params.refine && start_nid.is_some() => (None, *start, None, Vec::new(), start_nid),
            None => {
                return Err(failure.unwrap_or(CalibrationError::TooFewCorrespondences {
                    found: 0,
                    required: params.min_correspondences,
                }))
            }
        };
        let estimate = Answer { pose, nid: final_nid, refined: false, from_start_won: false };
        let answer = if params.refine {
            let t = Instant::now();
            let answer = self.refine_answer(scorer, &judged, pivot, estimate, best_iteration.is_some(), beside);
            times.refine += t.elapsed();
            answer
        } else {
            estimate
        };
        let mut warnings = Vec::new();
        if answer.from_start_won && best_iteration.is_some() {
            warnings.push(CalibrationWarning::StartHypothesisWon);
        }
        let Answer { pose: t_camera_lidar, nid: final_nid, refined, .. } = answer;
        Ok(Found {
            t_camera_lidar,
            start_nid,
            final_nid,
            best_iteration,
            solution,
            pooled,
            failure,
            refined,
            warnings,
            iterations,
            debug,
            judge,
        })
    }

    /// The final refinement from the loop's `estimate` (the start itself
    /// where C3M gave none, `from_estimate` false). Hypotheses: the C3M
    /// estimate, the start itself (for when a wrong C3M consensus sits in a
    /// poor minimum) and the coarse grid's minima, each searched on the
    /// coarse levels by the judge. The coarse level ranks them, but it can
    /// mislead, so the best two are finished on the full-resolution image and
    /// the judge picks there. NID alone steers no search across degrees: it
    /// is fooled by poses that put points on the sky (see `Judge`).
    fn refine_answer(
        &self,
        scorer: &Scorer<'_>,
        judged: &(impl Fn(&Extrinsic, usize) -> Option<f64> + Sync),
        pivot: Option<f64>,
        estimate: Answer,
        from_estimate: bool,
        beside: BesideLoop,
    ) -> Answer {
        let params = &self.params;
        let BesideLoop { from_start, independent, early_finish } = beside;
        let mut answer = estimate;
        let mut candidates: Vec<Candidate> = Vec::new();
        // Without a C3M estimate the answer is the start, searched already.
        let searched = if from_estimate {
            pattern_search_levels(&estimate.pose, &params.nid, params.nid.pyramid_levels, 1, None, judged)
        } else {
            from_start
        };
        if let Some(r) = searched {
            candidates.push((r.pose, r.final_score, false));
        }
        if from_estimate {
            // The coarse hypotheses were searched on these levels already.
            candidates.extend(independent);
        }
        candidates.sort_by(|a, b| a.1.total_cmp(&b.1));
        // The winner on the full-resolution image, by the judge; the
        // unrefined C3M estimate competes too. `best_cost` is the answer's
        // judged cost there, where known.
        let mut best_cost = estimate.nid.and_then(|_| judged(&estimate.pose, 0)).unwrap_or(f64::INFINITY);
        // The two finishes are independent; they are compared in rank
        // order. A search is a function of its start, so the one finished
        // beside the loop is reused as it is.
        let finished: Vec<(Option<Refinement>, bool)> = candidates
            .par_iter()
            .take(2)
            .map(|(coarse, _, from_start)| {
                let early = early_finish.filter(|(started, _)| started == coarse).map(|(_, r)| r);
                (early.unwrap_or_else(|| judged_finish(coarse, &params.nid, pivot, judged)), *from_start)
            })
            .collect();
        for (finish, from_start) in finished {
            let Some(r) = finish else { continue };
            let Some(nid) = scorer.nid(&r.pose).filter(|_| r.final_score < best_cost) else { continue };
            best_cost = r.final_score;
            answer = Answer { pose: r.pose, nid: Some(nid), refined: true, from_start_won: from_start };
        }
        // The finishes can stop partway along the shift–yaw valley.
        if let Some(scan) = &params.valley_scan {
            if let Some(r) =
                scan_the_valley(&answer.pose, scan, &params.nid, pivot, judged).filter(|r| r.final_score < best_cost)
            {
                if let Some(nid) = scorer.nid(&r.pose) {
                    best_cost = r.final_score;
                    answer = Answer { pose: r.pose, nid: Some(nid), refined: true, ..answer };
                }
            }
        }
        // The judge places the result; NID alone, smoother and unbiased
        // near the optimum, gives the last digits (the edge score's spread
        // edges pull a few centimetres off) — only the last digits: a walk
        // beyond `polish_free_walk_m` must be one the judge scores no worse.
        let nid_only = |p: &Extrinsic, l: usize| scorer.nid_at(p, l);
        if let Some(r) = pattern_search_levels(&answer.pose, &params.nid, 1, 0, None, nid_only) {
            let (_, walked_m) = distance_between(&answer.pose, &r.pose);
            let before = || Some(best_cost).filter(|c| c.is_finite()).or_else(|| judged(&answer.pose, 0));
            let judge_agrees = || judged(&r.pose, 0).zip(before()).is_some_and(|(after, before)| after <= before);
            let believed = walked_m <= params.polish_free_walk_m || judge_agrees();
            if believed && answer.nid.is_none_or(|n| r.final_score < n) {
                answer = Answer { pose: r.pose, nid: Some(r.final_score), refined: true, ..answer };
            }
        }
        answer
    }

    /// The virtual-camera loop of section III-A from `start`: LIP, masks, C3M,
    /// PnP, repeat. Errors only when no point projects at all.
    fn iterate(
        &self,
        frames: &[FrameInput<'_>],
        rgb_masks: &[Vec<Mask>],
        scorer: &Scorer<'_>,
        start: &Extrinsic,
        times: &mut StageTimes,
    ) -> Result<LoopOutcome, CalibrationError> {
        let camera = frames[0].camera;
        let params = &self.params;
        let mut iterations: Vec<IterationReport> = Vec::new();
        let mut debug = Vec::new();
        // The kept estimate: iteration, PnP solution, its correspondences, its NID.
        let mut best: Option<(usize, PnpSolution, Vec<Correspondence>, Option<f64>)> = None;
        let mut virtual_pose = *start;
        let mut failure: Option<CalibrationError> = None;
        for k in 0..params.max_iterations.max(1) {
            let mut pooled: Vec<Correspondence> = Vec::new();
            let mut report = IterationReport { virtual_pose, ..IterationReport::default() };
            for (f, frame) in frames.iter().enumerate() {
                let t = Instant::now();
                let lip = render_lip(frame.cloud, camera, &virtual_pose, &params.lip);
                times.lip += t.elapsed();
                if lip.direct_points == 0 {
                    return Err(CalibrationError::NoOverlap { frame: f });
                }
                let t = Instant::now();
                let valid = lip.valid_mask();
                let lip_masks = self.segmenter.segment(&SegmentInput::lip(&lip, &valid))?;
                times.segment += t.elapsed();
                let t = Instant::now();
                let rgb_clipped: Vec<Mask> = match params.clip_rgb_to_lip {
                    Some(min_fraction) => rgb_masks[f]
                        .iter()
                        .filter_map(|m| m.clipped(&valid, camera.width, min_fraction, CLIP_CORNER_TOLERANCE))
                        .collect(),
                    None => rgb_masks[f].clone(),
                };
                let result = match_masks(&lip_masks, &rgb_clipped, &lip, frame.cloud, &params.c3m);
                times.c3m += t.elapsed();
                report.lip_masks += lip_masks.len();
                report.rgb_masks += rgb_clipped.len();
                report.references += result.references.len();
                report.mask_matches += result.matches.len();
                pooled.extend(&result.correspondences);
                if params.keep_debug && f == 0 {
                    debug.push(IterationDebug {
                        lip,
                        lip_masks,
                        rgb_masks: rgb_clipped.clone(),
                        matches: result.matches,
                        correspondences: result.correspondences,
                    });
                }
            }
            report.correspondences = pooled.len();
            if report.lip_masks == 0 || report.rgb_masks == 0 {
                failure = Some(CalibrationError::NoMasks { lip: report.lip_masks, rgb: report.rgb_masks });
                iterations.push(report);
                break;
            }
            if pooled.len() < params.min_correspondences {
                failure = Some(CalibrationError::TooFewCorrespondences {
                    found: pooled.len(),
                    required: params.min_correspondences,
                });
                iterations.push(report);
                break;
            }
            let (points, pixels) = points_and_pixels(&pooled);
            let t = Instant::now();
            let solved = solve_pnp_ransac(camera, &points, &pixels, Some(&virtual_pose), &params.pnp);
            times.pnp += t.elapsed();
            let solution = match solved {
                Ok(solution) => solution,
                Err(e) => {
                    failure = Some(e.into());
                    iterations.push(report);
                    break;
                }
            };
            let t = Instant::now();
            let nid = scorer.nid(&solution.pose);
            times.refine += t.elapsed();
            report.inliers = solution.inliers.len();
            report.mean_error_px = Some(solution.mean_error_px);
            report.pose = Some(solution.pose);
            report.nid = nid;
            iterations.push(report);
            let moved = virtual_pose.rotation.angle_to(&solution.pose.rotation).to_degrees() > 0.005
                || (virtual_pose.translation.vector - solution.pose.translation.vector).norm() > 5e-4;
            virtual_pose = solution.pose;
            let improved = match (&best, params.stop) {
                (None, _) => true,
                (Some((_, b, _, _)), StopRule::ReprojectionError) => solution.mean_error_px <= b.mean_error_px,
                (Some((_, _, _, b)), StopRule::Nid) => match (nid, b) {
                    (Some(n), Some(b)) => n < *b,
                    (Some(_), None) => true,
                    _ => false,
                },
            };
            if improved {
                best = Some((k, solution, pooled, nid));
            } else {
                break;
            }
            if !moved {
                break;
            }
        }
        Ok(LoopOutcome { iterations, debug, best, failure })
    }
}

/// What one search found, before the guard.
struct Found {
    t_camera_lidar: Extrinsic,
    /// NID at the search's start and at its answer.
    start_nid: Option<f64>,
    final_nid: Option<f64>,
    best_iteration: Option<usize>,
    /// The kept C3M estimate and its correspondences.
    solution: Option<PnpSolution>,
    pooled: Vec<Correspondence>,
    /// Why C3M gave no estimate, if it did not.
    failure: Option<CalibrationError>,
    refined: bool,
    warnings: Vec<CalibrationWarning>,
    iterations: Vec<IterationReport>,
    debug: Vec<IterationDebug>,
    /// The judge fitted to this search's coarse grid (around its start).
    judge: Judge,
}

impl Found {
    /// `next`, a later round's, with this one's start (and the judge fitted
    /// around it) and iterations before its own.
    fn then(mut self, next: Found) -> Found {
        let offset = self.iterations.len();
        self.iterations.extend(next.iterations);
        self.debug.extend(next.debug);
        Found {
            start_nid: self.start_nid,
            judge: self.judge,
            best_iteration: next.best_iteration.map(|k| k + offset),
            refined: self.refined || next.refined,
            iterations: self.iterations,
            debug: self.debug,
            ..next
        }
    }
}

/// A hypothesis of the final refinement: its pose on pyramid level 1, its
/// judged cost there, and whether it came from a start hypothesis (the
/// start itself or a coarse-grid minimum) rather than the C3M estimate.
type Candidate = (Extrinsic, f64, bool);

/// What the searches beside the loop found: the dense search from the start
/// itself, every start hypothesis with its judged cost on level 1, and the
/// best of them finished on the full-resolution image (with its start).
#[derive(Default)]
struct BesideLoop {
    from_start: Option<Refinement>,
    independent: Vec<Candidate>,
    early_finish: Option<(Extrinsic, Option<Refinement>)>,
}

/// A search's answer so far: its pose and NID, whether the dense
/// refinement moved it, and whether a start hypothesis (not the C3M
/// estimate) won the judged finishes.
#[derive(Clone, Copy)]
struct Answer {
    pose: Extrinsic,
    nid: Option<f64>,
    refined: bool,
    from_start_won: bool,
}

/// What one run of the virtual-camera loop produced.
struct LoopOutcome {
    iterations: Vec<IterationReport>,
    debug: Vec<IterationDebug>,
    /// The kept estimate: iteration, PnP solution, its correspondences, its NID.
    best: Option<(usize, PnpSolution, Vec<Correspondence>, Option<f64>)>,
    failure: Option<CalibrationError>,
}

impl LoopOutcome {
    /// This run followed by `second`'s iterations, with `second`'s estimate
    /// (and its failure) kept where its NID is lower.
    fn or_better(mut self, second: LoopOutcome) -> LoopOutcome {
        let nid_of = |o: &LoopOutcome| o.best.as_ref().and_then(|b| b.3).unwrap_or(f64::INFINITY);
        let offset = self.iterations.len();
        let second_better = nid_of(&second) < nid_of(&self);
        let LoopOutcome { iterations, debug, best, failure } = second;
        self.iterations.extend(iterations);
        self.debug.extend(debug);
        if second_better {
            self.best = best.map(|(k, s, p, n)| (k + offset, s, p, n));
            self.failure = failure;
        }
        self
    }
}

/// Start hypotheses from a yaw × pitch grid around `initial` on a coarse
/// pyramid level (× roll within ±`roll_half_range_deg`, 0 to keep the start's
/// roll): the distinct minima of the [`Judge`]'s cost, each polished by the
/// pattern search on that level, best first; and the judge, its scales taken
/// from the grid. No hypotheses when the grid cannot be scored.
fn coarse_align(
    scorer: &Scorer<'_>,
    initial: &Extrinsic,
    search: &CoarseSearch,
    nid: &NidParams,
    roll_half_range_deg: f64,
) -> (Vec<Extrinsic>, Judge) {
    let level = search.level.min(nid.pyramid_levels.saturating_sub(1));
    let steps = (search.half_range_deg / search.step_deg).round() as i64;
    let roll_steps = (roll_half_range_deg / search.step_deg).round() as i64;
    let step = search.step_deg;
    let offsets: Vec<[f64; 3]> = (-steps..=steps)
        .flat_map(|i| (-steps..=steps).flat_map(move |j| (-roll_steps..=roll_steps).map(move |k| [i, j, k])))
        .map(|cell| cell.map(|c| c as f64 * step))
        .collect();
    // Cells in parallel: each score alone is too little work to split well.
    let cells: Vec<(Extrinsic, Scores)> = offsets
        .par_iter()
        .filter_map(|&ypr| {
            let pose = perturb_in_lidar_frame(initial, ypr, [0.0; 3]);
            Some((pose, scorer.scores_at(&pose, level)?))
        })
        .collect();
    let scored: Vec<Scores> = cells.iter().map(|c| c.1).collect();
    let judge = Judge::fitted(&scored, search.judge);
    let mut ranked: Vec<(Extrinsic, f64)> = cells.iter().map(|c| (c.0, judge.cost(&c.1))).collect();
    ranked.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut minima: Vec<Extrinsic> = Vec::new();
    for (pose, _) in ranked {
        if minima.len() >= search.hypotheses.max(1) {
            break;
        }
        if minima.iter().all(|m| m.rotation.angle_to(&pose.rotation).to_degrees() >= search.separation_deg) {
            minima.push(pose);
        }
    }
    let cost = |p: &Extrinsic, l: usize| judge.cost_at(scorer, p, l);
    // The polishes are independent: side by side they keep both cores busier
    // than each one's chunked scores alone.
    let mut polished: Vec<(Extrinsic, f64)> = minima
        .par_iter()
        .filter_map(|m| pattern_search_levels(m, nid, level + 1, level, None, cost).map(|r| (r.pose, r.final_score)))
        .collect();
    polished.sort_by(|a, b| a.1.total_cmp(&b.1));
    (polished.into_iter().map(|p| p.0).collect(), judge)
}

/// A hypothesis finished from pyramid level 1 down to the full-resolution
/// image by the judge, with swings about the scene at `pivot` (the judged
/// finishes of [`Calibrator::search`]).
fn judged_finish(
    coarse: &Extrinsic,
    nid: &NidParams,
    pivot: Option<f64>,
    judged: &impl Fn(&Extrinsic, usize) -> Option<f64>,
) -> Option<Refinement> {
    pattern_search_levels(coarse, nid, 1, 0, pivot, judged)
}

/// The judged finishes walk the valley of a sideways shift and a yaw by
/// swings one translation step long, and stop where the scores' noise puts a
/// bump on its floor — on the bench's misses 2–3° and 0.15–0.35 m along it,
/// about a point 4–7 m ahead, where the judge scores the truth better. So
/// from `pose` the camera is swung by whole degrees about points at several
/// depths ([`ValleyScan`]), the swings scored on a coarse level side by side;
/// the best is finished down to full resolution when it beats `pose` there.
/// `None` when no swing does (on all but a few scenes) or the finish fails;
/// the caller compares the finish's full-resolution cost with its own.
fn scan_the_valley(
    pose: &Extrinsic,
    scan: &ValleyScan,
    nid: &NidParams,
    pivot: Option<f64>,
    judged: &(impl Fn(&Extrinsic, usize) -> Option<f64> + Sync),
) -> Option<Refinement> {
    let level = scan.level.min(nid.pyramid_levels.saturating_sub(1));
    let swings: Vec<Extrinsic> = scan
        .angles_deg
        .iter()
        .flat_map(|&angle| [angle, -angle])
        .flat_map(|angle| scan.pivots_m.map(|depth| rotate_about_pivot(pose, &Vector3::y_axis(), angle, depth)))
        .collect();
    let scored: Vec<Option<f64>> = swings.par_iter().map(|swing| judged(swing, level)).collect();
    let (best, best_cost) = swings
        .iter()
        .zip(scored)
        .filter_map(|(swing, cost)| Some((swing, cost?)))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    if best_cost >= judged(pose, level)? {
        return None;
    }
    pattern_search_levels(best, nid, level + 1, 0, pivot, judged)
}

/// What the scores say of one pose, for the guard against making the start worse.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Evidence {
    /// NID of each validation quarter (`None`: too few of its points in view).
    validation: Option<[f64; 2]>,
    /// Edge alignment on the full-resolution image.
    edge: Option<f64>,
    /// The judge's cost on the full-resolution image.
    judged: Option<f64>,
}

impl Evidence {
    fn of(scorer: &Scorer<'_>, judge: &Judge, pose: &Extrinsic) -> Self {
        // The judged cost reads the edge score too; alone only where the
        // other scores cannot be taken, so the edge witness never vanishes with them.
        let scores = scorer.scores_at(pose, 0);
        Self {
            validation: scorer.validate(pose),
            edge: scores.map(|s| s.edge).or_else(|| scorer.edge_at(pose, 0)),
            judged: scores.map(|s| judge.cost(&s)),
        }
    }
}

/// Refuses a result that the evidence does not show to beat its start.
///
/// Each validation quarter (points nothing was fitted on) must lower its NID
/// by at least `min_nid_gain`, or get no worse while the judge gains at
/// least `min_judged_gain`; what cannot be judged is not returned either.
/// The edge alignment is a second witness: it helped choose the result, so
/// its agreement is necessary rather than sufficient, but a result whose NID
/// gain comes with worse edges is a false NID minimum (seen on real sparse
/// sweeps). `failure` is why C3M gave no pose, if it did not.
fn check_improvement(
    start: &Evidence,
    result: &Evidence,
    params: &CalibrateParams,
    failure: Option<&CalibrationError>,
) -> Result<(), Refusal> {
    let (Some(before), Some(after)) = (start.validation, result.validation) else {
        return Err(Refusal::Unverifiable { min_points: params.nid.min_points });
    };
    let nid_gain = (before[0] - after[0]).min(before[1] - after[1]);
    let judged_gain = start.judged.zip(result.judged).map(|(before, after)| before - after);
    let decisive = judged_gain.is_some_and(|gain| gain >= params.min_judged_gain) && nid_gain >= 0.0;
    if nid_gain < params.min_nid_gain && !decisive {
        return Err(Refusal::NoImprovement {
            start_nid: (before[0] + before[1]) / 2.0,
            result_nid: (after[0] + after[1]) / 2.0,
            judged_gain,
            failure: failure.map(|f| f.to_string()),
        });
    }
    if let (Some(start_edge), Some(result_edge)) = (start.edge, result.edge) {
        if result_edge < start_edge {
            return Err(Refusal::ScoresDisagree { start_edge, result_edge });
        }
    }
    Ok(())
}

/// Warns when the inliers constrain the pose poorly: too few, all on one
/// plane or line in 3D, one region of the image, or a wide `covariance`
/// (the result's).
fn assess(
    solution: &PnpSolution,
    covariance: &Matrix6<f64>,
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
    let std = |values: Vec<f64>| standard_deviation(&values);
    // A uniform spread over the image has σ = side/√12 ≈ 0.29·side.
    let spread_x =
        std(solution.inliers.iter().map(|&i| pooled[i].pixel.x).collect()) * 12f64.sqrt() / camera.width as f64;
    let spread_y =
        std(solution.inliers.iter().map(|&i| pooled[i].pixel.y).collect()) * 12f64.sqrt() / camera.height as f64;
    if spread_x < 0.25 || spread_y < 0.15 {
        warnings.push(CalibrationWarning::PixelsInOneRegion { spread_x, spread_y });
    }
    let rotation = rotation_sigma_deg(covariance).iter().map(|s| s * s).sum::<f64>().sqrt();
    let translation = translation_sigma_m(covariance).iter().map(|s| s * s).sum::<f64>().sqrt();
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

impl Calibration {
    /// An answer of `t_camera_lidar` with σ of `rotation_sigma_deg` (each
    /// axis) and 1 cm, for the daemon's tests, which gate answers without
    /// running the pipeline.
    #[cfg(test)]
    pub(crate) fn answer(t_camera_lidar: Extrinsic, rotation_sigma_deg: f64) -> Self {
        Calibration {
            t_camera_lidar,
            iterations: Vec::new(),
            best_iteration: None,
            inliers: 40,
            correspondences: 60,
            mean_error_px: 1.0,
            covariance: Matrix6::identity() * 1e-6,
            rotation_sigma_deg: [rotation_sigma_deg; 3],
            translation_sigma_m: [0.01; 3],
            local_covariance: None,
            start_nid: None,
            final_nid: None,
            refined: true,
            warnings: Vec::new(),
            times: Default::default(),
            debug: Vec::new(),
        }
    }

    /// Diagnostics as JSON (what `lcec calibrate --output` stores beside the matrix).
    pub fn diagnostics_json(&self) -> serde_json::Value {
        let ms = |d: Duration| (d.as_secs_f64() * 1e4).round() / 10.0;
        let finite = |v: f64| if v.is_finite() { serde_json::json!(v) } else { serde_json::Value::Null };
        let iterations: Vec<serde_json::Value> = self
            .iterations
            .iter()
            .map(|it| {
                serde_json::json!({
                    "lip_masks": it.lip_masks,
                    "rgb_masks": it.rgb_masks,
                    "references": it.references,
                    "mask_matches": it.mask_matches,
                    "correspondences": it.correspondences,
                    "inliers": it.inliers,
                    "mean_error_px": it.mean_error_px,
                    "nid": it.nid,
                })
            })
            .collect();
        serde_json::json!({
            "method": "MIAS-LCEC (LIP + C3M + PnP) with NID refinement",
            "best_iteration": self.best_iteration,
            "iterations": iterations,
            "correspondences": self.correspondences,
            "inliers": self.inliers,
            "mean_error_px": finite(self.mean_error_px),
            "rotation_sigma_deg": self.rotation_sigma_deg.map(finite),
            "translation_sigma_m": self.translation_sigma_m.map(finite),
            "local_rotation_sigma_deg": self.local_covariance.map(|c| rotation_sigma_deg(&c).map(finite)),
            "local_translation_sigma_m": self.local_covariance.map(|c| translation_sigma_m(&c).map(finite)),
            "start_nid": self.start_nid,
            "final_nid": self.final_nid,
            "refined": self.refined,
            "warnings": self.warnings.iter().map(|w| w.to_string()).collect::<Vec<_>>(),
            "times_ms": {
                "lip": ms(self.times.lip),
                "segment": ms(self.times.segment),
                "c3m": ms(self.times.c3m),
                "pnp": ms(self.times.pnp),
                "refine": ms(self.times.refine),
                "total": ms(self.times.total),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn evidence(validation: Option<[f64; 2]>, edge: Option<f64>) -> Evidence {
        Evidence { validation, edge, judged: None }
    }

    #[test]
    fn a_rig_placed_by_its_references_gives_every_camera_its_own_back() {
        let (cloud, image) = (PointCloud::default(), RgbImage::new(4, 4));
        let camera = CameraModel::pinhole(4, 4, 2.0, 2.0, 2.0, 2.0);
        let turned = |yaw: f64, x: f64| {
            Extrinsic::from_parts(
                nalgebra::Translation3::new(x, 0.1, -0.2),
                nalgebra::UnitQuaternion::from_euler_angles(0.1, yaw, 0.0),
            )
        };
        let references = [turned(0.0, 0.0), turned(1.2, 0.3), turned(-2.0, -0.5)];
        let rig = FrameInput::rig_placed_by(references.iter().map(|t| (FrameInput::new(&cloud, &image, &camera), *t)));
        assert!(rig[0].from_primary.is_none() && rig[1..].iter().all(|f| f.from_primary.is_some()));
        // Under the primary's own reference every camera gets its reference;
        // under another LiDAR pose, each moves with it.
        let moved = Extrinsic::translation(0.05, 0.0, 0.0) * references[0];
        for (frame, reference) in rig.iter().zip(&references) {
            approx::assert_relative_eq!(frame.pose(&references[0]).to_matrix(), reference.to_matrix(), epsilon = 1e-12);
            let expected = reference * references[0].inverse() * moved;
            approx::assert_relative_eq!(frame.pose(&moved).to_matrix(), expected.to_matrix(), epsilon = 1e-12);
        }
    }

    #[test]
    fn a_later_round_keeps_the_first_start_and_every_iteration() {
        let round = |start_nid: f64, iterations: usize, best: Option<usize>, refined: bool| Found {
            t_camera_lidar: Extrinsic::translation(start_nid, 0.0, 0.0),
            start_nid: Some(start_nid),
            final_nid: Some(start_nid - 0.01),
            best_iteration: best,
            solution: None,
            pooled: Vec::new(),
            failure: None,
            refined,
            warnings: Vec::new(),
            iterations: vec![IterationReport::default(); iterations],
            debug: Vec::new(),
            judge: Judge::typical(JudgeWeights { edge: start_nid, consistency: 0.75 }),
        };
        let both = round(0.95, 3, Some(1), true).then(round(0.93, 2, Some(0), false));
        assert_eq!((both.start_nid, both.final_nid), (Some(0.95), Some(0.92)));
        assert_eq!((both.iterations.len(), both.best_iteration), (5, Some(3)));
        assert_eq!(both.t_camera_lidar, Extrinsic::translation(0.93, 0.0, 0.0));
        assert!(both.refined);
        assert_eq!(both.judge.weights.edge, 0.95, "the judge fitted around the first start");
        assert_eq!(round(0.95, 3, Some(1), false).then(round(0.93, 2, None, false)).best_iteration, None);
    }

    #[test]
    fn the_guard_passes_only_a_result_every_witness_calls_better() {
        let params = CalibrateParams::default(); // min_nid_gain 0.005
        let start = evidence(Some([0.90, 0.91]), Some(1.5));
        let check = |result: Evidence| check_improvement(&start, &result, &params, None);
        assert_eq!(check(evidence(Some([0.85, 0.86]), Some(1.8))), Ok(()));
        // One quarter gains too little.
        let err = check(evidence(Some([0.85, 0.907]), Some(1.8))).unwrap_err();
        assert!(
            matches!(err, Refusal::NoImprovement { start_nid, result_nid, .. }
            if (start_nid - 0.905).abs() < 1e-12 && (result_nid - 0.8785).abs() < 1e-12),
            "{err:?}"
        );
        // NID agrees, edges do not.
        assert_eq!(
            check(evidence(Some([0.85, 0.86]), Some(1.4))),
            Err(Refusal::ScoresDisagree { start_edge: 1.5, result_edge: 1.4 })
        );
        // No edge score at all leaves NID to decide.
        assert_eq!(check(evidence(Some([0.85, 0.86]), None)), Ok(()));
        // Nothing to judge by, at the result or at the start.
        let unverifiable = Err(Refusal::Unverifiable { min_points: params.nid.min_points });
        assert_eq!(check(evidence(None, Some(1.8))), unverifiable);
        let blind_start = evidence(None, Some(1.5));
        assert_eq!(
            check_improvement(&blind_start, &evidence(Some([0.5, 0.5]), Some(2.0)), &params, None),
            unverifiable
        );
    }

    #[test]
    fn a_decisive_judged_gain_passes_a_nid_gain_below_the_margin_but_never_a_nid_loss() {
        let params = CalibrateParams::default(); // min_nid_gain 0.005, min_judged_gain 10
        let judged = |validation, cost| Evidence { validation: Some(validation), edge: Some(1.6), judged: Some(cost) };
        let start = Evidence { edge: Some(1.5), ..judged([0.90, 0.91], 30.0) };
        let check = |result| check_improvement(&start, &result, &params, None);
        // NID gains of 0.001 and 0.002: enough with the judge 12 better ...
        assert_eq!(check(judged([0.899, 0.908], 18.0)), Ok(()));
        // ... not with it 9 better,
        let err = check(judged([0.899, 0.908], 21.0)).unwrap_err();
        assert!(
            matches!(err, Refusal::NoImprovement { judged_gain: Some(g), .. } if (g - 9.0).abs() < 1e-12),
            "{err:?}"
        );
        assert!(err.to_string().contains("judged 9.0 better"), "{err}");
        // nor with one quarter's NID worse, however much the judge gains;
        assert!(matches!(check(judged([0.899, 0.911], 0.0)), Err(Refusal::NoImprovement { .. })));
        // and the edges must still not get worse.
        let worse_edges = Evidence { edge: Some(1.4), ..judged([0.899, 0.908], 18.0) };
        assert_eq!(check(worse_edges), Err(Refusal::ScoresDisagree { start_edge: 1.5, result_edge: 1.4 }));
    }

    #[test]
    fn a_refusal_says_why_matching_failed_too() {
        let params = CalibrateParams::default();
        let failure = CalibrationError::TooFewCorrespondences { found: 3, required: 8 };
        let same = evidence(Some([0.9, 0.9]), Some(1.5));
        let err = check_improvement(&same, &same, &params, Some(&failure)).unwrap_err();
        assert!(err.to_string().contains("only 3 correspondences"), "{err}");
    }
}
