//! `lcec bench recalibration`: what `lcecd`'s safety gate lets into service.
//!
//! When the drift monitor raises the alarm, the daemon calibrates from the
//! extrinsic in service on `--frames` LiDAR windows and their pictures,
//! solved jointly, and publishes the result only if the gate
//! ([`lcec::daemon::gate`]) finds it better on `--validation-frames` further
//! windows the solver never saw, with a 1σ inside its bounds
//! ([`lcec::daemon::gate::recalibration_params`]). This bench
//! plays that out on the synthetic scenes of a standing rig, with the
//! daemon's defaults: the extrinsic in service is the truth moved by each
//! `--drifts` step in a random direction (fixed per scene), and what is
//! measured is what ends up in service — the candidate if the gate accepts
//! it, the drifted extrinsic if not — in rotation and translation, and as ε,
//! the mean pixel distance of the scene's points projected by it and by the
//! truth (what an overlay, and a perception process, sees).
//!
//! `bench accuracy` asks how close a calibration from the canonical pose
//! gets; this one asks what the whole loop of recalibration and gate does
//! to an extrinsic that has drifted, and how often it makes one worse. A
//! drift of 0 is the control: the extrinsic in service is already right,
//! and whatever the gate lets through can only be worse.

use anyhow::{bail, Context, Result};
use clap::Args;
use lcec::calibrate::{Calibrator, FrameInput};
use lcec::daemon::gate::{judge, recalibration_params, Candidate, GateParams, Rejection, ValidationFrame, Verdict};
use lcec::drift::{DriftParams, MonitorImage};
use lcec::geometry::{CameraModel, Extrinsic};
use lcec::metrics::{
    error_mahalanobis_squared, extrinsic_errors, perturb_randomly, projection_displacement, CHI2_6DOF_95,
};
use lcec::segment::GraphSegmenter;
use lcec::sim::lidar::scan;
use lcec::sim::render::render_camera;
use lcec::sim::{simulate, LidarModel, SimParams};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

use crate::bench::{by_group, median};

#[derive(Args)]
pub struct RecalibrationArgs {
    /// Synthetic seeds per LiDAR model.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// The first synthetic seed.
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// LiDAR models.
    #[arg(long, value_delimiter = ',', default_value = "mid70,mid360,spin64")]
    pub models: Vec<LidarModel>,
    /// Drifts of the extrinsic in service from the truth, each `DEG/M`
    /// (rotation °, camera-centre shift m), in a random direction.
    #[arg(long, value_delimiter = ',', default_value = "0/0,0.5/0.03,1.5/0.1,3/0.2")]
    pub drifts: Vec<String>,
    /// Windows the calibration solves jointly (`[recalibration] frames`).
    #[arg(long, default_value_t = 3)]
    pub frames: usize,
    /// Windows the gate compares on (`[recalibration] validation_frames`).
    #[arg(long, default_value_t = 2)]
    pub validation_frames: usize,
    /// Seconds of points per window (`[lidar] calibration_window_s`).
    #[arg(long, default_value_t = 1.0)]
    pub window_s: f64,
}

/// What one drifted extrinsic came to.
struct Case {
    group: String,
    /// The drift's error and the error of what ended in service (geodesic °, e_t m).
    drifted: (f64, f64),
    in_service: (f64, f64),
    /// The same two as ε: the mean pixel distance between the scene's points
    /// projected by each and by the truth — what an overlay shows.
    drifted_px: f64,
    in_service_px: f64,
    /// The candidate's true error as d² under the covariance the gate
    /// bounded (`None`: no candidate, or an infinite covariance).
    candidate_d2: Option<f64>,
    outcome: Outcome,
}

enum Outcome {
    Accepted,
    Rejected(Rejection),
    /// The calibrator answered nothing (refused, or no correspondences).
    NoCandidate,
}

impl Outcome {
    /// The summary's column for this outcome.
    fn column(&self) -> usize {
        match self {
            Outcome::Accepted => 0,
            Outcome::NoCandidate => 1,
            Outcome::Rejected(Rejection::NotBetter { .. } | Rejection::SmallGain { .. } | Rejection::NothingScored) => {
                2
            }
            Outcome::Rejected(Rejection::RotationUncertainty { .. } | Rejection::TranslationUncertainty { .. }) => 3,
        }
    }
}

/// The longest window: as `bench accuracy`'s longest capture.
const MAX_WINDOW_S: f64 = 15.0;

/// An extrinsic that ended in service further from the truth than the
/// drifted one by more than this, in rotation (°) or translation (m),
/// counts as worse there.
const WORSE_BY_DEG: f64 = 0.1;
const WORSE_BY_M: f64 = 0.01;

/// `DEG/M` → (°, m).
fn parse_drift(text: &str) -> Result<(f64, f64)> {
    let (deg, m) = text.split_once('/').with_context(|| format!("--drifts: {text:?} is not DEG/M"))?;
    let parse =
        |v: &str| v.trim().parse::<f64>().with_context(|| format!("--drifts: {v:?} in {text:?} is not a number"));
    let (deg, m) = (parse(deg)?, parse(m)?);
    if !(deg >= 0.0 && m >= 0.0 && deg.is_finite() && m.is_finite()) {
        bail!("--drifts: {text:?} must be two non-negative numbers");
    }
    Ok((deg, m))
}

/// `count` windows of `window_s` of one standing rig's scene, one after the
/// other, each with its own picture (the same view, its own sensor noise).
fn windows(
    model: LidarModel,
    seed: u64,
    count: usize,
    window_s: f64,
) -> (Vec<(lcec::cloud::PointCloud, image::RgbImage)>, CameraModel, Extrinsic) {
    let first = simulate(&SimParams { seed, lidar: model, seconds: Some(window_s), ..SimParams::default() });
    let params = SimParams::default();
    let mut out = vec![(first.cloud, first.image)];
    for k in 1..count as u64 {
        let cloud = scan(&first.scene, model, k as f64 * window_s, window_s, &params.lidar_noise, seed ^ (k << 32));
        let image = render_camera(&first.scene, &first.camera, &first.truth, &params.render, seed ^ (k << 40));
        out.push((cloud, image));
    }
    (out, first.camera, first.truth)
}

pub fn recalibration(args: &RecalibrationArgs) -> Result<()> {
    let drifts: Vec<(f64, f64)> = args.drifts.iter().map(|d| parse_drift(d)).collect::<Result<_>>()?;
    if args.frames == 0 || args.validation_frames == 0 {
        bail!("--frames and --validation-frames must be at least 1");
    }
    if !(args.window_s > 0.0 && args.window_s <= MAX_WINDOW_S) {
        bail!("--window-s must be in (0, {MAX_WINDOW_S}] s, got {}", args.window_s);
    }
    let (drift_params, gate) = (DriftParams::default(), GateParams::default());
    let calibrator = Calibrator::new(recalibration_params(), Box::new(GraphSegmenter::default()));
    say!(
        "Standing rigs, {} calibration and {} validation windows of {} s each; gate: NID gain ≥ {}, 1σ ≤ {}° / {} m.",
        args.frames,
        args.validation_frames,
        args.window_s,
        gate.min_gain,
        gate.max_rotation_sigma_deg,
        gate.max_translation_sigma_m
    );
    say!("");
    say!("| model | scene | drift | drifted (geodesic / e_t) | candidate | gate | in service |");
    say!("|---|---|---|---|---|---|---|");
    let mut cases = Vec::new();
    for &model in &args.models {
        for seed in args.first_seed..args.first_seed + args.seeds {
            let (windows, camera, truth) = windows(model, seed, args.frames + args.validation_frames, args.window_s);
            let (solved, held_out) = windows.split_at(args.frames);
            let inputs: Vec<FrameInput<'_>> = solved.iter().map(|(c, i)| FrameInput::new(c, i, &camera)).collect();
            let validation: Vec<ValidationFrame> = held_out
                .iter()
                .map(|(cloud, image)| ValidationFrame {
                    image: MonitorImage::new(image, &camera, &drift_params),
                    cloud: cloud.clone(),
                })
                .collect();
            for &(deg, m) in &drifts {
                let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x9a7e);
                let service = perturb_randomly(&truth, deg, m, &mut rng);
                let error = |e: &Extrinsic| {
                    let e = extrinsic_errors(e, &truth);
                    (e.geodesic_deg, e.e_t_m)
                };
                // The outcome, the candidate, what ends in service and what the gate said of it.
                let (outcome, candidate, in_service, said, candidate_d2) = match calibrator.calibrate(&inputs, &service)
                {
                    Err(e) => (Outcome::NoCandidate, None, service, format!("no candidate: {e}"), None),
                    Ok(c) => {
                        let candidate = c.t_camera_lidar;
                        let bounded = c.local_covariance.unwrap_or(c.covariance);
                        let d2 = error_mahalanobis_squared(&candidate, &truth, &bounded);
                        match judge(&Candidate::computed(&c), &service, &validation, &drift_params, &gate).0 {
                            Verdict::Accept => (Outcome::Accepted, Some(candidate), candidate, "accepted".into(), d2),
                            Verdict::Reject(why) => {
                                let said = format!("rejected: {why}");
                                (Outcome::Rejected(why), Some(candidate), service, said, d2)
                            }
                        }
                    }
                };
                // No point in view would be as bad as it gets.
                let displacement = |e: &Extrinsic| {
                    projection_displacement(&camera, e, &truth, &windows[0].0.points).unwrap_or(f64::INFINITY)
                };
                let case = Case {
                    group: format!("{model}, drift {deg}° / {m} m"),
                    drifted: error(&service),
                    in_service: error(&in_service),
                    drifted_px: displacement(&service),
                    in_service_px: displacement(&in_service),
                    candidate_d2,
                    outcome,
                };
                let show = |(g, t): (f64, f64)| format!("{g:.3}° / {t:.3} m");
                say!(
                    "| {model} | seed {seed} | {deg}° / {m} m | {} | {} | {said} | {} |",
                    show(case.drifted),
                    candidate.map_or("—".into(), |c| show(error(&c))),
                    show(case.in_service)
                );
                cases.push(case);
            }
        }
    }
    summarise(&cases)
}

/// Per model and drift: what the gate did, how many extrinsics it made
/// worse, and the median error before and after.
fn summarise(cases: &[Case]) -> Result<()> {
    say!("");
    say!(
        "| model, drift | scenes | accepted | no candidate | rejected: not better | rejected: uncertainty | \
         ε worse | rotation worse (> {WORSE_BY_DEG}°) / translation worse (> {WORSE_BY_M} m) | \
         median drifted | median in service | median ε drifted / in service | \
         candidates inside the gate's 95 % ellipsoid, median d² (χ²₆: 5.3) |"
    );
    say!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (group, of) in by_group(cases, |c| &c.group) {
        let mut columns = [0usize; 4];
        of.iter().for_each(|c| columns[c.outcome.column()] += 1);
        let count = |worse: fn(&Case) -> bool| of.iter().filter(|c| worse(c)).count();
        let (worse_px, worse_deg, worse_m) = (
            count(|c| c.in_service_px > c.drifted_px),
            count(|c| c.in_service.0 > c.drifted.0 + WORSE_BY_DEG),
            count(|c| c.in_service.1 > c.drifted.1 + WORSE_BY_M),
        );
        let medians = |pick: fn(&Case) -> (f64, f64)| {
            let (g, t): (Vec<f64>, Vec<f64>) = of.iter().map(|c| pick(c)).unzip();
            format!("{:.3}° / {:.3} m", median(g), median(t))
        };
        let (drifted_px, in_service_px): (Vec<f64>, Vec<f64>) =
            of.iter().map(|c| (c.drifted_px, c.in_service_px)).unzip();
        let d2: Vec<f64> = of.iter().filter_map(|c| c.candidate_d2).collect();
        let inside = d2.iter().filter(|&&d| d <= CHI2_6DOF_95).count();
        say!(
            "| {group} | {} | {} | {} | {} | {} | {worse_px} | {worse_deg} / {worse_m} | {} | {} | {:.2} / {:.2} px | \
             {inside}/{}, {:.1} |",
            of.len(),
            columns[0],
            columns[1],
            columns[2],
            columns[3],
            medians(|c| c.drifted),
            medians(|c| c.in_service),
            median(drifted_px),
            median(in_service_px),
            d2.len(),
            median(d2)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drifts_are_read_as_degrees_and_metres_and_nonsense_is_refused() {
        assert_eq!(parse_drift("1.5/0.1").unwrap(), (1.5, 0.1));
        assert_eq!(parse_drift(" 0 / 0 ").unwrap(), (0.0, 0.0));
        for bad in ["1.5", "a/0.1", "1/-0.1", "inf/0", "1/0.1/2"] {
            let message = parse_drift(bad).unwrap_err().to_string();
            assert!(message.contains("--drifts"), "{bad}: {message}");
        }
    }
}
