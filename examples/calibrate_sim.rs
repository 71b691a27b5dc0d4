//! Calibrate a synthetic Mid-70 scene with the library API (the README's snippet).

use lcec::calibrate::{Calibrator, FrameInput};
use lcec::geometry::canonical_extrinsic;
use lcec::metrics::extrinsic_errors;
use lcec::sim::{simulate, LidarModel, SimParams};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frame = simulate(&SimParams { seed: 1, lidar: LidarModel::Mid70, ..Default::default() });
    let input = FrameInput::new(&frame.cloud, &frame.image, &frame.camera);
    let calibration = Calibrator::default().calibrate(&[input], &canonical_extrinsic())?;
    let errors = extrinsic_errors(&calibration.t_camera_lidar, &frame.truth);
    println!("{:.3}° / {:.4} m, {} inliers", errors.geodesic_deg, errors.e_t_m, calibration.inliers);
    for warning in &calibration.warnings {
        println!("warning: {warning}");
    }
    Ok(())
}
