//! `lcec demo`: the embedded-default run. Renders a synthetic Livox Mid-70
//! scene (1 s of points, a 1200×800 image), calibrates it target-free from the
//! canonical pose of eq. 3, and reports the result against the ground truth,
//! with overlays before and after.

use anyhow::{Context, Result};
use clap::Args;
use lcec::calibrate::{Calibrator, FrameInput};
use lcec::geometry::canonical_extrinsic;
use lcec::io::extrinsic::write_extrinsic_json;
use lcec::io::image::write_rgb_image;
use lcec::metrics::{extrinsic_errors, projection_displacement};
use lcec::overlay::{draw_overlay, OverlayParams};
use lcec::sim::{simulate, LidarModel, SimParams};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct DemoArgs {
    /// Where to write the frame directory, overlays and the result.
    #[arg(long, default_value = "lcec-demo")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let started = Instant::now();
    let frame = simulate(&SimParams { seed: args.seed, lidar: LidarModel::Mid70, ..Default::default() });
    let rendered = started.elapsed();
    let frame_dir = args.out.join("frame");
    super::sim::write_sim_frame(&frame_dir, &frame)?;
    say!(
        "rendered synthetic Mid-70 scene (seed {}): {} points over 1 s, {}×{} image in {:.2} s → {}",
        args.seed,
        frame.cloud.len(),
        frame.camera.width,
        frame.camera.height,
        rendered.as_secs_f64(),
        frame_dir.display()
    );
    let start = canonical_extrinsic();
    let before = extrinsic_errors(&start, &frame.truth);
    say!(
        "start (canonical pose, eq. 3): geodesic {:.3}°  e_t {:.3} m from the truth",
        before.geodesic_deg,
        before.e_t_m
    );

    let calibration = Calibrator::default()
        .calibrate(&[FrameInput::new(&frame.cloud, &frame.image, &frame.camera)], &start)
        .context("the demo calibration failed")?;
    let t = calibration.t_camera_lidar;
    let after = extrinsic_errors(&t, &frame.truth);
    let eps = projection_displacement(&frame.camera, &t, &frame.truth, &frame.cloud.points);
    say!(
        "calibrated in {:.2} s: geodesic {:.3}°  e_r {:.3}°  e_t {:.4} m  ε {:.2} px  ({} inliers of {} correspondences)",
        calibration.times.total.as_secs_f64(),
        after.geodesic_deg,
        after.e_r_deg,
        after.e_t_m,
        eps.unwrap_or(f64::NAN),
        calibration.inliers,
        calibration.correspondences
    );
    for warning in &calibration.warnings {
        say!("warning: {warning}");
    }
    let result_path = args.out.join("extrinsic_calibrated.json");
    write_extrinsic_json(&result_path, &t, Some(&calibration.diagnostics_json()))?;
    say!("result: {}", result_path.display());
    for (name, pose) in [("overlay_start.png", &start), ("overlay_calibrated.png", &t)] {
        let path = args.out.join(name);
        write_rgb_image(
            &path,
            &draw_overlay(&frame.image, &frame.camera, pose, &frame.cloud, &OverlayParams::default()),
        )?;
        say!("overlay: {}", path.display());
    }
    Ok(())
}
