//! `lcec sim`: write a synthetic frame directory.

use crate::recording::{write_recording, Drive, RecordingParams};
use anyhow::{Context, Result};
use clap::Args;
use lcec::io::frame::{write_frame, FrameContents};
use lcec::sim::{simulate, LidarModel, SimFrame, SimParams};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct SimArgs {
    /// Frame directory to create (or overwrite).
    pub out_dir: PathBuf,
    /// Scene, mounting and noise seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// LiDAR scan pattern: mid70, mid360 or spin64.
    #[arg(long, default_value = "mid70")]
    pub lidar: LidarModel,
    /// Accumulation window in seconds [default: 1 for Livox, 0.1 for spin64].
    #[arg(long)]
    pub seconds: Option<f64>,
    /// The rig drives forward (LiDAR x) at this speed while it scans (m/s):
    /// the cloud is as measured, smeared along the motion, with per-point
    /// times; the picture is taken at the window's centre.
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
    /// Write a recording of a drive instead of one frame, `--seconds` long
    /// [default 4.8]: `lidar.pcap` (the LiDAR's point packets, real SDK1/SDK2
    /// bytes), `camera/` (10 Hz JPEG frames with `timestamps.txt`),
    /// `camera.yaml` and `extrinsic_gt.json` — what `lcecd` replays with
    /// `[lidar] replay` (mid70 and mid360 only).
    #[arg(long)]
    pub recording: bool,
    /// With `--recording`: drive this far forward and back again (m) instead
    /// of at `--speed`, at rest at both ends; the period must be a multiple
    /// of 0.6 s (Mid-70) or 0.3 s (Mid-360), so that a looped replay is seamless.
    #[arg(long, requires = "recording", conflicts_with = "speed")]
    pub shuttle: Option<f64>,
    /// With `--shuttle`: the shuttle's path curves to the left and back
    /// (m; y = W·(1 − cos 2πx/L) over its length L: 2W out mid-way), the rig
    /// heading along it, so that its turn rate changes all the time; at most L/2π.
    #[arg(long, requires = "shuttle", default_value_t = 0.0)]
    pub weave: f64,
}

/// Writes a simulated frame as a frame directory with its `extrinsic_gt.json`.
pub fn write_sim_frame(dir: &Path, frame: &SimFrame) -> Result<()> {
    let contents = FrameContents {
        cloud: &frame.cloud,
        image: &frame.image,
        camera: &frame.camera,
        ground_truth: Some(&frame.truth),
        initial: None,
    };
    write_frame(dir, contents).with_context(|| format!("writing frame directory {}", dir.display()))
}

/// `--speed` of `sim` and `bench accuracy`: a road vehicle's, finite.
pub fn check_speed(speed_mps: f64) -> Result<()> {
    anyhow::ensure!(
        speed_mps.is_finite() && speed_mps.abs() <= 60.0,
        "--speed must be within ±60 m/s, got {speed_mps}"
    );
    Ok(())
}

pub fn run(args: &SimArgs) -> Result<()> {
    if args.recording {
        return record(args);
    }
    if let Some(s) = args.seconds {
        anyhow::ensure!(s.is_finite() && s > 0.0 && s <= 60.0, "--seconds must be in (0, 60], got {s}");
    }
    check_speed(args.speed)?;
    let params = SimParams {
        seed: args.seed,
        lidar: args.lidar,
        seconds: args.seconds,
        speed_mps: args.speed,
        ..Default::default()
    };
    let frame = simulate(&params);
    write_sim_frame(&args.out_dir, &frame)?;
    say!(
        "wrote {}: {} points ({}, {:.2} s), {}×{} image, extrinsic_gt.json",
        args.out_dir.display(),
        frame.cloud.len(),
        args.lidar,
        params.capture_seconds(),
        frame.camera.width,
        frame.camera.height
    );
    Ok(())
}

fn record(args: &SimArgs) -> Result<()> {
    check_speed(args.speed)?;
    let drive = match args.shuttle {
        Some(length_m) => Drive::Shuttle { length_m, weave_m: args.weave },
        None => Drive::Straight { speed_mps: args.speed },
    };
    let params = RecordingParams { seed: args.seed, lidar: args.lidar, seconds: args.seconds.unwrap_or(4.8), drive };
    let written = write_recording(&args.out_dir, &params)
        .with_context(|| format!("writing the recording {}", args.out_dir.display()))?;
    say!(
        "wrote {}: {:.1} s of {} ({} packets, {} points) and {} camera frames, extrinsic_gt.json",
        args.out_dir.display(),
        params.seconds,
        args.lidar,
        written.packets,
        written.points,
        written.frames
    );
    Ok(())
}
