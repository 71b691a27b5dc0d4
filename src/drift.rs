//! Drift monitor: is the extrinsic in service still right?
//!
//! **Score.** A correct extrinsic sits at the optimum of the LiDAR–image
//! alignment; a drifted one does not. Per synchronised pair we evaluate NID
//! (normalised information distance between LiDAR intensities and the grey
//! levels under their projections, [`crate::refine`]) at the extrinsic in
//! service and on both sides of it along nine probe axes: yaw, pitch and roll
//! by ±`rotation_probe_deg` and by ±`wide_rotation_probe_deg`, and shifts of
//! the camera by ±`translation_probe_m` across its view and ±`axial_probe_m`
//! along its optical axis. Each axis gives a **slope**
//! `(NID(−probe) − NID(+probe)) / 2`, standardised by a baseline learnt on
//! the rig — its mean and spread at a known-good extrinsic — into
//! `z = (slope − μ) / σ`.
//!
//! Why slopes and not "is some neighbour better": at a correct extrinsic the
//! per-frame noise of NID (texture, occlusions, the Livox pattern, 1–2 k
//! points in view for a Mid-360 window) makes some of twelve neighbours
//! better on most frames, so the best neighbour's margin is mostly the
//! noise's maximum — on two of three synthetic Mid-360 rigs it raised 80–100
//! false alarms an hour, and it found a 10 cm shift along the optical axis
//! in at most a quarter of the trials on all three. A slope is
//! noise around zero, whose sign flips from frame to frame at the optimum and
//! stays put under a drift, however small the drift is against the probe.
//!
//! **Evidence over frames.** Per axis and per side a one-sided CUSUM,
//! `S ← max(0, S ± z − k)`, accumulates only persistent evidence: one bad
//! frame (rain, glare, a truck filling the view) raises `S` by a few units
//! that decay again, while a real drift tilts the same slope every frame. The
//! evidence is the largest `S`; `≥ suspect_at` is `Suspect`, `≥ degraded_at`
//! is `Degraded` (latched until a recalibration or a reset).
//!
//! **One scene, one piece of evidence.** Much of a slope's spread at a
//! correct extrinsic belongs to the scene, not to the window: on a synthetic
//! Mid-360 rig, 39–91 % of each axis's variance stayed put over ten windows of
//! one scene. So a vehicle standing before a scene whose slope sits 2σ out
//! would gain a unit of evidence every frame, and degrade within seconds (940–2 279
//! false alarms an hour in 5 s stops on seven synthetic rigs, `lcec bench drift`). The monitor keeps
//! the scene in view, a *sighting*, by its [`SceneSignature`]: frames of the
//! same scene are averaged, and the sighting adds its mean slope's `z − k`
//! once, on top of the evidence of the scenes before. A drift is then found
//! standing only if one scene shows it clearly (`z ≥ degraded_at + k`), and
//! otherwise as soon as the view changes; the baseline is learnt from
//! `learn_frames` different scenes. A fixed installation, which always sees
//! one view, counts every frame instead ([`EVERY_FRAME_A_NEW_SCENE`]).
//!
//! **Sightings by distance.** On a road the signature calls a frame new
//! after about a metre, while a scene's offset persists for several: one
//! stretch of road then counts as several sightings and their correlated
//! offsets add up to false alarms. Where the rig's position is known
//! ([`DriftMonitor::observe_at`], from [`crate::odometry`]), a sighting
//! instead lasts until the rig is `sighting_distance_m` from where it began
//! or has turned `sighting_turn_deg` from its heading there, whatever the
//! picture does, and its evidence is forgiven
//! `cusum_slack_by_distance`; frames whose position is not known fall back
//! on the signature.
//!
//! **What is not scored.** Frames with too few points in the image or a
//! featureless image are skipped and counted; many in a row make the monitor
//! `Unobservable`. While the baseline is learnt, an extrinsic that is *not* at
//! the score's optimum on most frames (some neighbour clearly better: seen on
//! some real sweeps, where no score peaks at the reference) also makes the
//! window `Unobservable` rather than a trusted baseline.
//!
//! **Baseline.** Until `learn_frames` scenes have been scored, a prior baseline
//! measured on synthetic rigs is used (`DriftParams::default`, see the README's
//! drift table); scenes scored while the evidence stays below `suspect_at`
//! then replace it with the rig's own. Each sighting teaches its *first
//! frame's* slopes, not its mean: the evidence is tested at every frame, and
//! at a sighting's first the mean is that one frame, its widest; a baseline
//! of finished means would be narrower wherever sightings last several
//! frames, and alarm on new scenes. On a road a sighting lasts about a
//! metre while a scene's offset persists for several (`lcec bench
//! sightings`), so consecutive sightings correlate and their evidence adds up
//! faster than independent evidence would: the learnt spread is the long-run
//! one, from the means of `baseline_batch` consecutive sightings, wherever that
//! is clearly the larger (by more than its own uncertainty). [`DriftMonitor::rebaseline`] starts
//! learning again — the daemon calls it after it accepts a recalibration.

use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::cloud::PointCloud;
use crate::geometry::{CameraModel, Extrinsic};
use crate::imgproc::gaussian_blur;
use crate::metrics::perturb_in_lidar_frame;
use crate::refine::{nid_and_count, points_in_reach, GreyImage, LidarSamples, NidParams};
use nalgebra::{Isometry3, Vector3};

/// Parameters of the drift score and the sequential test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftParams {
    /// Rotation probe (°) about each LiDAR axis, for drifts of a fraction
    /// of a degree.
    pub rotation_probe_deg: f64,
    /// A wider rotation probe (°) about each LiDAR axis, for drifts beyond
    /// the narrow one, where both its sides lie out on the score's flanks.
    pub wide_rotation_probe_deg: f64,
    /// Translation probe (m) along the camera's x and y axes, across its view.
    pub translation_probe_m: f64,
    /// Translation probe (m) along the camera's optical axis. Longer than
    /// the others because a shift along it only scales the image about the
    /// principal point: a point r px off centre at depth d moves r·Δ/d px,
    /// against f·Δ/d px (f the focal length in px) for the same shift across
    /// the view.
    pub axial_probe_m: f64,
    /// The NID score's own parameters (bins, blur, point budget, minimum points).
    pub nid: NidParams,
    /// The image is scored at 1/downsample resolution.
    pub downsample: u32,
    /// Images whose grey levels under the points vary less than this (std, 0–255) carry
    /// no alignment information (night, lens covered, fog).
    pub min_grey_std: f64,
    /// Baseline used until the rig's own is learnt.
    pub prior: Baseline,
    /// Scenes scored to learn the rig's baseline (frames, where every frame
    /// is a new scene).
    pub learn_frames: usize,
    /// Consecutive sightings averaged to learn the baseline's long-run
    /// spread (see `long_run_spread`): the learnt σ is that where it is
    /// clearly wider than the sightings' own spread.
    pub baseline_batch: usize,
    /// Floor on the learnt spread, so a very regular scene cannot make the test hair-trigger.
    pub min_sigma: f64,
    /// CUSUM slack k (in σ): the evidence per sighting that is forgiven.
    pub cusum_slack: f64,
    /// The slack of a sighting that ends by distance: lower, because such
    /// sightings are fewer and nearer independent (a scene's offset half gone
    /// 4 m on), so each carries more of the road's evidence. On a simulated
    /// drive, 4 m sightings with 0.75 found the bench's drifts within 3 s in
    /// 67–100 % of trials at 10–30 m/s, against 59–100 % with 1, for
    /// 51 / 12 / 8 false alarms an hour against 34 / 10 / 8
    /// (docs/measurements/lcecd.md, *Sightings that end by distance*).
    pub cusum_slack_by_distance: f64,
    pub suspect_at: f64,
    pub degraded_at: f64,
    /// Skipped frames in a row after which the monitor reports `Unobservable`.
    pub unobservable_after: usize,
    /// While learning: the share of frames with a clearly better neighbour (margin above
    /// `not_optimal_margin`) beyond which the extrinsic is not at the score's optimum and
    /// the window is `Unobservable`.
    pub max_not_optimal_share: f64,
    /// A neighbour better by less than this is noise, not a better alignment: at a correct
    /// extrinsic on sparse windows (3–4 k points in the image) margins of +0.0005 are common.
    pub not_optimal_margin: f64,
    /// Frames whose [`SceneSignature`] correlates at least this well with the
    /// first frame of the scene in view are that scene seen again. Between
    /// different synthetic scenes the correlation was at most 0.92 (1 770
    /// pairs), and a view shifted by 6 px kept at least 0.987. On a synthetic
    /// drive a sighting so lasts about a metre while a scene's slope offset
    /// is half gone only about 4 m on (`lcec bench sightings`); from 0.6 the
    /// sightings would last about 3 m and the monitor false-alarm less, but a
    /// third of different scenes would be called the same
    /// (docs/measurements/lcecd.md, *On a continuous drive*).
    pub same_scene_correlation: f64,
    /// Where the rig's position is known ([`DriftMonitor::observe_at`], from
    /// [`crate::odometry`]), a sighting lasts until the rig is this far (m)
    /// from where it began, and the signature is not asked: a scene's offset
    /// is half gone about 4 m on, and sightings that end by distance do not
    /// count one stretch of road several times (docs/measurements/lcecd.md,
    /// *Sightings that end by distance*).
    pub sighting_distance_m: f64,
    /// Where the rig's pose is known, a sighting also ends once the rig has
    /// turned this far (°) from its heading at the sighting's start: a rig
    /// turning on the spot sees new ground without moving (a fifth to a
    /// third of a 60–90° view is new at 20°). Measured on arcs of 10°/m
    /// (`lcec bench sightings --turn-deg-per-m 10`): 10° ends half again as
    /// many sightings and raises a third to a half more false alarms; 40°,
    /// or no turn rule, about as many as 20°, but on the odometry's poses
    /// finds a 2 cm shift within 3 s less often (87–94 % against 99 %).
    pub sighting_turn_deg: f64,
}

impl Default for DriftParams {
    fn default() -> Self {
        Self {
            rotation_probe_deg: 0.5,
            wide_rotation_probe_deg: 1.5,
            translation_probe_m: 0.02,
            axial_probe_m: 0.10,
            nid: NidParams { max_points: 8_000, min_points: 1_000, blur_sigma: 1.0, ..NidParams::default() },
            downsample: 2,
            min_grey_std: 3.0,
            // Learnt slope spreads on synthetic rigs (`lcec bench drift`, 0.1 s
            // windows, nine rigs): 0.001–0.007 for the narrow turns, 0.0015–0.0055
            // for the wide ones, 0.001–0.004 for the shifts.
            prior: Baseline {
                mean: [0.0; PROBE_AXES],
                sigma: [0.005, 0.005, 0.005, 0.005, 0.005, 0.005, 0.004, 0.004, 0.004],
            },
            // On a continuous drive (`lcec bench sightings`, Mid-70 rig 7) a
            // baseline from 150 sightings rather than 60, its spread the long-run
            // one of 4-sighting batches, took false alarms from 1 176 / 301 an hour
            // at 10 / 20 m/s to 179 / 66 (158 / 11 with the whole long-run
            // spread where it is clearly the larger): 60 sightings of a road
            // are about eight scenes. On three Mid-360 rigs, every frame a new scene, 60 frames
            // rather than 30 had taken false alarms from 5 to 0 an hour.
            learn_frames: 150,
            baseline_batch: 4,
            min_sigma: 0.001,
            cusum_slack: 1.0,
            cusum_slack_by_distance: 0.75,
            suspect_at: 5.0,
            degraded_at: 10.0,
            unobservable_after: 20,
            max_not_optimal_share: 0.6,
            not_optimal_margin: 0.002,
            same_scene_correlation: 0.95,
            sighting_distance_m: 4.0,
            sighting_turn_deg: 20.0,
        }
    }
}

/// One axis the drift score probes on both sides.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Probe {
    /// Yaw, pitch or roll (LiDAR frame) by `deg`.
    Turn { lidar_axis: usize, deg: f64 },
    /// A camera-centre shift along the camera's own axis by `m`.
    Shift { camera_axis: usize, m: f64 },
}

impl DriftParams {
    /// The probe axes, in the order of [`FrameScore::slopes`].
    fn probes(&self) -> [Probe; PROBE_AXES] {
        let turn = |lidar_axis, deg| Probe::Turn { lidar_axis, deg };
        let (r, w, t) = (self.rotation_probe_deg, self.wide_rotation_probe_deg, self.translation_probe_m);
        [
            turn(0, r),
            turn(1, r),
            turn(2, r),
            turn(0, w),
            turn(1, w),
            turn(2, w),
            Probe::Shift { camera_axis: 0, m: t },
            Probe::Shift { camera_axis: 1, m: t },
            Probe::Shift { camera_axis: 2, m: self.axial_probe_m },
        ]
    }

    /// Whether two frames' signatures show one scene (see `same_scene_correlation`).
    pub fn same_scene(&self, a: &SceneSignature, b: &SceneSignature) -> bool {
        a.correlation(b) >= self.same_scene_correlation
    }

    /// Whether `now` shows the scene that `seen` began on: by the rig's
    /// motion where both poses are known (still within `sighting_distance_m`
    /// and `sighting_turn_deg`), else by signature; never on a fixed
    /// installation ([`EVERY_FRAME_A_NEW_SCENE`]). The monitor's sightings
    /// and the daemon's calibration windows tell scenes apart by this one rule.
    pub fn shows_scene(&self, seen: &SceneView, now: &SceneView) -> bool {
        if self.same_scene_correlation >= EVERY_FRAME_A_NEW_SCENE {
            return false;
        }
        match seen.poses_with(now) {
            Some((from, to)) => {
                let driven_m = (to.translation.vector - from.translation.vector).norm();
                let turned = from.rotation.angle_to(&to.rotation);
                driven_m < self.sighting_distance_m && turned < self.sighting_turn_deg.to_radians()
            }
            None => self.same_scene(&seen.signature, &now.signature),
        }
    }

    /// The largest rotation (°) and camera-centre shift (m) any probe makes.
    fn reach(&self) -> (f64, f64) {
        (self.rotation_probe_deg.max(self.wide_rotation_probe_deg), self.translation_probe_m.max(self.axial_probe_m))
    }
}

/// What a frame shows and where the rig was when it was taken (`None`
/// where the odometry does not know): the two ways a scene is told apart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneView {
    pub signature: SceneSignature,
    pub pose: Option<RigPose>,
}

impl SceneView {
    /// Both views' poses, where both are known in one map: what the
    /// distance driven between them is measured from.
    fn poses_with(&self, other: &SceneView) -> Option<(Isometry3<f64>, Isometry3<f64>)> {
        let (a, b) = (self.pose?, other.pose?);
        (a.map == b.map).then_some((a.pose, b.pose))
    }
}

/// The rig's pose in one of the odometry's maps
/// ([`crate::odometry::Motion::map`]; any fixed frame will do, as map 1).
/// Poses of two maps are not compared: the travel between them is a guess
/// (coasted through the windows lost, then held), and a frame in a new map
/// is told apart from the scene before by its signature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigPose {
    pub pose: Isometry3<f64>,
    pub map: u64,
}

impl RigPose {
    /// A pose in the one frame of a source without maps (map 1).
    pub fn in_one_frame(pose: Isometry3<f64>) -> Self {
        Self { pose, map: 1 }
    }
}

impl From<crate::odometry::Motion> for RigPose {
    fn from(motion: crate::odometry::Motion) -> Self {
        Self { pose: motion.pose, map: motion.map }
    }
}

/// A [`DriftParams::same_scene_correlation`] no two frames reach: every frame
/// is a scene of its own (a fixed installation, which always sees one view).
pub const EVERY_FRAME_A_NEW_SCENE: f64 = f64::INFINITY;

/// Probe axes: yaw, pitch, roll by the narrow and by the wide rotation
/// probe, then shifts along the camera's x, y and optical axis.
pub const PROBE_AXES: usize = 9;

/// The probe axes' names, in the order of [`FrameScore::slopes`]: the
/// rotations are about the LiDAR's axes, the shifts along the camera's.
pub const PROBE_AXIS_NAMES: [&str; PROBE_AXES] =
    ["yaw", "pitch", "roll", "wide yaw", "wide pitch", "wide roll", "camera x", "camera y", "optical axis"];

/// Where the monitor's evidence lies: the probe axis whose CUSUM is the
/// largest, and the side of the extrinsic in service that the scores
/// prefer — where the extrinsic has drifted *from*, so the direction a
/// correction would move it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Leading {
    /// Index into [`PROBE_AXIS_NAMES`] and [`FrameScore::slopes`].
    pub axis: usize,
    /// `true`: the scores prefer the probe's + side (NID lower at + than at −).
    pub towards_plus: bool,
}

impl std::fmt::Display for Leading {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}", PROBE_AXIS_NAMES[self.axis], if self.towards_plus { '+' } else { '−' })
    }
}

/// Mean and spread of each probe axis's slope at a good extrinsic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Baseline {
    pub mean: [f64; PROBE_AXES],
    pub sigma: [f64; PROBE_AXES],
}

/// The drift score of one pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameScore {
    /// NID at the extrinsic in service.
    pub nid: f64,
    /// The lowest NID among the neighbours.
    pub best_neighbour_nid: f64,
    /// `nid − best_neighbour_nid`: positive when a neighbour aligns better.
    pub margin: f64,
    /// Per probe axis ([`PROBE_AXES`]): `(NID(−probe) − NID(+probe)) / 2`, the score's slope
    /// across the extrinsic, positive when the + side aligns better; 0 where
    /// a side could not be scored. The sequential test runs on these.
    pub slopes: [f64; PROBE_AXES],
    /// Points that landed in the image.
    pub points: usize,
    /// What the camera saw, coarsely: tells a new scene from the same one again.
    #[serde(skip)]
    pub scene: SceneSignature,
}

/// Cells across and down a [`SceneSignature`], and in all.
const SIGNATURE_GRID: (usize, usize) = (16, 10);
const SIGNATURE_CELLS: usize = SIGNATURE_GRID.0 * SIGNATURE_GRID.1;

/// A coarse picture of a camera frame: the mean grey level of each cell of a
/// 16 × 10 grid, less their mean and scaled to unit length, so that the
/// correlation of two is 1 for the same view whatever the exposure. The
/// monitor tells a scene seen again by it (see the module's *One scene, one
/// piece of evidence*).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneSignature([f32; SIGNATURE_CELLS]);

impl Default for SceneSignature {
    /// No picture: correlates with nothing, so every frame is a new scene.
    fn default() -> Self {
        Self([0.0; SIGNATURE_CELLS])
    }
}

impl SceneSignature {
    /// The signature of a grey image, `width × height`, row-major.
    pub fn of(values: &[f32], width: usize, height: usize) -> Self {
        let (across, down) = SIGNATURE_GRID;
        // Cell column c spans x from ⌈c·width/across⌉: summed a run at a time, not a pixel at a time.
        let bounds: [usize; SIGNATURE_GRID.0 + 1] = std::array::from_fn(|c| (c * width).div_ceil(across));
        let mut sums = [0f64; SIGNATURE_CELLS];
        let mut counts = [0usize; SIGNATURE_CELLS];
        for (y, row) in values.chunks_exact(width.max(1)).take(height).enumerate() {
            let row_cell = y * down / height * across;
            for (c, run) in bounds.windows(2).enumerate() {
                let run = &row[run[0]..run[1]];
                sums[row_cell + c] += f64::from(run.iter().sum::<f32>());
                counts[row_cell + c] += run.len();
            }
        }
        let means: [f64; SIGNATURE_CELLS] = std::array::from_fn(|c| sums[c] / counts[c].max(1) as f64);
        let centre = means.iter().sum::<f64>() / means.len() as f64;
        let norm = means.iter().map(|m| (m - centre).powi(2)).sum::<f64>().sqrt();
        if norm < 1e-9 {
            return Self::default();
        }
        Self(means.map(|m| ((m - centre) / norm) as f32))
    }

    /// The signature of a camera frame, as the monitor computes it (on the frame
    /// downsampled by `params.downsample`).
    pub fn of_image(image: &RgbImage, params: &DriftParams) -> Self {
        let (values, width, height) = downsampled_grey(image, params.downsample.max(1) as usize);
        Self::of(&values, width, height)
    }

    /// Correlation of two signatures, −1 to 1 (0 where either has no picture).
    pub fn correlation(&self, other: &Self) -> f64 {
        self.0.iter().zip(&other.0).map(|(&a, &b)| f64::from(a) * f64::from(b)).sum()
    }
}

/// Why a pair was not scored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, thiserror::Error)]
pub enum Skip {
    /// Fewer than `NidParams::min_points` samples landed in the image (the count is
    /// known only when the centre pose could be scored at all; 0 otherwise).
    #[error("too few points in the image ({points})")]
    TooFewPoints { points: usize },
    #[error("featureless image (grey std {grey_std:.1})")]
    Featureless { grey_std: f64 },
}

/// Grey levels of `image` averaged over `factor × factor` blocks, row-major, and
/// the downsampled width and height.
fn downsampled_grey(image: &RgbImage, factor: usize) -> (Vec<f32>, usize, usize) {
    let (width, height) = (image.width() as usize / factor, image.height() as usize / factor);
    let raw = image.as_raw();
    let stride = image.width() as usize * 3;
    let mut values = vec![0f32; width * height];
    for (i, value) in values.iter_mut().enumerate() {
        let (x, y) = (i % width * factor, i / width * factor);
        let mut sum = 0.0;
        for dy in 0..factor {
            let row = &raw[(y + dy) * stride + x * 3..][..factor * 3];
            sum += row
                .chunks_exact(3)
                .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
                .sum::<f32>();
        }
        *value = sum / (factor * factor) as f32;
    }
    (values, width, height)
}

/// The image side of a drift score, prepared once per camera frame: grey levels at
/// 1/`downsample` resolution (the score needs a few-pixel basin, not full detail, and
/// blurring a full-resolution frame would cost more than scoring it), with the camera
/// model scaled to match.
#[derive(Debug, Clone)]
pub struct MonitorImage {
    camera: CameraModel,
    grey: GreyImage,
    grey_std: f64,
    scene: SceneSignature,
}

impl MonitorImage {
    pub fn new(image: &RgbImage, camera: &CameraModel, params: &DriftParams) -> Self {
        let factor = params.downsample.max(1) as usize;
        let (values, width, height) = downsampled_grey(image, factor);
        let n = values.len().max(1) as f64;
        let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let grey_std = (values.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum::<f64>() / n).sqrt();
        let scale = 1.0 / factor as f64;
        let camera = CameraModel {
            width: width as u32,
            height: height as u32,
            fx: camera.fx * scale,
            fy: camera.fy * scale,
            cx: camera.cx * scale,
            cy: camera.cy * scale,
            distortion: camera.distortion,
        };
        let scene = SceneSignature::of(&values, width, height);
        let grey = GreyImage {
            width,
            height,
            values: gaussian_blur(&values, width, height, params.nid.blur_sigma),
            coarser: Vec::new(),
        };
        Self { camera, grey, grey_std, scene }
    }
}

impl MonitorImage {
    /// NID of `samples` under `pose` on this image (`None`: too few points land in it).
    pub fn nid(&self, samples: &LidarSamples, pose: &Extrinsic, params: &DriftParams) -> Option<f64> {
        self.nid_and_count(samples, pose, params).map(|(score, _)| score)
    }

    /// [`Self::nid`] and the number of samples that landed in the image.
    pub fn nid_and_count(
        &self,
        samples: &LidarSamples,
        pose: &Extrinsic,
        params: &DriftParams,
    ) -> Option<(f64, usize)> {
        nid_and_count(&self.camera, &self.grey, 0, samples, pose, &params.nid)
    }

    /// The camera model at this image's resolution.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }
}

/// The LiDAR side of a drift score: NID samples of the points that the
/// extrinsic in service or one of its neighbours can see.
///
/// Why not the whole cloud: the point budget is an even subsample, and a 360°
/// LiDAR puts three quarters of its points outside the camera's view, so a
/// Mid-360 window would land barely `min_points` in the image.
pub fn monitor_samples(
    cloud: &PointCloud,
    camera: &CameraModel,
    extrinsic: &Extrinsic,
    params: &DriftParams,
) -> LidarSamples {
    let (rotation_deg, translation_m) = params.reach();
    let in_reach = points_in_reach(cloud, camera, extrinsic, rotation_deg, translation_m);
    LidarSamples::from_cloud(&in_reach, &params.nid)
}

/// The probe poses around `extrinsic`, in pairs (− side, + side), one pair
/// per probe axis ([`PROBE_AXES`], in the order of [`FrameScore::slopes`]).
pub fn neighbours(extrinsic: &Extrinsic, params: &DriftParams) -> [[Extrinsic; 2]; PROBE_AXES] {
    params.probes().map(|probe| {
        [-1.0, 1.0].map(|sign| match probe {
            Probe::Turn { lidar_axis, deg } => {
                let mut ypr = [0.0; 3];
                ypr[lidar_axis] = sign * deg;
                perturb_in_lidar_frame(extrinsic, ypr, [0.0; 3])
            }
            Probe::Shift { camera_axis, m } => {
                let mut along = Vector3::zeros();
                along[camera_axis] = sign * m;
                let shift = extrinsic.rotation.inverse() * along;
                perturb_in_lidar_frame(extrinsic, [0.0; 3], shift.into())
            }
        })
    })
}

/// Scores one pair: NID at `extrinsic` against its neighbours.
pub fn score_pair(
    image: &MonitorImage,
    samples: &LidarSamples,
    extrinsic: &Extrinsic,
    params: &DriftParams,
) -> Result<FrameScore, Skip> {
    if image.grey_std < params.min_grey_std {
        return Err(Skip::Featureless { grey_std: image.grey_std });
    }
    let Some((centre, points)) = image.nid_and_count(samples, extrinsic, params) else {
        return Err(Skip::TooFewPoints { points: 0 });
    };
    let probed = neighbours(extrinsic, params).map(|pair| pair.map(|pose| image.nid(samples, &pose, params)));
    let best_neighbour_nid = probed.iter().flatten().flatten().copied().fold(f64::INFINITY, f64::min);
    if !best_neighbour_nid.is_finite() {
        return Err(Skip::TooFewPoints { points });
    }
    let slopes = probed.map(|pair| match pair {
        [Some(minus), Some(plus)] => (minus - plus) / 2.0,
        _ => 0.0,
    });
    Ok(FrameScore {
        nid: centre,
        best_neighbour_nid,
        margin: centre - best_neighbour_nid,
        slopes,
        points,
        scene: image.scene,
    })
}

/// What the monitor concludes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriftState {
    Ok,
    Suspect,
    Degraded,
    Recalibrating,
    Unobservable,
}

impl DriftState {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Suspect => "suspect",
            Self::Degraded => "degraded",
            Self::Recalibrating => "recalibrating",
            Self::Unobservable => "unobservable",
        }
    }
}

/// Counters a health endpoint reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MonitorCounts {
    pub scored: u64,
    pub skipped: u64,
    /// Scenes come into view among the scored pairs, each one piece of
    /// evidence (see the module's *One scene, one piece of evidence*).
    pub sightings: u64,
}

/// The scene in view and the slopes scored of it so far.
#[derive(Debug, Clone)]
struct Sighting {
    /// The signature of its first frame and the rig's pose at its first
    /// frame with a known one: later frames are compared with this, not with
    /// the frame before, so a slow pan ends the sighting too.
    start: SceneView,
    /// The slopes of its first frame: what the baseline learns from it.
    first_slopes: [f64; PROBE_AXES],
    slope_sums: [f64; PROBE_AXES],
    frames: usize,
    /// Whether the evidence stood at `suspect_at` or above after its last frame.
    suspected: bool,
}

impl Sighting {
    /// A sighting that starts on a frame of this view and slopes.
    fn new(start: SceneView, slopes: [f64; PROBE_AXES]) -> Self {
        Self { start, first_slopes: slopes, slope_sums: slopes, frames: 1, suspected: false }
    }

    fn add(&mut self, slopes: &[f64; PROBE_AXES], pose: Option<RigPose>) {
        self.slope_sums.iter_mut().zip(slopes).for_each(|(sum, slope)| *sum += slope);
        self.frames += 1;
        self.start.pose = self.start.pose.or(pose);
    }

    fn mean_slopes(&self) -> [f64; PROBE_AXES] {
        self.slope_sums.map(|sum| sum / self.frames as f64)
    }
}

/// The spread of one axis's sighting slopes that a sum over consecutive
/// sightings sees: `√b ×` the spread of the means of `b` consecutive ones
/// (batch means) where that is wider than their own spread `plain` by more
/// than one standard error of the batch estimate, else `plain`. Consecutive
/// sightings on a road show overlapping views, so their offsets correlate
/// and a CUSUM sums them faster than it would independent ones. Why the
/// test: for independent sightings the batch estimate is the plain spread
/// give or take its noise, and taking the larger of the two widened the
/// spread of 60 independent Mid-360 frames enough to miss a 2 cm shift in a
/// third of the trials (`lcec bench drift`); why the batch estimate is then
/// taken whole, not lowered by its error: on the drive the lowered one
/// understated the long-run spread that the CUSUM sums under (`lcec bench
/// sightings`, 20 m/s: 66 false alarms an hour, against 11 taken whole).
fn long_run_spread(sightings: &[[f64; PROBE_AXES]], axis: usize, mean: f64, batch: usize, plain: f64) -> f64 {
    let batch = batch.max(1);
    let means: Vec<f64> =
        sightings.chunks_exact(batch).map(|b| b.iter().map(|s| s[axis]).sum::<f64>() / batch as f64).collect();
    if means.len() < 2 {
        return plain;
    }
    let dof = (means.len() - 1) as f64;
    let variance = means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / dof;
    let long_run = (variance * batch as f64).sqrt();
    // A spread estimated with `dof` degrees of freedom is uncertain by about 1/√(2·dof) of itself.
    if long_run * (1.0 - (0.5 / dof).sqrt()) > plain {
        long_run
    } else {
        plain
    }
}

/// The sequential test over frame scores.
#[derive(Debug, Clone)]
pub struct DriftMonitor {
    params: DriftParams,
    baseline: Baseline,
    learnt: bool,
    /// The first frames' slopes of the scenes that have left the view while learning.
    learning: Vec<[f64; PROBE_AXES]>,
    /// Frames seen while learning, and how many of them had a better neighbour.
    seen_while_learning: usize,
    not_optimal_while_learning: usize,
    /// Per probe axis, the evidence for a drift to its + and to its − side.
    cusum: [[f64; 2]; PROBE_AXES],
    /// The evidence from the scenes before the one in view.
    cusum_before: [[f64; 2]; PROBE_AXES],
    /// The scene in view, `None` before the first scored frame.
    sighting: Option<Sighting>,
    skipped_in_a_row: usize,
    degraded: bool,
    recalibrating: bool,
    not_at_optimum: bool,
    counts: MonitorCounts,
}

impl DriftMonitor {
    pub fn new(params: DriftParams) -> Self {
        Self {
            params,
            baseline: params.prior,
            learnt: false,
            learning: Vec::new(),
            seen_while_learning: 0,
            not_optimal_while_learning: 0,
            cusum: [[0.0; 2]; PROBE_AXES],
            cusum_before: [[0.0; 2]; PROBE_AXES],
            sighting: None,
            skipped_in_a_row: 0,
            degraded: false,
            recalibrating: false,
            not_at_optimum: false,
            counts: MonitorCounts::default(),
        }
    }

    /// Folds in one pair's score (or why it was skipped) and returns the new
    /// state; sightings end by [`SceneSignature`].
    pub fn observe(&mut self, score: Result<&FrameScore, &Skip>) -> DriftState {
        self.observe_at(score, None)
    }

    /// [`Self::observe`] for a pair taken with the rig at `pose`, where that
    /// is known: sightings then end by the distance driven and the angle
    /// turned ([`DriftParams::sighting_distance_m`],
    /// [`DriftParams::sighting_turn_deg`]), measured within one of the
    /// odometry's maps ([`RigPose`]).
    pub fn observe_at(&mut self, score: Result<&FrameScore, &Skip>, pose: Option<RigPose>) -> DriftState {
        let score = match score {
            Ok(score) => score,
            Err(_) => {
                self.counts.skipped += 1;
                self.skipped_in_a_row += 1;
                return self.state();
            }
        };
        self.counts.scored += 1;
        self.skipped_in_a_row = 0;
        let view = SceneView { signature: score.scene, pose };
        let mut sighting = match self.sighting.take() {
            Some(mut seen) if self.params.shows_scene(&seen.start, &view) => {
                seen.add(&score.slopes, pose);
                seen
            }
            previous => {
                if let Some(closed) = previous {
                    self.close_sighting(closed);
                }
                self.cusum_before = self.cusum;
                self.counts.sightings += 1;
                Sighting::new(view, score.slopes)
            }
        };
        let slopes = sighting.mean_slopes();
        // One scene is one piece of evidence however long it stays in view:
        // its frames' mean slope, on top of the evidence of the scenes before.
        let slack = if sighting.start.poses_with(&view).is_some() {
            self.params.cusum_slack_by_distance
        } else {
            self.params.cusum_slack
        };
        for (axis, (sides, before)) in self.cusum.iter_mut().zip(&self.cusum_before).enumerate() {
            let z = (slopes[axis] - self.baseline.mean[axis]) / self.baseline.sigma[axis].max(self.params.min_sigma);
            sides[0] = (before[0] + z - slack).max(0.0);
            sides[1] = (before[1] - z - slack).max(0.0);
        }
        if self.evidence() >= self.params.degraded_at {
            self.degraded = true;
        }
        sighting.suspected = self.evidence() >= self.params.suspect_at;
        self.sighting = Some(sighting);
        if !self.learnt && !self.degraded {
            self.learn(score.margin);
        }
        self.state()
    }

    /// A scene has left the view: while learning, it teaches the baseline its
    /// first frame's slopes, unless it looked drifted.
    fn close_sighting(&mut self, closed: Sighting) {
        if !self.learnt && !closed.suspected {
            self.learning.push(closed.first_slopes);
        }
    }

    fn learn(&mut self, margin: f64) {
        self.seen_while_learning += 1;
        if margin > self.params.not_optimal_margin {
            self.not_optimal_while_learning += 1;
        }
        // Scenes already suspected of drift do not teach the baseline what "good" looks like.
        let in_view = self.sighting.as_ref().filter(|seen| !seen.suspected).map(|seen| seen.first_slopes);
        if self.learning.len() + usize::from(in_view.is_some()) < self.params.learn_frames {
            return;
        }
        let scenes: Vec<[f64; PROBE_AXES]> = self.learning.iter().copied().chain(in_view).collect();
        let share = self.not_optimal_while_learning as f64 / self.seen_while_learning as f64;
        self.not_at_optimum = share > self.params.max_not_optimal_share;
        let n = scenes.len() as f64;
        let mut baseline = Baseline { mean: [0.0; PROBE_AXES], sigma: [0.0; PROBE_AXES] };
        for axis in 0..PROBE_AXES {
            let mean = scenes.iter().map(|s| s[axis]).sum::<f64>() / n;
            let variance = scenes.iter().map(|s| (s[axis] - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
            baseline.mean[axis] = mean;
            let sigma = long_run_spread(&scenes, axis, mean, self.params.baseline_batch, variance.sqrt());
            baseline.sigma[axis] = sigma.max(self.params.min_sigma);
        }
        self.baseline = baseline;
        self.learnt = true;
    }

    /// The current state.
    pub fn state(&self) -> DriftState {
        if self.recalibrating {
            DriftState::Recalibrating
        } else if self.degraded {
            DriftState::Degraded
        } else if self.skipped_in_a_row >= self.params.unobservable_after || self.not_at_optimum {
            DriftState::Unobservable
        } else if self.evidence() >= self.params.suspect_at {
            DriftState::Suspect
        } else {
            DriftState::Ok
        }
    }

    /// The accumulated evidence S (in σ units): the largest of the
    /// per-axis, per-side CUSUMs.
    pub fn evidence(&self) -> f64 {
        self.cusum.iter().flatten().copied().fold(0.0, f64::max)
    }

    /// The axis and side that carry the evidence ([`Self::evidence`]), `None`
    /// while there is none: what an operator looks at first after an alarm.
    pub fn leading(&self) -> Option<Leading> {
        let (index, largest) =
            self.cusum
                .iter()
                .flatten()
                .enumerate()
                .fold((0, 0.0), |best, (i, &s)| if s > best.1 { (i, s) } else { best });
        (largest > 0.0).then_some(Leading { axis: index / 2, towards_plus: index % 2 == 0 })
    }

    pub fn baseline(&self) -> (Baseline, bool) {
        (self.baseline, self.learnt)
    }

    pub fn counts(&self) -> MonitorCounts {
        self.counts
    }

    /// Marks a recalibration in progress (or finished, when `false`).
    pub fn set_recalibrating(&mut self, recalibrating: bool) {
        self.recalibrating = recalibrating;
    }

    /// Clears the evidence, keeping the baseline: after a candidate was rejected, the
    /// drift must be detected afresh before the next attempt.
    pub fn clear_evidence(&mut self) {
        self.cusum = [[0.0; 2]; PROBE_AXES];
        self.cusum_before = self.cusum;
        // The scene in view counts afresh, as a new one.
        self.sighting = None;
        self.degraded = false;
    }

    /// Clears the evidence and learns the baseline again: after a new extrinsic is accepted.
    pub fn rebaseline(&mut self) {
        *self = Self { counts: self.counts, ..Self::new(self.params) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{simulate, LidarModel, SimFrame, SimParams};
    use std::sync::OnceLock;

    /// Four synthetic Mid-70 rigs (1200×800 camera), 0.1 s of points each (≈ 7 k in the image).
    fn rigs() -> &'static [SimFrame] {
        static RIGS: OnceLock<Vec<SimFrame>> = OnceLock::new();
        RIGS.get_or_init(|| {
            (0..4)
                .map(|seed| {
                    simulate(&SimParams { seed, lidar: LidarModel::Mid70, seconds: Some(0.1), ..SimParams::default() })
                })
                .collect()
        })
    }

    fn score(frame: &SimFrame, pose: &Extrinsic) -> Result<FrameScore, Skip> {
        let params = DriftParams::default();
        let image = MonitorImage::new(&frame.image, &frame.camera, &params);
        score_pair(&image, &monitor_samples(&frame.cloud, &frame.camera, pose, &params), pose, &params)
    }

    /// A frame score with `margin` and these slopes.
    fn frame(margin: f64, slopes: [f64; PROBE_AXES]) -> FrameScore {
        FrameScore {
            nid: 0.9,
            best_neighbour_nid: 0.9 - margin,
            margin,
            slopes,
            points: 5_000,
            scene: SceneSignature::default(),
        }
    }

    /// A frame score whose probe axis `axis` has slope `slope`, the others none.
    fn tilted(axis: usize, slope: f64) -> FrameScore {
        let mut slopes = [0.0; PROBE_AXES];
        slopes[axis] = slope;
        frame(0.0, slopes)
    }

    /// A frame score of scene `k` (a pseudo-random picture of its own) with these slopes.
    fn of_scene(k: u64, slopes: [f64; PROBE_AXES]) -> FrameScore {
        let (width, height) = (64, 40);
        let values: Vec<f32> = (0..width * height)
            .map(|i| {
                let cell = (i / width / 4 * 16 + i % width / 4) as u64;
                ((cell.wrapping_mul(2_654_435_761) ^ k.wrapping_mul(0x9e37_79b9)) % 251) as f32
            })
            .collect();
        FrameScore { scene: SceneSignature::of(&values, width, height), ..frame(0.0, slopes) }
    }

    fn tilted_scene(k: u64, axis: usize, slope: f64) -> FrameScore {
        of_scene(k, tilted(axis, slope).slopes)
    }

    const YAW: usize = 0;
    const WIDE_YAW: usize = 3;
    const CAMERA_X: usize = 6;
    const OPTICAL_AXIS: usize = 8;

    #[test]
    fn a_drift_tilts_the_slopes_of_its_axis() {
        for (i, frame) in rigs().iter().enumerate() {
            let slopes = |ypr: [f64; 3], shift: [f64; 3]| {
                score(frame, &perturb_in_lidar_frame(&frame.truth, ypr, shift)).unwrap().slopes
            };
            let at_truth = score(frame, &frame.truth).unwrap();
            assert!(at_truth.points > 1_000);
            assert!(at_truth.slopes.iter().all(|s| s.abs() < 0.005), "rig {i} at the truth: {:?}", at_truth.slopes);
            let turned = slopes([0.5, 0.0, 0.0], [0.0; 3]);
            assert!(turned[YAW] < -0.015, "rig {i}, 0.5° yaw: {turned:?}");
            // 2° is beyond the narrow probe, whose sides both lie on the flank: the wide one sees it.
            let turned = slopes([2.0, 0.0, 0.0], [0.0; 3]);
            assert!(turned[WIDE_YAW] < -0.012 && turned[WIDE_YAW] < 3.0 * turned[YAW], "rig {i}, 2° yaw: {turned:?}");
            // 5 cm to the LiDAR's left is to the camera's −x: its + side aligns better.
            let shifted = slopes([0.0; 3], [0.0, 0.05, 0.0]);
            assert!(shifted[CAMERA_X] > 0.002, "rig {i}, 5 cm left: {shifted:?}");
            // 10 cm forward, along the optical axis, which the long axial probe sees.
            let shifted = slopes([0.0; 3], [0.1, 0.0, 0.0]);
            assert!(shifted[OPTICAL_AXIS] < -0.0035, "rig {i}, 10 cm forward: {shifted:?}");
        }
    }

    #[test]
    fn a_360_degree_window_is_scored_on_the_points_in_view() {
        let frame =
            simulate(&SimParams { seed: 2, lidar: LidarModel::Mid360, seconds: Some(0.1), ..SimParams::default() });
        let params = DriftParams::default();
        let image = MonitorImage::new(&frame.image, &frame.camera, &params);
        let counting = NidParams { min_points: 1, ..params.nid };
        let in_view = |samples: &LidarSamples| {
            nid_and_count(&image.camera, &image.grey, 0, samples, &frame.truth, &counting).map_or(0, |s| s.1)
        };
        let whole_cloud = LidarSamples::from_cloud(&frame.cloud, &params.nid);
        let reach = monitor_samples(&frame.cloud, &frame.camera, &frame.truth, &params);
        let (whole, reached) = (in_view(&whole_cloud), in_view(&reach));
        // An even subsample of the whole window spends most of the budget
        // behind the camera and lands too few points to be scored.
        assert!(whole < params.nid.min_points, "{whole} in view");
        assert!(score_pair(&image, &whole_cloud, &frame.truth, &params).is_err());
        assert!(reach.points.len() <= params.nid.max_points);
        assert!(reached >= params.nid.min_points && reached as f64 >= 1.5 * whole as f64, "{reached} vs {whole}");
        assert!(score_pair(&image, &reach, &frame.truth, &params).is_ok());
    }

    #[test]
    fn monitor_stays_ok_on_a_good_extrinsic_and_degrades_on_a_drifted_one() {
        let mut good = DriftMonitor::new(DriftParams::default());
        let mut drifted = DriftMonitor::new(DriftParams::default());
        let mut degraded_after = None;
        for (i, frame) in rigs().iter().cycle().take(8).enumerate() {
            assert_eq!(good.observe(score(frame, &frame.truth).as_ref()), DriftState::Ok, "frame {i}");
            let pose = perturb_in_lidar_frame(&frame.truth, [0.0, 1.0, 0.0], [0.0, 0.0, 0.05]);
            if drifted.observe(score(frame, &pose).as_ref()) == DriftState::Degraded && degraded_after.is_none() {
                degraded_after = Some(i + 1);
            }
        }
        assert!(degraded_after.is_some_and(|n| n <= 3), "1° / 5 cm flagged after {degraded_after:?} frames");
        // Four different rigs' scenes, each seen twice but not in a row: eight sightings.
        assert_eq!(good.counts(), MonitorCounts { scored: 8, skipped: 0, sightings: 8 });
    }

    #[test]
    fn featureless_frames_are_skipped_and_many_make_the_window_unobservable() {
        let frame = &rigs()[0];
        let params = DriftParams { unobservable_after: 3, ..DriftParams::default() };
        let blank =
            MonitorImage::new(&RgbImage::from_pixel(1200, 800, image::Rgb([40, 40, 40])), &frame.camera, &params);
        let samples = monitor_samples(&frame.cloud, &frame.camera, &frame.truth, &params);
        let skip = score_pair(&blank, &samples, &frame.truth, &params).unwrap_err();
        assert!(matches!(skip, Skip::Featureless { .. }), "{skip}");
        let far_away = perturb_in_lidar_frame(&frame.truth, [120.0, 0.0, 0.0], [0.0; 3]);
        let skip = score(frame, &far_away).unwrap_err();
        assert!(matches!(skip, Skip::TooFewPoints { .. }), "{skip}");

        let mut monitor = DriftMonitor::new(params);
        for _ in 0..2 {
            assert_eq!(monitor.observe(Err(&skip)), DriftState::Ok);
        }
        assert_eq!(monitor.observe(Err(&skip)), DriftState::Unobservable);
        assert_eq!(monitor.observe(Ok(&tilted(YAW, 0.0))), DriftState::Ok, "a scored frame ends the outage");
        assert_eq!(monitor.counts(), MonitorCounts { scored: 1, skipped: 3, sightings: 1 });
    }

    #[test]
    fn one_bad_frame_neither_triggers_nor_masks_a_drift() {
        let sigma = 0.002;
        let prior = Baseline { mean: [0.0; PROBE_AXES], sigma: [sigma; PROBE_AXES] };
        let mut monitor = DriftMonitor::new(DriftParams { prior, ..DriftParams::default() });
        // One frame at 6σ (glare, a truck): suspect at most, then the evidence decays.
        assert_eq!(monitor.observe(Ok(&tilted(CAMERA_X, 6.0 * sigma))), DriftState::Suspect);
        for _ in 0..5 {
            monitor.observe(Ok(&tilted(CAMERA_X, -0.5 * sigma)));
        }
        assert_eq!(monitor.state(), DriftState::Ok);
        assert_eq!(monitor.evidence(), 0.0);
        // Slopes of 3σ whose sign flips from frame to frame are noise at the optimum: no evidence builds.
        for i in 0..40 {
            let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
            assert_ne!(monitor.observe(Ok(&tilted(CAMERA_X, sign * 3.0 * sigma))), DriftState::Suspect, "frame {i}");
        }
        // A persistent 3σ tilt with one good-looking frame in the middle still accumulates,
        // to either side of an axis.
        for side in [1.0, -1.0] {
            monitor.clear_evidence();
            assert_eq!(monitor.leading(), None);
            let mut states = Vec::new();
            for z in [3.0, 3.0, -1.0, 3.0, 3.0, 3.0, 3.0] {
                states.push(monitor.observe(Ok(&tilted(OPTICAL_AXIS, side * z * sigma))));
            }
            assert_eq!(states.last(), Some(&DriftState::Degraded), "{side}: {states:?}");
            // A positive slope is a lower NID on the probe's + side: the scores prefer it.
            let leading = Leading { axis: OPTICAL_AXIS, towards_plus: side > 0.0 };
            assert_eq!(monitor.leading(), Some(leading));
        }
        assert_eq!(Leading { axis: OPTICAL_AXIS, towards_plus: false }.to_string(), "optical axis −");
        // Degraded is latched until a recalibration is accepted.
        monitor.observe(Ok(&tilted(OPTICAL_AXIS, 0.0)));
        assert_eq!(monitor.state(), DriftState::Degraded);
        monitor.set_recalibrating(true);
        assert_eq!(monitor.state(), DriftState::Recalibrating);
        monitor.rebaseline();
        assert_eq!(monitor.state(), DriftState::Ok);
        assert_eq!(monitor.evidence(), 0.0);
    }

    #[test]
    fn a_signature_knows_a_scene_whatever_the_exposure() {
        let (a, b) = (of_scene(1, [0.0; PROBE_AXES]).scene, of_scene(2, [0.0; PROBE_AXES]).scene);
        assert!((a.correlation(&a) - 1.0).abs() < 1e-6);
        assert!(a.correlation(&b).abs() < 0.5, "{}", a.correlation(&b));
        // The same view, brighter and with more contrast.
        let frame = &rigs()[0];
        let params = DriftParams::default();
        let mut brighter = frame.image.clone();
        brighter.pixels_mut().for_each(|p| p.0 = p.0.map(|c| (f32::from(c) * 0.8 + 30.0) as u8));
        let (seen, again) = (
            MonitorImage::new(&frame.image, &frame.camera, &params),
            MonitorImage::new(&brighter, &frame.camera, &params),
        );
        assert!(seen.scene.correlation(&again.scene) > 0.999);
        let other = MonitorImage::new(&rigs()[1].image, &frame.camera, &params);
        assert!(seen.scene.correlation(&other.scene) < params.same_scene_correlation);
        // A blank frame has no picture and is never the scene in view.
        let blank = SceneSignature::of(&[7.0; 64 * 40], 64, 40);
        assert_eq!((blank, blank.correlation(&blank)), (SceneSignature::default(), 0.0));
    }

    #[test]
    fn a_scene_seen_again_is_one_piece_of_evidence() {
        let sigma = 0.002;
        let prior = Baseline { mean: [0.0; PROBE_AXES], sigma: [sigma; PROBE_AXES] };
        let vehicle = DriftParams { prior, learn_frames: 10, ..DriftParams::default() };
        // Standing before one scene whose slope sits 3σ out: one scene's worth (3 − 1), however long.
        let mut monitor = DriftMonitor::new(vehicle);
        for _ in 0..200 {
            assert_eq!(monitor.observe(Ok(&tilted_scene(1, CAMERA_X, 3.0 * sigma))), DriftState::Ok);
        }
        assert!((monitor.evidence() - 2.0).abs() < 1e-9, "{}", monitor.evidence());
        assert!(!monitor.baseline().1, "one scene teaches no baseline");
        // Its frames are averaged: as many again at 0σ bring the scene's mean to 1.5σ, its evidence to 0.5.
        for _ in 0..200 {
            monitor.observe(Ok(&tilted_scene(1, CAMERA_X, 0.0)));
        }
        assert!((monitor.evidence() - 0.5).abs() < 1e-9, "{}", monitor.evidence());
        // Driving on, scenes at 3σ one after another: the evidence of each adds up.
        let states: Vec<_> = (2..7).map(|k| monitor.observe(Ok(&tilted_scene(k, CAMERA_X, 3.0 * sigma)))).collect();
        assert_eq!(states.last(), Some(&DriftState::Degraded), "{states:?}");

        // A fixed installation counts every frame, and learns its baseline on its one scene.
        let fixed = DriftParams { same_scene_correlation: EVERY_FRAME_A_NEW_SCENE, ..vehicle };
        let mut monitor = DriftMonitor::new(fixed);
        let states: Vec<_> = (0..6).map(|_| monitor.observe(Ok(&tilted_scene(1, CAMERA_X, 3.0 * sigma)))).collect();
        assert_eq!(states.last(), Some(&DriftState::Degraded), "{states:?}");
        let mut monitor = DriftMonitor::new(fixed);
        for i in 0..10 {
            monitor.observe(Ok(&tilted_scene(1, YAW, 0.0001 * f64::from(i % 2))));
        }
        assert!(monitor.baseline().1);
    }

    #[test]
    fn where_the_pose_is_known_a_sighting_lasts_its_distance_or_its_turn_whatever_the_view() {
        let sigma = 0.004;
        let prior = Baseline { mean: [0.0; PROBE_AXES], sigma: [sigma; PROBE_AXES] };
        let vehicle = DriftParams { prior, learn_frames: 10, sighting_distance_m: 4.0, ..DriftParams::default() };
        let at = |x: f64| Some(RigPose::in_one_frame(Isometry3::translation(x, 0.0, 0.0)));
        // Driving at 1 m a frame, a new view every frame, each 3σ out: one sighting per 4 m.
        let mut monitor = DriftMonitor::new(vehicle);
        for k in 0..12 {
            monitor.observe_at(Ok(&tilted_scene(k, CAMERA_X, 3.0 * sigma)), at(k as f64));
        }
        assert_eq!(monitor.counts().sightings, 3);
        // Each with the slack of a sighting that ends by distance.
        let each = 3.0 - vehicle.cusum_slack_by_distance;
        assert!((monitor.evidence() - 3.0 * each).abs() < 1e-9, "{}", monitor.evidence());
        // Standing, one view or many: one sighting, however long.
        let mut monitor = DriftMonitor::new(vehicle);
        for k in 0..200 {
            monitor.observe_at(Ok(&tilted_scene(k % 7, CAMERA_X, 3.0 * sigma)), at(0.001 * (k % 3) as f64));
        }
        assert_eq!(monitor.counts().sightings, 1);
        // Turning on the spot, 2° a frame, one view throughout: a sighting per 20°.
        let mut turning = DriftMonitor::new(vehicle);
        for k in 0..30 {
            let heading = Isometry3::rotation(Vector3::z() * (2.0 * k as f64).to_radians());
            turning.observe_at(Ok(&tilted_scene(1, CAMERA_X, 3.0 * sigma)), Some(RigPose::in_one_frame(heading)));
        }
        assert_eq!(turning.counts().sightings, 3);
        // Where the odometry lost a frame, the signature decides: a new view is a new sighting.
        monitor.observe_at(Ok(&tilted_scene(100, CAMERA_X, 0.0)), None);
        assert_eq!(monitor.counts().sightings, 2);
        monitor.observe_at(Ok(&tilted_scene(100, CAMERA_X, 0.0)), None);
        assert_eq!(monitor.counts().sightings, 2, "the same view again");
        // Its first known position (the same view, by signature) starts the distance.
        monitor.observe_at(Ok(&tilted_scene(100, CAMERA_X, 0.0)), at(10.0));
        monitor.observe_at(Ok(&tilted_scene(102, CAMERA_X, 0.0)), at(13.9));
        assert_eq!(monitor.counts().sightings, 2);
        monitor.observe_at(Ok(&tilted_scene(102, CAMERA_X, 0.0)), at(14.0));
        assert_eq!(monitor.counts().sightings, 3);
        // In the odometry's next map (it started again) the distance is not measured
        // from the sighting's start, 0.5 m on though it reads: the signature decides.
        let next_map = |x: f64| Some(RigPose { map: 2, ..at(x).unwrap() });
        monitor.observe_at(Ok(&tilted_scene(102, CAMERA_X, 0.0)), next_map(14.5));
        assert_eq!(monitor.counts().sightings, 3, "the same view in the next map");
        monitor.observe_at(Ok(&tilted_scene(104, CAMERA_X, 0.0)), next_map(14.5));
        assert_eq!(monitor.counts().sightings, 4, "a new view in the next map");
        monitor.observe_at(Ok(&tilted_scene(106, CAMERA_X, 0.0)), next_map(15.0));
        assert_eq!(monitor.counts().sightings, 4, "measured again in the map it started in");
        // A fixed installation counts every frame, positions or not.
        let fixed = DriftParams { same_scene_correlation: EVERY_FRAME_A_NEW_SCENE, ..vehicle };
        let mut monitor = DriftMonitor::new(fixed);
        for _ in 0..5 {
            monitor.observe_at(Ok(&tilted_scene(1, CAMERA_X, 0.0)), at(0.0));
        }
        assert_eq!(monitor.counts().sightings, 5);
    }

    #[test]
    fn sightings_whose_offsets_run_on_learn_their_long_run_spread() {
        let params = DriftParams { learn_frames: 40, baseline_batch: 4, ..DriftParams::default() };
        let learnt_sigma = |slope: &dyn Fn(u64) -> f64| {
            let mut monitor = DriftMonitor::new(params);
            for k in 0..40 {
                monitor.observe(Ok(&tilted_scene(k, CAMERA_X, slope(k))));
            }
            let (baseline, learnt) = monitor.baseline();
            assert!(learnt);
            baseline.sigma[CAMERA_X]
        };
        // Forty scenes at ±0.003: one sign per run of four, as on a road where a
        // scene's offset lasts several sightings, or a new sign every scene.
        let in_runs = learnt_sigma(&|k| if k / 4 % 2 == 0 { 0.003 } else { -0.003 });
        let alternating = learnt_sigma(&|k| if k % 2 == 0 { 0.003 } else { -0.003 });
        // Plain spread 0.003·√(40/39); runs of four sum like a quarter as many
        // independent sightings of twice the spread, clearly wider than the
        // plain one even less one standard error of a spread from ten batches.
        assert!((alternating - 0.003 * (40.0f64 / 39.0).sqrt()).abs() < 1e-9, "{alternating}");
        let long_run = 0.006 * (10.0f64 / 9.0).sqrt();
        assert!((in_runs - long_run).abs() < 1e-9, "{in_runs} vs {long_run}");
        // Runs of two: batches of four then hold one of each sign, so their
        // means are 0 and the plain spread stands.
        let in_pairs = learnt_sigma(&|k| if k / 2 % 2 == 0 { 0.003 } else { -0.003 });
        assert!((in_pairs - 0.003 * (40.0f64 / 39.0).sqrt()).abs() < 1e-9, "{in_pairs}");
    }

    #[test]
    fn the_baseline_learns_the_spread_of_a_sightings_first_frame() {
        let params = DriftParams { learn_frames: 10, baseline_batch: 1, ..DriftParams::default() };
        let mut monitor = DriftMonitor::new(params);
        // Ten scenes of four frames each: the first at ±0.004, the rest at 0,
        // so each sighting's mean ends at ±0.001.
        for k in 0..10 {
            let first = if k % 2 == 0 { 0.004 } else { -0.004 };
            for frame in 0..4 {
                monitor.observe(Ok(&tilted_scene(k, CAMERA_X, if frame == 0 { first } else { 0.0 })));
            }
        }
        let (baseline, learnt) = monitor.baseline();
        assert!(learnt);
        // The mean is tested at every frame, its first included, where it is
        // that frame alone: the baseline's spread is the first frames' one, not
        // the finished means' (0.001·√(10/9)), which would make every new scene
        // a 4σ alarm.
        let first_frames = 0.004 * (10.0f64 / 9.0).sqrt();
        assert!((baseline.sigma[CAMERA_X] - first_frames).abs() < 1e-9, "{baseline:?}");
    }

    #[test]
    fn the_rigs_baseline_is_learnt_and_an_extrinsic_off_the_optimum_is_unobservable() {
        let prior = Baseline { mean: [0.0; PROBE_AXES], sigma: [0.01; PROBE_AXES] };
        let params = DriftParams { learn_frames: 10, prior, ..DriftParams::default() };
        let mut monitor = DriftMonitor::new(params);
        for i in 0..10 {
            monitor.observe(Ok(&tilted(WIDE_YAW, -0.003 + 0.0004 * f64::from(i % 3))));
        }
        let (baseline, learnt) = monitor.baseline();
        assert!(learnt);
        assert!((baseline.mean[WIDE_YAW] - -0.00264).abs() < 1e-5, "{baseline:?}");
        assert_eq!(baseline.mean[YAW], 0.0);
        assert_eq!(baseline.sigma, [params.min_sigma; PROBE_AXES], "the spreads are floored");
        // Now 0.002 above the learnt mean is 4.6σ: a persistent tilt degrades quickly.
        let states: Vec<_> = (0..3).map(|_| monitor.observe(Ok(&tilted(WIDE_YAW, 0.002)))).collect();
        assert_eq!(states, [DriftState::Ok, DriftState::Suspect, DriftState::Degraded]);

        // Learning where most frames have a clearly better neighbour: the score does not peak here.
        let mut monitor = DriftMonitor::new(params);
        for i in 0..30 {
            monitor.observe(Ok(&frame(if i % 4 == 0 { -0.001 } else { 0.004 }, [0.0; PROBE_AXES])));
        }
        assert_eq!(monitor.state(), DriftState::Unobservable);
        // Neighbours better only by noise (sparse windows at a correct extrinsic) are not that.
        let mut monitor = DriftMonitor::new(params);
        for i in 0..30 {
            monitor.observe(Ok(&frame(if i % 4 == 0 { -0.001 } else { 0.0005 }, [0.0; PROBE_AXES])));
        }
        assert_eq!(monitor.state(), DriftState::Ok);
    }
}
