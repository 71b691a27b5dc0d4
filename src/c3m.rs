//! Cross-modal mask matching, C3M (paper, section III-B and Algorithm 1).
//!
//! Stage 1 matches LIP masks to RGB masks on bounding-box geometry alone
//! (eq. 10) and keeps only pairs that are each other's best — lowest in their
//! row and their column — under a strict threshold; inside those pairs it
//! matches contour corners the same way (eq. 11). Each reliable pair yields a
//! 2D similarity sR^A, t^A (eqs. 12–16) that maps LIP pixels near it onto the
//! RGB image. Stage 2 moves every LIP mask by the similarity of the reliable
//! references nearest to it (the paper's propagation argument: points close
//! in the image and in depth share the transform), then rematches instances
//! and corners densely. Matched corners become 2D pixel ↔ 3D point pairs
//! through the LIP's per-pixel point index.

use crate::cloud::PointCloud;
use crate::lip::LipImage;
use crate::segment::Mask;
use nalgebra::{Point2, Point3};

/// C3M thresholds. Costs of eqs. 10 and 11 lie in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct C3mParams {
    /// Stage-1 instance cost bound: strict, so that only unambiguous pairs
    /// become references (a 10 % size mismatch and a centre offset of 5 % of the
    /// boxes' summed sides cost ≈ 0.075).
    pub reference_threshold: f64,
    /// Stage-2 instance cost bound, after the similarity correction.
    pub dense_threshold: f64,
    /// Corner cost bound (eq. 11): 0.12 admits a 12 % relative offset.
    pub corner_threshold: f64,
    /// A stage-1 pair needs this many matched corners to serve as a reference.
    pub min_reference_corners: usize,
    /// How many nearest references vote on a target mask's similarity.
    pub references_per_target: usize,
    /// Search radius (px) around a LIP corner for a pixel of its mask with a point.
    pub lift_radius: i64,
}

impl Default for C3mParams {
    fn default() -> Self {
        Self {
            reference_threshold: 0.1,
            dense_threshold: 0.12,
            corner_threshold: 0.12,
            min_reference_corners: 2,
            references_per_target: 3,
            lift_radius: 3,
        }
    }
}

/// The bounding-box geometry eq. 10 compares: centre o and size w × h.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Instance {
    pub centre: [f64; 2],
    pub width: f64,
    pub height: f64,
}

impl Instance {
    pub fn of(mask: &Mask) -> Self {
        Self { centre: mask.centre, width: mask.bbox.width() as f64, height: mask.bbox.height() as f64 }
    }
}

/// Eq. 10: the matching cost between LIP instance `v` and RGB instance `c`.
pub fn instance_cost(v: &Instance, c: &Instance) -> f64 {
    let size = (c.width - v.width).abs() / (c.width + v.width) + (c.height - v.height).abs() / (c.height + v.height);
    let distance = ((v.centre[0] - c.centre[0]).powi(2) + (v.centre[1] - c.centre[1]).powi(2)).sqrt();
    let position = 2.0 * (1.0 - (-distance / (c.height + v.height + c.width + v.width)).exp());
    (size + position) / 4.0
}

/// Eq. 11: the matching cost between corner `cv` of a LIP mask centred at `ov`
/// and corner `cc` of an RGB mask centred at `oc`.
pub fn corner_cost(cv: [f64; 2], ov: [f64; 2], cc: [f64; 2], oc: [f64; 2]) -> f64 {
    let a = [cv[0] - ov[0], cv[1] - ov[1]];
    let b = [cc[0] - oc[0], cc[1] - oc[1]];
    let difference = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let norms = (a[0] * a[0] + a[1] * a[1]).sqrt() + (b[0] * b[0] + b[1] * b[1]).sqrt();
    if norms == 0.0 {
        0.0
    } else {
        difference / norms
    }
}

/// The paper's strict criterion: pairs (row, column, cost) whose cost is the
/// lowest in both its row and its column, and below `threshold`.
pub fn mutual_best(costs: &[Vec<f64>], threshold: f64) -> Vec<(usize, usize, f64)> {
    let columns = costs.first().map_or(0, Vec::len);
    let column_best: Vec<Option<usize>> =
        (0..columns).map(|j| (0..costs.len()).min_by(|&a, &b| costs[a][j].total_cmp(&costs[b][j]))).collect();
    costs
        .iter()
        .enumerate()
        .filter_map(|(i, row)| {
            let j = (0..row.len()).min_by(|&a, &b| row[a].total_cmp(&row[b]))?;
            (column_best[j] == Some(i) && row[j] < threshold).then_some((i, j, row[j]))
        })
        .collect()
}

/// A 2D similarity p ↦ s·R(θ)·p + t (eq. 12).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub angle: f64,
    pub translation: [f64; 2],
}

impl Similarity {
    pub fn identity() -> Self {
        Self { scale: 1.0, angle: 0.0, translation: [0.0; 2] }
    }

    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.angle.sin_cos();
        [
            self.scale * (c * p[0] - s * p[1]) + self.translation[0],
            self.scale * (s * p[0] + c * p[1]) + self.translation[1],
        ]
    }
}

/// Eqs. 13–16 from one matched mask pair and its matched corners
/// (`pairs` of LIP corner, RGB corner).
///
/// Two deliberate readings of the printed equations: θ is the circular mean
/// of atan2(c^C − o^C) − atan2(c^V − o^V), so that R(θ) turns LIP offsets onto
/// RGB offsets (eq. 14 as printed subtracts the other way round, and its
/// arctan loses the quadrant); and s is the square root of the bounding-box
/// area ratio of eq. 15, since s scales lengths in eq. 12.
pub fn estimate_similarity(lip: &Instance, rgb: &Instance, pairs: &[([f64; 2], [f64; 2])]) -> Similarity {
    let (mut sin_sum, mut cos_sum) = (0.0, 0.0);
    for (cv, cc) in pairs {
        let a = (cv[1] - lip.centre[1]).atan2(cv[0] - lip.centre[0]);
        let b = (cc[1] - rgb.centre[1]).atan2(cc[0] - rgb.centre[0]);
        sin_sum += (b - a).sin();
        cos_sum += (b - a).cos();
    }
    let angle = if pairs.is_empty() { 0.0 } else { sin_sum.atan2(cos_sum) };
    let scale = ((rgb.width * rgb.height) / (lip.width * lip.height)).sqrt();
    let rotated = Similarity { scale, angle, translation: [0.0; 2] }.apply(lip.centre);
    Similarity { scale, angle, translation: [rgb.centre[0] - rotated[0], rgb.centre[1] - rotated[1]] }
}

/// A matched instance pair: LIP mask, RGB mask, cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaskMatch {
    pub lip: usize,
    pub rgb: usize,
    pub cost: f64,
}

/// One 2D–3D correspondence produced by C3M.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// RGB image pixel (raw, distorted image coordinates).
    pub pixel: Point2<f64>,
    /// The LiDAR point (LiDAR frame, m).
    pub point: Point3<f64>,
    /// LIP pixel the corner was found at.
    pub lip_pixel: Point2<f64>,
    pub lip_mask: usize,
    pub rgb_mask: usize,
}

/// The LiDAR points and the image pixels of `correspondences`, in their
/// order: what PnP and its covariance take.
pub fn points_and_pixels(correspondences: &[Correspondence]) -> (Vec<Point3<f64>>, Vec<Point2<f64>>) {
    correspondences.iter().map(|c| (c.point, c.pixel)).unzip()
}

/// Everything C3M found, for diagnostics and the debug pictures.
#[derive(Debug, Clone, Default)]
pub struct C3mResult {
    /// Stage-1 pairs that qualified as references, with their similarity.
    pub references: Vec<(MaskMatch, Similarity)>,
    /// Stage-2 instance matches.
    pub matches: Vec<MaskMatch>,
    pub correspondences: Vec<Correspondence>,
}

/// Mutual-best corner matches between two masks under a similarity applied to
/// the LIP side; returns (LIP corner, RGB corner) pairs in original coordinates.
fn match_corners(lip: &Mask, rgb: &Mask, similarity: &Similarity, threshold: f64) -> Vec<([f64; 2], [f64; 2])> {
    let ov = similarity.apply(lip.centre);
    let moved: Vec<[f64; 2]> = lip.corners.iter().map(|&c| similarity.apply(c)).collect();
    let costs: Vec<Vec<f64>> =
        moved.iter().map(|&cv| rgb.corners.iter().map(|&cc| corner_cost(cv, ov, cc, rgb.centre)).collect()).collect();
    mutual_best(&costs, threshold).into_iter().map(|(r, s, _)| (lip.corners[r], rgb.corners[s])).collect()
}

fn moved_instance(mask: &Mask, similarity: &Similarity) -> Instance {
    let i = Instance::of(mask);
    Instance {
        centre: similarity.apply(i.centre),
        width: i.width * similarity.scale,
        height: i.height * similarity.scale,
    }
}

fn instance_costs(lip: &[Mask], rgb: &[Mask], transforms: &[Similarity]) -> Vec<Vec<f64>> {
    lip.iter()
        .zip(transforms)
        .map(|(v, t)| {
            let moved = moved_instance(v, t);
            rgb.iter().map(|c| instance_cost(&moved, &Instance::of(c))).collect()
        })
        .collect()
}

/// Runs both C3M stages and lifts the matched corners to 3D.
pub fn match_masks(
    lip_masks: &[Mask],
    rgb_masks: &[Mask],
    lip: &LipImage,
    cloud: &PointCloud,
    params: &C3mParams,
) -> C3mResult {
    if lip_masks.is_empty() || rgb_masks.is_empty() {
        return C3mResult::default();
    }
    // Stage 1: sparse, reliable references.
    let identity = vec![Similarity::identity(); lip_masks.len()];
    let stage1 = mutual_best(&instance_costs(lip_masks, rgb_masks, &identity), params.reference_threshold);
    let references: Vec<(MaskMatch, Similarity)> = stage1
        .into_iter()
        .filter_map(|(i, j, cost)| {
            let pairs = match_corners(&lip_masks[i], &rgb_masks[j], &Similarity::identity(), params.corner_threshold);
            (pairs.len() >= params.min_reference_corners).then(|| {
                let similarity =
                    estimate_similarity(&Instance::of(&lip_masks[i]), &Instance::of(&rgb_masks[j]), &pairs);
                (MaskMatch { lip: i, rgb: j, cost }, similarity)
            })
        })
        .collect();
    if references.is_empty() {
        return C3mResult::default();
    }
    // Stage 2: propagate the nearest references' similarity to every LIP mask.
    let transforms: Vec<Similarity> =
        lip_masks.iter().map(|mask| propagate(mask, lip_masks, &references, params.references_per_target)).collect();
    let matches: Vec<MaskMatch> =
        mutual_best(&instance_costs(lip_masks, rgb_masks, &transforms), params.dense_threshold)
            .into_iter()
            .map(|(i, j, cost)| MaskMatch { lip: i, rgb: j, cost })
            .collect();
    let mut correspondences = Vec::new();
    for m in &matches {
        for (cv, cc) in match_corners(&lip_masks[m.lip], &rgb_masks[m.rgb], &transforms[m.lip], params.corner_threshold)
        {
            if let Some(index) = lift_corner(lip, &lip_masks[m.lip], cv, params.lift_radius) {
                correspondences.push(Correspondence {
                    pixel: Point2::new(cc[0], cc[1]),
                    point: cloud.points[index as usize].cast::<f64>(),
                    lip_pixel: Point2::new(cv[0], cv[1]),
                    lip_mask: m.lip,
                    rgb_mask: m.rgb,
                });
            }
        }
    }
    C3mResult { references, matches, correspondences }
}

/// The similarity for a target mask: among its nearest references (by LIP
/// centre distance), the one whose prediction of the target's centre is the
/// medoid of all their predictions — robust to one wrong reference.
fn propagate(target: &Mask, lip_masks: &[Mask], references: &[(MaskMatch, Similarity)], k: usize) -> Similarity {
    let distance = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let mut nearest: Vec<&(MaskMatch, Similarity)> = references.iter().collect();
    nearest.sort_by(|a, b| {
        distance(lip_masks[a.0.lip].centre, target.centre)
            .total_cmp(&distance(lip_masks[b.0.lip].centre, target.centre))
    });
    nearest.truncate(k.max(1));
    let predictions: Vec<[f64; 2]> = nearest.iter().map(|(_, s)| s.apply(target.centre)).collect();
    let medoid = (0..predictions.len())
        .min_by(|&a, &b| {
            let total = |i: usize| predictions.iter().map(|&p| distance(p, predictions[i])).sum::<f64>();
            total(a).total_cmp(&total(b))
        })
        .expect("at least one reference");
    nearest[medoid].1
}

/// The cloud index behind a LIP corner: the nearest pixel within `radius`
/// that belongs to the mask and has a point (corners sit on the boundary,
/// where the pixel itself may be empty or belong to a neighbour).
fn lift_corner(lip: &LipImage, mask: &Mask, corner: [f64; 2], radius: i64) -> Option<u32> {
    let (cx, cy) = (corner[0].round() as i64, corner[1].round() as i64);
    let mut best: Option<(i64, u32)> = None;
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            let (x, y) = (cx + dx, cy + dy);
            if x < 0 || y < 0 || x >= lip.width as i64 || y >= lip.height as i64 || !mask.contains(x as u32, y as u32) {
                continue;
            }
            if let Some(point) = lip.point_at(x as u32, y as u32) {
                let d = dx * dx + dy * dy;
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, point));
                }
            }
        }
    }
    best.map(|(_, p)| p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn rect_mask(x0: u32, y0: u32, w: u32, h: u32) -> Mask {
        let width = 400;
        let pixels: Vec<usize> =
            (y0..y0 + h).flat_map(|y| (x0..x0 + w).map(move |x| (y * width + x) as usize)).collect();
        Mask::from_pixels(width, &pixels, 1.0).unwrap()
    }

    #[test]
    fn instance_cost_matches_eq_10_by_hand() {
        let v = Instance { centre: [100.0, 100.0], width: 40.0, height: 20.0 };
        let c = Instance { centre: [103.0, 104.0], width: 60.0, height: 20.0 };
        // (20/100 + 0 + 2(1 − e^(−5/140))) / 4
        let expected = (0.2 + 2.0 * (1.0 - (-5.0f64 / 140.0).exp())) / 4.0;
        assert_relative_eq!(instance_cost(&v, &c), expected, epsilon = 1e-12);
        assert_relative_eq!(instance_cost(&v, &v), 0.0);
        assert!(instance_cost(&v, &Instance { centre: [1e6, 0.0], width: 1.0, height: 1e5 }) < 1.0);
    }

    #[test]
    fn corner_cost_matches_eq_11_by_hand() {
        // offsets (3, 4) and (3, 0): ‖(0, 4)‖ / (5 + 3) = 0.5
        assert_relative_eq!(corner_cost([13.0, 24.0], [10.0, 20.0], [53.0, 50.0], [50.0, 50.0]), 0.5);
        assert_relative_eq!(corner_cost([1.0, 1.0], [0.0, 0.0], [6.0, 6.0], [5.0, 5.0]), 0.0);
    }

    #[test]
    fn mutual_best_keeps_only_row_and_column_minima_under_threshold() {
        let costs = vec![vec![0.05, 0.30, 0.20], vec![0.04, 0.50, 0.60], vec![0.40, 0.08, 0.09]];
        // Row 0's best (col 0) is not col 0's best (row 1): dropped.
        assert_eq!(mutual_best(&costs, 0.1), vec![(1, 0, 0.04), (2, 1, 0.08)]);
        assert_eq!(mutual_best(&costs, 0.06), vec![(1, 0, 0.04)]);
    }

    #[test]
    fn recovers_a_known_similarity_transform() {
        let truth = Similarity { scale: 1.2, angle: 0.0, translation: [25.0, -10.0] };
        let lip = rect_mask(100, 100, 50, 30);
        let moved_corners: Vec<([f64; 2], [f64; 2])> = lip.corners.iter().map(|&c| (c, truth.apply(c))).collect();
        let lip_instance = Instance::of(&lip);
        let rgb_instance = Instance {
            centre: truth.apply(lip.centre),
            width: lip_instance.width * 1.2,
            height: lip_instance.height * 1.2,
        };
        let estimated = estimate_similarity(&lip_instance, &rgb_instance, &moved_corners);
        assert_relative_eq!(estimated.scale, 1.2, epsilon = 1e-12);
        assert_relative_eq!(estimated.angle, 0.0, epsilon = 1e-12);
        for &c in &lip.corners {
            let (a, b) = (estimated.apply(c), truth.apply(c));
            assert_relative_eq!(a[0], b[0], epsilon = 1e-9);
            assert_relative_eq!(a[1], b[1], epsilon = 1e-9);
        }
        // A rotation is recovered from the corner angles.
        let turned = Similarity { scale: 1.0, angle: 0.05, translation: [0.0; 2] };
        let pairs: Vec<_> = lip.corners.iter().map(|&c| (c, turned.apply(c))).collect();
        let rgb_instance = Instance { centre: turned.apply(lip.centre), ..lip_instance };
        assert_relative_eq!(estimate_similarity(&lip_instance, &rgb_instance, &pairs).angle, 0.05, epsilon = 1e-9);
    }

    #[test]
    fn propagation_uses_the_nearest_consistent_reference() {
        let masks = vec![rect_mask(10, 10, 20, 20), rect_mask(300, 10, 20, 20), rect_mask(40, 40, 20, 20)];
        let near = Similarity { scale: 1.0, angle: 0.0, translation: [5.0, 0.0] };
        let far = Similarity { scale: 1.0, angle: 0.0, translation: [-50.0, 0.0] };
        let references =
            vec![(MaskMatch { lip: 0, rgb: 0, cost: 0.0 }, near), (MaskMatch { lip: 1, rgb: 1, cost: 0.0 }, far)];
        assert_eq!(propagate(&masks[2], &masks, &references, 1), near);
    }
}
