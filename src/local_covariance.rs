//! How precisely the dense scores place an answer: the curvature of the
//! judge's cost around it, as a 6 × 6 covariance.
//!
//! The calibration's reported covariance is the mask-matching
//! correspondences' ([`crate::pnp::pose_covariance`] at the answer). It is
//! wide wherever those correspondences disagree with the dense refinement
//! that placed the answer — a useful sign of a possible wrong basin when the
//! start is far off, but also most of the time on a Mid-360's one-second
//! windows, whose few correspondences scatter: `lcec bench recalibration`
//! (docs/measurements/lcecd.md, *Recalibration through the gate*) found the
//! daemon's gate refusing 9 of 10 such recalibrations for their 1σ, every
//! one of them within 0.2° / 0.06 m of the truth.
//!
//! This one asks the scores that chose the answer: the judge's cost on the
//! full-resolution image ([`Judge::cost_at`]) by central differences around
//! the answer, a Hessian H, and the covariance H⁻¹ / [`CURVATURE_SCALE`]. The
//! cost is no log-likelihood, so the scale is measured: on the synthetic
//! suites from the canonical pose (`lcec bench accuracy`, seeds 0–19 of
//! Mid-70, Mid-360 and spin64) the true errors' median squared Mahalanobis
//! distance under H⁻¹ was 0.40, where a right covariance gives χ²₆'s 5.35.
//! A curvature knows only its own basin, so it can be narrow around an
//! answer in the wrong one; that is why the gate asks it only after the
//! answer has proved better than the extrinsic in service on windows it was
//! not solved from, and why calibrations from far off keep reporting the
//! correspondences' covariance.

use nalgebra::{Matrix6, Vector6};
use rayon::prelude::*;

use crate::geometry::Extrinsic;
use crate::judge::{Judge, Scorer};
use crate::pnp::perturb;

/// The judge's cost is scaled by this to act as a negative log-likelihood:
/// the median d² of the true errors under H⁻¹ was 0.40 on the 60 synthetic
/// scenes of `bench accuracy` (module docs), 13.5 times too small.
pub const CURVATURE_SCALE: f64 = 13.5;

/// Central-difference steps: rotation (rad) and translation (m), about the
/// finest steps of the searches that placed the answer (0.1° is 1.6 px at
/// fx = 900, 1 cm a pixel at 9 m).
const ROTATION_STEP_RAD: f64 = 0.1 * std::f64::consts::PI / 180.0;
const TRANSLATION_STEP_M: f64 = 0.01;

/// Eigenvalues of H below this fraction of its largest are raised to it: a
/// direction the cost does not curve up along (noise, or a saddle) gets a
/// wide but finite variance instead of a negative one.
const MIN_EIGENVALUE_FRACTION: f64 = 1e-4;

/// The covariance of `pose` (left perturbation δ = (ω rad, v m), as
/// [`crate::pnp::PnpSolution::covariance`]) from the curvature of `judge`'s
/// cost at full resolution; infinite where a neighbouring pose cannot be
/// scored or the cost curves up along no direction. 73 judged scorings.
pub fn local_covariance(scorer: &Scorer<'_>, judge: &Judge, pose: &Extrinsic) -> Matrix6<f64> {
    let unknown = Matrix6::from_diagonal_element(f64::INFINITY);
    let step = |axis: usize| if axis < 3 { ROTATION_STEP_RAD } else { TRANSLATION_STEP_M };
    // The pose itself, ± each axis, and the four corners of each pair of axes.
    let mut offsets: Vec<Vector6<f64>> = vec![Vector6::zeros()];
    for i in 0..6 {
        for sign in [1.0, -1.0] {
            offsets.push(Vector6::ith(i, sign * step(i)));
        }
        for j in i + 1..6 {
            for (a, b) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                offsets.push(Vector6::ith(i, a * step(i)) + Vector6::ith(j, b * step(j)));
            }
        }
    }
    let costs: Option<Vec<f64>> = offsets.par_iter().map(|d| judge.cost_at(scorer, &perturb(pose, d), 0)).collect();
    let Some(costs) = costs else { return unknown };
    let mut hessian = Matrix6::zeros();
    let mut next = costs[1..].iter().copied();
    let mut take = || next.next().expect("one cost per offset");
    for i in 0..6 {
        let (plus, minus) = (take(), take());
        hessian[(i, i)] = (plus - 2.0 * costs[0] + minus) / (step(i) * step(i));
        for j in i + 1..6 {
            let (pp, pm, mp, mm) = (take(), take(), take(), take());
            let mixed = (pp - pm - mp + mm) / (4.0 * step(i) * step(j));
            hessian[(i, j)] = mixed;
            hessian[(j, i)] = mixed;
        }
    }
    let eigen = hessian.symmetric_eigen();
    let largest = eigen.eigenvalues.max();
    if !(largest > 0.0 && largest.is_finite()) {
        return unknown;
    }
    let inverse_eigenvalues =
        eigen.eigenvalues.map(|e| 1.0 / (CURVATURE_SCALE * e.max(largest * MIN_EIGENVALUE_FRACTION)));
    eigen.eigenvectors * Matrix6::from_diagonal(&inverse_eigenvalues) * eigen.eigenvectors.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::FrameInput;
    use crate::edges::EdgeParams;
    use crate::judge::JudgeWeights;
    use crate::metrics::{error_mahalanobis_squared, perturb_in_lidar_frame, CHI2_6DOF_95};
    use crate::pnp::{rotation_sigma_deg, translation_sigma_m};
    use crate::refine::NidParams;
    use crate::segment::GraphSegmenterParams;
    use crate::sim::{simulate, LidarModel, SimFrame, SimParams};

    /// `check` with a synthetic Mid-70 frame of `seconds` and its scorer, built around the truth.
    fn with_scorer(seconds: f64, check: impl FnOnce(&SimFrame, &Scorer<'_>, &Judge)) {
        let frame =
            simulate(&SimParams { seed: 4, lidar: LidarModel::Mid70, seconds: Some(seconds), ..Default::default() });
        let (nid, edges) = (NidParams::default(), EdgeParams::default());
        let input = FrameInput::new(&frame.cloud, &frame.image, &frame.camera);
        let scorer = Scorer::new(&[input], &frame.truth, &nid, &edges, &GraphSegmenterParams::default());
        check(&frame, &scorer, &Judge::typical(JudgeWeights::default()));
    }

    #[test]
    fn the_truth_is_placed_precisely_and_a_nearby_pose_lies_inside_its_ellipsoid() {
        with_scorer(1.0, |frame, scorer, judge| {
            let covariance = local_covariance(scorer, judge, &frame.truth);
            assert!(covariance.symmetric_eigen().eigenvalues.iter().all(|&e| e > 0.0 && e.is_finite()), "{covariance}");
            let (rotation, translation) = (rotation_sigma_deg(&covariance), translation_sigma_m(&covariance));
            assert!(rotation.iter().all(|&s| s > 0.005 && s < 0.3), "{rotation:?}");
            assert!(translation.iter().all(|&s| s > 0.001 && s < 0.05), "{translation:?}");
            // A pose 0.05° and 5 mm off is well inside the 95 % ellipsoid; 2° and 20 cm is far outside.
            let near = perturb_in_lidar_frame(&frame.truth, [0.05, 0.0, 0.0], [0.0, 0.005, 0.0]);
            let far = perturb_in_lidar_frame(&frame.truth, [2.0, 0.0, 0.0], [0.0, 0.2, 0.0]);
            let d2 = |estimate: &Extrinsic| error_mahalanobis_squared(estimate, &frame.truth, &covariance).unwrap();
            assert!(d2(&near) < CHI2_6DOF_95, "{}", d2(&near));
            assert!(d2(&far) > 10.0 * CHI2_6DOF_95, "{}", d2(&far));
        });
    }

    #[test]
    fn a_pose_that_cannot_be_scored_has_no_precision() {
        with_scorer(0.3, |frame, scorer, judge| {
            // Looking away from every point: nothing lands in the image.
            let away = perturb_in_lidar_frame(&frame.truth, [180.0, 0.0, 0.0], [0.0; 3]);
            let covariance = local_covariance(scorer, judge, &away);
            assert!(covariance[(0, 0)].is_infinite(), "{covariance}");
        });
    }
}
