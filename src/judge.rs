//! The dense scores of a calibration's frames and the judge that weighs them.
//!
//! [`Scorer`] holds, per frame, what every dense score needs: NID's sampled
//! points ([`crate::refine`]), split into a fitting half and two validation
//! quarters; the edge score's points and edge image ([`crate::edges`]); and
//! the image's whole weight-free segmentation for the segment consistency
//! ([`crate::consistency`]). [`Judge`] standardises the three and weighs them
//! into one cost.
//!
//! The calibrator searches by them, and `lcec bench landscape` builds the
//! same scorer and judge to ask where their minima lie with no search
//! involved, so what the bench measures is what the calibrator uses.

use crate::calibrate::{pose_in_rig, FrameInput};
use crate::consistency::nid_and_unexplained_variance;
use crate::edges::{edge_score, EdgeImage, EdgeParams, LidarEdges};
use crate::geometry::{CameraModel, Extrinsic};
use crate::refine::{
    joint_histogram, nid_at_level, points_in_reach, GreyImage, JointHistogram, LidarSamples, NidParams,
};
use crate::segment::{GraphSegmenter, GraphSegmenterParams, Partition, SegmentInput};

/// The three dense scores of one pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scores {
    /// NID of the fitting samples (lower is better).
    pub nid: f64,
    /// Edge alignment (higher is better).
    pub edge: f64,
    /// Reflectivity variance the image segments leave unexplained (lower is better).
    pub consistency: f64,
}

/// Mean NID, edge alignment and segment consistency over the frames of a
/// calibration.
///
/// The NID's sampled points are split, interleaved, into a fitting half (which every
/// search and iteration choice uses) and two validation quarters that nothing
/// is optimised on: the no-worse-than-start guard asks the validation points,
/// so a minimum that exists only in the fitted points' noise is not believed.
pub struct Scorer<'a> {
    params: &'a NidParams,
    edge_params: &'a EdgeParams,
    frames: Vec<ScoredFrame>,
}

struct ScoredFrame {
    camera: CameraModel,
    /// Its camera's pose relative to the primary camera, whose extrinsic the
    /// scores are asked about (`None`: the primary camera itself).
    from_primary: Option<Extrinsic>,
    grey: GreyImage,
    fit: LidarSamples,
    validation: [LidarSamples; 2],
    edge_image: EdgeImage,
    edges: LidarEdges,
    /// The image's whole weight-free segmentation, for the consistency score.
    segments: Partition,
}

impl<'a> Scorer<'a> {
    /// Scores for poses within twice the trust region of `params` around
    /// `initial`: each search may start anywhere in the trust region and
    /// move a trust region further, so only the points the camera can see
    /// from there are kept ([`points_in_reach`]).
    ///
    /// Every pose asked about is the primary camera's; a frame of another
    /// camera of the rig ([`FrameInput::from_primary`]) is scored at that
    /// camera's pose, so the frames of all cameras pool into one score.
    pub fn new(
        frames: &[FrameInput<'_>],
        initial: &Extrinsic,
        params: &'a NidParams,
        edge_params: &'a EdgeParams,
        segments: &GraphSegmenterParams,
    ) -> Self {
        let segmenter = GraphSegmenter::new(*segments);
        let frames = frames
            .iter()
            .map(|f| {
                let (camera, initial) = (f.camera, f.pose(initial));
                let lidar_side = || {
                    let in_reach = points_in_reach(
                        f.cloud,
                        camera,
                        &initial,
                        2.0 * params.max_rotation_deg,
                        2.0 * params.max_translation_m,
                    );
                    rayon::join(
                        || LidarSamples::from_cloud(&in_reach, params),
                        || LidarEdges::from_cloud(&in_reach, edge_params),
                    )
                };
                let image_side = || {
                    let grey = GreyImage::pyramid(f.image, params.blur_sigma, params.pyramid_levels);
                    let edge_image = EdgeImage::from_grey(&grey, edge_params);
                    (grey, edge_image)
                };
                let segments = || segmenter.partition(&SegmentInput::rgb(f.image));
                // The sides are independent, and each has sequential parts.
                let ((samples, edges), ((grey, edge_image), segments)) =
                    rayon::join(lidar_side, || rayon::join(image_side, segments));
                ScoredFrame {
                    camera: *camera,
                    from_primary: f.from_primary,
                    edge_image,
                    edges: edges.in_image_order(camera, &initial),
                    segments,
                    grey,
                    fit: samples.every_nth(2, 0).in_image_order(camera, &initial),
                    validation: [
                        samples.every_nth(4, 1).in_image_order(camera, &initial),
                        samples.every_nth(4, 3).in_image_order(camera, &initial),
                    ],
                }
            })
            .collect();
        Self { params, edge_params, frames }
    }

    /// The whole segmentation of frame `frame`'s image (the RGB masks can be
    /// cut from it instead of segmenting the image again).
    pub fn partition(&self, frame: usize) -> &Partition {
        &self.frames[frame].segments
    }

    /// Mean NID of the fitting points at full resolution; `None` unless every frame can be scored.
    pub fn nid(&self, pose: &Extrinsic) -> Option<f64> {
        self.nid_at(pose, 0)
    }

    /// Mean NID of the fitting points on pyramid level `level`.
    pub fn nid_at(&self, pose: &Extrinsic, level: usize) -> Option<f64> {
        self.mean(|f| nid_at_level(&f.camera, &f.grey, level, &f.fit, &f.pose(pose), self.params))
    }

    /// All three scores on pyramid level `level`. NID and consistency read
    /// the same fitting samples, so one projection of them serves both.
    pub fn scores_at(&self, pose: &Extrinsic, level: usize) -> Option<Scores> {
        let mut sums = [0.0; 2];
        for f in &self.frames {
            let (camera, pose) = (&f.camera, &f.pose(pose));
            let scores = nid_and_unexplained_variance(camera, &f.grey, &f.segments, &f.fit, pose, level, self.params)?;
            sums.iter_mut().zip(scores).for_each(|(sum, score)| *sum += score);
        }
        let n = self.frames.len() as f64;
        Some(Scores { nid: sums[0] / n, edge: self.edge_at(pose, level)?, consistency: sums[1] / n })
    }

    /// Mean edge alignment on pyramid level `level` (higher is better).
    pub fn edge_at(&self, pose: &Extrinsic, level: usize) -> Option<f64> {
        self.mean(|f| edge_score(&f.camera, &f.edge_image, level, &f.edges, &f.pose(pose), self.edge_params))
    }

    /// NID of each validation quarter at full resolution, from one joint
    /// histogram over all frames (`None`: fewer than `min_points` of its
    /// samples in view in all). Pooled rather than averaged, so that a frame
    /// with few points in view — a camera of a rig that a sparse sweep barely
    /// reaches — adds what it has instead of making the whole unverifiable.
    pub fn validate(&self, pose: &Extrinsic) -> Option<[f64; 2]> {
        let quarter = |q: usize| {
            let histogram = self
                .frames
                .iter()
                .filter_map(|f| joint_histogram(&f.camera, &f.grey, 0, &f.validation[q], &f.pose(pose), self.params))
                .reduce(JointHistogram::merge)?;
            (histogram.count() >= self.params.min_points).then(|| histogram.nid()).flatten()
        };
        Some([quarter(0)?, quarter(1)?])
    }

    /// Median depth (camera z, m) of the fitting samples in the primary
    /// camera's image at `pose`.
    pub fn median_depth(&self, pose: &Extrinsic) -> Option<f64> {
        let mut depths: Vec<f64> = self
            .frames
            .iter()
            .filter(|f| f.from_primary.is_none())
            .flat_map(|f| {
                let projector = f.camera.projector(pose, 1.0);
                f.fit.points.iter().filter_map(move |p| {
                    projector.pixel_and_depth(p).filter(|(px, _)| f.camera.contains(px)).map(|(_, z)| z)
                })
            })
            .collect();
        if depths.is_empty() {
            return None;
        }
        let middle = depths.len() / 2;
        Some(*depths.select_nth_unstable_by(middle, f64::total_cmp).1)
    }

    fn mean(&self, per_frame: impl Fn(&ScoredFrame) -> Option<f64>) -> Option<f64> {
        let total: Option<f64> = self.frames.iter().map(per_frame).sum();
        total.map(|t| t / self.frames.len() as f64)
    }
}

impl ScoredFrame {
    /// This frame's camera pose when the primary camera's is `primary`.
    fn pose(&self, primary: &Extrinsic) -> Extrinsic {
        pose_in_rig(self.from_primary.as_ref(), primary)
    }
}

/// How much the edge score and the segment consistency count against NID in
/// the [`Judge`] (all three standardised; 0 leaves a score out).
///
/// The consistency weight (0.75) was chosen on `lcec bench accuracy` from
/// 0.5 / 0.75 / 1. At 1 the synthetic Mid-360 suite drops from 16 to 13 of 20
/// within 1° / 0.1 m. At 0.5 and at 1, Pandar64 ours_1 is returned with a
/// rotation worse than its 3° start (3.4°, 4.8°). At 0.75 the synthetic suites
/// keep their gains and no real result comes back with a worse rotation than
/// its start (docs/measurements/calibration.md has the figures).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JudgeWeights {
    pub edge: f64,
    pub consistency: f64,
}

impl Default for JudgeWeights {
    fn default() -> Self {
        Self { edge: 1.0, consistency: 0.75 }
    }
}

/// How poses far apart are compared: NID, the edge score ([`crate::edges`])
/// and the segment consistency ([`crate::consistency`]), each standardised by
/// its spread over a grid of poses so that none dominates by its units. No
/// score alone is a safe judge across several degrees — NID is drawn to poses
/// that put points on the sky, the edge score to poses that align the
/// horizontal edges only — but they are rarely fooled by the same pose.
/// Lower cost is better.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Judge {
    /// Each score's spread (standard deviation) over the grid it was fitted to.
    pub spreads: Scores,
    pub weights: JudgeWeights,
}

impl Judge {
    /// Typical spreads over a ±10° grid, for calibrations without a grid.
    pub fn typical(weights: JudgeWeights) -> Self {
        Self { spreads: Scores { nid: 0.015, edge: 0.4, consistency: 0.1 }, weights }
    }

    /// Standardised by the spreads of `scored`, the scores of a grid of poses;
    /// a score that does not vary over it keeps its typical spread.
    pub fn fitted(scored: &[Scores], weights: JudgeWeights) -> Self {
        let typical = Self::typical(weights).spreads;
        let spread = |of: fn(&Scores) -> f64, default: f64| {
            let values: Vec<f64> = scored.iter().map(of).collect();
            Some(standard_deviation(&values)).filter(|s| *s > 1e-9).unwrap_or(default)
        };
        let spreads = Scores {
            nid: spread(|s| s.nid, typical.nid),
            edge: spread(|s| s.edge, typical.edge),
            consistency: spread(|s| s.consistency, typical.consistency),
        };
        Self { spreads, weights }
    }

    pub fn cost(&self, scores: &Scores) -> f64 {
        let (s, w) = (&self.spreads, &self.weights);
        scores.nid / s.nid - w.edge * scores.edge / s.edge + w.consistency * scores.consistency / s.consistency
    }

    /// The cost of `pose` on pyramid level `level`; `None` where it cannot be scored.
    pub fn cost_at(&self, scorer: &Scorer<'_>, pose: &Extrinsic, level: usize) -> Option<f64> {
        Some(self.cost(&scorer.scores_at(pose, level)?))
    }
}

/// Population standard deviation (0 for no values).
pub fn standard_deviation(values: &[f64]) -> f64 {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_judge_standardises_each_score_by_its_spread_over_the_grid() {
        // NID spread 0.01, edge 0.5, consistency spread 0 (typical 0.1 kept).
        let grid =
            [Scores { nid: 0.90, edge: 1.0, consistency: 0.4 }, Scores { nid: 0.92, edge: 2.0, consistency: 0.4 }];
        let judge = Judge::fitted(&grid, JudgeWeights { edge: 2.0, consistency: 0.5 });
        assert!((judge.spreads.nid - 0.01).abs() < 1e-12 && (judge.spreads.edge - 0.5).abs() < 1e-12);
        assert_eq!(judge.spreads.consistency, 0.1);
        let cost = judge.cost(&Scores { nid: 0.9, edge: 1.0, consistency: 0.2 });
        assert!((cost - (90.0 - 2.0 * 2.0 + 0.5 * 2.0)).abs() < 1e-9, "{cost}");
        // Lower NID and consistency and higher edges all lower the cost.
        let better = judge.cost(&Scores { nid: 0.89, edge: 1.5, consistency: 0.1 });
        assert!(better < cost);
    }
}
