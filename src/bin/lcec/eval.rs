//! `lcec eval`: errors of an estimate against a reference extrinsic.

use anyhow::Result;
use clap::Args;
use lcec::io::extrinsic::read_extrinsic_json;
use lcec::io::Frame;
use lcec::metrics::{extrinsic_errors, projection_displacement};
use std::path::PathBuf;

#[derive(Args)]
pub struct EvalArgs {
    /// The estimated extrinsic (project JSON).
    #[arg(long)]
    pub estimate: PathBuf,
    /// The reference extrinsic (project JSON), e.g. a frame's extrinsic_gt.json.
    #[arg(long)]
    pub truth: PathBuf,
    /// A frame directory: also report ε, the mean pixel displacement of its cloud.
    #[arg(long)]
    pub frame: Option<PathBuf>,
    /// End with one JSON object on the last line of stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let estimate = read_extrinsic_json(&args.estimate)?;
    let truth = read_extrinsic_json(&args.truth)?;
    let errors = extrinsic_errors(&estimate, &truth);
    let [yaw, pitch, roll] = errors.euler_delta_deg;
    let [x, y, z] = errors.translation_delta_m;
    say!(
        "rotation:    geodesic {:.4}°   e_r {:.4}°   (yaw {yaw:+.4}° pitch {pitch:+.4}° roll {roll:+.4}°, LiDAR frame)",
        errors.geodesic_deg,
        errors.e_r_deg
    );
    say!("translation: e_t {:.4} m   (camera centre Δx {x:+.4} Δy {y:+.4} Δz {z:+.4} m, LiDAR frame)", errors.e_t_m);
    let mut reprojection = None;
    if let Some(dir) = &args.frame {
        let frame = Frame::load(dir)?;
        reprojection = projection_displacement(&frame.camera, &estimate, &truth, &frame.cloud.points);
        match reprojection {
            Some(eps) => say!("reprojection: ε {eps:.3} px (mean displacement of the cloud's in-image points)"),
            None => say!("reprojection: no point of the cloud lands in the image under the reference"),
        }
    }
    if args.json {
        let mut value = serde_json::to_value(errors)?;
        value["reprojection_px"] = serde_json::json!(reprojection);
        say!("{}", serde_json::to_string(&value)?);
    }
    Ok(())
}
