//! `lcec sim`: write a synthetic frame directory.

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
