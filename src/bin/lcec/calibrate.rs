//! `lcec calibrate`: target-free calibration of one rig from frame directories.

use crate::segmenter::SegmenterArgs;
use anyhow::{Context, Result};
use clap::Args;
use lcec::calibrate::{CalibrateParams, CalibrationError, Calibrator, FrameInput};
use lcec::capture_velocity::{measured_velocity, CaptureVelocityParams};
use lcec::deskew::{deskew, RigVelocity};
use lcec::geometry::{canonical_extrinsic, Extrinsic};
use lcec::io::extrinsic::{matrix_rows, read_extrinsic_json, write_extrinsic_json};
use lcec::io::image::write_rgb_image;
use lcec::io::Frame;
use lcec::overlay::{draw_overlay, OverlayParams};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct CalibrateArgs {
    /// Frame directories of one rig (solved jointly).
    #[arg(required = true)]
    pub frames: Vec<PathBuf>,
    /// The directories are the cameras of one rig around one LiDAR: each
    /// one's extrinsic_init.json fixes its camera's pose relative to the
    /// first's, and only the LiDAR's mounting is solved, for all of them at
    /// once. The result is the first camera's; every camera's is printed and
    /// written beside it.
    #[arg(long)]
    pub rig: bool,
    /// Initial extrinsic [default: the first frame's extrinsic_init.json, else the canonical pose].
    #[arg(long)]
    pub initial: Option<PathBuf>,
    #[command(flatten)]
    pub segmenter: SegmenterArgs,
    /// Maximum virtual-camera iterations.
    #[arg(long, default_value_t = 5)]
    pub iterations: usize,
    /// Write the result (project JSON with diagnostics).
    #[arg(long)]
    pub output: Option<PathBuf>,
    /// Write the first frame's image with the cloud overlaid under the result.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Write LIP, masks and matches of every iteration as PNGs.
    #[arg(long)]
    pub debug_dir: Option<PathBuf>,
    /// Largest correction to accept, as DEGREES,METRES from the initial
    /// extrinsic; results beyond are refused as mismatches [default: 12,0.6,
    /// for a first calibration from the canonical pose].
    #[arg(long, value_delimiter = ',', value_name = "DEG,M")]
    pub max_correction: Option<Vec<f64>>,
    /// The rig was moving while the clouds were taken: `odometry` measures
    /// each cloud's velocity from its own 0.1 s windows; VX,VY,VZ (m/s) or
    /// VX,VY,VZ,WX,WY,WZ (m/s, rad/s, LiDAR frame) gives it. Each cloud is
    /// deskewed into the LiDAR frame of the middle of its time span, where
    /// the picture is taken (the clouds need per-point times).
    #[arg(long, value_name = "odometry|VX,VY,VZ[,WX,WY,WZ]", allow_hyphen_values = true)]
    pub velocity: Option<String>,
}

/// How `--velocity` gives each cloud its velocity.
enum VelocitySource {
    Odometry,
    Given(RigVelocity),
}

impl VelocitySource {
    fn parse(text: &str) -> Result<Self> {
        if text == "odometry" {
            return Ok(Self::Odometry);
        }
        let values: Vec<f64> = text
            .split(',')
            .map(|v| v.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
            .collect::<Option<_>>()
            .with_context(|| {
                format!("--velocity: `{text}` is not `odometry` nor finite numbers VX,VY,VZ[,WX,WY,WZ]")
            })?;
        let vector = |i: usize| Vector3::new(values[i], values[i + 1], values[i + 2]);
        match values.len() {
            3 => Ok(Self::Given(RigVelocity { linear: vector(0), angular: Vector3::zeros() })),
            6 => Ok(Self::Given(RigVelocity { linear: vector(0), angular: vector(3) })),
            n => anyhow::bail!("--velocity takes three (VX,VY,VZ) or six (…,WX,WY,WZ) numbers, got {n}"),
        }
    }
}

/// `frame`'s cloud deskewed into the LiDAR frame of the middle of its time span.
fn deskew_frame(frame: &mut Frame, source: &VelocitySource) -> Result<()> {
    let context = || format!("--velocity: the cloud of {}", frame.dir.display());
    let velocity = match source {
        VelocitySource::Given(velocity) => *velocity,
        VelocitySource::Odometry => {
            let v = measured_velocity(&frame.cloud, &CaptureVelocityParams::default()).with_context(context)?;
            let (l, w) = (v.linear, v.angular);
            say!(
                "{}: measured velocity {:.2},{:.2},{:.2} m/s, {:.3},{:.3},{:.3} rad/s",
                frame.dir.display(),
                l.x,
                l.y,
                l.z,
                w.x,
                w.y,
                w.z
            );
            v
        }
    };
    let middle_s = frame.cloud.time_span().map_or(0.0, |(first, last)| (first + last) / 2.0);
    frame.cloud = deskew(&frame.cloud, &velocity, middle_s).with_context(context)?;
    Ok(())
}

pub fn run(args: &CalibrateArgs) -> Result<()> {
    anyhow::ensure!((1..=50).contains(&args.iterations), "--iterations must be 1..50, got {}", args.iterations);
    let mut frames: Vec<Frame> = args.frames.iter().map(|dir| Frame::load(dir)).collect::<Result<_, _>>()?;
    if let Some(velocity) = &args.velocity {
        let source = VelocitySource::parse(velocity)?;
        frames.iter_mut().try_for_each(|frame| deskew_frame(frame, &source))?;
    }
    let (initial, initial_source) = initial_extrinsic(args, &frames[0])?;
    let mut params =
        CalibrateParams { max_iterations: args.iterations, keep_debug: args.debug_dir.is_some(), ..Default::default() };
    if let Some(correction) = &args.max_correction {
        let positive = |v: f64| v > 0.0 && v.is_finite();
        let &[deg, m] = &correction[..] else {
            anyhow::bail!("--max-correction must be two positive numbers DEG,M, got {} values", correction.len())
        };
        anyhow::ensure!(
            positive(deg) && positive(m),
            "--max-correction must be two positive numbers DEG,M (degrees, metres), got {deg},{m}"
        );
        (params.nid.max_rotation_deg, params.nid.max_translation_m) = (deg, m);
    }
    let calibrator = Calibrator::new(params, args.segmenter.load()?);
    let from_primary = cameras_of_rig(args, &frames)?;
    let inputs: Vec<FrameInput> = frames
        .iter()
        .zip(&from_primary)
        .map(|(f, rig)| FrameInput { from_primary: *rig, ..FrameInput::new(&f.cloud, &f.image, &f.camera) })
        .collect();
    let calibration = match calibrator.calibrate(&inputs, &initial) {
        Ok(calibration) => calibration,
        Err(error) => {
            // What the guard kept out, for a person to look at (e.g. with
            // `lcec eval --estimate`): printed, never written as a result.
            if let CalibrationError::Refused { candidate, .. } = &error {
                eprintln!("the refused candidate, not written (for inspection only):");
                matrix_lines(candidate).iter().for_each(|line| eprintln!("{line}"));
            }
            return Err(anyhow::Error::new(error).context("calibration failed; no result written"));
        }
    };

    let t = calibration.t_camera_lidar;
    say!(
        "calibrated {} frame(s) from {initial_source} in {:.2} s",
        frames.len(),
        calibration.times.total.as_secs_f64()
    );
    let (r, p) = (calibration.rotation_sigma_deg, calibration.translation_sigma_m);
    say!(
        "  correspondences {}  inliers {}  ε {:.2} px  NID {:.4} → {:.4}{}",
        calibration.correspondences,
        calibration.inliers,
        calibration.mean_error_px,
        calibration.start_nid.unwrap_or(f64::NAN),
        calibration.final_nid.unwrap_or(f64::NAN),
        if calibration.refined { " (refined)" } else { "" }
    );
    say!("  1σ: rotation {:.3}° {:.3}° {:.3}°  translation {:.3} {:.3} {:.3} m", r[0], r[1], r[2], p[0], p[1], p[2]);
    for line in matrix_lines(&t) {
        say!("{line}");
    }
    for warning in &calibration.warnings {
        say!("  warning: {warning}");
    }
    let mut cameras = Vec::new();
    for (input, dir) in inputs.iter().zip(&args.frames).filter(|(input, _)| input.from_primary.is_some()) {
        let pose = input.pose(&t);
        say!("  {}:", dir.display());
        for line in matrix_lines(&pose) {
            say!("{line}");
        }
        cameras.push(serde_json::json!({ "frame": dir.display().to_string(), "T_camera_lidar": matrix_rows(&pose) }));
    }
    if let Some(path) = &args.output {
        let mut diagnostics = calibration.diagnostics_json();
        diagnostics["initial"] =
            serde_json::json!({ "source": initial_source, "T_camera_lidar": matrix_rows(&initial) });
        diagnostics["frames"] =
            serde_json::json!(args.frames.iter().map(|f| f.display().to_string()).collect::<Vec<_>>());
        if args.rig {
            diagnostics["other_cameras"] = serde_json::json!(cameras);
        }
        write_extrinsic_json(path, &t, Some(&diagnostics))?;
        say!("wrote {}", path.display());
    }
    if let Some(path) = &args.overlay {
        let frame = &frames[0];
        write_rgb_image(path, &draw_overlay(&frame.image, &frame.camera, &t, &frame.cloud, &OverlayParams::default()))?;
        say!("wrote {}", path.display());
    }
    if let Some(dir) = &args.debug_dir {
        write_debug_images(dir, &frames[0], &calibration)?;
        say!("wrote debug images to {}", dir.display());
    }
    Ok(())
}

/// The rows of an extrinsic as the summary prints them.
fn matrix_lines(t: &Extrinsic) -> Vec<String> {
    matrix_rows(t)
        .iter()
        .map(|row| format!("  [{:>10.6} {:>10.6} {:>10.6} {:>10.5}]", row[0], row[1], row[2], row[3]))
        .collect()
}

/// Per frame, its camera's pose relative to the first camera's (`None`: the
/// first camera's own frames; all of them without `--rig`).
fn cameras_of_rig(args: &CalibrateArgs, frames: &[Frame]) -> Result<Vec<Option<Extrinsic>>> {
    if !args.rig {
        return Ok(vec![None; frames.len()]);
    }
    let init = |f: &Frame| {
        f.initial.with_context(|| {
            format!("--rig: {} has no extrinsic_init.json, which places its camera in the rig", f.dir.display())
        })
    };
    let primary = init(&frames[0])?;
    frames.iter().enumerate().map(|(i, f)| Ok((i > 0).then_some(init(f)? * primary.inverse()))).collect()
}

fn initial_extrinsic(args: &CalibrateArgs, first: &Frame) -> Result<(Extrinsic, String)> {
    Ok(match (&args.initial, first.initial) {
        (Some(path), _) => (read_extrinsic_json(path)?, path.display().to_string()),
        (None, Some(t)) => (t, first.dir.join("extrinsic_init.json").display().to_string()),
        (None, None) => (canonical_extrinsic(), "the canonical pose (eq. 3)".to_string()),
    })
}

fn write_debug_images(dir: &Path, frame: &Frame, calibration: &lcec::calibrate::Calibration) -> Result<()> {
    use lcec::overlay::{draw_iteration, DebugPicture};
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    if let Some(first) = calibration.debug.first() {
        write_rgb_image(&dir.join("rgb_masks.png"), &draw_iteration(&frame.image, first, DebugPicture::RgbMasks))?;
    }
    for (k, it) in calibration.debug.iter().enumerate() {
        for picture in [DebugPicture::Lip, DebugPicture::LipMasks, DebugPicture::Matches] {
            write_rgb_image(
                &dir.join(format!("{}_{k}.png", picture.stem())),
                &draw_iteration(&frame.image, it, picture),
            )?;
        }
    }
    Ok(())
}
