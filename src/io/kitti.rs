//! KITTI calibration text → intrinsics and `T_camera_lidar` for colour camera 2.
//!
//! Object benchmark (`calib/NNNNNN.txt`: `P2`, `R0_rect`, `Tr_velo_to_cam`) and
//! raw recordings (`calib_cam_to_cam.txt`: `P_rect_02`, `R_rect_00`, `S_rect_02`;
//! `calib_velo_to_cam.txt`: `R`, `T`). `Tr_velo_to_cam` lands in the
//! *unrectified camera 0* frame; `R0_rect` rotates into rectified camera 0, and
//! `P2 = K2·[I | b]` carries the cam0→cam2 baseline in its fourth column. The
//! metric LiDAR→cam2 extrinsic is therefore
//! `T = [I | K2⁻¹·P2[:,3]] · R0_rect · Tr_velo_to_cam`; leaving out the baseline
//! puts a ≈6 cm lateral error into every evaluation.

use super::error::{read_text, ParseError, Result};
use super::keyvalue::KeyValueText;
use crate::geometry::{extrinsic_from_rt, CameraModel, Extrinsic};
use nalgebra::{Matrix3, Matrix3x4, Vector3};
use std::path::Path;

/// Camera-2 intrinsics and the LiDAR→camera-2 extrinsic of a KITTI sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiCalib {
    /// K2 = P2[:, :3] (rectified images carry no distortion).
    pub k: Matrix3<f64>,
    /// Image size when the calibration states it (raw recordings do, objects do not).
    pub image_size: Option<(u32, u32)>,
    pub t_camera_lidar: Extrinsic,
}

impl KittiCalib {
    /// The pinhole camera of `image_2` at the given image size.
    pub fn camera(&self, width: u32, height: u32) -> CameraModel {
        CameraModel::pinhole(width, height, self.k[(0, 0)], self.k[(1, 1)], self.k[(0, 2)], self.k[(1, 2)])
    }
}

fn matrix3x4(values: &[f64]) -> Matrix3x4<f64> {
    Matrix3x4::from_row_slice(values)
}

fn compose(
    p2: &Matrix3x4<f64>,
    r0_rect: &Matrix3<f64>,
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    key: &str,
) -> Result<KittiCalib, ParseError> {
    let k: Matrix3<f64> = p2.fixed_view::<3, 3>(0, 0).into_owned();
    let k_inverse = k.try_inverse().ok_or_else(|| ParseError::at_key(key, "the 3×3 part of P2 is singular"))?;
    let baseline = k_inverse * p2.column(3);
    let r = r0_rect * rotation;
    let t = r0_rect * translation + baseline;
    Ok(KittiCalib { k, image_size: None, t_camera_lidar: extrinsic_from_rt(&r, &t) })
}

/// Parses an object-benchmark calibration file's text.
pub fn parse_kitti_object_calib(text: &str) -> Result<KittiCalib, ParseError> {
    let kv = KeyValueText::parse(text);
    let p2 = matrix3x4(&kv.numbers("P2", &[12])?);
    let r0 = Matrix3::from_row_slice(&kv.numbers("R0_rect", &[9])?);
    let tr = matrix3x4(&kv.numbers("Tr_velo_to_cam", &[12])?);
    compose(&p2, &r0, &tr.fixed_view::<3, 3>(0, 0).into_owned(), &tr.column(3).into_owned(), "P2")
}

/// Parses a raw recording's `calib_cam_to_cam.txt` and `calib_velo_to_cam.txt` texts.
pub fn parse_kitti_raw_calib(cam_to_cam: &str, velo_to_cam: &str) -> Result<KittiCalib, ParseError> {
    let cams = KeyValueText::parse(cam_to_cam);
    let velo = KeyValueText::parse(velo_to_cam);
    let p2 = matrix3x4(&cams.numbers("P_rect_02", &[12])?);
    let r0 = Matrix3::from_row_slice(&cams.numbers("R_rect_00", &[9])?);
    let rotation = Matrix3::from_row_slice(&velo.numbers("R", &[9])?);
    let translation = Vector3::from_row_slice(&velo.numbers("T", &[3])?);
    let mut calib = compose(&p2, &r0, &rotation, &translation, "P_rect_02")?;
    if cams.contains("S_rect_02") {
        let size = cams.numbers("S_rect_02", &[2])?;
        calib.image_size = Some((size[0] as u32, size[1] as u32));
    }
    Ok(calib)
}

/// Reads an object-benchmark calibration file.
pub fn read_kitti_object_calib(path: &Path) -> Result<KittiCalib> {
    parse_kitti_object_calib(&read_text(path)?).map_err(|e| e.in_path(path))
}

/// Reads a raw recording's two calibration files.
pub fn read_kitti_raw_calib(cam_to_cam: &Path, velo_to_cam: &Path) -> Result<KittiCalib> {
    let cams = read_text(cam_to_cam)?;
    let velo = read_text(velo_to_cam)?;
    parse_kitti_raw_calib(&cams, &velo).map_err(|e| {
        // Name the file the failing key belongs to.
        let velo_key = matches!(&e.location, super::error::Location::Key(k) if k == "R" || k == "T");
        e.in_path(if velo_key { velo_to_cam } else { cam_to_cam })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;

    const OBJECT: &str = "P0: 700 0 600 0 0 700 180 0 0 0 1 0\n\
P2: 700 0 600 46.2 0 700 180 -0.35 0 0 1 0.005\n\
R0_rect: 1 0 0 0 1 0 0 0 1\n\
Tr_velo_to_cam: 0 -1 0 0.1 0 0 -1 -0.2 1 0 0 -0.3\n";

    #[test]
    fn object_calib_includes_the_p2_baseline() {
        let calib = parse_kitti_object_calib(OBJECT).unwrap();
        assert_relative_eq!(calib.k, Matrix3::new(700.0, 0.0, 600.0, 0.0, 700.0, 180.0, 0.0, 0.0, 1.0));
        // K⁻¹·(46.2, −0.35, 0.005): z = 0.005, x = (46.2 − 600·0.005)/700, y = (−0.35 − 180·0.005)/700
        let b = Vector3::new((46.2 - 3.0) / 700.0, (-0.35 - 0.9) / 700.0, 0.005);
        assert_relative_eq!(
            calib.t_camera_lidar.translation.vector,
            Vector3::new(0.1, -0.2, -0.3) + b,
            epsilon = 1e-12
        );
        // The full chain P2·R0·Tr maps a point to the same pixel as K·T.
        let x = Point3::new(12.0, -1.5, 0.7);
        let p2 = matrix3x4(&[700.0, 0.0, 600.0, 46.2, 0.0, 700.0, 180.0, -0.35, 0.0, 0.0, 1.0, 0.005]);
        let tr = matrix3x4(&[0.0, -1.0, 0.0, 0.1, 0.0, 0.0, -1.0, -0.2, 1.0, 0.0, 0.0, -0.3]);
        let chain = p2 * (tr * x.to_homogeneous()).push(1.0);
        let pixel = calib.camera(1242, 375).project(&(calib.t_camera_lidar * x)).unwrap();
        assert_relative_eq!(pixel.x, chain.x / chain.z, epsilon = 1e-9);
        assert_relative_eq!(pixel.y, chain.y / chain.z, epsilon = 1e-9);
    }

    #[test]
    fn raw_calib_reads_both_files_and_image_size() {
        let cams = "calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1242 375\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 700 0 600 46.2 0 700 180 -0.35 0 0 1 0.005\n";
        let velo = "calib_time: 15-Mar-2012 11:37:16\nR: 0 -1 0 0 0 -1 1 0 0\nT: 0.1 -0.2 -0.3\n";
        let raw = parse_kitti_raw_calib(cams, velo).unwrap();
        let object = parse_kitti_object_calib(OBJECT).unwrap();
        assert_eq!(raw.image_size, Some((1242, 375)));
        assert_relative_eq!(raw.t_camera_lidar, object.t_camera_lidar, epsilon = 1e-12);
    }

    #[test]
    fn rejects_missing_and_short_entries() {
        assert_eq!(
            parse_kitti_object_calib("P2: 1 2 3\n").unwrap_err().to_string(),
            "line 1: `P2` has 3 numbers, expected 12"
        );
        let no_tr = "P2: 700 0 600 0 0 700 180 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n";
        assert_eq!(parse_kitti_object_calib(no_tr).unwrap_err().to_string(), "key `Tr_velo_to_cam`: missing");
        let dir = tempfile::tempdir().unwrap();
        let (cams, velo) = (dir.path().join("calib_cam_to_cam.txt"), dir.path().join("calib_velo_to_cam.txt"));
        std::fs::write(&cams, "R_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
        std::fs::write(&velo, "R: 1 0 0 0 1 0 0 0 1\n").unwrap();
        let message = read_kitti_raw_calib(&cams, &velo).unwrap_err().to_string();
        assert!(message.contains("calib_velo_to_cam.txt") && message.contains("`T`"), "{message}");
    }
}
