//! Segment consistency score: how much of the LiDAR reflectivity the image's
//! segments explain — the correlation ratio (Roche, Malandain, Pennec &
//! Ayache, "The correlation ratio as a new similarity measure for multimodal
//! image registration", MICCAI 1998) with the image segment as the category.
//!
//! At the right pose the points that land in one image segment lie on one
//! surface of one object and share its reflectivity; a pose error slides
//! points of the neighbouring objects into each segment and raises the
//! variance within it. The score is the fraction of the reflectivity variance
//! the segments leave unexplained (lower is better).
//!
//! Why beside NID and the edges ([`crate::refine`], [`crate::edges`]): both of
//! those pool the whole image into one histogram or one mean, so on a sparse
//! real sweep a pose can trade a few misaligned objects for many points on
//! texture. This score asks every segment on its own. Measured with `lcec
//! bench landscape` on the 16 real frames of `../shared/data/real/` (±6°
//! rotation grid, full resolution): NID and edges combined rank a pose within
//! 1° of the reference first on 8; with this score added, on 11 (with the
//! points that bench sampled then; docs/measurements/calibration.md, *Why the
//! real frames fail*, says how much the sample alone moves such counts).
//!
//! The segments are the weight-free segmenter's whole partition
//! ([`crate::segment::Partition`]), not its size-limited masks: the road and
//! the sky are segments too, and points of a building that slide onto the sky
//! must count against the pose.

use crate::geometry::{CameraModel, Extrinsic};
use crate::refine::{level_stride, tally_projected, GreyImage, JointHistogram, LidarSamples, NidParams};
use crate::segment::Partition;
use nalgebra::Point2;

/// The fraction of the samples' reflectivity variance (their rank bins, so
/// any intensity scale gives the same score) left unexplained by the image
/// segment each sample lands in, at `pose`; 0 when every segment holds one
/// reflectivity, about 1 when the segments say nothing about it.
///
/// On pyramid level `level` every 2^level-th sample is used, as NID does on
/// the coarse levels (the segments are looked up by full-resolution pixel on
/// every level). `None` when fewer than `min_points / 2^level` samples land in
/// a segment, or when they all share one reflectivity.
pub fn unexplained_variance(
    camera: &CameraModel,
    segments: &Partition,
    samples: &LidarSamples,
    pose: &Extrinsic,
    level: usize,
    min_points: usize,
) -> Option<f64> {
    let landings = tally_projected(
        camera,
        samples,
        pose,
        level,
        Landings::default,
        |landings, landed| landings.add_all(segments, landed),
        Landings::merge,
    )?;
    landings.unexplained_variance(segments, min_points / level_stride(level))
}

/// NID ([`crate::refine`]) and [`unexplained_variance`] of the same samples
/// at the same pose on pyramid level `level`, from one projection of them:
/// the calibrator's judge asks for both at every pose it compares, and
/// projecting is most of the work of either. `None` unless both can be scored.
pub fn nid_and_unexplained_variance(
    camera: &CameraModel,
    pyramid: &GreyImage,
    segments: &Partition,
    samples: &LidarSamples,
    pose: &Extrinsic,
    level: usize,
    params: &NidParams,
) -> Option<[f64; 2]> {
    let grey = pyramid.at_level(level);
    let (histogram, landings) = tally_projected(
        camera,
        samples,
        pose,
        level,
        || (JointHistogram::new(params.bins), Landings::default()),
        |(histogram, landings), landed| {
            histogram.add_all(grey, landed);
            landings.add_all(segments, landed);
        },
        |(h, l), (other_h, other_l)| (h.merge(other_h), l.merge(other_l)),
    )?;
    let min_points = params.min_points / level_stride(level);
    if histogram.count() < min_points {
        return None;
    }
    Some([histogram.nid()?, landings.unexplained_variance(segments, min_points)?])
}

/// Where samples landed: (segment label, rank bin) of each sample that fell
/// on a segment, in sample order.
///
/// Why a list and not per-segment sums straight away: every parallel chunk
/// would need sums for every segment (thousands), more to clear and merge
/// than the list of its few thousand samples is to keep.
#[derive(Debug, Clone, Default, PartialEq)]
struct Landings(Vec<(u32, u8)>);

impl Landings {
    #[inline]
    fn add_all(&mut self, segments: &Partition, landed: &[(Point2<f64>, u8)]) {
        let (width, height) = (segments.width as f64, segments.height as f64);
        for (pixel, bin) in landed {
            if pixel.x < 0.0 || pixel.y < 0.0 || pixel.x >= width || pixel.y >= height {
                continue;
            }
            if let Some(label) = segments.label(pixel.x as u32, pixel.y as u32) {
                self.0.push((label, *bin));
            }
        }
    }

    fn merge(mut self, other: Self) -> Self {
        self.0.extend(other.0);
        self
    }

    /// The score over the landed samples; `None` for fewer than `min_points`
    /// or one reflectivity only. The sums are integers, so they are the same
    /// in any order.
    fn unexplained_variance(&self, segments: &Partition, min_points: usize) -> Option<f64> {
        if self.0.len() < min_points {
            return None;
        }
        // Per segment: sample count, sum and sum of squares of the rank bins.
        let mut moments = vec![[0u64; 3]; segments.count];
        for &(label, bin) in &self.0 {
            let (m, value) = (&mut moments[label as usize], u64::from(bin));
            m[0] += 1;
            m[1] += value;
            m[2] += value * value;
        }
        let squares_about_mean = |[n, sum, squares]: [u64; 3]| {
            if n == 0 {
                return 0.0;
            }
            squares as f64 - (sum as f64) * (sum as f64) / n as f64
        };
        let total = moments.iter().fold([0u64; 3], |t, m| [t[0] + m[0], t[1] + m[1], t[2] + m[2]]);
        let total_squares = squares_about_mean(total);
        if total_squares <= 1e-9 {
            return None;
        }
        let within: f64 = moments.iter().map(|&m| squares_about_mean(m)).sum();
        Some(within / total_squares)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::perturb_in_lidar_frame;
    use crate::refine::nid_at_level;
    use crate::segment::{GraphSegmenter, GraphSegmenterParams, SegmentInput};
    use crate::sim::{simulate, LidarModel, SimParams};
    use nalgebra::Point3;

    #[test]
    fn lowest_at_the_true_extrinsic_on_a_synthetic_scene() {
        let frame =
            simulate(&SimParams { seed: 3, lidar: LidarModel::Mid70, seconds: Some(0.5), ..Default::default() });
        let segments = GraphSegmenter::default().partition(&SegmentInput::rgb(&frame.image));
        let samples = LidarSamples::from_cloud(&frame.cloud, &NidParams::default());
        let score = |pose: &Extrinsic| unexplained_variance(&frame.camera, &segments, &samples, pose, 0, 1000).unwrap();
        let at_truth = score(&frame.truth);
        assert!(at_truth < 0.5, "the segments explain only {:.0} % of the variance", 100.0 * (1.0 - at_truth));
        for (ypr, xyz) in [([2.0, 0.0, 0.0], [0.0; 3]), ([0.0, 1.0, 0.0], [0.0; 3]), ([0.0; 3], [0.0, 0.2, 0.0])] {
            let off = score(&perturb_in_lidar_frame(&frame.truth, ypr, xyz));
            assert!(off > at_truth, "{ypr:?} {xyz:?}: {off} ≤ {at_truth}");
        }
    }

    #[test]
    fn one_pass_gives_both_scores_exactly_as_two_would() {
        let frame =
            simulate(&SimParams { seed: 5, lidar: LidarModel::Mid70, seconds: Some(0.5), ..Default::default() });
        let params = NidParams::default();
        let segments = GraphSegmenter::default().partition(&SegmentInput::rgb(&frame.image));
        let samples = LidarSamples::from_cloud(&frame.cloud, &params);
        let grey = GreyImage::pyramid(&frame.image, params.blur_sigma, params.pyramid_levels);
        let pose = perturb_in_lidar_frame(&frame.truth, [1.0, -0.5, 0.3], [0.05, 0.0, -0.1]);
        for level in [0, 2] {
            let both = nid_and_unexplained_variance(&frame.camera, &grey, &segments, &samples, &pose, level, &params);
            let nid = nid_at_level(&frame.camera, &grey, level, &samples, &pose, &params).unwrap();
            let unexplained =
                unexplained_variance(&frame.camera, &segments, &samples, &pose, level, params.min_points).unwrap();
            assert_eq!(both, Some([nid, unexplained]), "level {level}");
        }
        // Too few samples for NID: neither score.
        let strict = NidParams { min_points: 10 * samples.points.len(), ..params };
        assert_eq!(nid_and_unexplained_variance(&frame.camera, &grey, &segments, &samples, &pose, 0, &strict), None);
    }

    /// Two segments (left and right half); points of reflectivity 0 on the
    /// left, 1 on the right of the true pose.
    #[test]
    fn counts_the_variance_within_segments_against_the_variance_overall() {
        let camera = CameraModel::pinhole(100, 100, 100.0, 100.0, 50.0, 50.0);
        let params = GraphSegmenterParams { downscale: 1, ..Default::default() };
        let labels = (0..100 * 100).map(|i| if i % 100 < 50 { 0 } else { 1 }).collect();
        let segments = Partition::from_labels(100, 100, 100, labels, params);
        let identity = Extrinsic::identity();
        let mut points = Vec::new();
        let mut bins = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (-0.45 + i as f64 * 0.9 / 39.0, -0.45 + j as f64 * 0.9 / 39.0);
                points.push(Point3::new(x, y, 1.0));
                bins.push(u8::from(x > 0.0));
            }
        }
        let samples = LidarSamples { points, bins };
        let aligned = unexplained_variance(&camera, &segments, &samples, &identity, 0, 100).unwrap();
        assert!(aligned < 1e-9, "{aligned}");
        // Shifted by a quarter of the image, the right segment holds dark and bright points.
        let shifted = Extrinsic::translation(0.25, 0.0, 0.0);
        let off = unexplained_variance(&camera, &segments, &samples, &shifted, 0, 100).unwrap();
        assert!(off > 0.3 && off < 1.0, "{off}");
        // Too few samples in view, and one reflectivity only, give no score.
        assert_eq!(unexplained_variance(&camera, &segments, &samples, &identity, 0, 5000), None);
        let flat = LidarSamples { points: samples.points.clone(), bins: vec![3; samples.bins.len()] };
        assert_eq!(unexplained_variance(&camera, &segments, &flat, &identity, 0, 100), None);
    }
}
