//! `lcec demo`: the embedded-default run. Renders a synthetic Livox Mid-70
//! scene, perturbs its ground truth the way a knocked sensor would be, and
//! reports the metrics and overlays. (Calibration joins when the calibration
//! core lands.)

use anyhow::{Context, Result};
use clap::Args;
use lcec::io::extrinsic::write_extrinsic_json;
use lcec::io::frame::{write_frame, FrameContents};
use lcec::io::image::write_rgb_image;
use lcec::metrics::{extrinsic_errors, perturb_in_lidar_frame, projection_displacement};
use lcec::overlay::{draw_overlay, OverlayParams};
use lcec::sim::{simulate, LidarModel, SimParams};
use std::path::PathBuf;
use std::time::Instant;

/// The demo's perturbation: yaw, pitch, roll (°) and camera-centre shift (m).
const PERTURBATION_DEG: [f64; 3] = [2.0, -1.0, 0.5];
const PERTURBATION_M: [f64; 3] = [0.05, -0.03, 0.04];

#[derive(Args)]
pub struct DemoArgs {
    /// Where to write the frame directory, overlays and extrinsics.
    #[arg(long, default_value = "lcec-demo")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let started = Instant::now();
    let params = SimParams { seed: args.seed, lidar: LidarModel::Mid70, ..Default::default() };
    let frame = simulate(&params);
    let rendered = started.elapsed();
    let frame_dir = args.out.join("frame");
    write_frame(
        &frame_dir,
        FrameContents {
            cloud: &frame.cloud,
            image: &frame.image,
            camera: &frame.camera,
            ground_truth: Some(&frame.truth),
            initial: None,
        },
    )
    .with_context(|| format!("writing {}", frame_dir.display()))?;
    say!(
        "rendered synthetic Mid-70 scene (seed {}): {} points over 1 s, {}×{} image in {:.2} s → {}",
        args.seed,
        frame.cloud.len(),
        frame.camera.width,
        frame.camera.height,
        rendered.as_secs_f64(),
        frame_dir.display()
    );

    let perturbed = perturb_in_lidar_frame(&frame.truth, PERTURBATION_DEG, PERTURBATION_M);
    let perturbed_path = args.out.join("extrinsic_perturbed.json");
    write_extrinsic_json(&perturbed_path, &perturbed, None)?;
    let errors = extrinsic_errors(&perturbed, &frame.truth);
    let eps = projection_displacement(&frame.camera, &perturbed, &frame.truth, &frame.cloud.points);
    say!(
        "perturbed extrinsic ({}): geodesic {:.3}°  e_r {:.3}°  e_t {:.4} m  ε {:.1} px",
        perturbed_path.display(),
        errors.geodesic_deg,
        errors.e_r_deg,
        errors.e_t_m,
        eps.unwrap_or(f64::NAN)
    );

    for (name, t) in [("overlay_truth.png", &frame.truth), ("overlay_perturbed.png", &perturbed)] {
        let path = args.out.join(name);
        write_rgb_image(&path, &draw_overlay(&frame.image, &frame.camera, t, &frame.cloud, &OverlayParams::default()))?;
        say!("overlay: {}", path.display());
    }
    say!("calibration: not yet available in this build (the calibration core is the next issue)");
    Ok(())
}
