//! `lcec bench sightings`: how far the rig must drive before a scene's own
//! offset is new again, against what the monitor's scene signature says, and
//! what that does to false alarms on a continuous drive.
//!
//! The drift monitor counts the frames of one scene as one *sighting*
//! (`drift::SceneSignature`), because a scene's slopes at the true extrinsic
//! are not zero but the scene's own offset, the same in every frame of it:
//! counted per frame, a stop at a light adds up that offset into an alarm.
//! The rule is right when the signature calls a frame new exactly when its
//! slopes no longer correlate with the earlier frame's. Here each synthetic
//! scene is driven through for 8 m (the world moving past both sensors,
//! textures and all), a frame every metre, scored at the truth: per distance
//! from the scene's first frame, the signatures' correlation and how often
//! they call it the same scene, beside the correlation of the slopes across
//! scenes ("0 m" is another LiDAR window of the first view, as standing at a
//! light). Then the monitor drives an hour at each speed through the
//! held-out scenes, each scene's frames in order, and its false alarms are
//! counted beside those of the same frames drawn independently (as `bench
//! drift` draws its driving hour); and it drives on through them under each
//! of `bench drift`'s drifts, to count how soon it degrades. Every frame is
//! scored once; the monitor then runs under each `--same-scene-correlation`,
//! each `--learn-frames`, each `--baseline-batch` and each
//! `--sighting-distance` (sightings that end after that many metres, the
//! rig's positions measured by LiDAR odometry on the drive's own clouds, at
//! each `--odometry-voxel`) with each `--slack-by-distance` and each
//! `--sighting-turn-deg`. With `--turn-deg-per-m` the drives follow an arc
//! instead of a straight line, for the sightings that end by the angle
//! turned. Each drive keeps to a road cleared through its scene
//! (`Scene::with_road`; until stop 47 most drives went through a box).

use crate::bench_drift::{
    by_axis, false_alarms, learn_baseline, unplaced, Hour, Observed, SyntheticRig, HORIZON, PERTURBATIONS,
};
use anyhow::Result;
use clap::Args;
use lcec::cloud::PointCloud;
use lcec::drift::{
    monitor_samples, score_pair, DriftMonitor, DriftParams, DriftState, FrameScore, MonitorImage, RigPose, Skip,
    PROBE_AXES,
};
use lcec::geometry::Extrinsic;
use lcec::metrics::perturb_in_lidar_frame;
use lcec::odometry::{LidarOdometry, OdometryParams};
use lcec::sim::lidar::{scan_from, LidarNoise};
use lcec::sim::render::render_camera;
use lcec::sim::scene::{Scene, ROAD_AHEAD_M, ROAD_HALF_WIDTH_M};
use lcec::sim::{default_camera, random_mounting, RenderParams};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use std::time::Instant;

#[derive(Args)]
pub struct SightingsArgs {
    /// Synthetic scenes; the drives through the first `--learning-scenes`
    /// teach the monitor its baseline, the others make the false-alarm hours
    /// and the drifted drives.
    #[arg(long, default_value_t = 100)]
    pub scenes: u64,
    /// Scenes whose drives teach the baseline (the first ones).
    #[arg(long, default_value_t = 60)]
    pub learning_scenes: usize,
    /// Sightings the baseline is learnt from on the drive, one row each
    /// [default: the monitor's].
    #[arg(long, value_delimiter = ',')]
    pub learn_frames: Vec<usize>,
    /// Consecutive sightings averaged for the baseline's long-run spread,
    /// one row each [default: the monitor's].
    #[arg(long, value_delimiter = ',')]
    pub baseline_batch: Vec<usize>,
    /// Speeds of the drives (m/s, multiples of 10: a frame every metre at
    /// 10 Hz is 10 m/s).
    #[arg(long, value_delimiter = ',', default_value = "10,20")]
    pub speeds: Vec<u32>,
    /// Same-scene correlations to run the monitor under, one row each
    /// [default: the monitor's].
    #[arg(long, value_delimiter = ',')]
    pub same_scene_correlation: Vec<f64>,
    /// Sighting distances (m) to run the monitor under, one row each, the
    /// rig's positions measured by LiDAR odometry; 0 ends sightings by
    /// signature alone [default: 0 and the monitor's].
    #[arg(long, value_delimiter = ',')]
    pub sighting_distance: Vec<f64>,
    /// CUSUM slacks of the sightings that end by distance, one row each
    /// [default: the monitor's].
    #[arg(long, value_delimiter = ',')]
    pub slack_by_distance: Vec<f64>,
    /// Voxel edges (m) of the LiDAR odometry that measures the positions of
    /// the sightings that end by distance, one row each; 0 tells the monitor
    /// the frames' true spacing instead, what perfect odometry would
    /// [default: the odometry's].
    #[arg(long, value_delimiter = ',')]
    pub odometry_voxel: Vec<f64>,
    /// Angles turned (°) at which a sighting that ends by distance also
    /// ends, one row each [default: the monitor's].
    #[arg(long, value_delimiter = ',')]
    pub sighting_turn_deg: Vec<f64>,
    /// How far the drives turn left per metre (°/m, at most 20; negative:
    /// right): each scene is driven along an arc of radius 57.3/T m rather
    /// than straight ahead.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub turn_deg_per_m: f64,
    #[command(flatten)]
    pub synthetic: SyntheticRig,
}

/// Distance between two rendered frames of a drive (m).
const STEP_M: f64 = 1.0;
/// Frames per scene's drive: 0 to 8 m.
const DRIVE_FRAMES: usize = 9;
/// Distances from a scene's first frame that the table reports (in steps).
const TABLE_STEPS: [usize; 4] = [1, 2, 4, 8];
const FRAME_PERIOD_S: f64 = 0.1;
/// The road each drive keeps clear (`Scene::with_road`): the drive's 8 m and
/// the road on.
const ROAD_LENGTH_M: f64 = (DRIVE_FRAMES - 1) as f64 * STEP_M + ROAD_AHEAD_M;
/// The sharpest `--turn-deg-per-m` (°/m): 160° over a scene's 8 m.
const MAX_TURN_DEG_PER_M: f64 = 20.0;

/// The rig's pose `s` metres along a drive that turns left by `turn` (rad)
/// a metre: an arc from the origin, heading along it (straight for 0).
fn along_the_drive(s: f64, turn: f64) -> Isometry3<f64> {
    if turn == 0.0 {
        return Isometry3::translation(s, 0.0, 0.0);
    }
    let heading = turn * s;
    let at = Translation3::new(heading.sin() / turn, (1.0 - heading.cos()) / turn, 0.0);
    Isometry3::from_parts(at, UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading))
}

type Score = Result<FrameScore, Skip>;

/// One row's monitor.
struct Monitor {
    label: String,
    params: DriftParams,
    /// Which of `--odometry-voxel`'s positions it is told, where its sightings end by distance.
    placed: Option<usize>,
}

/// One scene's frames: another LiDAR window of its first view, then its
/// drive at the truth and, for the held-out scenes, under each drift.
struct Drive {
    standing: Score,
    frames: Vec<Score>,
    /// Per drift of [`PERTURBATIONS`], the drive's frames under it (empty for learning scenes).
    drifted: Vec<Vec<Score>>,
    /// Per `--odometry-voxel` and speed, the rig's pose at each of the
    /// frames driven at it (every stride-th), by LiDAR odometry over them from
    /// the first (`None` where a window did not register).
    poses: Vec<Vec<Vec<Option<Isometry3<f64>>>>>,
    /// Per `--odometry-voxel`, the milliseconds each registration took.
    odometry_ms: Vec<Vec<f64>>,
}

/// The values given for a list flag, or the monitor's default alone.
fn given_or<T: Copy>(given: &[T], default: T) -> Vec<T> {
    if given.is_empty() {
        vec![default]
    } else {
        given.to_vec()
    }
}

/// Refuses a list flag with a value below `least`, naming the flag and why.
fn each_at_least(flag: &str, values: &[usize], least: usize, why: &str) -> Result<()> {
    match values.iter().find(|&&v| v < least) {
        Some(few) => anyhow::bail!("{flag} must each be at least {least} ({why}), got {few}"),
        None => Ok(()),
    }
}

/// Drives joined into one road, at one speed (`speed` indexes `--speeds`,
/// `stride` its frames): each drive's odometry positions continue from where
/// the drive before ended, one frame's travel on. The bench jumps from
/// scene to scene, which no road does; a monitor that ends sightings by
/// distance (`placed`: which odometry's positions) would otherwise compare
/// positions of two maps.
struct Road {
    speed: usize,
    stride: usize,
    placed: Option<usize>,
    /// The drives' turn per metre (rad).
    turn: f64,
    /// Where the next drive's first frame lies on the road, and its heading.
    next: Isometry3<f64>,
}

impl Road {
    fn new(speed: usize, stride: usize, placed: Option<usize>, turn: f64) -> Self {
        Self { speed, stride, placed, turn, next: Isometry3::identity() }
    }

    /// Every `stride`-th frame of `frames` (a drive's frames, at the truth or
    /// drifted: `stride` × 10 m/s), placed on the road where the monitor ends
    /// sightings by distance.
    fn drive<'a>(&mut self, drive: &'a Drive, frames: &'a [Score]) -> Vec<Observed<'a>> {
        let Some(voxel) = self.placed else {
            return frames.iter().step_by(self.stride).map(|score| (score, None)).collect();
        };
        let poses = &drive.poses[voxel][self.speed];
        let offset = self.next;
        let last = poses.iter().rev().flatten().next().copied().unwrap_or_else(Isometry3::identity);
        let step_m = self.stride as f64 * STEP_M;
        self.next = offset * last * along_the_drive(step_m, self.turn);
        // The drives joined into one road, in one frame (each scene's odometry map placed after the last).
        let on_the_road = |pose: &Option<Isometry3<f64>>| pose.map(|p| RigPose::in_one_frame(offset * p));
        frames.iter().step_by(self.stride).zip(poses).map(|(score, pose)| (score, on_the_road(pose))).collect()
    }
}

/// The rig's poses along `clouds`, taken `stride` frames apart, by LiDAR
/// odometry on voxels of `voxel_m` (see [`Drive::poses`]), and the
/// milliseconds each took; with `voxel_m` 0, the frames' true poses (along
/// the drive, which turns by `turn` rad a metre).
/// Each scene's map starts afresh, but the rig is already under way: the
/// first motion is predicted as the drive's step, as on the road the bench
/// joins the scenes into, where the odometry would carry its velocity from
/// the scene before. (Until stop 39 it was predicted as none, a standing
/// start 2–3 m from the first registration at 20–30 m/s, which 0.5 m
/// voxels measured as no motion on half the drives.)
fn odometry_poses(
    clouds: &[&PointCloud],
    stride: usize,
    voxel_m: f64,
    turn: f64,
) -> (Vec<Option<Isometry3<f64>>>, Vec<f64>) {
    let step_m = stride as f64 * STEP_M;
    if voxel_m == 0.0 {
        return ((0..clouds.len()).map(|k| Some(along_the_drive(k as f64 * step_m, turn))).collect(), Vec::new());
    }
    let mut odometry = LidarOdometry::new(OdometryParams { voxel_m, ..OdometryParams::default() })
        .predicting(along_the_drive(step_m, turn));
    let mut took_ms = Vec::new();
    let poses = clouds
        .iter()
        .map(|cloud| {
            let start = Instant::now();
            let motion = odometry.register(cloud);
            took_ms.push(start.elapsed().as_secs_f64() * 1e3);
            motion.ok().map(|motion| motion.pose)
        })
        .collect();
    (poses, took_ms)
}

pub fn sightings(args: &SightingsArgs) -> Result<()> {
    let params = DriftParams::default();
    let learn = args.learning_scenes;
    anyhow::ensure!(learn >= 5, "--learning-scenes must be at least 5 (a spread needs scenes), got {learn}");
    anyhow::ensure!(
        args.scenes as usize >= learn + 3,
        "--scenes must be at least {} (the drives through {learn} teach the baseline, at least 3 held out), got {}",
        learn + 3,
        args.scenes
    );
    let strides: Vec<usize> = args
        .speeds
        .iter()
        .map(|&v| {
            anyhow::ensure!(v > 0 && v % 10 == 0, "--speeds must be positive multiples of 10 m/s, got {v}");
            Ok(v as usize / 10)
        })
        .collect::<Result<_>>()?;
    let correlations = given_or(&args.same_scene_correlation, params.same_scene_correlation);
    let learn_frames = given_or(&args.learn_frames, params.learn_frames);
    each_at_least("--learn-frames", &learn_frames, 5, "a spread needs sightings")?;
    let batches = given_or(&args.baseline_batch, params.baseline_batch);
    each_at_least("--baseline-batch", &batches, 1, "a batch holds sightings")?;
    let distances = if args.sighting_distance.is_empty() {
        vec![0.0, params.sighting_distance_m]
    } else {
        args.sighting_distance.clone()
    };
    if let Some(bad) = distances.iter().find(|d| !(d.is_finite() && **d >= 0.0)) {
        anyhow::bail!("--sighting-distance must each be 0 (by signature) or a distance in metres, got {bad}");
    }
    let voxels = given_or(&args.odometry_voxel, OdometryParams::default().voxel_m);
    if let Some(bad) = voxels.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
        anyhow::bail!("--odometry-voxel must each be 0 (the true spacing) or an edge in metres, got {bad}");
    }
    let slacks = given_or(&args.slack_by_distance, params.cusum_slack_by_distance);
    if let Some(bad) = slacks.iter().find(|k| !(k.is_finite() && **k > 0.0)) {
        anyhow::bail!("--slack-by-distance must each be a positive number of σ, got {bad}");
    }
    let turns = given_or(&args.sighting_turn_deg, params.sighting_turn_deg);
    if let Some(bad) = turns.iter().find(|t| !(t.is_finite() && **t > 0.0)) {
        anyhow::bail!("--sighting-turn-deg must each be a positive angle in degrees, got {bad}");
    }
    let turn_per_m = args.turn_deg_per_m;
    anyhow::ensure!(
        turn_per_m.is_finite() && turn_per_m.abs() <= MAX_TURN_DEG_PER_M,
        "--turn-deg-per-m must lie within ±{MAX_TURN_DEG_PER_M} (°/m), got {turn_per_m}"
    );
    let turn = turn_per_m.to_radians();
    // Each row's monitor: a same-scene correlation, the sightings it learns from and their
    // batches, the distance its sightings end at (0: by signature) and the odometry that
    // measures it, and its label (naming what was varied).
    let monitors: Vec<Monitor> = correlations
        .iter()
        .flat_map(|&correlation| learn_frames.iter().map(move |&learn_frames| (correlation, learn_frames)))
        .flat_map(|(correlation, learn_frames)| batches.iter().map(move |&batch| (correlation, learn_frames, batch)))
        .flat_map(|(c, l, b)| distances.iter().map(move |&d| (c, l, b, d)))
        .flat_map(|(c, l, b, d)| {
            // The slack, the odometry and the turn matter only where sightings end by distance.
            let (slacks, odometries, turns) =
                if d > 0.0 { (&slacks[..], 0..voxels.len(), &turns[..]) } else { (&slacks[..1], 0..1, &turns[..1]) };
            slacks.iter().flat_map(move |&k| {
                odometries.clone().flat_map(move |o| turns.iter().map(move |&t| (c, l, b, d, k, o, t)))
            })
        })
        .map(|(correlation, learn_frames, baseline_batch, distance, cusum_slack_by_distance, odometry, turn_deg)| {
            let mut label = if distance > 0.0 {
                format!("{distance} m by odometry, slack {cusum_slack_by_distance}")
            } else {
                format!("{correlation} by signature")
            };
            if distance > 0.0 && !args.odometry_voxel.is_empty() {
                let voxel = voxels[odometry];
                label += &if voxel == 0.0 { ", the true travel".to_string() } else { format!(", voxels {voxel} m") };
            }
            if !args.learn_frames.is_empty() {
                label += &format!(", {learn_frames} sightings");
            }
            if !args.baseline_batch.is_empty() {
                label += &format!(", batches of {baseline_batch}");
            }
            if distance > 0.0 && !args.sighting_turn_deg.is_empty() {
                label += &format!(" or {turn_deg}° turned");
            }
            let sighting_distance_m = if distance > 0.0 { distance } else { params.sighting_distance_m };
            Monitor {
                label,
                params: DriftParams {
                    same_scene_correlation: correlation,
                    learn_frames,
                    baseline_batch,
                    sighting_distance_m,
                    cusum_slack_by_distance,
                    sighting_turn_deg: turn_deg,
                    ..params
                },
                placed: (distance > 0.0).then_some(odometry),
            }
        })
        .collect();
    let (camera, mounting) = (default_camera(), random_mounting(args.synthetic.rig));
    let drifted = PERTURBATIONS.map(|(_, ypr, shift)| perturb_in_lidar_frame(&mounting, ypr, shift));
    // The frame of `scene` seen from `driven_m` along the drive, its LiDAR window starting at
    // `window_s`, scored under each extrinsic in service (the monitor takes its samples around
    // it), and its cloud.
    let (lidar, seconds, noise) = (args.synthetic.lidar, args.synthetic.seconds, LidarNoise::default());
    let score = |scene: &Scene, seed: u64, driven_m: f64, window_s: f64, in_service: &[Extrinsic]| {
        // The camera's pose in the scene is the rig's, then the mounting's.
        let rig = along_the_drive(driven_m, turn);
        let image = render_camera(scene, &camera, &(mounting * rig.inverse()), &RenderParams::default(), seed);
        let cloud = scan_from(scene, lidar, window_s, seconds, &noise, seed, |_| rig);
        let image = MonitorImage::new(&image, &camera, &params);
        let scores = in_service
            .iter()
            .map(|extrinsic| {
                score_pair(&image, &monitor_samples(&cloud, &camera, extrinsic, &params), extrinsic, &params)
            })
            .collect::<Vec<Score>>();
        (scores, cloud)
    };
    let held_out_extrinsics: Vec<Extrinsic> = std::iter::once(mounting).chain(drifted).collect();
    let drives: Vec<Drive> = (0..args.scenes)
        .into_par_iter()
        .map(|s| {
            let seed = 1_000 + s;
            let road = Scene::road_along(|s| along_the_drive(s, turn).translation.vector.into(), ROAD_LENGTH_M);
            let scene = Scene::generate(seed).with_road(road, ROAD_HALF_WIDTH_M);
            let in_service = if (s as usize) < learn { &held_out_extrinsics[..1] } else { &held_out_extrinsics[..] };
            // A frame every metre, the k-th LiDAR window starting k windows after the first, as
            // the LiDAR streams them: a Livox pattern never repeats, a spinning LiDAR's repeats
            // every revolution. (Until stop 39 every window started at 0, the same rays for
            // every LiDAR, which let the odometry pair a Livox's ground points with themselves.)
            let (per_frame, clouds): (Vec<Vec<Score>>, Vec<PointCloud>) = (0..DRIVE_FRAMES)
                .map(|k| score(&scene, seed, k as f64 * STEP_M, k as f64 * args.synthetic.seconds, in_service))
                .unzip();
            // Per extrinsic in service, the drive's frames under it: the truth first, then each drift.
            let mut drives_under = (0..in_service.len()).map(|k| per_frame.iter().map(|f| f[k]).collect());
            let frames = drives_under.next().unwrap_or_default();
            let standing = score(&scene, seed, 0.0, args.synthetic.seconds, &in_service[..1]).0[0];
            let (poses, odometry_ms): (Vec<Vec<_>>, Vec<Vec<_>>) = voxels
                .iter()
                .map(|&voxel| {
                    let (poses, ms): (Vec<_>, Vec<_>) = strides
                        .iter()
                        .map(|&stride| {
                            odometry_poses(&clouds.iter().step_by(stride).collect::<Vec<_>>(), stride, voxel, turn)
                        })
                        .unzip();
                    (poses, ms.concat())
                })
                .unzip();
            Drive { standing, frames, drifted: drives_under.collect(), poses, odometry_ms }
        })
        .collect();
    say!(
        "{} synthetic scenes, {} rig {}, {} s windows",
        args.scenes,
        args.synthetic.lidar,
        args.synthetic.rig,
        args.synthetic.seconds
    );
    for (k, voxel) in voxels.iter().enumerate().filter(|(_, v)| **v > 0.0) {
        let mut odometry_ms: Vec<f64> = drives.iter().flat_map(|d| d.odometry_ms[k].iter().copied()).collect();
        odometry_ms.sort_by(f64::total_cmp);
        say!(
            "LiDAR odometry on {voxel} m voxels: {:.1} ms a window (median, {} windows)",
            odometry_ms.get(odometry_ms.len() / 2).copied().unwrap_or(f64::NAN),
            odometry_ms.len(),
        );
    }
    say!("");
    let thresholds = correlations.iter().map(|c| format!("{c}")).collect::<Vec<_>>().join(" / ");
    say!("| from the scene's first frame | pairs scored | signature correlation (median) | called the same scene at {thresholds} | slope correlation (mean of 9 axes; lowest – highest) |");
    say!("|---|---|---|---|---|");
    let standing = ("0 m (another LiDAR window)".to_string(), drives.iter().map(|d| &d.standing).collect::<Vec<_>>());
    let driven = TABLE_STEPS
        .iter()
        .map(|&k| (format!("{} m", k as f64 * STEP_M), drives.iter().map(|d| &d.frames[k]).collect::<Vec<_>>()));
    // The next scene's first frame: what the signature must tell apart.
    let other =
        ("another scene".to_string(), drives.iter().cycle().skip(1).take(drives.len()).map(|d| &d.frames[0]).collect());
    for (label, later) in std::iter::once(standing).chain(driven).chain(std::iter::once(other)) {
        let pairs: Vec<(&FrameScore, &FrameScore)> = drives
            .iter()
            .zip(later)
            .filter_map(|(d, later)| Some((d.frames[0].as_ref().ok()?, later.as_ref().ok()?)))
            .collect();
        say!("{}", correlation_row(&label, &pairs, &correlations));
    }

    let (learning, held_out) = drives.split_at(learn);
    say!("");
    say!("False alarms per hour on the correct extrinsic, the held-out scenes driven through in turn (each");
    say!("scene's frames in order), or the same frames drawn independently, as `bench drift` draws its hour");
    say!("");
    say!("| sightings end | speed | sightings per scene (8 m) | σ learnt on the drive (lowest – highest axis) | alarms while learning on the drive | baseline learnt on the drive, as the daemon: driving on | its alarms by leading axis | baseline from {learn} scenes: driving on | baseline from {learn} scenes: frames drawn independently | `bench drift`'s hour: first frames drawn independently |");
    say!("|---|---|---|---|---|---|---|---|---|---|");
    // Alarms in an hour (`false_alarms` also counts skipped frames, not shown here).
    let shown = |hour: Option<&Hour>| hour.map_or("baseline not learnt".to_string(), |h| h.alarms.len().to_string());
    let mut detections = Vec::new();
    for Monitor { label, params, placed } in &monitors {
        let (params, placed) = (*params, *placed);
        // As in `bench drift`: the baseline from the first frames of `learn` different scenes.
        let from_scenes = learnt(
            learn_baseline(
                DriftParams { learn_frames: learn, ..params },
                learning.iter().map(|d| unplaced(&d.frames[0])),
            )
            .0,
        );
        // The check against `bench drift`: its hour, the held-out scenes' first frames drawn independently.
        let firsts: Vec<&Score> = held_out.iter().map(|d| &d.frames[0]).collect();
        let firsts = from_scenes.as_ref().map(|m| drawn_independently(m, &firsts, args.synthetic.rig));
        for (speed_index, (&speed, &stride)) in args.speeds.iter().zip(&strides).enumerate() {
            let road = || Road::new(speed_index, stride, placed, turn);
            let learning_road: Vec<Observed> = {
                let mut road = road();
                learning.iter().flat_map(|d| road.drive(d, &d.frames)).collect()
            };
            // The daemon learns on the road: its first `learn_frames` sightings, of however few scenes.
            let (on_the_drive, learning_alarms) = learn_baseline(params, learning_road.iter().copied());
            let on_the_drive = learnt(on_the_drive);
            let truth: Vec<Vec<Observed>> = held_out.iter().map(|d| road().drive(d, &d.frames)).collect();
            let sightings: u64 = truth
                .iter()
                .map(|frames| {
                    let mut monitor = DriftMonitor::new(params);
                    frames.iter().for_each(|(s, at)| _ = monitor.observe_at(s.as_ref(), *at));
                    monitor.counts().sightings
                })
                .sum();
            let driving_on = |learnt: &DriftMonitor| {
                let mut rng = Pcg64Mcg::seed_from_u64(args.synthetic.rig);
                let mut road = road();
                let mut scene = Vec::new().into_iter();
                false_alarms(learnt, || loop {
                    if let Some(frame) = scene.next() {
                        return frame;
                    }
                    let drive = &held_out[rng.random_range(0..held_out.len())];
                    scene = road.drive(drive, &drive.frames).into_iter();
                })
            };
            let every: Vec<&Score> = truth.iter().flatten().map(|(score, _)| *score).collect();
            let independent = from_scenes.as_ref().map(|m| drawn_independently(m, &every, args.synthetic.rig));
            let sigmas = on_the_drive.as_ref().map_or("—".to_string(), |m| {
                let sigma = m.baseline().0.sigma;
                let (lowest, highest) = sigma.iter().fold((f64::INFINITY, 0f64), |(l, h), &s| (l.min(s), h.max(s)));
                format!("{lowest:.4} – {highest:.4}")
            });
            let hour = on_the_drive.as_ref().map(driving_on);
            say!(
                "| {label} | {speed} m/s ({:.0} m a frame) | {:.1} | {sigmas} | {learning_alarms} | {} | {} | {} | {} | {} |",
                speed as f64 * FRAME_PERIOD_S,
                sightings as f64 / held_out.len() as f64,
                shown(hour.as_ref()),
                hour.as_ref().map_or("—".to_string(), |h| by_axis(&h.alarms)),
                shown(from_scenes.as_ref().map(driving_on).as_ref()),
                shown(independent.as_ref()),
                shown(firsts.as_ref()),
            );
            let row = on_the_drive
                .as_ref()
                .map(|learnt| held_out_delays(learnt, held_out, road).map(|delays| cell(delays, held_out.len())));
            detections.push((label, speed, row));
        }
    }
    say!("");
    say!("Drifts on the drive: from each held-out scene's first frame on, the drifted frames of it and the");
    say!("scenes after it; median delay (ms at 10 Hz) / share degraded within 3 s, baseline learnt on the drive");
    say!("");
    let names: Vec<&str> = PERTURBATIONS.iter().map(|p| p.0).collect();
    say!("| sightings end | speed | {} |", names.join(" | "));
    say!("|---|---|{}", "---|".repeat(names.len()));
    for (label, speed, row) in detections {
        let cells = row.map_or_else(|| vec!["baseline not learnt".to_string(); names.len()], |r| r.to_vec());
        say!("| {label} | {speed} m/s | {} |", cells.join(" | "));
    }
    Ok(())
}

/// Per drift, the frames to `Degraded` of the trials that start at each held-out
/// scene's first frame and drive on through the scenes after it (`None`: not within
/// [`HORIZON`]).
fn held_out_delays(
    learnt: &DriftMonitor,
    held_out: &[Drive],
    road: impl Fn() -> Road,
) -> [Vec<Option<usize>>; PERTURBATIONS.len()] {
    std::array::from_fn(|k| {
        (0..held_out.len())
            .map(|start| {
                let mut monitor = learnt.clone();
                let mut road = road();
                held_out
                    .iter()
                    .cycle()
                    .skip(start)
                    .flat_map(|d| road.drive(d, &d.drifted[k]))
                    .take(HORIZON)
                    .position(|(score, at)| monitor.observe_at(score.as_ref(), at) == DriftState::Degraded)
            })
            .collect()
    })
}

/// "median delay / share within 3 s" of one drift's trials.
fn cell(delays: Vec<Option<usize>>, trials: usize) -> String {
    let mut found: Vec<usize> = delays.into_iter().flatten().collect();
    if found.is_empty() {
        return "— / 0 %".to_string();
    }
    found.sort_unstable();
    let median_ms = (found[found.len() / 2] + 1) as f64 * FRAME_PERIOD_S * 1e3;
    format!("{median_ms:.0} / {:.0} %", 100.0 * found.len() as f64 / trials as f64)
}

/// [`false_alarms`] over an hour of `frames` drawn independently (with `seed`).
fn drawn_independently(learnt: &DriftMonitor, frames: &[&Score], seed: u64) -> Hour {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    false_alarms(learnt, || unplaced(frames[rng.random_range(0..frames.len())]))
}

/// The monitor, if it learnt its own baseline (not the prior's).
fn learnt(monitor: DriftMonitor) -> Option<DriftMonitor> {
    monitor.baseline().1.then_some(monitor)
}

/// One row of the correlation table over (first frame, later frame) pairs.
fn correlation_row(label: &str, pairs: &[(&FrameScore, &FrameScore)], correlations: &[f64]) -> String {
    if pairs.len() < 3 {
        return format!("| {label} | {} | — | — | — |", pairs.len());
    }
    let mut signatures: Vec<f64> = pairs.iter().map(|(a, b)| a.scene.correlation(&b.scene)).collect();
    signatures.sort_by(f64::total_cmp);
    let same: Vec<String> = correlations
        .iter()
        .map(|&c| {
            let params = DriftParams { same_scene_correlation: c, ..DriftParams::default() };
            let same = pairs.iter().filter(|(a, b)| params.same_scene(&a.scene, &b.scene)).count();
            format!("{:.0} %", 100.0 * same as f64 / pairs.len() as f64)
        })
        .collect();
    let slopes: Vec<f64> = (0..PROBE_AXES)
        .map(|axis| {
            let (x, y): (Vec<f64>, Vec<f64>) = pairs.iter().map(|(a, b)| (a.slopes[axis], b.slopes[axis])).unzip();
            pearson(&x, &y)
        })
        .collect();
    let (lowest, highest) = slopes.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &r| (l.min(r), h.max(r)));
    format!(
        "| {label} | {} | {:.3} | {} | {:.2} ({lowest:.2} – {highest:.2}) |",
        pairs.len(),
        signatures[signatures.len() / 2],
        same.join(" / "),
        slopes.iter().sum::<f64>() / slopes.len() as f64,
    )
}

/// Pearson correlation of two equally long samples (0 where either is constant).
fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
        syy += (b - my).powi(2);
    }
    if sxx <= 0.0 || syy <= 0.0 {
        return 0.0;
    }
    sxy / (sxx * syy).sqrt()
}
