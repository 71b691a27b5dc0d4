//! The safety gate: a recalibration result replaces the extrinsic in service
//! only when it is provably better.
//!
//! "Better" is measured on **validation frames the solver never saw**: the NID
//! of the candidate must be lower than the NID of the extrinsic in service on
//! every validation frame, and lower by at least `min_gain` on average (NID
//! differences between unrelated poses on one frame are a few 0.001, so a
//! margin of that size is what noise alone rarely clears). Its 1-σ uncertainty
//! must also be known and below the configured bounds — a candidate the
//! scores cannot pin down is not published, however well it happens to score.
//! That 1σ is the calibration's local precision by the dense scores'
//! curvature ([`crate::local_covariance`], which [`recalibration_params`]
//! asks for) where it has one, the mask-matching correspondences' otherwise:
//! those scatter on a Mid-360's one-second windows, and bounded by them the
//! gate kept out 27 of 30 recalibrations that had each come within 0.2° /
//! 0.06 m (`lcec bench recalibration`, docs/measurements/lcecd.md,
//! *Recalibration through the gate*).

use serde::Serialize;
use thiserror::Error;

use crate::calibrate::{CalibrateParams, Calibration};
use crate::cloud::PointCloud;
use crate::drift::{DriftParams, MonitorImage};
use crate::geometry::Extrinsic;
use crate::metrics::extrinsic_errors;
use crate::pnp::{rotation_sigma_deg, translation_sigma_m};
use crate::refine::{distance_between, points_in_reach, LidarSamples, NidParams};

/// The gate's thresholds (`[recalibration]` in the configuration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateParams {
    pub min_gain: f64,
    pub max_rotation_sigma_deg: f64,
    pub max_translation_sigma_m: f64,
    /// LiDAR samples per validation window for the NID comparison.
    pub validation_points: usize,
}

impl Default for GateParams {
    fn default() -> Self {
        Self { min_gain: 0.002, max_rotation_sigma_deg: 0.5, max_translation_sigma_m: 0.05, validation_points: 30_000 }
    }
}

/// One validation frame: an image and the LiDAR window of a pair not used by the solver.
#[derive(Debug, Clone)]
pub struct ValidationFrame {
    pub image: MonitorImage,
    pub cloud: PointCloud,
}

/// What the gate measured; recorded in the history with the decision.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GateEvidence {
    /// NID of the extrinsic in service and of the candidate, per validation frame.
    pub service_nid: Vec<f64>,
    pub candidate_nid: Vec<f64>,
    /// Validation samples that landed in the image at the extrinsic in service, per frame scored.
    pub points: Vec<usize>,
    /// Mean of `service_nid − candidate_nid`.
    pub mean_gain: f64,
    /// Largest per-axis 1-σ of the candidate (`None` for a manual one).
    pub rotation_sigma_deg: Option<f64>,
    pub translation_sigma_m: Option<f64>,
    /// How far the candidate is from the extrinsic in service.
    pub change_deg: f64,
    pub change_m: f64,
}

/// The gate's decision.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    Accept,
    Reject(Rejection),
}

/// Why the gate kept the extrinsic in service: the first test the candidate
/// failed, in the order they are made.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Rejection {
    #[error("no validation frame could be scored")]
    NothingScored,
    #[error("the candidate does not score better on validation frame {frame} (gain {gain:.4})")]
    NotBetter { frame: usize, gain: f64 },
    #[error("mean NID gain {gain:.4} is below the required {required:.4}")]
    SmallGain { gain: f64, required: f64 },
    #[error("rotation uncertainty {sigma_deg:.3}° exceeds {bound_deg:.3}°")]
    RotationUncertainty { sigma_deg: f64, bound_deg: f64 },
    #[error("translation uncertainty {sigma_m:.3} m exceeds {bound_m:.3} m")]
    TranslationUncertainty { sigma_m: f64, bound_m: f64 },
}

/// `value ≤ bound`, false for NaN (an unknown uncertainty).
fn within(value: f64, bound: f64) -> bool {
    value.partial_cmp(&bound).is_some_and(|o| o.is_le())
}

fn largest(values: &[f64; 3]) -> f64 {
    values.iter().copied().fold(0.0, |a, b| if b.is_nan() { f64::NAN } else { a.max(b) })
}

/// What the gate judges: an extrinsic and, for a computed one, its per-axis 1-σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub extrinsic: Extrinsic,
    /// `None` for a manual extrinsic: a person's choice has no covariance, so only the
    /// NID test applies to it.
    pub sigma: Option<([f64; 3], [f64; 3])>,
}

impl Candidate {
    /// A calibration's result, with its local precision where it has one (module docs).
    pub fn computed(calibration: &Calibration) -> Self {
        let sigma = match &calibration.local_covariance {
            Some(local) => (rotation_sigma_deg(local), translation_sigma_m(local)),
            None => (calibration.rotation_sigma_deg, calibration.translation_sigma_m),
        };
        Self { extrinsic: calibration.t_camera_lidar, sigma: Some(sigma) }
    }

    pub fn manual(extrinsic: Extrinsic) -> Self {
        Self { extrinsic, sigma: None }
    }
}

/// How `lcecd` recalibrates: the calibrator's defaults, with the answer's
/// local precision measured for [`Candidate::computed`] (module docs).
pub fn recalibration_params() -> CalibrateParams {
    CalibrateParams { local_covariance: true, ..CalibrateParams::default() }
}

/// Judges `candidate` against the extrinsic in service on `validation`.
pub fn judge(
    candidate: &Candidate,
    service: &Extrinsic,
    validation: &[ValidationFrame],
    drift: &DriftParams,
    params: &GateParams,
) -> (Verdict, GateEvidence) {
    let mut evidence = GateEvidence {
        service_nid: Vec::new(),
        candidate_nid: Vec::new(),
        points: Vec::new(),
        mean_gain: f64::NAN,
        rotation_sigma_deg: candidate.sigma.map(|(r, _)| largest(&r)),
        translation_sigma_m: candidate.sigma.map(|(_, t)| largest(&t)),
        change_deg: 0.0,
        change_m: 0.0,
    };
    let change = extrinsic_errors(&candidate.extrinsic, service);
    (evidence.change_deg, evidence.change_m) = (change.e_r_deg, change.e_t_m);
    // The samples are the points that either extrinsic can see: the view from
    // the one in service, widened by the change. An even subsample of the whole
    // window would spend most of the budget behind a 360° LiDAR's camera.
    let (reach_deg, reach_m) = distance_between(service, &candidate.extrinsic);
    let nid = NidParams { max_points: params.validation_points, ..drift.nid };
    for frame in validation {
        let in_reach = points_in_reach(&frame.cloud, frame.image.camera(), service, reach_deg, reach_m);
        let samples = LidarSamples::from_cloud(&in_reach, &nid);
        let scored = frame.image.nid_and_count(&samples, service, drift).zip(frame.image.nid(
            &samples,
            &candidate.extrinsic,
            drift,
        ));
        if let Some(((s, points), c)) = scored {
            evidence.service_nid.push(s);
            evidence.candidate_nid.push(c);
            evidence.points.push(points);
        }
    }
    let gains: Vec<f64> = evidence.service_nid.iter().zip(&evidence.candidate_nid).map(|(s, c)| s - c).collect();
    if gains.is_empty() {
        return (Verdict::Reject(Rejection::NothingScored), evidence);
    }
    evidence.mean_gain = gains.iter().sum::<f64>() / gains.len() as f64;
    let verdict = if let Some(frame) = gains.iter().position(|&g| g <= 0.0) {
        Verdict::Reject(Rejection::NotBetter { frame, gain: gains[frame] })
    } else if evidence.mean_gain < params.min_gain {
        Verdict::Reject(Rejection::SmallGain { gain: evidence.mean_gain, required: params.min_gain })
    } else if let Some(r) = evidence.rotation_sigma_deg.filter(|&r| !within(r, params.max_rotation_sigma_deg)) {
        Verdict::Reject(Rejection::RotationUncertainty { sigma_deg: r, bound_deg: params.max_rotation_sigma_deg })
    } else if let Some(t) = evidence.translation_sigma_m.filter(|&t| !within(t, params.max_translation_sigma_m)) {
        Verdict::Reject(Rejection::TranslationUncertainty { sigma_m: t, bound_m: params.max_translation_sigma_m })
    } else {
        Verdict::Accept
    };
    (verdict, evidence)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::perturb_in_lidar_frame;
    use crate::refine::NidParams;
    use crate::sim::{simulate, LidarModel, SimParams};

    fn candidate(t: Extrinsic, sigma_deg: f64) -> Candidate {
        Candidate::computed(&Calibration::answer(t, sigma_deg))
    }

    #[test]
    fn validation_samples_are_the_points_either_extrinsic_can_see() {
        let frame =
            simulate(&SimParams { seed: 5, lidar: LidarModel::Mid360, seconds: Some(1.0), ..SimParams::default() });
        let drift = DriftParams::default();
        let params = GateParams { validation_points: 8_000, ..GateParams::default() };
        assert!(frame.cloud.len() > 5 * params.validation_points, "the window must exceed the budget");
        let image = MonitorImage::new(&frame.image, &frame.camera, &drift);
        let validation = [ValidationFrame { image: image.clone(), cloud: frame.cloud.clone() }];
        let drifted = perturb_in_lidar_frame(&frame.truth, [1.0, 0.0, 0.0], [0.0, 0.03, 0.0]);
        let (verdict, evidence) = judge(&Candidate::manual(frame.truth), &drifted, &validation, &drift, &params);
        assert_eq!(verdict, Verdict::Accept, "{evidence:?}");
        // An even subsample of the whole 360° window lands a small share of the budget in the image.
        let whole =
            LidarSamples::from_cloud(&frame.cloud, &NidParams { max_points: params.validation_points, ..drift.nid });
        let whole_in_view = image.nid_and_count(&whole, &drifted, &drift).map_or(0, |s| s.1);
        assert!(evidence.points[0] > params.validation_points / 2, "{evidence:?}");
        assert!(evidence.points[0] > 3 * whole_in_view, "{} vs {whole_in_view}", evidence.points[0]);
    }

    #[test]
    fn only_a_better_and_certain_candidate_passes() {
        let drift = DriftParams::default();
        let validation: Vec<ValidationFrame> = (0..2)
            .map(|seed| {
                let frame = simulate(&SimParams {
                    seed: 11,
                    lidar: LidarModel::Mid70,
                    seconds: Some(0.3 + 0.1 * f64::from(seed)),
                    ..SimParams::default()
                });
                ValidationFrame { image: MonitorImage::new(&frame.image, &frame.camera, &drift), cloud: frame.cloud }
            })
            .collect();
        let truth = simulate(&SimParams { seed: 11, seconds: Some(0.05), ..SimParams::default() }).truth;
        let drifted = perturb_in_lidar_frame(&truth, [1.0, -0.8, 0.7], [0.06, -0.06, 0.05]);
        let params = GateParams::default();

        let (verdict, evidence) = judge(&candidate(truth, 0.1), &drifted, &validation, &drift, &params);
        assert_eq!(verdict, Verdict::Accept, "{evidence:?}");
        assert!(evidence.mean_gain > 0.01 && evidence.change_deg > 1.4, "{evidence:?}");
        // The same candidate with an uncertainty above the bound.
        let (verdict, _) = judge(&candidate(truth, 0.8), &drifted, &validation, &drift, &params);
        assert!(
            matches!(&verdict, Verdict::Reject(Rejection::RotationUncertainty { sigma_deg, .. }) if *sigma_deg > 0.79),
            "{verdict:?}"
        );
        // A "correction" that makes things worse, and one that changes nothing.
        let (verdict, _) = judge(&candidate(drifted, 0.1), &truth, &validation, &drift, &params);
        assert!(matches!(&verdict, Verdict::Reject(Rejection::NotBetter { gain, .. }) if *gain < 0.0), "{verdict:?}");
        let (verdict, evidence) = judge(&candidate(truth, 0.1), &truth, &validation, &drift, &params);
        assert!(matches!(verdict, Verdict::Reject(_)), "{evidence:?}");
        // A manual candidate has no uncertainty to bound: only the NID test applies.
        let (verdict, _) = judge(&Candidate::manual(truth), &drifted, &validation, &drift, &params);
        assert_eq!(verdict, Verdict::Accept);
        // No validation frame can be scored.
        let (verdict, _) = judge(&candidate(truth, 0.1), &drifted, &[], &drift, &params);
        assert_eq!(verdict, Verdict::Reject(Rejection::NothingScored));
    }
}
