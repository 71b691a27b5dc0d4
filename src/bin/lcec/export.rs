//! `lcec export`: an extrinsic JSON in the forms other tools take.

use anyhow::Result;
use clap::{Args, ValueEnum};
use lcec::io::extrinsic::{format_kitti, format_ros_static_transform, format_urdf_joint, read_extrinsic_json};
use std::path::PathBuf;

#[derive(Clone, Copy, ValueEnum)]
pub enum ExportFormat {
    /// KITTI `Tr_velo_to_cam:` line (LiDAR → camera).
    Kitti,
    /// `static_transform_publisher` arguments: camera pose in the LiDAR frame.
    Ros,
    /// URDF fixed joint, LiDAR link → camera optical link.
    Urdf,
}

#[derive(Args)]
pub struct ExportArgs {
    /// The extrinsic (project JSON).
    pub extrinsic: PathBuf,
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// TF frame / URDF link of the LiDAR.
    #[arg(long, default_value = "lidar")]
    pub lidar_frame: String,
    /// TF frame / URDF link of the camera's optical frame (x right, y down, z forward).
    #[arg(long, default_value = "camera_optical")]
    pub camera_frame: String,
}

pub fn run(args: &ExportArgs) -> Result<()> {
    let t = read_extrinsic_json(&args.extrinsic)?;
    let text = match args.format {
        ExportFormat::Kitti => format_kitti(&t),
        ExportFormat::Ros => format_ros_static_transform(&t, &args.lidar_frame, &args.camera_frame),
        ExportFormat::Urdf => format_urdf_joint(&t, &args.lidar_frame, &args.camera_frame),
    };
    {
        use std::io::Write as _;
        std::io::stdout().write_all(text.as_bytes())?;
    }
    Ok(())
}
