//! `lcec bench drift`: the drift monitor's cost, detection delay and false alarms.
//!
//! One rig (a fixed synthetic mounting) drives through `--frames` different
//! synthetic scenes. Every frame is scored once at the true extrinsic and at each
//! perturbation; the sequential test then runs on those scores: the baseline is
//! learnt on the first `learn_frames` frames at the truth (at most half of them),
//! then the extrinsic jumps by the perturbation and the frames until
//! `degraded` are counted (10 Hz).
//! False alarms: the test runs over an hour of frames (36 000) resampled from the
//! truth scores of the frames after the learning window, which the baseline
//! never saw (resampling the learning frames too would test the baseline on
//! its own training data and count too few alarms) — once driving (a new
//! scene every frame) and once standing (`--dwell` frames on each scene
//! drawn, different LiDAR windows of it, as at a red light).

use anyhow::Result;
use clap::Args;
use lcec::drift::{
    monitor_samples, score_pair, DriftMonitor, DriftParams, DriftState, FrameScore, Leading, MonitorImage, RigPose,
    Skip, PROBE_AXES,
};
use lcec::metrics::perturb_in_lidar_frame;
use lcec::sim::lidar::{scan, LidarNoise};
use lcec::sim::{random_mounting, simulate, LidarModel, SimParams};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::time::Instant;

#[derive(Args)]
pub struct DriftArgs {
    /// Synthetic scenes the rig drives through (the first half, at most
    /// the monitor's learning frames, learn the baseline).
    #[arg(long, default_value_t = 120)]
    pub frames: u64,
    #[command(flatten)]
    pub synthetic: SyntheticRig,
    /// CUSUM slack k in σ [default: the monitor's].
    #[arg(long)]
    pub slack: Option<f64>,
    /// CUSUM level for `degraded` [default: the monitor's].
    #[arg(long)]
    pub degraded_at: Option<f64>,
    /// Frames a stop holds one scene for, in the false-alarm hour standing still.
    #[arg(long, default_value_t = 50)]
    pub dwell: usize,
    /// Scene-signature correlation from which a frame is the scene in view
    /// seen again [default: the monitor's; above 1 every frame is a new scene].
    #[arg(long)]
    pub same_scene_correlation: Option<f64>,
}

/// The synthetic rig the drift benches drive.
#[derive(Args)]
pub struct SyntheticRig {
    /// Seconds of points per frame (0.1 s ≈ 10 k Mid-70 returns).
    #[arg(long, default_value_t = 0.1)]
    pub seconds: f64,
    /// LiDAR model of the rig.
    #[arg(long, default_value = "mid70")]
    pub lidar: LidarModel,
    /// Seed of the rig's mounting.
    #[arg(long, default_value_t = 7)]
    pub rig: u64,
}

/// The drifts both benches apply: name, yaw/pitch/roll (°), shift (m), in the LiDAR frame.
pub(crate) const PERTURBATIONS: [(&str, [f64; 3], [f64; 3]); 7] = [
    ("0.25° yaw", [0.25, 0.0, 0.0], [0.0; 3]),
    ("0.5° pitch", [0.0, 0.5, 0.0], [0.0; 3]),
    ("1° roll", [0.0, 0.0, 1.0], [0.0; 3]),
    ("2° yaw", [2.0, 0.0, 0.0], [0.0; 3]),
    ("2 cm lateral (y)", [0.0; 3], [0.0, 0.02, 0.0]),
    ("5 cm vertical (z)", [0.0; 3], [0.0, 0.0, 0.05]),
    ("10 cm forward (x)", [0.0; 3], [0.10, 0.0, 0.0]),
];

/// Frames after the jump within which a detection counts (3 s at 10 Hz).
pub(crate) const HORIZON: usize = 30;
pub(crate) const FRAMES_PER_HOUR: usize = 36_000;
/// LiDAR windows scored per held-out scene for the stops (0.1 s apart), cycled through a stop.
const STOP_WINDOWS: usize = 10;

pub fn drift(args: &DriftArgs) -> Result<()> {
    let defaults = DriftParams::default();
    let params = DriftParams {
        cusum_slack: args.slack.unwrap_or(defaults.cusum_slack),
        degraded_at: args.degraded_at.unwrap_or(defaults.degraded_at),
        same_scene_correlation: args.same_scene_correlation.unwrap_or(defaults.same_scene_correlation),
        ..defaults
    };
    let learn = params.learn_frames.min(args.frames as usize / 2);
    say!("CUSUM slack {} σ, degraded at {}", params.cusum_slack, params.degraded_at);
    let mounting = random_mounting(args.synthetic.rig);
    let drifted = PERTURBATIONS.map(|(_, ypr, shift)| perturb_in_lidar_frame(&mounting, ypr, shift));
    let single = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let mut truth_scores = Vec::new();
    // Per held-out scene, the scores of its other LiDAR windows (the first is in `truth_scores` and
    // `perturbed_scores`) at the truth and at each perturbation.
    let mut stop_scores = Vec::new();
    let mut perturbed_scores = vec![Vec::new(); PERTURBATIONS.len()];
    let (mut prepare_ms, mut score_ms, mut points) = (Vec::new(), Vec::new(), Vec::new());
    for scene in 0..args.frames {
        let frame = simulate(&SimParams {
            seed: 1_000 + scene,
            lidar: args.synthetic.lidar,
            seconds: Some(args.synthetic.seconds),
            extrinsic: Some(mounting),
            ..SimParams::default()
        });
        single.install(|| {
            let start = Instant::now();
            let image = MonitorImage::new(&frame.image, &frame.camera, &params);
            let samples = monitor_samples(&frame.cloud, &frame.camera, &mounting, &params);
            prepare_ms.push(start.elapsed().as_secs_f64() * 1e3);
            let start = Instant::now();
            let at_truth = score_pair(&image, &samples, &mounting, &params);
            score_ms.push(start.elapsed().as_secs_f64() * 1e3);
            points.push(frame.cloud.len());
            truth_scores.push(at_truth);
            // The monitor takes its samples around the extrinsic in service: here the drifted one.
            for (scores, in_service) in perturbed_scores.iter_mut().zip(&drifted) {
                let samples = monitor_samples(&frame.cloud, &frame.camera, in_service, &params);
                scores.push(score_pair(&image, &samples, in_service, &params));
            }
            if scene as usize >= learn {
                // Per extrinsic in service (the truth, then each perturbation), its other windows.
                let mut windows = vec![Vec::new(); 1 + PERTURBATIONS.len()];
                for window in 1..STOP_WINDOWS {
                    let start_s = window as f64 * args.synthetic.seconds;
                    let cloud = scan(
                        &frame.scene,
                        args.synthetic.lidar,
                        start_s,
                        args.synthetic.seconds,
                        &LidarNoise::default(),
                        1_000 + scene,
                    );
                    for (scores, in_service) in windows.iter_mut().zip(std::iter::once(&mounting).chain(&drifted)) {
                        let samples = monitor_samples(&cloud, &frame.camera, in_service, &params);
                        scores.push(score_pair(&image, &samples, in_service, &params));
                    }
                }
                stop_scores.push(windows);
            }
        });
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    say!(
        "drift score, one core, {} frames of {:.0} k points: prepare (grey image + samples) {:.1} ms, score ({} NID) {:.1} ms (medians)",
        args.frames,
        points.iter().sum::<usize>() as f64 / points.len().max(1) as f64 / 1e3,
        median(&mut prepare_ms),
        1 + 2 * PROBE_AXES,
        median(&mut score_ms)
    );
    // Every trial and every restart after a false alarm starts from this
    // monitor: a sequential test is a function of the scores it has seen.
    let (learnt, learning_alarms) =
        learn_baseline(DriftParams { learn_frames: learn, ..params }, truth_scores[..learn].iter().map(unplaced));
    if !learnt.baseline().1 {
        say!("the rig's baseline was not learnt from {learn} frames seen four times: the prior's was used");
    }
    if learning_alarms > 0 {
        say!("{learning_alarms} false alarms while learning the baseline (each cleared the evidence, as in `lcecd`)");
    }
    say!("");
    say!("| drift (after {learn} frames learning the baseline) | detected in 1 frame | median delay | detected within 3 s | standing: within 3 s |");
    say!("|---|---|---|---|---|");
    // The scene `held` of the held-out ones, its `window`-th LiDAR window, under the truth (0) or perturbation k + 1.
    let stop_score = |extrinsic: usize, held: usize, window: usize| match (window % STOP_WINDOWS, extrinsic) {
        (0, 0) => &truth_scores[learn + held],
        (0, k) => &perturbed_scores[k - 1][learn + held],
        (window, k) => &stop_scores[held][k][window - 1],
    };
    for (k, ((name, ..), scores)) in PERTURBATIONS.iter().zip(&perturbed_scores).enumerate() {
        // Each frame after the learning window starts one trial: the drift begins there.
        let (mut delays, mut first_frame, mut trials) = (Vec::new(), 0, 0);
        for start in learn..scores.len() {
            let mut monitor = learnt.clone();
            trials += 1;
            let delay = (0..HORIZON)
                .map(|k| scores[(start + k - learn) % (scores.len() - learn) + learn].as_ref())
                .position(|score| monitor.observe(score) == DriftState::Degraded);
            if let Some(delay) = delay {
                first_frame += usize::from(delay == 0);
                delays.push((delay + 1) as f64 * 100.0);
            }
        }
        let detected = delays.len();
        let median_delay = if delays.is_empty() { "—".to_string() } else { format!("{:.0} ms", median(&mut delays)) };
        // Standing: the drift is there from the first frame of a stop on each held-out scene.
        let standing = (0..stop_scores.len())
            .filter(|&held| {
                let mut monitor = learnt.clone();
                (0..HORIZON)
                    .any(|frame| monitor.observe(stop_score(k + 1, held, frame).as_ref()) == DriftState::Degraded)
            })
            .count();
        say!(
            "| {name} | {:.0} % | {median_delay} | {:.0} % | {:.0} % |",
            100.0 * first_frame as f64 / trials as f64,
            100.0 * detected as f64 / trials as f64,
            100.0 * standing as f64 / stop_scores.len().max(1) as f64
        );
    }
    let held_out = truth_scores.len() - learn;
    let mut rng = Pcg64Mcg::seed_from_u64(args.synthetic.rig);
    let driving = false_alarms(&learnt, || unplaced(&truth_scores[rng.random_range(learn..truth_scores.len())]));
    let mut rng = Pcg64Mcg::seed_from_u64(args.synthetic.rig);
    let (mut scene, mut frame) = (0, 0);
    let standing = false_alarms(&learnt, || {
        if frame % args.dwell.max(1) == 0 {
            scene = rng.random_range(0..held_out);
        }
        frame += 1;
        unplaced(stop_score(0, scene, frame))
    });
    say!("");
    say!(
        "false alarms on the correct extrinsic: {} per hour at 10 Hz driving ({FRAMES_PER_HOUR} frames resampled from the {held_out} not learnt from; {} skipped as uninformative; {}), {} standing ({}-frame stops on one of them, {STOP_WINDOWS} LiDAR windows each)",
        driving.alarms.len(),
        driving.skipped,
        by_axis(&driving.alarms),
        standing.alarms.len(),
        args.dwell
    );
    Ok(())
}

/// Which probe axes and sides led at the alarms, most often first: "yaw + 3,
/// camera y − 1", or "none".
pub(crate) fn by_axis(alarms: &[Leading]) -> String {
    let mut counts: Vec<(Leading, usize)> = Vec::new();
    for leading in alarms {
        match counts.iter_mut().find(|(l, _)| l == leading) {
            Some((_, n)) => *n += 1,
            None => counts.push((*leading, 1)),
        }
    }
    if counts.is_empty() {
        return "none".to_string();
    }
    counts.sort_by_key(|&(l, n)| (std::cmp::Reverse(n), l.axis, !l.towards_plus));
    counts.iter().map(|(l, n)| format!("{l} {n}")).collect::<Vec<_>>().join(", ")
}

/// A monitor that has learnt its baseline from `frames` in order, seen over
/// again at most four times (with the prior's if that was not enough: see
/// `baseline().1`), and the alarms it raised while learning. As in the
/// daemon, frames that look drifted under the prior teach the baseline
/// nothing, so learning may go on past the frames the baseline takes, and
/// an alarm clears the evidence and learning goes on (the daemon's gate
/// rejects a recalibration at the truth, and `lcecd` clears the evidence).
pub(crate) fn learn_baseline<'a>(
    params: DriftParams,
    frames: impl Iterator<Item = Observed<'a>> + Clone,
) -> (DriftMonitor, usize) {
    let mut monitor = DriftMonitor::new(params);
    let seen = frames.clone().count();
    let mut alarms = 0;
    for (score, pose) in frames.cycle().take(4 * seen) {
        if monitor.baseline().1 {
            break;
        }
        if monitor.observe_at(score.as_ref(), pose) == DriftState::Degraded {
            alarms += 1;
            monitor.clear_evidence();
        }
    }
    (monitor, alarms)
}

/// A frame's score and the rig's position when it was taken, where
/// odometry measured it (`DriftMonitor::observe_at`).
pub(crate) type Observed<'a> = (&'a Result<FrameScore, Skip>, Option<RigPose>);

/// A frame whose position is not known: its sighting ends by signature.
pub(crate) fn unplaced(score: &Result<FrameScore, Skip>) -> Observed<'_> {
    (score, None)
}

/// An hour of frames through a monitor.
pub(crate) struct Hour {
    /// Where the evidence lay at each alarm ([`DriftMonitor::leading`]).
    pub alarms: Vec<Leading>,
    /// Frames skipped as uninformative.
    pub skipped: usize,
}

/// Alarms (and skipped frames) over an hour of frames drawn by `next`; the
/// monitor starts again from `learnt` after each alarm.
pub(crate) fn false_alarms<'a>(learnt: &DriftMonitor, mut next: impl FnMut() -> Observed<'a>) -> Hour {
    let mut monitor = learnt.clone();
    let mut hour = Hour { alarms: Vec::new(), skipped: 0 };
    for _ in 0..FRAMES_PER_HOUR {
        let (score, pose) = next();
        hour.skipped += usize::from(score.is_err());
        if monitor.observe_at(score.as_ref(), pose) == DriftState::Degraded {
            // Degraded means evidence, so an axis leads.
            hour.alarms.extend(monitor.leading());
            monitor = learnt.clone();
        }
    }
    hour
}
