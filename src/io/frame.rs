//! The frame directory (`shared/DATA.md`): the unit every tool exchanges.
//!
//! ```text
//! <frame>/cloud.pcd | cloud.bin | cloud.pcd.bin   LiDAR points, LiDAR frame (m)
//! <frame>/image.png | image.jpg                   camera image
//! <frame>/camera.yaml                             ROS camera_info intrinsics
//! <frame>/extrinsic_init.json                     optional initial guess
//! <frame>/extrinsic_gt.json                       optional reference (evaluation only)
//! ```
//!
//! [`Frame::load`] never reads `extrinsic_gt.json`: a calibrator cannot peek at
//! the answer by accident. Evaluation reads it through [`read_ground_truth`].

use super::error::{Error, Result};
use super::extrinsic::{read_extrinsic_json, write_extrinsic_json};
use super::image::{read_rgb_image, write_rgb_image};
use super::intrinsics::{read_camera_yaml, write_camera_yaml};
use super::pcd::{read_pcd, write_pcd, PcdEncoding};
use super::raw_cloud::{read_raw_cloud, RawCloudLayout};
use crate::cloud::{DropCounts, PointCloud};
use crate::geometry::{CameraModel, Extrinsic};
use image::RgbImage;
use std::path::{Path, PathBuf};

pub const CLOUD_PCD: &str = "cloud.pcd";
pub const CLOUD_KITTI: &str = "cloud.bin";
pub const CLOUD_NUSCENES: &str = "cloud.pcd.bin";
pub const IMAGE_PNG: &str = "image.png";
pub const IMAGE_JPG: &str = "image.jpg";
pub const CAMERA_YAML: &str = "camera.yaml";
pub const EXTRINSIC_INIT: &str = "extrinsic_init.json";
pub const EXTRINSIC_GT: &str = "extrinsic_gt.json";

/// One synchronised LiDAR sweep and camera image of a rig.
#[derive(Debug, Clone)]
pub struct Frame {
    pub dir: PathBuf,
    pub cloud: PointCloud,
    /// Points dropped while reading the cloud.
    pub drops: DropCounts,
    pub image: RgbImage,
    pub camera: CameraModel,
    /// `extrinsic_init.json`, when present.
    pub initial: Option<Extrinsic>,
}

impl Frame {
    /// Loads a frame directory, checking that the image matches the intrinsics.
    pub fn load(dir: &Path) -> Result<Self> {
        if !dir.is_dir() {
            return Err(frame_error(dir, "is not a directory".into()));
        }
        let (cloud, drops) = read_cloud(dir)?;
        let image_path = first_existing(dir, &[IMAGE_PNG, IMAGE_JPG])
            .ok_or_else(|| frame_error(dir, format!("no camera image: expected {IMAGE_PNG} or {IMAGE_JPG}")))?;
        let image = read_rgb_image(&image_path)?;
        let camera_path = dir.join(CAMERA_YAML);
        if !camera_path.is_file() {
            return Err(frame_error(dir, format!("no intrinsics: expected {CAMERA_YAML} (ROS camera_info YAML)")));
        }
        let camera = read_camera_yaml(&camera_path)?;
        if image.dimensions() != (camera.width, camera.height) {
            return Err(frame_error(
                dir,
                format!(
                    "{} is {}×{} but {CAMERA_YAML} says {}×{}",
                    image_path.file_name().and_then(|n| n.to_str()).unwrap_or("image"),
                    image.width(),
                    image.height(),
                    camera.width,
                    camera.height
                ),
            ));
        }
        let initial = read_optional_extrinsic(&dir.join(EXTRINSIC_INIT))?;
        Ok(Self { dir: dir.to_path_buf(), cloud, drops, image, camera, initial })
    }
}

fn frame_error(dir: &Path, message: String) -> Error {
    Error::FrameDirectory { dir: dir.to_path_buf(), message }
}

fn first_existing(dir: &Path, names: &[&str]) -> Option<PathBuf> {
    names.iter().map(|n| dir.join(n)).find(|p| p.is_file())
}

/// Reads the frame's cloud, whichever of the accepted files it has.
pub fn read_cloud(dir: &Path) -> Result<(PointCloud, DropCounts)> {
    let path = first_existing(dir, &[CLOUD_PCD, CLOUD_KITTI, CLOUD_NUSCENES]).ok_or_else(|| {
        frame_error(dir, format!("no point cloud: expected {CLOUD_PCD}, {CLOUD_KITTI} or {CLOUD_NUSCENES}"))
    })?;
    match path.file_name().and_then(|n| n.to_str()) {
        Some(CLOUD_PCD) => read_pcd(&path).map(|d| (d.cloud, d.drops)),
        Some(CLOUD_KITTI) => read_raw_cloud(&path, RawCloudLayout::KittiXyzi),
        _ => read_raw_cloud(&path, RawCloudLayout::NuScenesXyzir),
    }
}

fn read_optional_extrinsic(path: &Path) -> Result<Option<Extrinsic>> {
    path.is_file().then(|| read_extrinsic_json(path)).transpose()
}

/// Reads `extrinsic_gt.json` of a frame directory, if it has one.
pub fn read_ground_truth(dir: &Path) -> Result<Option<Extrinsic>> {
    read_optional_extrinsic(&dir.join(EXTRINSIC_GT))
}

/// What to write into a new frame directory.
#[derive(Debug, Clone, Copy)]
pub struct FrameContents<'a> {
    pub cloud: &'a PointCloud,
    pub image: &'a RgbImage,
    pub camera: &'a CameraModel,
    pub ground_truth: Option<&'a Extrinsic>,
    pub initial: Option<&'a Extrinsic>,
}

/// Writes a frame directory (binary PCD, PNG, ROS YAML, JSON extrinsics),
/// creating the directory if needed.
pub fn write_frame(dir: &Path, contents: FrameContents<'_>) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    write_pcd(&dir.join(CLOUD_PCD), contents.cloud, PcdEncoding::Binary)?;
    write_rgb_image(&dir.join(IMAGE_PNG), contents.image)?;
    write_camera_yaml(&dir.join(CAMERA_YAML), contents.camera)?;
    if let Some(t) = contents.ground_truth {
        write_extrinsic_json(&dir.join(EXTRINSIC_GT), t, None)?;
    }
    if let Some(t) = contents.initial {
        write_extrinsic_json(&dir.join(EXTRINSIC_INIT), t, None)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::canonical_extrinsic;
    use nalgebra::Point3;

    fn contents_parts() -> (PointCloud, RgbImage, CameraModel) {
        let cloud = PointCloud {
            points: vec![Point3::new(5.0, 0.0, 0.0), Point3::new(6.0, 1.0, 0.5)],
            intensity: Some(vec![10.0, 20.0]),
            ..Default::default()
        };
        (cloud, RgbImage::new(40, 30), CameraModel::pinhole(40, 30, 30.0, 30.0, 20.0, 15.0))
    }

    #[test]
    fn frame_round_trips_and_hides_ground_truth() {
        let dir = tempfile::tempdir().unwrap();
        let (cloud, image, camera) = contents_parts();
        let truth = canonical_extrinsic();
        write_frame(
            dir.path(),
            FrameContents { cloud: &cloud, image: &image, camera: &camera, ground_truth: Some(&truth), initial: None },
        )
        .unwrap();
        let frame = Frame::load(dir.path()).unwrap();
        assert_eq!(frame.cloud, cloud);
        assert_eq!(frame.image, image);
        assert_eq!(frame.initial, None);
        assert!(read_ground_truth(dir.path()).unwrap().is_some());
    }

    #[test]
    fn reports_missing_parts_and_size_mismatch() {
        let dir = tempfile::tempdir().unwrap();
        let message = Frame::load(dir.path()).unwrap_err().to_string();
        assert!(message.contains("no point cloud"), "{message}");
        let (cloud, image, camera) = contents_parts();
        write_frame(
            dir.path(),
            FrameContents { cloud: &cloud, image: &image, camera: &camera, ground_truth: None, initial: None },
        )
        .unwrap();
        std::fs::remove_file(dir.path().join(CAMERA_YAML)).unwrap();
        assert!(Frame::load(dir.path()).unwrap_err().to_string().contains("no intrinsics"));
        let wrong = CameraModel { width: 41, ..camera };
        write_camera_yaml(&dir.path().join(CAMERA_YAML), &wrong).unwrap();
        let message = Frame::load(dir.path()).unwrap_err().to_string();
        assert!(message.contains("40×30") && message.contains("41×30"), "{message}");
        std::fs::remove_file(dir.path().join(IMAGE_PNG)).unwrap();
        assert!(Frame::load(dir.path()).unwrap_err().to_string().contains("no camera image"));
        assert!(Frame::load(&dir.path().join("nope")).unwrap_err().to_string().contains("not a directory"));
    }
}
