//! `lcec bench landscape`: can the dense scores locate the reference at all?
//!
//! `bench accuracy` measures the whole calibrator; when it fails on a frame,
//! that may be the search's fault or the scores'. This bench takes the search
//! away: it scores every pose of a grid around the reference — rotations
//! (±`--rotation-deg`, translation held at the reference) and camera-centre
//! shifts (±`--translation-m`, rotation held) — and reports where each score
//! has its minimum and how the reference ranks among the grid's poses. A
//! score whose grid minimum lies far from the reference cannot be made to
//! find it by any search.
//!
//! The scores are the calibrator's own ([`lcec::judge::Scorer`], built around
//! the reference as the calibrator builds it around its start): NID of the
//! fitting half of the samples, the edge alignment, the segment consistency,
//! and the [`lcec::judge::Judge`] that weighs the three, here fitted to the
//! spreads over the grid (the calibrator's to those over its coarse grid).

use anyhow::{Context, Result};
use clap::Args;
use lcec::calibrate::FrameInput;
use lcec::cloud::PointCloud;
use lcec::edges::EdgeParams;
use lcec::geometry::{CameraModel, Extrinsic};
use lcec::io::datasets;
use lcec::judge::{Judge, JudgeWeights, Scorer, Scores};
use lcec::metrics::perturb_in_lidar_frame;
use lcec::refine::NidParams;
use lcec::segment::GraphSegmenterParams;
use lcec::sim::{simulate, LidarModel, SimParams};
use rayon::prelude::*;
use std::path::PathBuf;

#[derive(Args)]
pub struct LandscapeArgs {
    /// Half-width of the rotation grid (°, yaw × pitch × roll, 1° steps).
    #[arg(long, default_value_t = 6)]
    pub rotation_deg: u32,
    /// Half-width of the camera-centre grid (m, x × y × z, steps of a sixth of it).
    #[arg(long, default_value_t = 0.3)]
    pub translation_m: f64,
    /// Pyramid level the grids are scored on (the calibrator's coarse levels are 1–3).
    #[arg(long, default_value_t = 1)]
    pub level: usize,
    /// Synthetic seeds per model (Mid-70, spin64) scored beside the real frames, for contrast.
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// A `data/real/`-style folder of real frames [default: ../shared/data/real if present].
    #[arg(long)]
    pub real: Option<PathBuf>,
}

/// Steps each side of the reference on every axis of the translation grid.
const TRANSLATION_STEPS: i32 = 6;

/// Where one score puts its grid minimum, and how the reference ranks.
#[derive(Debug, Clone, Copy)]
struct Verdict {
    /// Distance of the grid minimum from the reference (° or m).
    minimum_at: f64,
    /// Grid poses scoring strictly better than the reference.
    better_than_reference: usize,
}

/// The scores a grid is judged by, in the order of the table's columns.
const SCORES: usize = 4;

/// Verdicts for NID, edges, consistency and the judge over one grid of
/// `(distance from the reference, pose)`; the reference is the cell at distance 0.
fn judge_grid(scorer: &Scorer<'_>, level: usize, grid: &[(f64, Extrinsic)]) -> Option<[Verdict; SCORES]> {
    let scored: Vec<(f64, Scores)> =
        grid.par_iter().filter_map(|(distance, pose)| Some((*distance, scorer.scores_at(pose, level)?))).collect();
    let reference = scored.iter().find(|(d, _)| *d < 1e-9)?.1;
    let values: Vec<Scores> = scored.iter().map(|(_, s)| *s).collect();
    let judge = Judge::fitted(&values, JudgeWeights::default());
    // 0: NID, 1: edges, 2: consistency, 3: the judge; all lower-is-better.
    let cost = |which: usize, s: &Scores| match which {
        0 => s.nid,
        1 => -s.edge,
        2 => s.consistency,
        _ => judge.cost(s),
    };
    Some([0, 1, 2, 3].map(|which| {
        let minimum = scored
            .iter()
            .min_by(|a, b| cost(which, &a.1).total_cmp(&cost(which, &b.1)))
            .expect("the reference was scored");
        Verdict {
            minimum_at: minimum.0,
            better_than_reference: scored.iter().filter(|(_, s)| cost(which, s) < cost(which, &reference)).count(),
        }
    }))
}

fn rotation_grid(reference: &Extrinsic, half_deg: i32) -> Vec<(f64, Extrinsic)> {
    let steps: Vec<f64> = (-half_deg..=half_deg).map(f64::from).collect();
    let mut grid = Vec::new();
    for &yaw in &steps {
        for &pitch in &steps {
            for &roll in &steps {
                let pose = perturb_in_lidar_frame(reference, [yaw, pitch, roll], [0.0; 3]);
                grid.push((reference.rotation.angle_to(&pose.rotation).to_degrees(), pose));
            }
        }
    }
    grid
}

fn translation_grid(reference: &Extrinsic, half_m: f64) -> Vec<(f64, Extrinsic)> {
    let step = half_m / TRANSLATION_STEPS as f64;
    let steps: Vec<f64> = (-TRANSLATION_STEPS..=TRANSLATION_STEPS).map(|i| i as f64 * step).collect();
    let mut grid = Vec::new();
    for &x in &steps {
        for &y in &steps {
            for &z in &steps {
                grid.push(((x * x + y * y + z * z).sqrt(), perturb_in_lidar_frame(reference, [0.0; 3], [x, y, z])));
            }
        }
    }
    grid
}

struct Case {
    group: String,
    rotation: Option<[Verdict; SCORES]>,
    translation: Option<[Verdict; SCORES]>,
}

fn run_case(
    group: &str,
    name: &str,
    frame: (&PointCloud, &image::RgbImage, &CameraModel),
    reference: &Extrinsic,
    args: &LandscapeArgs,
) -> Result<Case> {
    let (nid, edges) = (NidParams::default(), EdgeParams::default());
    let (cloud, image, camera) = frame;
    let input = FrameInput::new(cloud, image, camera);
    let scorer = Scorer::new(&[input], reference, &nid, &edges, &GraphSegmenterParams::default());
    let case = Case {
        group: group.into(),
        rotation: judge_grid(&scorer, args.level, &rotation_grid(reference, args.rotation_deg as i32)),
        translation: judge_grid(&scorer, args.level, &translation_grid(reference, args.translation_m)),
    };
    let cells = |v: &Option<[Verdict; SCORES]>, unit: &str, digits: usize| match v {
        Some(v) => v
            .iter()
            .map(|v| format!("{:.digits$} {unit} ({})", v.minimum_at, v.better_than_reference))
            .collect::<Vec<_>>()
            .join(" | "),
        None => ["—"; SCORES].join(" | "),
    };
    say!("| {group} | {name} | {} | {} |", cells(&case.rotation, "°", 1), cells(&case.translation, "m", 2));
    Ok(case)
}

pub fn landscape(args: &LandscapeArgs) -> Result<()> {
    say!(
        "Grid minimum's distance from the reference (and how many grid poses score better than it), on level {}: \
         rotation grid ±{}° (1° steps), translation grid ±{} m ({:.3} m steps).",
        args.level,
        args.rotation_deg,
        args.translation_m,
        args.translation_m / TRANSLATION_STEPS as f64
    );
    say!("");
    say!("| group | scene | rotation: NID | edges | consistency | judge | translation: NID | edges | consistency | judge |");
    say!("|---|---|---|---|---|---|---|---|---|---|");
    let mut cases = Vec::new();
    for model in [LidarModel::Mid70, LidarModel::Spin64] {
        for seed in 0..args.seeds {
            // As `bench accuracy`'s suites: 1 s of Mid-70, one spin64 revolution.
            let seconds = if model == LidarModel::Mid70 { 1.0 } else { 0.1 };
            let f = simulate(&SimParams { seed, lidar: model, seconds: Some(seconds), ..Default::default() });
            let frame = (&f.cloud, &f.image, &f.camera);
            cases.push(run_case(&format!("synthetic {model}"), &format!("seed {seed}"), frame, &f.truth, args)?);
        }
    }
    let real = args.real.clone().or_else(|| {
        let default = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real");
        default.is_dir().then_some(default)
    });
    if let Some(dir) = real {
        let frames =
            datasets::discover(&dir).with_context(|| format!("reading real frames under {}", dir.display()))?;
        for f in &frames {
            let group = if f.reference_doubtful { "real (doubtful reference)" } else { "real" };
            cases.push(run_case(group, &f.name, (&f.cloud, &f.image, &f.camera), &f.reference, args)?);
        }
    }
    summarise(&cases, args)
}

/// Per group and score: the scenes whose grid minimum lies within one grid
/// step of the reference (1°; one translation step).
fn summarise(cases: &[Case], args: &LandscapeArgs) -> Result<()> {
    let translation_step = args.translation_m / TRANSLATION_STEPS as f64;
    say!("");
    say!(
        "| group | scenes | rotation minimum within 1°: NID | edges | consistency | judge | \
         translation minimum within {translation_step:.3} m: NID | edges | consistency | judge |"
    );
    say!("|---|---|---|---|---|---|---|---|---|---|");
    for (group, of) in crate::bench::by_group(cases, |c| &c.group) {
        let count = |grid: fn(&Case) -> Option<[Verdict; SCORES]>, score: usize, within: f64| {
            of.iter().filter(|c| grid(c).is_some_and(|v| v[score].minimum_at <= within + 1e-9)).count()
        };
        let row = |grid: fn(&Case) -> Option<[Verdict; SCORES]>, within: f64| {
            (0..SCORES).map(|s| format!("{}/{}", count(grid, s, within), of.len())).collect::<Vec<_>>().join(" | ")
        };
        say!(
            "| {group} | {} | {} | {} |",
            of.len(),
            row(|c| c.rotation, 1.0),
            row(|c| c.translation, translation_step)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use lcec::geometry::canonical_extrinsic;
    use lcec::metrics::camera_centre_in_lidar;

    #[test]
    fn each_grid_holds_the_reference_once_and_measures_distances_from_it() {
        let reference = canonical_extrinsic();
        let rotations = rotation_grid(&reference, 2);
        assert_eq!(rotations.len(), 125);
        assert_eq!(rotations.iter().filter(|(d, _)| *d < 1e-9).count(), 1);
        for (distance, pose) in &rotations {
            assert!((reference.rotation.angle_to(&pose.rotation).to_degrees() - distance).abs() < 1e-9);
            assert!((camera_centre_in_lidar(pose) - camera_centre_in_lidar(&reference)).norm() < 1e-9);
        }
        let shifts = translation_grid(&reference, 0.3);
        assert_eq!(shifts.len(), 13usize.pow(3));
        assert_eq!(shifts.iter().filter(|(d, _)| *d < 1e-9).count(), 1);
        for (distance, pose) in &shifts {
            let moved = (camera_centre_in_lidar(pose) - camera_centre_in_lidar(&reference)).norm();
            assert!((moved - distance).abs() < 1e-9, "{moved} vs {distance}");
            assert!(reference.rotation.angle_to(&pose.rotation) < 1e-9);
        }
    }
}
