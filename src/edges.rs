//! Edge alignment score (after Levinson & Thrun, "Automatic online calibration
//! of cameras and lasers", RSS 2013): LiDAR points on a depth or reflectivity
//! discontinuity should project onto an image edge.
//!
//! Why beside NID ([`crate::refine`]): NID compares histograms of the points
//! that land in the image, so it rewards any pose that puts many points on a
//! uniform region (the sky, a blank wall), whose grey level is then perfectly
//! predictable. Measured on the synthetic Mid-70 suite: seeds 10 and 16 have a
//! lower NID 9–22° away from the truth than at it. An edge score cannot be
//! fooled that way — a point on a uniform region scores nothing — so it is
//! the score of the wide coarse search and the judge between distant
//! hypotheses, while NID, smoother near the optimum, does the fine refinement.
//!
//! Edges on the LiDAR side are found once, pose-independently, in a spherical
//! range image around the sensor (the camera sits centimetres from it, so the
//! same points are on silhouettes from both viewpoints).

use crate::cloud::{pick, PointCloud};
use crate::geometry::{CameraModel, Extrinsic};
use crate::imgproc::gaussian_blur;
use crate::refine::{fold_chunks_in_order, image_order_keys, GreyImage};
use nalgebra::Point3;
use rayon::prelude::*;

/// Parameters of the edge score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeParams {
    /// Cell size (°) of the spherical range image the LiDAR edges are found in:
    /// 0.2° is about the spacing of a 64-beam sweep's rings (0.4°) halved.
    pub angular_resolution_deg: f64,
    /// Neighbourhood (cells each side) a point is compared with.
    pub neighbourhood: usize,
    /// Relative depth jumps (neighbour range / own range − 1) below this are
    /// surface slope, not a silhouette: a ground plane seen at grazing angle
    /// changes range by ~4 % over two cells.
    pub min_depth_jump: f64,
    /// Reflectivity differences below this fraction of the cloud's 99th
    /// percentile are noise, not a painted edge.
    pub min_intensity_jump: f64,
    /// Edge points used at most (an even subsample).
    pub max_points: usize,
    /// Gaussian σ (px, on the level scored) spreading the image edges, so the
    /// score has a basin of a few pixels around each edge.
    pub spread_sigma: f32,
    /// Fewer in-image edge points than this make the score meaningless.
    pub min_points: usize,
}

impl Default for EdgeParams {
    fn default() -> Self {
        Self {
            angular_resolution_deg: 0.2,
            neighbourhood: 2,
            min_depth_jump: 0.1,
            min_intensity_jump: 0.15,
            max_points: 20_000,
            spread_sigma: 3.0,
            min_points: 200,
        }
    }
}

/// The LiDAR side: points on silhouettes or reflectivity edges, with a weight
/// in (0, 1] saying how strong the edge is.
#[derive(Debug, Clone, Default)]
pub struct LidarEdges {
    pub points: Vec<Point3<f64>>,
    pub weights: Vec<f32>,
}

impl LidarEdges {
    pub fn from_cloud(cloud: &PointCloud, params: &EdgeParams) -> Self {
        let grid = RangeImage::new(cloud, params.angular_resolution_deg);
        let intensity_scale = percentile_99(cloud).max(f32::EPSILON);
        let k = params.neighbourhood as i64;
        // Edges are looked for among an even subsample of the points (all of
        // them still fill the range image): a tenth of a dense cloud lies on
        // edges, so five candidates per kept point are plenty.
        let stride = cloud.len().div_ceil(5 * params.max_points.max(1)).max(1);
        let candidates: Vec<usize> = (0..cloud.len()).step_by(stride).collect();
        let weights: Vec<f32> = candidates
            .par_iter()
            .map(|&i| {
                let p = cloud.points[i];
                let range = p.coords.norm() as f64;
                let Some((row, col)) = grid.cell_of(&p) else { return 0.0 };
                let own_intensity = cloud.intensity_at(i) / intensity_scale;
                let (mut depth_jump, mut intensity_jump) = (0.0f64, 0.0f32);
                for dr in -k..=k {
                    for dc in -k..=k {
                        let Some(cell) = grid.at(row + dr, col + dc) else { continue };
                        // Only a nearer point is on the silhouette: its far
                        // neighbours are occluded background.
                        depth_jump = depth_jump.max(cell.range as f64 / range - 1.0);
                        intensity_jump = intensity_jump.max((cell.intensity / intensity_scale - own_intensity).abs());
                    }
                }
                let depth = ((depth_jump - params.min_depth_jump) / (4.0 * params.min_depth_jump)).clamp(0.0, 1.0);
                let reflect = ((intensity_jump as f64 - params.min_intensity_jump) / (2.0 * params.min_intensity_jump))
                    .clamp(0.0, 1.0);
                depth.max(reflect) as f32
            })
            .collect();
        let edge_indices: Vec<usize> = (0..candidates.len()).filter(|&c| weights[c] > 0.0).collect();
        let stride = edge_indices.len().div_ceil(params.max_points.max(1)).max(1);
        let kept: Vec<usize> = edge_indices.into_iter().step_by(stride).collect();
        Self {
            points: kept.iter().map(|&c| cloud.points[candidates[c]].cast::<f64>()).collect(),
            weights: kept.iter().map(|&c| weights[c]).collect(),
        }
    }
}

fn percentile_99(cloud: &PointCloud) -> f32 {
    let Some(intensity) = &cloud.intensity else { return 1.0 };
    let mut sample: Vec<f32> = intensity.iter().step_by((intensity.len() / 10_000).max(1)).copied().collect();
    if sample.is_empty() {
        return 1.0;
    }
    let k = (sample.len() * 99 / 100).min(sample.len() - 1);
    *sample.select_nth_unstable_by(k, f32::total_cmp).1
}

/// One cell of the spherical range image: the nearest point's range and intensity.
#[derive(Debug, Clone, Copy)]
struct Cell {
    range: f32,
    intensity: f32,
}

/// Azimuth × elevation grid around the LiDAR origin, nearest point per cell.
struct RangeImage {
    columns: i64,
    rows: i64,
    resolution_rad: f64,
    cells: Vec<Option<Cell>>,
}

impl RangeImage {
    fn new(cloud: &PointCloud, resolution_deg: f64) -> Self {
        let resolution_rad = resolution_deg.max(0.01).to_radians();
        let columns = (std::f64::consts::TAU / resolution_rad).ceil() as i64;
        let rows = (std::f64::consts::PI / resolution_rad).ceil() as i64 + 1;
        let mut grid = Self { columns, rows, resolution_rad, cells: vec![None; (columns * rows) as usize] };
        let slots: Vec<Option<usize>> =
            cloud.points.par_iter().map(|p| grid.cell_of(p).map(|(row, col)| (row * columns + col) as usize)).collect();
        for (i, slot) in slots.into_iter().enumerate() {
            let Some(slot) = slot else { continue };
            let range = cloud.points[i].coords.norm();
            let cell = &mut grid.cells[slot];
            if cell.is_none_or(|c| range < c.range) {
                *cell = Some(Cell { range, intensity: cloud.intensity_at(i) });
            }
        }
        grid
    }

    fn cell_of(&self, p: &Point3<f32>) -> Option<(i64, i64)> {
        let range = p.coords.norm() as f64;
        if range <= 1e-3 {
            return None;
        }
        let azimuth = (p.y as f64).atan2(p.x as f64) + std::f64::consts::PI;
        let elevation = (p.z as f64 / range).clamp(-1.0, 1.0).asin() + std::f64::consts::FRAC_PI_2;
        let col = ((azimuth / self.resolution_rad) as i64).rem_euclid(self.columns);
        let row = ((elevation / self.resolution_rad) as i64).min(self.rows - 1);
        Some((row, col))
    }

    /// The cell at `row`, `col` (azimuth wraps around), if it holds a point.
    fn at(&self, row: i64, col: i64) -> Option<Cell> {
        if !(0..self.rows).contains(&row) {
            return None;
        }
        self.cells[(row * self.columns + col.rem_euclid(self.columns)) as usize]
    }
}

/// The image side: per pyramid level, the grey image's gradient magnitude
/// spread by a Gaussian and scaled to mean 1 (so scores of different images
/// and levels are comparable).
#[derive(Debug, Clone)]
pub struct EdgeImage {
    levels: Vec<EdgeLevel>,
    full_width: usize,
}

#[derive(Debug, Clone)]
struct EdgeLevel {
    width: usize,
    height: usize,
    values: Vec<f32>,
}

impl EdgeImage {
    pub fn from_grey(pyramid: &GreyImage, params: &EdgeParams) -> Self {
        let levels = (0..pyramid.levels())
            .map(|l| {
                let grey = pyramid.level(l);
                let (w, h) = (grey.width, grey.height);
                let at = |x: usize, y: usize| grey.values[y * w + x];
                let mut gradient = vec![0.0f32; w * h];
                gradient.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
                    if y == 0 || y + 1 >= h {
                        return;
                    }
                    let inner = w.saturating_sub(2);
                    for (x, out) in row.iter_mut().enumerate().skip(1).take(inner) {
                        let gx = at(x + 1, y) - at(x - 1, y);
                        let gy = at(x, y + 1) - at(x, y - 1);
                        *out = (gx * gx + gy * gy).sqrt();
                    }
                });
                let mut values = gaussian_blur(&gradient, w, h, params.spread_sigma);
                let mean = values.iter().sum::<f32>() / values.len().max(1) as f32;
                if mean > 0.0 {
                    values.iter_mut().for_each(|v| *v /= mean);
                }
                EdgeLevel { width: w, height: h, values }
            })
            .collect();
        Self { levels, full_width: pyramid.width }
    }
}

impl LidarEdges {
    /// The same edge points sorted to land near each other in the image at
    /// `pose` ([`image_order_keys`]), so the edge score's reads stay in cache.
    pub fn in_image_order(&self, camera: &CameraModel, pose: &Extrinsic) -> Self {
        let keys = image_order_keys(camera, pose, &self.points);
        let mut order: Vec<usize> = (0..self.points.len()).collect();
        order.sort_by_key(|&i| keys[i]);
        Self { points: pick(&self.points, &order), weights: pick(&self.weights, &order) }
    }
}

/// Mean image edge strength under the LiDAR edge points at `pose`, weighted by
/// their own edge strength, on pyramid level `level`; higher is better aligned
/// (1 = no better than chance). `None` when too few edge points land in the image.
pub fn edge_score(
    camera: &CameraModel,
    image: &EdgeImage,
    level: usize,
    edges: &LidarEdges,
    pose: &Extrinsic,
    params: &EdgeParams,
) -> Option<f64> {
    let grid = &image.levels[level.min(image.levels.len() - 1)];
    let projector = camera.projector(pose, grid.width as f64 / image.full_width as f64);
    let (width, height) = (grid.width as f64, grid.height as f64);
    let partial = |(points, weights): (&[Point3<f64>], &[f32])| {
        let (mut sum, mut weight, mut count) = (0.0f64, 0.0f64, 0usize);
        projector.project_in_batches(points.iter().zip(weights.iter().copied()), |landed| {
            for (px, w) in landed {
                if px.x < 0.0 || px.y < 0.0 || px.x >= width || px.y >= height {
                    continue;
                }
                let value = grid.values[px.y as usize * grid.width + px.x as usize];
                sum += *w as f64 * value as f64;
                weight += *w as f64;
                count += 1;
            }
        });
        (sum, weight, count)
    };
    let (sum, weight, count) =
        fold_chunks_in_order(&edges.points, &edges.weights, 2048, partial, |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2))?;
    (count >= params.min_points && weight > 0.0).then(|| sum / weight)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::perturb_in_lidar_frame;
    use crate::refine::NidParams;
    use crate::sim::{simulate, LidarModel, SimParams};
    use image::RgbImage;

    /// A wall 10 m ahead with a 1 m box 5 m ahead in front of it, sampled on
    /// a 0.1° grid: the box's outline is a silhouette, its inside is not.
    fn box_before_wall() -> PointCloud {
        let mut cloud = PointCloud { intensity: Some(Vec::new()), ..Default::default() };
        for i in -100..=100 {
            for j in -100..=100 {
                let (azimuth, elevation) = ((i as f64 * 0.1).to_radians(), (j as f64 * 0.1).to_radians());
                let direction = nalgebra::Vector3::new(1.0, azimuth.tan(), elevation.tan());
                let on_box = (5.0 * direction.y).abs() <= 0.5 && (5.0 * direction.z).abs() <= 0.5;
                let point = direction * if on_box { 5.0 } else { 10.0 };
                cloud.points.push(Point3::new(point.x as f32, point.y as f32, point.z as f32));
                cloud.intensity.as_mut().unwrap().push(100.0);
            }
        }
        cloud
    }

    #[test]
    fn silhouettes_of_the_nearer_object_are_edges_and_flat_surfaces_are_not() {
        let params = EdgeParams { max_points: usize::MAX / 8, ..Default::default() };
        let edges = LidarEdges::from_cloud(&box_before_wall(), &params);
        assert!(!edges.points.is_empty());
        for p in &edges.points {
            // Every edge point is on the box (5 m), at its border (|y| or |z| ≈ 0.5 m).
            assert!((p.x - 5.0).abs() < 0.01, "{p:?} is not on the box");
            let border = (p.y.abs() - 0.5).abs().min((p.z.abs() - 0.5).abs());
            assert!(border < 0.05, "{p:?} is inside the box face");
        }
        // Two cells (0.2° each) at 5 m: the border band is about 35 mm wide on every side.
        assert!(edges.points.len() > 4 * 40, "{} edge points", edges.points.len());
    }

    #[test]
    fn a_reflectivity_step_on_a_flat_wall_is_an_edge() {
        let mut cloud = box_before_wall();
        let intensity = cloud.intensity.as_mut().unwrap();
        for (p, i) in cloud.points.iter().zip(intensity.iter_mut()) {
            if p.x > 9.0 && p.y > 1.0 {
                *i = 200.0; // a painted stripe on the wall
            }
        }
        let edges = LidarEdges::from_cloud(&cloud, &EdgeParams { max_points: usize::MAX / 8, ..Default::default() });
        assert!(edges.points.iter().any(|p| p.x > 9.0 && (p.y - 1.0).abs() < 0.1));
        assert!(edges.points.iter().all(|p| p.x < 9.0 || (p.y - 1.0).abs() < 0.1));
    }

    /// A small Mid-70 scene, its image's edges and its LiDAR edges (default parameters).
    fn scene_and_its_edges() -> (crate::sim::SimFrame, EdgeImage, LidarEdges) {
        let frame =
            simulate(&SimParams { seed: 3, lidar: LidarModel::Mid70, seconds: Some(0.5), ..Default::default() });
        let (params, nid) = (EdgeParams::default(), NidParams::default());
        let image =
            EdgeImage::from_grey(&GreyImage::pyramid(&frame.image, nid.blur_sigma, nid.pyramid_levels), &params);
        let edges = LidarEdges::from_cloud(&frame.cloud, &params);
        (frame, image, edges)
    }

    #[test]
    fn edge_points_in_image_order_score_the_same() {
        let (frame, image, edges) = scene_and_its_edges();
        let params = EdgeParams::default();
        let ordered = edges.in_image_order(&frame.camera, &frame.truth);
        let keys = image_order_keys(&frame.camera, &frame.truth, &ordered.points);
        assert!(keys.windows(2).all(|w| w[0] <= w[1]));
        let pairs = |e: &LidarEdges| {
            let mut all: Vec<_> = e.points.iter().zip(&e.weights).map(|(p, w)| [p.x, p.y, p.z, *w as f64]).collect();
            all.sort_by(|a, b| a.partial_cmp(b).unwrap());
            all
        };
        assert_eq!(pairs(&edges), pairs(&ordered));
        let pose = perturb_in_lidar_frame(&frame.truth, [0.5, 0.0, -0.3], [0.0, 0.02, 0.0]);
        for level in 0..3 {
            let before = edge_score(&frame.camera, &image, level, &edges, &pose, &params).unwrap();
            let after = edge_score(&frame.camera, &image, level, &ordered, &pose, &params).unwrap();
            assert!((before - after).abs() < 1e-12 * before.abs(), "level {level}: {before} {after}");
        }
    }

    #[test]
    fn scores_highest_at_the_true_extrinsic_and_nothing_on_a_uniform_image() {
        let (frame, image, edges) = scene_and_its_edges();
        let (params, nid) = (EdgeParams::default(), NidParams::default());
        let score = |pose: &Extrinsic| edge_score(&frame.camera, &image, 0, &edges, pose, &params).unwrap();
        let at_truth = score(&frame.truth);
        assert!(at_truth > 1.5, "edges align {at_truth}× better than chance at the truth");
        for ypr in [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]] {
            let off = score(&perturb_in_lidar_frame(&frame.truth, ypr, [0.0; 3]));
            assert!(off < at_truth, "{ypr:?}: {off} ≥ {at_truth}");
        }
        let blank = RgbImage::from_pixel(frame.image.width(), frame.image.height(), image::Rgb([128, 160, 200]));
        let blank = EdgeImage::from_grey(&GreyImage::pyramid(&blank, nid.blur_sigma, nid.pyramid_levels), &params);
        assert_eq!(edge_score(&frame.camera, &blank, 0, &edges, &frame.truth, &params), Some(0.0));
    }

    #[test]
    fn too_few_edge_points_in_view_give_no_score() {
        let frame =
            simulate(&SimParams { seed: 3, lidar: LidarModel::Mid70, seconds: Some(0.2), ..Default::default() });
        let params = EdgeParams::default();
        let grey = GreyImage::pyramid(&frame.image, 1.5, 1);
        let image = EdgeImage::from_grey(&grey, &params);
        let edges = LidarEdges::from_cloud(&frame.cloud, &params);
        let facing_away = perturb_in_lidar_frame(&frame.truth, [180.0, 0.0, 0.0], [0.0; 3]);
        assert_eq!(edge_score(&frame.camera, &image, 0, &edges, &facing_away, &params), None);
    }
}
