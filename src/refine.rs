//! Dense alignment score and refinement: the normalised information distance
//! (NID) between LiDAR intensities and the image grey levels under the points'
//! projections, and a coarse-to-fine pattern search that minimises it.
//!
//! C3M + PnP locate the extrinsic from a few dozen mask corners, each good to
//! a few pixels. NID uses every point in the image, so it is the natural final
//! stage (as DVL does) and a yardstick that compares poses on the same data —
//! unlike ε, which each iteration measures on its own correspondences. It also
//! tells the calibrator when a result is no better than where it started.
//!
//! NID(X, Y) = 1 − I(X; Y) / H(X, Y) ∈ [0, 1]; lower is better aligned.

use crate::cloud::{pick, PointCloud};
use crate::geometry::{CameraModel, Extrinsic, PROJECTION_BATCH};
use crate::imgproc::gaussian_blur;
use crate::metrics::{camera_centre_in_lidar, extrinsic_from_rotation_and_centre, perturb_in_lidar_frame};
use image::RgbImage;
use nalgebra::{Point2, Point3, Unit, UnitQuaternion, Vector3};
use rayon::prelude::*;
use rustc_hash::FxHashMap;

/// Parameters of the NID score and its pattern search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NidParams {
    /// Histogram bins per modality (16: enough to separate materials, few
    /// enough to fill the 256 joint cells from ~10 k points).
    pub bins: usize,
    /// Points used at most (an even subsample of the cloud).
    pub max_points: usize,
    /// Gaussian σ (px) of the blur applied to the grey image, widening the
    /// score's basin to a few pixels.
    pub blur_sigma: f32,
    /// Rotation step (°) and translation step (m) of the search on the
    /// full-resolution image; on pyramid level l they are 2^l times larger.
    pub rotation_step_deg: f64,
    pub translation_step_m: f64,
    /// Image pyramid levels (each halves the resolution). The coarse levels
    /// widen NID's basin so that a start several degrees off still descends to
    /// the right minimum; the finest level gives the precision.
    pub pyramid_levels: usize,
    /// Extra step halvings on the finest level.
    pub fine_halvings: usize,
    /// Fewer in-image points than this make the score meaningless.
    pub min_points: usize,
    /// The search never leaves this rotation (°) / camera-centre shift (m)
    /// around its start: on sparse real sweeps NID is flat enough a few degrees
    /// out that an unbounded search can wander into a distant false minimum.
    pub max_rotation_deg: f64,
    pub max_translation_m: f64,
}

impl Default for NidParams {
    fn default() -> Self {
        Self {
            bins: 16,
            max_points: 40_000,
            blur_sigma: 1.5,
            rotation_step_deg: 0.2,
            translation_step_m: 0.02,
            pyramid_levels: 4,
            fine_halvings: 2,
            min_points: 800,
            max_rotation_deg: 12.0,
            max_translation_m: 0.6,
        }
    }
}

/// The points of `cloud` that the camera could see from any pose within
/// `rotation_deg` / `translation_m` of `pose`, and that alone.
///
/// Why: a spinning or 360° LiDAR puts three quarters of its points behind or
/// beside the camera; the dense scores subsample a fixed number of points, so
/// without this most of their budget projects nowhere. The test is a cone
/// around the optical axis (the view's half-angle, widened by the rotation
/// and by the angle the translation can shift a point at its range), so it is
/// conservative: no pose inside the region sees a point it drops.
pub fn points_in_reach(
    cloud: &PointCloud,
    camera: &CameraModel,
    pose: &Extrinsic,
    rotation_deg: f64,
    translation_m: f64,
) -> PointCloud {
    let half_angle = camera.half_field_of_view() + rotation_deg.to_radians();
    let keep: Vec<usize> = (0..cloud.len())
        .into_par_iter()
        .filter(|&i| {
            let q = pose * cloud.points[i].cast::<f64>();
            let range = q.coords.norm();
            if range <= translation_m {
                return true;
            }
            let shift = (translation_m / range).asin();
            q.coords.angle(&Vector3::z()) <= half_angle + shift
        })
        .collect();
    cloud.select(&keep)
}

/// The image side of the NID score: a pyramid of blurred grey images, level 0
/// at full resolution, each next level at half the previous one.
#[derive(Debug, Clone)]
pub struct GreyImage {
    pub width: usize,
    pub height: usize,
    pub values: Vec<f32>,
    /// Coarser levels (level 1 first); empty for a single level.
    pub coarser: Vec<GreyImage>,
}

/// One level of a grey pyramid and its scale against the full-resolution image.
#[derive(Debug, Clone, Copy)]
pub struct GreyLevel<'a> {
    pub image: &'a GreyImage,
    pub scale: f64,
}

impl GreyImage {
    pub fn from_rgb(image: &RgbImage, blur_sigma: f32) -> Self {
        Self::pyramid(image, blur_sigma, 1)
    }

    /// A pyramid of `levels` levels (at least 1).
    pub fn pyramid(image: &RgbImage, blur_sigma: f32, levels: usize) -> Self {
        let (width, height) = (image.width() as usize, image.height() as usize);
        let values: Vec<f32> =
            image.pixels().map(|p| 0.299 * p.0[0] as f32 + 0.587 * p.0[1] as f32 + 0.114 * p.0[2] as f32).collect();
        let mut coarser = Vec::new();
        let (mut w, mut h, mut current) = (width, height, values.clone());
        for _ in 1..levels.max(1) {
            if w < 8 || h < 8 {
                break;
            }
            let (nw, nh) = (w / 2, h / 2);
            let half: Vec<f32> = (0..nw * nh)
                .map(|i| {
                    let (x, y) = (2 * (i % nw), 2 * (i / nw));
                    (current[y * w + x]
                        + current[y * w + x + 1]
                        + current[(y + 1) * w + x]
                        + current[(y + 1) * w + x + 1])
                        / 4.0
                })
                .collect();
            coarser.push(GreyImage {
                width: nw,
                height: nh,
                values: gaussian_blur(&half, nw, nh, blur_sigma),
                coarser: Vec::new(),
            });
            (w, h, current) = (nw, nh, half);
        }
        Self { width, height, values: gaussian_blur(&values, width, height, blur_sigma), coarser }
    }

    /// Pyramid level `l` (0: full resolution), clamped to the coarsest.
    pub fn level(&self, l: usize) -> &GreyImage {
        if l == 0 || self.coarser.is_empty() {
            self
        } else {
            &self.coarser[(l - 1).min(self.coarser.len() - 1)]
        }
    }

    /// Level `l` with its scale against this (full-resolution) image.
    pub fn at_level(&self, l: usize) -> GreyLevel<'_> {
        let image = self.level(l);
        GreyLevel { image, scale: image.width as f64 / self.width as f64 }
    }

    pub fn levels(&self) -> usize {
        1 + self.coarser.len()
    }

    /// Bilinear sample at a pixel position (pixel centres at +0.5).
    fn sample(&self, p: &Point2<f64>) -> Option<f32> {
        let (x, y) = (p.x - 0.5, p.y - 0.5);
        if x < 0.0 || y < 0.0 || x >= (self.width - 1) as f64 || y >= (self.height - 1) as f64 {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let at = |xx: usize, yy: usize| self.values[yy * self.width + xx];
        let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
        let bottom = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }
}

/// The LiDAR side of the NID score: a subsample of points with their
/// intensities quantised by rank (equal-count bins), robust to any intensity scale.
#[derive(Debug, Clone)]
pub struct LidarSamples {
    pub points: Vec<Point3<f64>>,
    pub bins: Vec<u8>,
}

impl LidarSamples {
    pub fn from_cloud(cloud: &PointCloud, params: &NidParams) -> Self {
        let stride = cloud.len().div_ceil(params.max_points.max(1)).max(1);
        let indices: Vec<usize> = (0..cloud.len()).step_by(stride).collect();
        let mut order: Vec<usize> = (0..indices.len()).collect();
        order.sort_by(|&a, &b| cloud.intensity_at(indices[a]).total_cmp(&cloud.intensity_at(indices[b])));
        let mut bins = vec![0u8; indices.len()];
        for (rank, &i) in order.iter().enumerate() {
            bins[i] = (rank * params.bins / indices.len().max(1)).min(params.bins - 1) as u8;
        }
        // Equal intensities must share a bin: give ties the bin of their first rank.
        for w in 1..order.len() {
            let (a, b) = (order[w - 1], order[w]);
            if cloud.intensity_at(indices[a]) == cloud.intensity_at(indices[b]) {
                bins[b] = bins[a];
            }
        }
        Self { points: indices.iter().map(|&i| cloud.points[i].cast::<f64>()).collect(), bins }
    }

    /// The same samples reordered so that consecutive ones land near each
    /// other in the image at `pose` (by bands of rows, then column), keeping
    /// each pyramid level's subset: a sample moves only among the positions
    /// whose index has as many trailing zeros as its own (up to the coarsest
    /// level's stride), so every 2^l-th sample is the same set as before.
    pub fn in_image_order(&self, camera: &CameraModel, pose: &Extrinsic) -> Self {
        let order = stride_preserving_order(&image_order_keys(camera, pose, &self.points));
        Self { points: pick(&self.points, &order), bins: pick(&self.bins, &order) }
    }

    /// The samples whose index is `offset` modulo `n` (bins kept from the whole
    /// set): interleaved, disjoint subsets for fitting and for validating.
    pub fn every_nth(&self, n: usize, offset: usize) -> Self {
        let keep = |i: &usize| i % n == offset;
        Self {
            points: (0..self.points.len()).filter(keep).map(|i| self.points[i]).collect(),
            bins: (0..self.bins.len()).filter(keep).map(|i| self.bins[i]).collect(),
        }
    }
}

/// NID of the alignment at `pose` on the full-resolution image; `None` when
/// too few points land in the image.
pub fn nid(
    camera: &CameraModel,
    grey: &GreyImage,
    samples: &LidarSamples,
    pose: &Extrinsic,
    params: &NidParams,
) -> Option<f64> {
    nid_at_level(camera, grey, 0, samples, pose, params)
}

/// NID on pyramid level `level` (pixel coordinates scaled by 2^−level).
pub fn nid_at_level(
    camera: &CameraModel,
    pyramid: &GreyImage,
    level: usize,
    samples: &LidarSamples,
    pose: &Extrinsic,
    params: &NidParams,
) -> Option<f64> {
    nid_and_count(camera, pyramid, level, samples, pose, params).map(|(score, _)| score)
}

/// NID on pyramid level `level` and the number of samples that landed in the image.
pub fn nid_and_count(
    camera: &CameraModel,
    pyramid: &GreyImage,
    level: usize,
    samples: &LidarSamples,
    pose: &Extrinsic,
    params: &NidParams,
) -> Option<(f64, usize)> {
    let histogram = joint_histogram(camera, pyramid, level, samples, pose, params)?;
    let count = histogram.count();
    if count < params.min_points / level_stride(level) {
        return None;
    }
    Some((histogram.nid()?, count))
}

/// The joint histogram of `samples` at `pose` on pyramid level `level`
/// (`None` for no samples).
pub fn joint_histogram(
    camera: &CameraModel,
    pyramid: &GreyImage,
    level: usize,
    samples: &LidarSamples,
    pose: &Extrinsic,
    params: &NidParams,
) -> Option<JointHistogram> {
    let grey = pyramid.at_level(level);
    tally_projected(
        camera,
        samples,
        pose,
        level,
        || JointHistogram::new(params.bins),
        |joint, landed| joint.add_all(grey, landed),
        JointHistogram::merge,
    )
}

/// The joint histogram of LiDAR rank bins and grey levels that NID is
/// computed from, filled one landed sample at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct JointHistogram {
    bins: usize,
    /// Row-major: LiDAR bin × grey bin.
    cells: Vec<f64>,
    count: usize,
}

impl JointHistogram {
    pub fn new(bins: usize) -> Self {
        Self { bins, cells: vec![0.0; bins * bins], count: 0 }
    }

    /// Adds the samples (rank bin, and the full-resolution pixel each landed
    /// at) read on one level of the grey pyramid, in order; a pixel off that
    /// image adds nothing. The image is read for a whole batch of
    /// [`PROJECTION_BATCH`] before any cell is added to, so the reads,
    /// scattered, overlap (see
    /// [`PoseProjector::project_in_batches`](crate::geometry::PoseProjector::project_in_batches)).
    #[inline]
    pub fn add_all(&mut self, grey: GreyLevel<'_>, landed: &[(Point2<f64>, u8)]) {
        let mut read = [(0.0f32, 0u8); PROJECTION_BATCH];
        for chunk in landed.chunks(PROJECTION_BATCH) {
            let mut n = 0;
            for (pixel, bin) in chunk {
                if let Some(g) = grey.image.sample(&Point2::from(pixel.coords * grey.scale)) {
                    read[n] = (g, *bin);
                    n += 1;
                }
            }
            for &(g, bin) in &read[..n] {
                self.add_grey(g, bin);
            }
        }
    }

    /// Adds one sample of rank bin `lidar_bin` and grey value `g`.
    #[inline]
    fn add_grey(&mut self, g: f32, lidar_bin: u8) {
        // Soft assignment of the grey value to its two nearest bins keeps the score smooth.
        let b = self.bins;
        let position = (g / 256.0 * b as f32 - 0.5).clamp(0.0, (b - 1) as f32);
        let low = position as usize; // floor: position ≥ 0
        let frac = (position - low as f32) as f64;
        let high = (low + 1).min(b - 1);
        self.cells[lidar_bin as usize * b + low] += 1.0 - frac;
        self.cells[lidar_bin as usize * b + high] += frac;
        self.count += 1;
    }

    /// The sum of two histograms (of disjoint samples).
    pub fn merge(mut self, other: Self) -> Self {
        self.cells.iter_mut().zip(other.cells).for_each(|(a, b)| *a += b);
        self.count += other.count;
        self
    }

    /// Samples added.
    pub fn count(&self) -> usize {
        self.count
    }

    /// 1 − I(L; G) / H(L, G); `None` while the histogram is empty or all in one cell.
    pub fn nid(&self) -> Option<f64> {
        let (b, total) = (self.bins, self.count as f64);
        let entropy = |values: &mut dyn Iterator<Item = f64>| -> f64 {
            values
                .filter(|&v| v > 0.0)
                .map(|v| {
                    let p = v / total;
                    -p * p.ln()
                })
                .sum()
        };
        let cells = &self.cells;
        let h_joint = entropy(&mut cells.iter().copied());
        let h_lidar = entropy(&mut (0..b).map(|r| cells[r * b..(r + 1) * b].iter().sum::<f64>()));
        let h_grey = entropy(&mut (0..b).map(|c| (0..b).map(|r| cells[r * b + c]).sum::<f64>()));
        if h_joint <= 0.0 {
            return None;
        }
        let mutual = h_lidar + h_grey - h_joint;
        Some(1.0 - mutual / h_joint)
    }
}

/// One pass over the samples a score on pyramid level `level` reads (every
/// [`level_stride`]-th one): each that projects in front of the camera at
/// `pose` is handed to `add` with its full-resolution pixel and its rank bin.
/// Chunks fill their own tally from `empty` in parallel and are merged in
/// chunk order ([`fold_chunks_in_order`]); `None` for no samples.
///
/// Projecting is most of the work of every dense score, so scores that read
/// the same samples at the same pose share one pass (see
/// [`crate::consistency::nid_and_unexplained_variance`]).
pub fn tally_projected<T: Send>(
    camera: &CameraModel,
    samples: &LidarSamples,
    pose: &Extrinsic,
    level: usize,
    empty: impl Fn() -> T + Sync + Send,
    add: impl Fn(&mut T, &[(Point2<f64>, u8)]) + Sync + Send,
    merge: impl FnMut(T, T) -> T,
) -> Option<T> {
    let stride = level_stride(level);
    let projector = camera.projector(pose, 1.0);
    let tally = |(points, bins): (&[Point3<f64>], &[u8])| {
        let mut tally = empty();
        let samples = points.iter().zip(bins.iter().copied()).step_by(stride);
        projector.project_in_batches(samples, |landed| add(&mut tally, landed));
        tally
    };
    let chunk = level_chunk(samples.points.len(), stride);
    fold_chunks_in_order(&samples.points, &samples.bins, chunk, tally, merge)
}

/// The key a point sorts by to be read near the points before it: its
/// pixel at `pose` by bands of [`ORDER_BAND_ROWS`] rows, then by column;
/// points that do not project sort last.
pub fn image_order_keys(camera: &CameraModel, pose: &Extrinsic, points: &[Point3<f64>]) -> Vec<u64> {
    let projector = camera.projector(pose, 1.0);
    points
        .iter()
        .map(|p| match projector.pixel(p) {
            Some(px) if px.x >= 0.0 && px.y >= 0.0 => {
                ((px.y as u64 / ORDER_BAND_ROWS).min(u32::MAX as u64) << 32) | (px.x as u64).min(u32::MAX as u64)
            }
            _ => u64::MAX,
        })
        .collect()
}

/// Rows per band of [`image_order_keys`]: a band of a full-resolution grey
/// image is a few tens of kilobytes (38 KB at 1200 px), so the reads of one
/// band stay in the cache where samples in the cloud's order range over the
/// whole image (3.8 MB) from one sample to the next.
const ORDER_BAND_ROWS: u64 = 8;

/// A permutation sorting `keys` within each class of positions a level's
/// stride keeps: position i's class is the trailing zeros of i, capped at the
/// coarsest level's (0 counts as capped), so `(0..n).step_by(level_stride(l))`
/// picks the same elements after it as before.
fn stride_preserving_order(keys: &[u64]) -> Vec<usize> {
    let coarsest = level_stride(usize::MAX).trailing_zeros();
    let mut order: Vec<usize> = (0..keys.len()).collect();
    for c in 0..=coarsest {
        // Class c < coarsest: the odd multiples of 2^c; the coarsest: every multiple of 2^c, 0 included.
        let first = if c == coarsest { 0 } else { 1 << c };
        let step = if c == coarsest { 1 << c } else { 2 << c };
        let positions: Vec<usize> = (first..keys.len()).step_by(step).collect();
        let mut members = positions.clone();
        members.sort_by_key(|&i| keys[i]);
        for (&at, &from) in positions.iter().zip(&members) {
            order[at] = from;
        }
    }
    order
}

/// Coarse pyramid levels need fewer samples: every 2^level-th one.
pub fn level_stride(level: usize) -> usize {
    1usize << level.min(4)
}

/// Chunk length for scoring `samples` samples at `stride`: a whole multiple
/// of the stride, so every stride-th sample is kept, and sized by the level's
/// sample count alone (eight chunks, at least 1024 samples), so the coarse
/// levels, with few samples, still keep every core busy.
fn level_chunk(samples: usize, stride: usize) -> usize {
    samples.div_ceil(stride).div_ceil(8).max(1024) * stride
}

/// `map` over fixed chunks of two parallel slices, run in parallel, then the
/// results combined left to right in chunk order (`None` for empty slices).
///
/// Why not a rayon `reduce`: its grouping of floating-point sums follows the
/// work-stealing schedule, so a score could differ in its last bits from run
/// to run and tip a search one way or the other. Fixed chunks in a fixed order
/// give the same bits on any number of threads.
pub fn fold_chunks_in_order<A: Sync, B: Sync, T: Send>(
    a: &[A],
    b: &[B],
    chunk: usize,
    map: impl Fn((&[A], &[B])) -> T + Sync + Send,
    combine: impl FnMut(T, T) -> T,
) -> Option<T> {
    let partials: Vec<T> = a.par_chunks(chunk.max(1)).zip(b.par_chunks(chunk.max(1))).map(map).collect();
    partials.into_iter().reduce(combine)
}

/// How far `candidate` lies from `start`: rotation angle (°) and camera-centre
/// shift (m, in the LiDAR frame) — the two measures of the trust region.
pub fn distance_between(start: &Extrinsic, candidate: &Extrinsic) -> (f64, f64) {
    let rotation_deg = start.rotation.angle_to(&candidate.rotation).to_degrees();
    let translation_m = (camera_centre_in_lidar(start) - camera_centre_in_lidar(candidate)).norm();
    (rotation_deg, translation_m)
}

fn within_trust_region(start: &Extrinsic, candidate: &Extrinsic, params: &NidParams) -> bool {
    let (rotation_deg, translation_m) = distance_between(start, candidate);
    rotation_deg <= params.max_rotation_deg && translation_m <= params.max_translation_m
}

/// `pose` turned by `angle_deg` about `axis` of the camera's own frame
/// (x: the image's rows, y: its columns), through the point `depth_m` ahead
/// on the optical axis instead of through the camera centre: the camera
/// swings while its view of the scene at that depth stays put. In the
/// camera's frame, so a swing about y is sideways for any mounting (a
/// LiDAR-frame pitch would be a roll for a camera looking sideways).
pub fn rotate_about_pivot(pose: &Extrinsic, axis: &Unit<Vector3<f64>>, angle_deg: f64, depth_m: f64) -> Extrinsic {
    let optical_axis = |rotation: &UnitQuaternion<f64>| rotation.inverse() * Vector3::z();
    let pivot = camera_centre_in_lidar(pose) + optical_axis(&pose.rotation) * depth_m;
    // p_C' = Q p_C: the camera turned about its own axis, its centre kept.
    let rotation = UnitQuaternion::from_axis_angle(axis, angle_deg.to_radians()) * pose.rotation;
    let centre = pivot - optical_axis(&rotation) * depth_m;
    extrinsic_from_rotation_and_centre(&rotation.to_rotation_matrix(), &centre)
}

/// One move of a pattern search, tried in both directions.
///
/// Why the swings: a lateral shift of the camera and a small yaw move the
/// image of the scene at one depth alike, so the scores fall along a narrow
/// diagonal valley between the two. Axis moves zig-zag down it in steps that
/// soon drown in the scores' noise, and the search stops short; a swing moves
/// along the valley.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Move {
    /// A turn about one LiDAR axis (yaw, pitch, roll), the camera centre fixed.
    Turn(usize),
    /// A shift of the camera centre along one LiDAR axis.
    Shift(usize),
    /// A swing about the point `depth_m` ahead ([`rotate_about_pivot`]),
    /// sideways (about the camera's y axis) or vertically (about its x).
    /// It is sized as a camera-centre step, its turn the one that keeps the
    /// pivot in place.
    Swing { axis: Unit<Vector3<f64>>, depth_m: f64 },
}

impl Move {
    /// The moves about each pose: three turns, three shifts, and the two
    /// swings when a pivot depth is given.
    fn all(pivot_depth_m: Option<f64>) -> Vec<Move> {
        let axes = (0..3).map(Move::Turn).chain((0..3).map(Move::Shift));
        let swings = pivot_depth_m
            .into_iter()
            .flat_map(|depth_m| [Vector3::y_axis(), Vector3::x_axis()].map(|axis| Move::Swing { axis, depth_m }));
        axes.chain(swings).collect()
    }

    fn apply(self, pose: &Extrinsic, sign: f64, rotation_step_deg: f64, translation_step_m: f64) -> Extrinsic {
        let mut ypr = [0.0; 3];
        let mut shift = [0.0; 3];
        match self {
            Move::Turn(axis) => ypr[axis] = sign * rotation_step_deg,
            Move::Shift(axis) => shift[axis] = sign * translation_step_m,
            Move::Swing { axis, depth_m } => {
                return rotate_about_pivot(pose, &axis, sign * (translation_step_m / depth_m).to_degrees(), depth_m);
            }
        }
        perturb_in_lidar_frame(pose, ypr, shift)
    }
}

/// Result of [`refine_nid`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refinement {
    pub pose: Extrinsic,
    /// The score at the start and at the end, on the finest level searched
    /// (NID for [`refine_nid`]; whatever `score` is for [`pattern_search`]).
    pub start_score: f64,
    pub final_score: f64,
    /// Poses scored, each once per level (the start's and every level's entry included).
    pub evaluations: usize,
}

/// Minimises NID of one frame from `start`; see [`pattern_search`].
pub fn refine_nid(
    camera: &CameraModel,
    grey: &GreyImage,
    samples: &LidarSamples,
    start: &Extrinsic,
    params: &NidParams,
) -> Option<Refinement> {
    pattern_search(start, params, grey.levels(), |pose, level| nid_at_level(camera, grey, level, samples, pose, params))
}

/// Minimises `score(pose, level)` over yaw, pitch, roll and the camera centre
/// (LiDAR frame) by a coarse-to-fine pattern search from `start`: from the
/// coarsest pyramid level down, each axis is tried ± one step, the first
/// improvement is taken, and when no axis improves the step halves (twice per
/// level, `fine_halvings` more on the finest). `None` when the score cannot be
/// evaluated at the start. The reported NIDs are on the finest level.
pub fn pattern_search(
    start: &Extrinsic,
    params: &NidParams,
    levels: usize,
    score: impl Fn(&Extrinsic, usize) -> Option<f64>,
) -> Option<Refinement> {
    pattern_search_levels(start, params, levels, 0, None, score)
}

/// [`pattern_search`] over pyramid levels `levels − 1` down to `finest`; the
/// reported NIDs are on level `finest`. With `pivot_depth_m` (the scene's
/// typical depth) the search also swings the camera about the scene at that
/// depth (see `Move`).
pub fn pattern_search_levels(
    start: &Extrinsic,
    params: &NidParams,
    levels: usize,
    finest: usize,
    pivot_depth_m: Option<f64>,
    score: impl Fn(&Extrinsic, usize) -> Option<f64>,
) -> Option<Refinement> {
    let mut memo = ScoreMemo::new(score);
    let start_score = memo.score(start, finest)?;
    let moves = Move::all(pivot_depth_m);
    let mut pose = *start;
    for level in (finest..levels.max(finest + 1)).rev() {
        let Some(mut best) = memo.score(&pose, level) else { continue };
        let factor = (1u32 << level) as f64;
        let (mut rotation_step, mut translation_step) =
            (params.rotation_step_deg * factor, params.translation_step_m * factor);
        let halvings = if level == 0 { 2 + params.fine_halvings } else { 2 };
        for _ in 0..halvings {
            // The move that reached `pose`: its reverse leads back to the pose
            // just found worse (not bit for bit, so the memo would miss it).
            let mut arrived_by: Option<(usize, f64)> = None;
            loop {
                let mut improved = false;
                for (index, step) in moves.iter().enumerate() {
                    for sign in [1.0, -1.0] {
                        if arrived_by == Some((index, -sign)) {
                            continue;
                        }
                        let candidate = step.apply(&pose, sign, rotation_step, translation_step);
                        if !within_trust_region(start, &candidate, params) {
                            continue;
                        }
                        if let Some(value) = memo.score(&candidate, level) {
                            if value < best - 1e-7 {
                                best = value;
                                pose = candidate;
                                arrived_by = Some((index, sign));
                                improved = true;
                                break;
                            }
                        }
                    }
                }
                if !improved {
                    break;
                }
            }
            rotation_step /= 2.0;
            translation_step /= 2.0;
        }
    }
    let final_score = memo.score(&pose, finest)?;
    let evaluations = memo.evaluations();
    if final_score >= start_score {
        return Some(Refinement { pose: *start, start_score, final_score: start_score, evaluations });
    }
    Some(Refinement { pose, start_score, final_score, evaluations })
}

/// A search's scores by pose and level, so that no pose is scored twice on
/// one level: each score is a whole pass over the samples, and a search
/// returns to poses it has scored — a level entered where the last one
/// ended, the answer's own score, and two half steps landing, bit for bit,
/// where one whole step was tried and refused (11–18 % of the scorings on a
/// smooth bowl, 13 % of a calibration's: docs/measurements/calibration.md,
/// *Speed*). Keyed by the pose's bits: a score is a function of its pose,
/// so reuse cannot change a result.
struct ScoreMemo<F> {
    score: F,
    known: FxHashMap<(usize, [u64; 7]), Option<f64>>,
}

impl<F: Fn(&Extrinsic, usize) -> Option<f64>> ScoreMemo<F> {
    fn new(score: F) -> Self {
        Self { score, known: FxHashMap::default() }
    }

    fn score(&mut self, pose: &Extrinsic, level: usize) -> Option<f64> {
        let (q, t) = (pose.rotation.coords, pose.translation.vector);
        let bits = [q.x, q.y, q.z, q.w, t.x, t.y, t.z].map(f64::to_bits);
        *self.known.entry((level, bits)).or_insert_with(|| (self.score)(pose, level))
    }

    /// Poses actually scored.
    fn evaluations(&self) -> usize {
        self.known.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::extrinsic_errors;
    use crate::sim::{simulate, LidarModel, SimParams};

    fn small_frame() -> crate::sim::SimFrame {
        simulate(&SimParams {
            seed: 4,
            lidar: LidarModel::Mid70,
            seconds: Some(0.5),
            camera: CameraModel::pinhole(600, 400, 450.0, 450.0, 300.0, 200.0),
            ..Default::default()
        })
    }

    /// [`small_frame`] with the default NID parameters, its grey pyramid and its samples.
    fn small_frame_scored() -> (crate::sim::SimFrame, NidParams, GreyImage, LidarSamples) {
        let frame = small_frame();
        let params = NidParams::default();
        let grey = GreyImage::pyramid(&frame.image, params.blur_sigma, params.pyramid_levels);
        let samples = LidarSamples::from_cloud(&frame.cloud, &params);
        (frame, params, grey, samples)
    }

    #[test]
    fn nid_is_lowest_at_the_true_extrinsic() {
        let frame = small_frame();
        let params = NidParams::default();
        let grey = GreyImage::from_rgb(&frame.image, params.blur_sigma);
        let samples = LidarSamples::from_cloud(&frame.cloud, &params);
        let at_truth = nid(&frame.camera, &grey, &samples, &frame.truth, &params).unwrap();
        assert!((0.0..1.0).contains(&at_truth));
        for (ypr, shift) in [
            ([1.0, 0.0, 0.0], [0.0; 3]),
            ([0.0, 0.5, 0.0], [0.0; 3]),
            ([0.0; 3], [0.0, 0.1, 0.0]),
            ([0.0, 0.0, 1.0], [0.0; 3]),
        ] {
            let off = nid(&frame.camera, &grey, &samples, &perturb_in_lidar_frame(&frame.truth, ypr, shift), &params)
                .unwrap();
            assert!(off > at_truth, "{ypr:?} {shift:?}: {off} ≤ {at_truth}");
        }
    }

    #[test]
    fn image_order_keeps_every_level_subset_and_sorts_within_it() {
        let (frame, params, grey, samples) = small_frame_scored();
        let pose = perturb_in_lidar_frame(&frame.truth, [0.4, -0.2, 0.1], [0.02, 0.0, -0.01]);
        let ordered = samples.in_image_order(&frame.camera, &frame.truth);
        let key_of = |p: &Point3<f64>| image_order_keys(&frame.camera, &frame.truth, std::slice::from_ref(p))[0];
        for level in 0..=5 {
            let stride = level_stride(level);
            let subset = |s: &LidarSamples| {
                let mut kept: Vec<_> = s
                    .points
                    .iter()
                    .zip(&s.bins)
                    .step_by(stride)
                    .map(|(p, b)| (p.coords.as_slice().to_vec(), *b))
                    .collect();
                kept.sort_by(|a, b| a.partial_cmp(b).unwrap());
                kept
            };
            assert_eq!(subset(&samples), subset(&ordered), "level {level}");
            // The same samples give the same score; only the order of the sums differs.
            let (before, after) = (
                nid_and_count(&frame.camera, &grey, level, &samples, &pose, &params).unwrap(),
                nid_and_count(&frame.camera, &grey, level, &ordered, &pose, &params).unwrap(),
            );
            assert_eq!(before.1, after.1, "level {level}");
            assert!((before.0 - after.0).abs() < 1e-12, "level {level}: {before:?} {after:?}");
        }
        // Within each class of positions the samples run in image order.
        let class = |i: usize| if i == 0 { 4 } else { i.trailing_zeros().min(4) };
        for c in 0..=4 {
            let keys: Vec<u64> =
                (0..ordered.points.len()).filter(|&i| class(i) == c).map(|i| key_of(&ordered.points[i])).collect();
            assert!(keys.windows(2).all(|w| w[0] <= w[1]), "class {c}");
            assert!(keys.len() > 10);
        }
    }

    #[test]
    fn points_in_reach_keep_everything_a_pose_in_the_region_can_see() {
        let frame = small_frame();
        let cloud = PointCloud {
            points: frame.cloud.points.iter().flat_map(|p| [*p, -*p]).collect(), // a 360° cloud: half behind
            ..Default::default()
        };
        let (rotation_deg, translation_m) = (6.0, 0.3);
        let kept = points_in_reach(&cloud, &frame.camera, &frame.truth, rotation_deg, translation_m);
        assert!(kept.len() < cloud.len() * 3 / 5, "{} of {}", kept.len(), cloud.len());
        let in_image = |pose: &Extrinsic, points: &[Point3<f32>]| {
            let projector = frame.camera.projector(pose, 1.0);
            points.iter().filter(|p| projector.pixel(&p.cast()).is_some_and(|px| frame.camera.contains(&px))).count()
        };
        // Poses at the edge of the region see exactly as many points in the subset as in the whole.
        for (ypr, shift) in [
            ([6.0, 0.0, 0.0], [0.0, 0.3, 0.0]),
            ([0.0, -6.0, 0.0], [0.0, 0.0, 0.3]),
            ([0.0, 0.0, 6.0], [0.3, 0.0, 0.0]),
        ] {
            let pose = perturb_in_lidar_frame(&frame.truth, ypr, shift);
            assert_eq!(in_image(&pose, &kept.points), in_image(&pose, &cloud.points), "{ypr:?} {shift:?}");
        }
    }

    #[test]
    fn refinement_pulls_a_perturbed_extrinsic_back() {
        let (frame, params, grey, samples) = small_frame_scored();
        let start = perturb_in_lidar_frame(&frame.truth, [0.8, -0.6, 0.5], [0.05, -0.04, 0.03]);
        let refined = refine_nid(&frame.camera, &grey, &samples, &start, &params).unwrap();
        let before = extrinsic_errors(&start, &frame.truth);
        let after = extrinsic_errors(&refined.pose, &frame.truth);
        assert!(refined.final_score < refined.start_score);
        assert!(after.geodesic_deg < 0.3 * before.geodesic_deg, "{before:?} → {after:?}");
    }

    #[test]
    fn a_swing_keeps_the_pivot_in_place_and_moves_the_camera_sideways() {
        let pose = perturb_in_lidar_frame(&crate::geometry::canonical_extrinsic(), [2.0, -1.0, 0.5], [0.1, 0.2, 0.0]);
        let camera = CameraModel::pinhole(600, 400, 450.0, 450.0, 300.0, 200.0);
        let centre = camera_centre_in_lidar(&pose);
        let pivot = Point3::from(centre + pose.rotation.inverse() * Vector3::z() * 10.0);
        let swung = rotate_about_pivot(&pose, &Vector3::y_axis(), 0.5, 10.0);
        let pixel = |p: &Extrinsic| camera.project(&(p * pivot)).unwrap();
        assert!((pixel(&swung) - pixel(&pose)).norm() < 1e-9, "the pivot stays on the principal point");
        // 0.5° about the camera's y axis through a point 10 m ahead: the
        // camera moves ≈ 8.7 cm sideways (along LiDAR y for a camera looking along x).
        let moved = camera_centre_in_lidar(&swung) - centre;
        assert!((moved.norm() - 10.0 * 0.5f64.to_radians()).abs() < 1e-3, "{moved:?}");
        assert!(moved.y.abs() > 0.99 * moved.norm(), "{moved:?}");
        assert!((swung.rotation.angle_to(&pose.rotation).to_degrees() - 0.5).abs() < 1e-9);
    }

    #[test]
    fn a_search_scores_no_pose_twice_on_one_level() {
        // A smooth bowl about a pose off the start; every scoring recorded.
        let truth =
            perturb_in_lidar_frame(&crate::geometry::canonical_extrinsic(), [0.7, -0.4, 0.2], [0.03, -0.02, 0.01]);
        let scored = std::sync::Mutex::new(Vec::<(usize, Extrinsic)>::new());
        let score = |p: &Extrinsic, level: usize| {
            scored.lock().unwrap().push((level, *p));
            let (rotation_deg, translation_m) = distance_between(p, &truth);
            Some(rotation_deg.powi(2) + (10.0 * translation_m).powi(2))
        };
        let start = crate::geometry::canonical_extrinsic();
        for (levels, finest, pivot) in [(1, 0, None), (3, 1, None), (2, 0, Some(10.0))] {
            scored.lock().unwrap().clear();
            let found = pattern_search_levels(&start, &NidParams::default(), levels, finest, pivot, score).unwrap();
            assert!(found.final_score < found.start_score);
            let scored = scored.lock().unwrap();
            for (i, (level, pose)) in scored.iter().enumerate() {
                for (other_level, other) in &scored[..i] {
                    let (rotation_deg, translation_m) = distance_between(pose, other);
                    assert!(
                        level != other_level || rotation_deg > 1e-9 || translation_m > 1e-9,
                        "levels {levels}, finest {finest}: scoring {i} repeats a pose on level {level}"
                    );
                }
            }
            assert_eq!(found.evaluations, scored.len());
        }
    }

    #[test]
    fn swings_follow_the_valley_of_a_shift_and_a_yaw() {
        // The score: mean squared pixel error of a wall 10 m ahead and a few
        // points at 40 m, against the truth. A camera moved 0.2 m sideways
        // and turned to keep the wall in place sits in the valley: only the
        // far points, slightly, tell it from the truth.
        let camera = CameraModel::pinhole(600, 400, 450.0, 450.0, 300.0, 200.0);
        let truth = crate::geometry::canonical_extrinsic();
        let wall = (-4..=4).flat_map(|y| (-2..=2).map(move |z| Point3::new(10.0, y as f64, z as f64)));
        let far = (-2..=2).map(|y| Point3::new(40.0, 5.0 * y as f64, 1.0));
        let points: Vec<Point3<f64>> = wall.chain(far).collect();
        let pixels =
            |p: &Extrinsic| -> Vec<Point2<f64>> { points.iter().map(|q| camera.project(&(p * q)).unwrap()).collect() };
        let expected = pixels(&truth);
        let score = |p: &Extrinsic, _level: usize| {
            let error: f64 = pixels(p).iter().zip(&expected).map(|(a, b)| (a - b).norm_squared()).sum();
            Some(error / points.len() as f64)
        };
        let start = rotate_about_pivot(&truth, &Vector3::y_axis(), (0.2f64 / 10.0).to_degrees(), 10.0);
        let params = NidParams::default();
        let axes = pattern_search_levels(&start, &params, 2, 0, None, score).unwrap();
        let swings = pattern_search_levels(&start, &params, 2, 0, Some(10.0), score).unwrap();
        let e_t = |r: &Refinement| extrinsic_errors(&r.pose, &truth).e_t_m;
        // Axis moves crawl down the valley until their steps run out, 5 cm short.
        assert!(e_t(&axes) > 0.02, "axis moves: {:.4} m", e_t(&axes));
        assert!(e_t(&swings) < 0.001, "with swings: {:.4} m", e_t(&swings));
        assert!(swings.evaluations < axes.evaluations / 2);
    }
}
