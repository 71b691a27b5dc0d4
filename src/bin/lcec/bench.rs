//! `lcec bench`: accuracy over synthetic and real scenes, and calibration speed.
//! Benchmarks, not tests: they print measured tables for the README.

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use lcec::calibrate::{CalibrateParams, CalibrationError, Calibrator, FrameInput};
use lcec::capture_velocity::{measured_velocity, refined_velocity, CaptureVelocityParams};
use lcec::cloud::PointCloud;
use lcec::deskew::{deskew, RigVelocity};
use lcec::follow::{append_placed, cut_into_windows, MergedWindow, RigFollower};
use lcec::geometry::{canonical_extrinsic, Extrinsic};
use lcec::io::datasets::{self, LabelledFrame};
use lcec::metrics::{
    error_mahalanobis_squared, extrinsic_errors, perturb_randomly, projection_displacement, CHI2_6DOF_95,
};
use lcec::odometry::OdometryParams;
use lcec::segment::GraphSegmenter;
use lcec::sim::lidar::scan_driving;
use lcec::sim::{simulate, LidarModel, SimFrame, SimParams};
use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchKind,
}

#[derive(Subcommand)]
pub enum BenchKind {
    /// Calibration error per scene: synthetic suites from the canonical pose and
    /// real frames from a perturbed reference.
    Accuracy(AccuracyArgs),
    /// Wall time of one calibration (one frame pair, 1200×800, ~400 k points).
    Speed(SpeedArgs),
    /// Livox packet decode throughput (SDK1 type 2, SDK2 type 1), points/s on one core.
    Decode(DecodeArgs),
    /// Drift monitor: score cost, detection delay per perturbation, false alarms per hour.
    Drift(crate::bench_drift::DriftArgs),
    /// Drift monitor's sightings: how far the rig must drive before a scene's
    /// own offset is new again, against what the scene signature says.
    Sightings(crate::bench_sightings::SightingsArgs),
    /// Score landscapes around the reference: where NID, the edge score, the
    /// segment consistency and the judge put their minimum when no search is involved.
    Landscape(crate::bench_landscape::LandscapeArgs),
    /// Recalibration through `lcecd`'s safety gate: from a drifted extrinsic,
    /// what the gate lets into service and how often that is worse.
    Recalibration(crate::bench_recalibration::RecalibrationArgs),
    /// SAM automatic mask generator: time per 1200×800 image for several grids.
    #[cfg(feature = "sam")]
    Sam(crate::bench_sam::SamBenchArgs),
}

#[derive(Args)]
pub struct DecodeArgs {
    /// Packets decoded per measurement.
    #[arg(long, default_value_t = 200_000)]
    pub packets: usize,
}

#[derive(Args)]
pub struct AccuracyArgs {
    /// Synthetic seeds per LiDAR model (0 skips the synthetic suite).
    #[arg(long, default_value_t = 20)]
    pub seeds: u64,
    /// The first synthetic seed (seeds `first-seed .. first-seed + seeds`),
    /// to check a choice made on the first seeds on ones it never saw.
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// LiDAR models of the synthetic suite.
    #[arg(long, value_delimiter = ',', default_value = "mid70,mid360,spin64")]
    pub models: Vec<LidarModel>,
    /// A `data/real/`-style folder of real frames [default: ../shared/data/real if present].
    #[arg(long)]
    pub real: Option<PathBuf>,
    /// Skip the real frames.
    #[arg(long)]
    pub no_real: bool,
    /// The synthetic rigs drive forward at this speed while they scan (m/s;
    /// `lcec sim --speed`), the picture at the window's centre.
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
    /// Seconds of points per synthetic capture, at most 15 [default: the
    /// suite's: 1 s of Mid-70, 3 s of Mid-360, one spin64 revolution; for a
    /// driving rig at most 10 m of travel].
    #[arg(long)]
    pub seconds: Option<f64>,
    /// How a driving rig's clouds are deskewed before calibrating: not at
    /// all, by the true velocity, by the velocity measured from the capture
    /// itself (`lcec::capture_velocity`), or as `lcecd` follows the rig: the
    /// capture cut into 0.1 s pairs, each deskewed and placed by the
    /// streaming odometry (`lcec::follow`), or the whole capture deskewed by
    /// the velocity the joint stage of `lcec::capture_velocity` refines
    /// the streaming odometry's to; or as `lcecd` calibrates such a window,
    /// whichever of the two its pairs agree on better and whose turn
    /// follows the odometry's (`lcec::follow::MergedWindow`).
    #[arg(long, value_enum, default_value_t = DeskewBy::Truth)]
    pub deskew: DeskewBy,
    /// Voxel edge (m) of the streaming odometry of `--deskew streaming` and
    /// `streaming-joint` [default: `lcecd`'s].
    #[arg(long)]
    pub odometry_voxel: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DeskewBy {
    None,
    Truth,
    Odometry,
    Streaming,
    StreamingJoint,
    Lcecd,
}

/// A synthetic capture's cloud, deskewed as `by` says into the picture's
/// instant (the window's centre; `None`: the cloud as measured); why not,
/// where the odometry cannot measure it.
fn deskewed_capture(
    frame: &SimFrame,
    sim: &SimParams,
    by: DeskewBy,
    odometry: &OdometryParams,
) -> Result<Option<PointCloud>, String> {
    let seconds = sim.capture_seconds();
    let velocity = match by {
        DeskewBy::None => return Ok(None),
        DeskewBy::Truth => RigVelocity { linear: Vector3::new(sim.speed_mps, 0.0, 0.0), angular: Vector3::zeros() },
        DeskewBy::Odometry => measured_velocity(&frame.cloud, &CaptureVelocityParams::default())
            .map_err(|e| format!("no velocity measured: {e}"))?,
        DeskewBy::Streaming => return streamed(frame, sim, odometry).map(|(cloud, _)| Some(cloud)),
        DeskewBy::Lcecd => return merged_as_lcecd(frame, sim, odometry).map(Some),
        DeskewBy::StreamingJoint => {
            let (placed, streaming) = streamed(frame, sim, odometry)?;
            // Where the joint stage cannot measure (a spinning LiDAR's one revolution has
            // no second window to pair with), the pairs as placed, as `lcecd`'s worker
            // takes them (`MergedWindow::deskewed_else_placed`).
            match refined_velocity(&frame.cloud, streaming, &CaptureVelocityParams::default()) {
                Ok(velocity) => velocity,
                Err(_) => return Ok(Some(placed)),
            }
        }
    };
    deskew(&frame.cloud, &velocity, seconds / 2.0).map(Some).map_err(|e| e.to_string())
}

/// `lcecd`'s pair period, into which `--deskew streaming` cuts a capture.
const PAIR_S: f64 = 0.1;
/// Pairs the rig drives before the capture, so that its odometry is under
/// way (a velocity measured) when the capture's first pair comes, as in a
/// daemon that has followed the rig since it started.
const LEAD_IN_PAIRS: usize = 3;
/// The lead-in's length (s).
const LEAD_IN_S: f64 = LEAD_IN_PAIRS as f64 * PAIR_S;

/// `frame`'s capture as `lcecd` would merge it into one calibration window
/// while driving ([`RigFollower`]): cut into pairs of [`PAIR_S`], each timed
/// from its centre, deskewed by the velocity the odometry measured between
/// the pairs before, and registered; then each registered pair placed by its
/// pose into the LiDAR frame of the picture's instant, the capture's middle
/// (between the poses of the two registered pairs nearest it, by the motion
/// between them, which is also returned; from a capture of one pair, by the
/// velocity the follower measured up to it). The daemon places a window's
/// pairs in its first pair's frame, whose picture it calibrates against;
/// the bench's picture is at the capture's middle, so the pairs lie at most
/// half a capture from it instead of a whole one. The follower is first led
/// in over [`LEAD_IN_PAIRS`] pairs the rig drove just before (scanned from
/// the same scene, not merged). A pair the odometry lost is passed over, as
/// the daemon passes it over.
fn streamed(frame: &SimFrame, sim: &SimParams, odometry: &OdometryParams) -> Result<(PointCloud, RigVelocity), String> {
    let picture_s = sim.capture_seconds() / 2.0;
    let (mut follower, pairs) = led_in(frame, sim, odometry, 0.0);
    let followed: Vec<_> = pairs
        .into_iter()
        .filter_map(|StreamedPair { centre_s, centre_ns, mut measured }| {
            follower.follow(&mut measured, centre_ns, 0.0).map(|motion| (centre_s, measured, motion.pose))
        })
        .collect();
    let mut nearest: Vec<&(f64, PointCloud, Isometry3<f64>)> = followed.iter().collect();
    nearest.sort_by(|a, b| (a.0 - picture_s).abs().total_cmp(&(b.0 - picture_s).abs()));
    let (picture, between) = match nearest[..] {
        [first, second, ..] => {
            let ((at_a, _, a), (at_b, _, b)) = if first.0 < second.0 { (first, second) } else { (second, first) };
            let between =
                RigVelocity::from_motion(&(a.inverse() * b), at_b - at_a).ok_or("two pairs at one instant")?;
            (a * between.pose_after(picture_s - at_a), between)
        }
        // A capture of one pair (a spinning LiDAR's revolution): the velocity
        // the follower measured from the lead-in to it.
        [(at, _, pose)] => {
            let velocity = follower.velocity().ok_or("the streaming odometry measured no velocity")?;
            (pose * velocity.pose_after(picture_s - at), velocity)
        }
        [] => return Err("the streaming odometry registered none of the capture's pairs".into()),
    };
    let mut merged = PointCloud { intensity: frame.cloud.intensity.as_ref().map(|_| Vec::new()), ..Default::default() };
    for (_, pair, pose) in &followed {
        append_placed(&mut merged, pair, &(picture.inverse() * pose));
    }
    Ok((merged, between))
}

/// One of a capture's pairs as `lcecd` receives it: its centre on the
/// capture's time axis (s) and on the sensor's clock (ns), and its points
/// as measured, timed from that centre.
struct StreamedPair {
    centre_s: f64,
    centre_ns: u64,
    measured: PointCloud,
}

/// A follower led in over [`LEAD_IN_PAIRS`] pairs the rig drove just before
/// `frame`'s capture (scanned from the same scene), and the capture cut into
/// the pairs that follow them, the first starting `first_s` into it (the
/// lead-in's last pair takes the capture's points before).
fn led_in(
    frame: &SimFrame,
    sim: &SimParams,
    odometry: &OdometryParams,
    first_s: f64,
) -> (RigFollower, Vec<StreamedPair>) {
    let behind = frame.scene.driven(-sim.speed_mps * LEAD_IN_S);
    let mut drive =
        scan_driving(&behind, sim.lidar, 0.0, LEAD_IN_S, &sim.lidar_noise, sim.seed ^ 0x1ead, sim.speed_mps);
    drive.time.iter_mut().flatten().for_each(|t| *t -= LEAD_IN_S);
    // The lead-in and the capture on one time axis, as one drive.
    drive.extend_from(&frame.cloud);
    // Whole pairs only; the nudge keeps 1.0 / 0.1 (9.999…) at ten.
    let pairs = ((sim.capture_seconds() - first_s) / PAIR_S + 1e-9).floor() as usize;
    let mut streamed = cut_into_windows(&drive, first_s - LEAD_IN_S, PAIR_S, LEAD_IN_PAIRS + pairs).into_iter().map(
        |(start_s, mut measured)| {
            let centre_s = start_s + PAIR_S / 2.0;
            measured.time.iter_mut().flatten().for_each(|t| *t -= centre_s);
            let centre_ns = ((centre_s + LEAD_IN_S) * 1e9).round() as u64;
            StreamedPair { centre_s, centre_ns, measured }
        },
    );
    let mut follower = RigFollower::new(*odometry);
    for mut pair in streamed.by_ref().take(LEAD_IN_PAIRS) {
        follower.follow(&mut pair.measured, pair.centre_ns, 0.0);
    }
    (follower, streamed.collect())
}

/// `frame`'s capture as `lcecd` calibrates a window merged while driving
/// ([`MergedWindow::deskewed_else_placed`]): the pairs followed as the
/// daemon follows them, the one centred on the picture (the capture's
/// middle) beginning the window, the others merged into it by their poses
/// (passed over where the odometry lost them); then deskewed as one
/// capture by the velocity refined over it, where its pairs agree on that
/// better and its turn follows the odometry's, else as placed. The daemon's window runs on from its first
/// pair, whose picture it calibrates against; here the pairs lie on both
/// sides of it, as in [`streamed`].
fn merged_as_lcecd(frame: &SimFrame, sim: &SimParams, odometry: &OdometryParams) -> Result<PointCloud, String> {
    // The pairs cut so that one is centred on the picture, as `lcecd`'s
    // synchronisation pairs a window with the frame nearest its centre.
    let picture_s = sim.capture_seconds() / 2.0;
    let first_s = (picture_s - PAIR_S / 2.0).rem_euclid(PAIR_S);
    let (mut follower, pairs) = led_in(frame, sim, odometry, first_s);
    let nearest = ((picture_s - first_s) / PAIR_S).floor() as usize;
    if nearest >= pairs.len() {
        return Err("a capture too short for a pair at its middle".into());
    }
    // Each pair followed, with its pose, as measured, and the velocity measured at it.
    let followed: Vec<_> = pairs
        .into_iter()
        .map(|pair| {
            let mut placed = pair.measured.clone();
            let pose = follower.follow(&mut placed, pair.centre_ns, 0.0).map(|motion| motion.pose);
            (pair, placed, pose, follower.velocity())
        })
        .collect();
    let (first, placed, pose, velocity) = &followed[nearest];
    let first_pose = pose.ok_or("the streaming odometry lost the pair at the picture")?;
    let mut window = MergedWindow::begin(placed.clone(), Some(&first.measured), *velocity, first.centre_ns, 0.0);
    for (k, (pair, placed, pose, _)) in followed.iter().enumerate() {
        let Some(pose) = pose.filter(|_| k != nearest) else { continue };
        window.add(placed, &(first_pose.inverse() * pose), Some(&pair.measured), pair.centre_ns);
    }
    Ok(window.deskewed_else_placed(&CaptureVelocityParams::default()).0)
}

#[derive(Args)]
pub struct SpeedArgs {
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Seconds of Mid-70 points (5.5 s ≈ 400 k points).
    #[arg(long, default_value_t = 5.5)]
    pub seconds: f64,
}

pub fn run(args: &BenchArgs) -> Result<()> {
    match &args.what {
        BenchKind::Accuracy(a) => accuracy(a),
        BenchKind::Speed(s) => speed(s),
        BenchKind::Decode(d) => decode(d),
        BenchKind::Drift(d) => crate::bench_drift::drift(d),
        BenchKind::Sightings(s) => crate::bench_sightings::sightings(s),
        BenchKind::Landscape(l) => crate::bench_landscape::landscape(l),
        BenchKind::Recalibration(r) => crate::bench_recalibration::recalibration(r),
        #[cfg(feature = "sam")]
        BenchKind::Sam(s) => crate::bench_sam::sam(s),
    }
}

/// The real frames start from their reference perturbed by this much.
const REAL_PERTURBATION_DEG: f64 = 3.0;
const REAL_PERTURBATION_M: f64 = 0.15;
/// Starts per rig of cameras in the real suite.
const RIG_STARTS: u64 = 4;

/// The longest `--seconds` of a synthetic capture: enough for the dense
/// accumulated clouds the calibration must handle (15 s of Mid-70 are about
/// 1.05 M returns, of Mid-360 1.2 M), few enough to simulate in seconds.
const MAX_SUITE_SECONDS: f64 = 15.0;

/// Accumulation used for each model in the synthetic suite: 1 s of Livox
/// Mid-70, 3 s of Mid-360 (its 360° spreads points thin in the camera's view),
/// one revolution of the spinning LiDAR — and, for a rig driving at
/// `speed_mps`, no longer than it takes to drive [`MAX_SUITE_DRIVE_M`].
fn suite_seconds(model: LidarModel, speed_mps: f64) -> f64 {
    let standing: f64 = match model {
        LidarModel::Mid70 => 1.0,
        LidarModel::Mid360 => 3.0,
        LidarModel::Spin64 => 0.1,
    };
    if speed_mps > 0.0 {
        standing.min(MAX_SUITE_DRIVE_M / speed_mps)
    } else {
        standing
    }
}

/// The farthest a suite's capture drives (m): the Mid-70's second at
/// 10 m/s. A Mid-360's 3 s at 10 m/s would drive 30 m, out of the simulated
/// courtyard through where its front wall stands (22–32 m ahead; the road
/// clears it), and a capture spread over 30 m is not one a calibration is
/// built for.
const MAX_SUITE_DRIVE_M: f64 = 10.0;

struct Row {
    group: String,
    name: String,
    start_geodesic: f64,
    start_e_t: f64,
    outcome: Result<Answer, Refused>,
    seconds: f64,
}

/// Why no result was returned, and what the search had found when the
/// guard refused it.
struct Refused {
    message: String,
    /// The refused candidate's geodesic error (°) and e_t (m).
    candidate: Option<(f64, f64)>,
}

/// Within 1° and 0.1 m: the accuracy every table of this bench counts.
fn is_within(geodesic_deg: f64, e_t_m: f64) -> bool {
    geodesic_deg <= 1.0 && e_t_m <= 0.1
}

/// The errors of a returned result.
struct Answer {
    geodesic_deg: f64,
    e_r_deg: f64,
    e_t_m: f64,
    epsilon_px: Option<f64>,
    /// The true error's squared Mahalanobis distance under the reported
    /// covariance (`None`: no uncertainty reported).
    error_d2: Option<f64>,
}

/// One calibration case: a frame pair (or several of one rig, solved
/// jointly), its reference and where to start.
struct Scene<'a> {
    frames: Vec<FrameInput<'a>>,
    truth: &'a Extrinsic,
    start: Extrinsic,
}

fn run_scene(group: &str, name: String, scene: &Scene<'_>, params: &CalibrateParams) -> Row {
    let (truth, start) = (scene.truth, &scene.start);
    let (cloud, camera) = (scene.frames[0].cloud, scene.frames[0].camera);
    let before = extrinsic_errors(start, truth);
    let started = Instant::now();
    let calibrator = Calibrator::new(*params, Box::new(GraphSegmenter::default()));
    let result = calibrator.calibrate(&scene.frames, start);
    let seconds = started.elapsed().as_secs_f64();
    let outcome = result
        .map(|c| {
            let e = extrinsic_errors(&c.t_camera_lidar, truth);
            Answer {
                geodesic_deg: e.geodesic_deg,
                e_r_deg: e.e_r_deg,
                e_t_m: e.e_t_m,
                epsilon_px: projection_displacement(camera, &c.t_camera_lidar, truth, &cloud.points),
                error_d2: error_mahalanobis_squared(&c.t_camera_lidar, truth, &c.covariance),
            }
        })
        .map_err(|e| Refused {
            message: e.to_string(),
            candidate: match e {
                CalibrationError::Refused { candidate, .. } => {
                    let e = extrinsic_errors(&candidate, truth);
                    Some((e.geodesic_deg, e.e_t_m))
                }
                _ => None,
            },
        });
    Row { group: group.into(), name, start_geodesic: before.geodesic_deg, start_e_t: before.e_t_m, outcome, seconds }
}

fn print_row(row: &Row) -> Result<()> {
    match &row.outcome {
        Ok(a) => say!(
            "| {} | {} | {:.2}° / {:.3} m | {:.3} | {:.3} | {:.4} | {} | {:.2} |",
            row.group,
            row.name,
            row.start_geodesic,
            row.start_e_t,
            a.geodesic_deg,
            a.e_r_deg,
            a.e_t_m,
            a.epsilon_px.map_or("–".into(), |e| format!("{e:.2}")),
            row.seconds
        ),
        Err(refused) => say!(
            "| {} | {} | {:.2}° / {:.3} m | refused{}: {} | | | | {:.2} |",
            row.group,
            row.name,
            row.start_geodesic,
            row.start_e_t,
            refused.candidate.map_or(String::new(), |(g, t)| format!(" (found {g:.2}° / {t:.3} m)")),
            refused.message.chars().take(90).collect::<String>(),
            row.seconds
        ),
    }
    Ok(())
}

pub fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// `items` by group, groups in the order they first appear.
pub fn by_group<'a, T>(items: &'a [T], group: impl Fn(&'a T) -> &'a str) -> Vec<(&'a str, Vec<&'a T>)> {
    let mut groups: Vec<(&str, Vec<&T>)> = Vec::new();
    for item in items {
        let name = group(item);
        match groups.iter_mut().find(|(g, _)| *g == name) {
            Some((_, members)) => members.push(item),
            None => groups.push((name, vec![item])),
        }
    }
    groups
}

fn summarise(rows: &[Row]) -> Result<()> {
    say!("");
    say!("| group | scenes | solved | median geodesic | median e_r | median e_t | within 1° & 0.1 m | median time |");
    say!("|---|---|---|---|---|---|---|---|");
    for (group, of) in by_group(rows, |r| &r.group) {
        let solved: Vec<&Answer> = of.iter().filter_map(|r| r.outcome.as_ref().ok()).collect();
        let within = solved.iter().filter(|a| is_within(a.geodesic_deg, a.e_t_m)).count();
        // Refused scenes count as misses in the medians: the value is +∞.
        let with_misses = |f: fn(&Answer) -> f64| {
            median(of.iter().map(|r| r.outcome.as_ref().ok().map_or(f64::INFINITY, f)).collect())
        };
        say!(
            "| {group} | {} | {} | {:.3}° | {:.3}° | {:.4} m | {}/{} ({:.0} %) | {:.2} s |",
            of.len(),
            solved.len(),
            with_misses(|a| a.geodesic_deg),
            with_misses(|a| a.e_r_deg),
            with_misses(|a| a.e_t_m),
            within,
            of.len(),
            100.0 * within as f64 / of.len().max(1) as f64,
            median(of.iter().map(|r| r.seconds).collect())
        );
    }
    summarise_guard(rows)?;
    summarise_uncertainty(rows)
}

/// How well the guard tells good answers from bad: per group, the answers
/// it let through that miss 1° / 0.1 m, and the candidates it refused that
/// were within.
fn summarise_guard(rows: &[Row]) -> Result<()> {
    say!("");
    say!("| group | returned: within / outside | refused with a candidate: within / outside | no candidate |");
    say!("|---|---|---|---|");
    for (group, of) in by_group(rows, |r| &r.group) {
        let (mut returned, mut refused, mut none) = ([0; 2], [0; 2], 0);
        for row in of {
            match &row.outcome {
                Ok(a) => returned[usize::from(!is_within(a.geodesic_deg, a.e_t_m))] += 1,
                Err(Refused { candidate: Some((g, t)), .. }) => refused[usize::from(!is_within(*g, *t))] += 1,
                Err(_) => none += 1,
            }
        }
        say!("| {group} | {} / {} | {} / {} | {none} |", returned[0], returned[1], refused[0], refused[1]);
    }
    Ok(())
}

/// Does the reported covariance describe the error? Per group: how many
/// answers (of those that report one) have their true error inside the 95 %
/// ellipsoid, and the median squared Mahalanobis distance (5.35, the median
/// of χ² with 6 degrees of freedom, when right).
fn summarise_uncertainty(rows: &[Row]) -> Result<()> {
    say!("");
    say!("| group | answers with an uncertainty | true error inside the reported 95 % ellipsoid | median d² (χ²₆: 5.3) |");
    say!("|---|---|---|---|");
    for (group, of) in by_group(rows, |r| &r.group) {
        let d2: Vec<f64> = of.iter().filter_map(|r| r.outcome.as_ref().ok()?.error_d2).collect();
        let (answers, inside) = (d2.len(), d2.iter().filter(|&&d| d <= CHI2_6DOF_95).count());
        say!("| {group} | {answers} | {inside}/{answers} | {:.1} |", median(d2));
    }
    Ok(())
}

fn accuracy(args: &AccuracyArgs) -> Result<()> {
    crate::sim::check_speed(args.speed)?;
    if let Some(seconds) = args.seconds {
        anyhow::ensure!(
            seconds > 0.0 && seconds <= MAX_SUITE_SECONDS,
            "--seconds must be in (0, {MAX_SUITE_SECONDS}] s, got {seconds}"
        );
    }
    say!("| group | scene | start (geodesic / e_t) | geodesic ° | e_r ° | e_t m | ε px | time s |");
    say!("|---|---|---|---|---|---|---|---|");
    // A rig standing still has nothing to deskew.
    let deskew_by = if args.speed == 0.0 { DeskewBy::None } else { args.deskew };
    let mut odometry = OdometryParams::default();
    if let Some(voxel_m) = args.odometry_voxel {
        anyhow::ensure!(
            voxel_m.is_finite() && voxel_m > 0.0,
            "--odometry-voxel must be a positive edge in metres, got {voxel_m}"
        );
        odometry.voxel_m = voxel_m;
    }
    let mut rows = Vec::new();
    for &model in &args.models {
        for seed in args.first_seed..args.first_seed + args.seeds {
            let seconds = args.seconds.unwrap_or_else(|| suite_seconds(model, args.speed));
            // The road runs back over the lead-in the streaming rows scan
            // (`led_in`), for every row alike: one scene per seed.
            let params = SimParams {
                seed,
                lidar: model,
                seconds: Some(seconds),
                speed_mps: args.speed,
                driven_before_s: LEAD_IN_S,
                ..Default::default()
            };
            let frame = simulate(&params);
            let (group, name) = (format!("synthetic {model}"), format!("seed {seed}"));
            let deskewed = match deskewed_capture(&frame, &params, deskew_by, &odometry) {
                Ok(deskewed) => deskewed,
                Err(message) => {
                    let start = extrinsic_errors(&canonical_extrinsic(), &frame.truth);
                    let outcome = Err(Refused { message, candidate: None });
                    let row = Row {
                        group,
                        name,
                        start_geodesic: start.geodesic_deg,
                        start_e_t: start.e_t_m,
                        outcome,
                        seconds: 0.0,
                    };
                    print_row(&row)?;
                    rows.push(row);
                    continue;
                }
            };
            let cloud = deskewed.as_ref().unwrap_or(&frame.cloud);
            let scene = Scene {
                frames: vec![FrameInput::new(cloud, &frame.image, &frame.camera)],
                truth: &frame.truth,
                start: canonical_extrinsic(),
            };
            let row = run_scene(&group, name, &scene, &CalibrateParams::default());
            print_row(&row)?;
            rows.push(row);
        }
    }
    let real = args.real.clone().or_else(|| {
        let default = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real");
        default.is_dir().then_some(default)
    });
    if let (false, Some(dir)) = (args.no_real, real) {
        let frames =
            datasets::discover(&dir).with_context(|| format!("reading real frames under {}", dir.display()))?;
        // A start known to within 3° / 0.15 m: accept corrections up to twice that.
        let mut recalibration = CalibrateParams::default();
        recalibration.nid.max_rotation_deg = 2.0 * REAL_PERTURBATION_DEG;
        recalibration.nid.max_translation_m = 2.0 * REAL_PERTURBATION_M;
        for (i, frame) in frames.iter().enumerate() {
            let mut rng = Pcg64Mcg::seed_from_u64(1000 + i as u64);
            let start = perturb_randomly(&frame.reference, REAL_PERTURBATION_DEG, REAL_PERTURBATION_M, &mut rng);
            let group = if frame.reference_doubtful { "real (doubtful reference)" } else { "real" };
            let scene = Scene { frames: vec![labelled_input(frame)], truth: &frame.reference, start };
            let row = run_scene(group, frame.name.clone(), &scene, &recalibration);
            print_row(&row)?;
            rows.push(row);
        }
        // Frames of one rig (same camera, same reference) solved jointly: the
        // multi-frame path on real data.
        let trusted: Vec<&LabelledFrame> = frames.iter().filter(|f| !f.reference_doubtful).collect();
        let rigs = groups_of_alike(&trusted, |a, b| a.camera == b.camera && a.reference == b.reference);
        for (i, rig) in rigs.iter().enumerate() {
            let mut rng = Pcg64Mcg::seed_from_u64(2000 + i as u64);
            let start = perturb_randomly(&rig[0].reference, REAL_PERTURBATION_DEG, REAL_PERTURBATION_M, &mut rng);
            let scene =
                Scene { frames: rig.iter().map(|f| labelled_input(f)).collect(), truth: &rig[0].reference, start };
            let name = rig.iter().map(|f| f.name.as_str()).collect::<Vec<_>>().join(" + ");
            let row = run_scene("real, frames of one rig jointly", name, &scene, &recalibration);
            print_row(&row)?;
            rows.push(row);
        }
        // The cameras of one rig around one LiDAR sweep, solved jointly: each
        // reference fixes its camera's pose relative to the first's, and one
        // LiDAR-frame error (3° / 0.15 m) is put on all of them.
        let sweeps = groups_of_alike(&trusted, |a, b| a.cloud.points == b.cloud.points);
        // Three rigs are too few for a median: each is solved from RIG_STARTS starts.
        for (i, sweep) in sweeps.iter().enumerate() {
            let primary = &sweep[0].reference;
            let frames = FrameInput::rig_placed_by(sweep.iter().map(|f| (labelled_input(f), f.reference)));
            let cameras = sweep.iter().map(|f| f.name.rsplit('/').next().unwrap_or(&f.name)).collect::<Vec<_>>();
            let rig = sweep[0].name.rsplit_once('/').map_or(sweep[0].name.as_str(), |(rig, _)| rig);
            for start_seed in 0..RIG_STARTS {
                let mut rng = Pcg64Mcg::seed_from_u64(3000 + 100 * i as u64 + start_seed);
                let start = perturb_randomly(primary, REAL_PERTURBATION_DEG, REAL_PERTURBATION_M, &mut rng);
                let scene = Scene { frames: frames.clone(), truth: primary, start };
                let name = format!("{rig} {} (start {start_seed})", cameras.join("+"));
                let row = run_scene("real, cameras of one rig jointly", name, &scene, &recalibration);
                print_row(&row)?;
                rows.push(row);
            }
        }
    }
    summarise(&rows)
}

/// The groups of two or more `frames` that are `alike` the group's first, in
/// the order their first appears.
fn groups_of_alike<'a>(
    frames: &[&'a LabelledFrame],
    alike: impl Fn(&LabelledFrame, &LabelledFrame) -> bool,
) -> Vec<Vec<&'a LabelledFrame>> {
    let mut groups: Vec<Vec<&LabelledFrame>> = Vec::new();
    for &frame in frames {
        match groups.iter_mut().find(|group| alike(group[0], frame)) {
            Some(group) => group.push(frame),
            None => groups.push(vec![frame]),
        }
    }
    groups.retain(|group| group.len() > 1);
    groups
}

fn labelled_input(frame: &LabelledFrame) -> FrameInput<'_> {
    FrameInput::new(&frame.cloud, &frame.image, &frame.camera)
}

fn speed(args: &SpeedArgs) -> Result<()> {
    let frame =
        simulate(&SimParams { seed: 1, lidar: LidarModel::Mid70, seconds: Some(args.seconds), ..Default::default() });
    say!(
        "scene: synthetic Mid-70, {} points, {}×{} image; {} runs on {} threads",
        frame.cloud.len(),
        frame.camera.width,
        frame.camera.height,
        args.runs,
        rayon::current_num_threads()
    );
    let calibrator = Calibrator::default();
    let mut times = Vec::new();
    for _ in 0..args.runs.max(1) {
        let c = calibrator
            .calibrate(&[FrameInput::new(&frame.cloud, &frame.image, &frame.camera)], &canonical_extrinsic())?;
        let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
        say!(
            "total {:.0} ms  (LIP {:.0}, segment {:.0}, C3M {:.0}, PnP {:.0}, NID {:.0}; {} iterations)",
            ms(c.times.total),
            ms(c.times.lip),
            ms(c.times.segment),
            ms(c.times.c3m),
            ms(c.times.pnp),
            ms(c.times.refine),
            c.iterations.len()
        );
        times.push(c.times.total.as_secs_f64());
    }
    say!("median {:.3} s", median(times));
    Ok(())
}

fn decode(args: &DecodeArgs) -> Result<()> {
    use lcec_livox::{sdk1, sdk2, PointBatch, RawReturn};
    let returns: Vec<RawReturn> = (0..96)
        .map(|i| RawReturn { xyz_mm: [10_000 + i, -2_000, 500], reflectivity: 20, tag: 0x10, ..Default::default() })
        .collect();
    let mut sdk1_packet = Vec::new();
    sdk1::encode_points(&sdk1::PointHeader::extended_cartesian(0), &returns, &[], &mut sdk1_packet);
    let mut sdk2_packet = Vec::new();
    sdk2::encode_points(
        &sdk2::PointHeader::cartesian_high(0, 0),
        &sdk2::cartesian_high_records(&returns),
        false,
        &mut sdk2_packet,
    );
    say!("| packet | points/packet | decoded points/s (one core) | input GB/s |");
    say!("|---|---|---|---|");
    let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
    for (name, packet) in [("SDK1 type 2 (1362 B)", &sdk1_packet), ("SDK2 type 1 (1380 B)", &sdk2_packet)] {
        let started = Instant::now();
        let mut points = 0usize;
        for _ in 0..args.packets {
            batch.clear();
            let summary = if packet[0] == sdk1::POINT_PACKET_VERSION {
                sdk1::decode_points(packet, sdk1::MID70_POINT_INTERVAL_NS, &mut batch, &mut imu)?.points
            } else {
                sdk2::decode_points(packet, &mut batch, &mut imu)?.points
            };
            points += std::hint::black_box(summary);
        }
        let seconds = started.elapsed().as_secs_f64();
        say!(
            "| {name} | 96 | {:.1} M | {:.2} |",
            points as f64 / seconds / 1e6,
            (args.packets * packet.len()) as f64 / seconds / 1e9
        );
    }
    Ok(())
}
