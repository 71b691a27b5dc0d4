//! Readers for public LiDAR–camera datasets in their own layouts, giving a
//! cloud, an image, the intrinsics and the dataset's reference extrinsic:
//! KITTI object frames, CalibAnything / OpenCalib scenes, the mmdetection3d
//! nuScenes sample (with `calib_derived.txt`) and SUSTechPOINTS scenes.
//! [`discover`] finds every frame under a folder laid out as
//! `shared/data/real/` is.

use super::error::{read_bytes, read_text, Error, ParseError, Result};
use super::extrinsic::extrinsic_from_matrix;
use super::image::read_rgb_image;
use super::keyvalue::KeyValueText;
use super::kitti::read_kitti_object_calib;
use super::pcd::{parse_pcd, read_pcd};
use super::raw_cloud::{read_raw_cloud, RawCloudLayout};
use crate::cloud::PointCloud;
use crate::geometry::{extrinsic_from_rt, CameraModel, Distortion, Extrinsic};
use image::RgbImage;
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::path::Path;

/// A frame pair with the dataset's reference extrinsic.
#[derive(Debug, Clone)]
pub struct LabelledFrame {
    /// `source/frame`, e.g. `kitti_object_vis/000001`.
    pub name: String,
    pub cloud: PointCloud,
    pub image: RgbImage,
    pub camera: CameraModel,
    pub reference: Extrinsic,
    /// The dataset documents this reference as not ground-truth quality.
    pub reference_doubtful: bool,
}

fn camera_from_k(k: &[f64], image: &RgbImage, distortion: Distortion) -> CameraModel {
    CameraModel { distortion, ..CameraModel::pinhole(image.width(), image.height(), k[0], k[4], k[2], k[5]) }
}

fn plumb_bob(d: &[f64]) -> Distortion {
    match d {
        [k1, k2, p1, p2, rest @ ..] => {
            Distortion::PlumbBob { k1: *k1, k2: *k2, p1: *p1, p2: *p2, k3: rest.first().copied().unwrap_or(0.0) }
        }
        _ => Distortion::None,
    }
}

/// A 3×4 row-major [R | t].
fn extrinsic_3x4(v: &[f64]) -> Extrinsic {
    let r = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
    extrinsic_from_rt(&r, &Vector3::new(v[3], v[7], v[11]))
}

fn json(path: &Path) -> Result<serde_json::Value> {
    serde_json::from_str(&read_text(path)?)
        .map_err(|e| ParseError::at_line(e.line(), format!("invalid JSON: {e}")).in_path(path))
}

/// All numbers of a JSON value (nested arrays flattened, row-major).
fn numbers(value: &serde_json::Value, path: &Path, key: &str) -> Result<Vec<f64>> {
    fn walk(v: &serde_json::Value, out: &mut Vec<f64>) -> bool {
        match v {
            serde_json::Value::Number(n) => n.as_f64().map(|x| out.push(x)).is_some(),
            serde_json::Value::Array(items) => items.iter().all(|i| walk(i, out)),
            _ => false,
        }
    }
    let mut out = Vec::new();
    if walk(value, &mut out) && !out.is_empty() {
        Ok(out)
    } else {
        Err(ParseError::at_key(key, "expected numbers").in_path(path))
    }
}

fn rigid(m: &[f64], path: &Path, key: &str) -> Result<Extrinsic> {
    if m.len() != 16 {
        return Err(ParseError::at_key(key, format!("{} numbers, expected 16", m.len())).in_path(path));
    }
    extrinsic_from_matrix(&Matrix4::from_row_slice(m)).map_err(|message| ParseError::at_key(key, message).in_path(path))
}

/// KITTI object frame `id` under `training/` (velodyne, image_2, calib).
pub fn kitti_object(training: &Path, id: &str) -> Result<LabelledFrame> {
    let (cloud, _) = read_raw_cloud(&training.join(format!("velodyne/{id}.bin")), RawCloudLayout::KittiXyzi)?;
    let image = read_rgb_image(&training.join(format!("image_2/{id}.png")))?;
    let calib = read_kitti_object_calib(&training.join(format!("calib/{id}.txt")))?;
    let camera = calib.camera(image.width(), image.height());
    Ok(LabelledFrame {
        name: format!("kitti/{id}"),
        cloud,
        image,
        camera,
        reference: calib.t_camera_lidar,
        reference_doubtful: false,
    })
}

/// A CalibAnything scene: `calib.pcd`, `calib.jpg|png`, `calib.txt` (K, D, T).
pub fn calibanything(dir: &Path, name: &str) -> Result<LabelledFrame> {
    let cloud = read_pcd(&dir.join("calib.pcd"))?.cloud;
    let image_path =
        ["calib.jpg", "calib.png"].iter().map(|n| dir.join(n)).find(|p| p.is_file()).ok_or_else(|| {
            Error::FrameDirectory { dir: dir.to_path_buf(), message: "no calib.jpg or calib.png".into() }
        })?;
    let image = read_rgb_image(&image_path)?;
    let calib_path = dir.join("calib.txt");
    let text = read_text(&calib_path)?;
    let kv = KeyValueText::parse(&text);
    let parse = |key: &str, lengths: &[usize]| kv.numbers(key, lengths).map_err(|e| e.in_path(&calib_path));
    let camera = camera_from_k(&parse("K", &[9])?, &image, plumb_bob(&parse("D", &[4, 5])?));
    Ok(LabelledFrame {
        name: name.into(),
        cloud,
        image,
        camera,
        reference: extrinsic_3x4(&parse("T", &[12])?),
        reference_doubtful: false,
    })
}

/// The OpenCalib manual-tool sample: `0.pcd`, `0.png` and its two JSON files.
pub fn opencalib_manual(dir: &Path, name: &str) -> Result<LabelledFrame> {
    let cloud = read_pcd(&dir.join("0.pcd"))?.cloud;
    let image = read_rgb_image(&dir.join("0.png"))?;
    let intrinsic_path = dir.join("center_camera-intrinsic.json");
    let intrinsic = json(&intrinsic_path)?;
    let param = &intrinsic["center_camera-intrinsic"]["param"];
    let k = numbers(&param["cam_K"]["data"], &intrinsic_path, "cam_K.data")?;
    let d = numbers(&param["cam_dist"]["data"], &intrinsic_path, "cam_dist.data")?;
    let extrinsic_path = dir.join("top_center_lidar-to-center_camera-extrinsic.json");
    let extrinsic = json(&extrinsic_path)?;
    let key = "sensor_calib.data";
    let m = numbers(
        &extrinsic["top_center_lidar-to-center_camera-extrinsic"]["param"]["sensor_calib"]["data"],
        &extrinsic_path,
        key,
    )?;
    // The JSON states 1920×1080; the PNG (1920×1200) is what the camera delivered.
    let camera = camera_from_k(&k, &image, plumb_bob(&d));
    Ok(LabelledFrame {
        name: name.into(),
        cloud,
        image,
        camera,
        reference: rigid(&m, &extrinsic_path, key)?,
        reference_doubtful: false,
    })
}

/// The mmdetection3d nuScenes sample: one sweep, six cameras, `calib_derived.txt`
/// (`T_lidar_to_cam`, which includes the ego motion between sweep and exposure).
pub fn nuscenes_mmdet3d(dir: &Path) -> Result<Vec<LabelledFrame>> {
    let calib_path = dir.join("calib_derived.txt");
    let text = read_text(&calib_path)?;
    let cloud_name = text
        .lines()
        .find_map(|l| l.strip_prefix("# lidar file: "))
        .and_then(|l| l.split_whitespace().next())
        .ok_or_else(|| ParseError::in_file("no `# lidar file:` line").in_path(&calib_path))?;
    let (cloud, _) = read_raw_cloud(&dir.join(cloud_name), RawCloudLayout::NuScenesXyzir)?;
    let mut frames = Vec::new();
    for section in text.split("\n[").skip(1) {
        let Some((camera_name, body)) = section.split_once("]\n") else { continue };
        let kv = KeyValueText::parse(body);
        let parse = |key: &str, lengths: &[usize]| kv.numbers(key, lengths).map_err(|e| e.in_path(&calib_path));
        let image_name = body
            .lines()
            .find_map(|l| l.strip_prefix("image: "))
            .ok_or_else(|| ParseError::at_key(format!("{camera_name}.image"), "missing").in_path(&calib_path))?;
        let image = read_rgb_image(&dir.join(image_name.trim()))?;
        let camera = camera_from_k(&parse("K", &[9])?, &image, Distortion::None);
        let reference = extrinsic_3x4(&parse("T_lidar_to_cam", &[12])?);
        frames.push(LabelledFrame {
            name: format!("nuscenes/{camera_name}"),
            cloud: cloud.clone(),
            image,
            camera,
            reference,
            reference_doubtful: false,
        });
    }
    Ok(frames)
}

/// A SUSTechPOINTS scene frame seen by one camera (`front`, `left`, `right`).
/// The right camera's reference is documented as visibly off.
pub fn sustechpoints(dir: &Path, frame: &str, side: &str) -> Result<LabelledFrame> {
    let cloud_path = dir.join(format!("lidar/{frame}.pcd"));
    let bytes = with_sustech_layout(read_bytes(&cloud_path)?);
    let cloud = parse_pcd(&bytes).map_err(|e| e.in_path(&cloud_path))?.cloud;
    let image = read_rgb_image(&dir.join(format!("camera/{side}/{frame}.jpg")))?;
    let calib_path = dir.join(format!("calib/camera/{side}.json"));
    let calib = json(&calib_path)?;
    let k = numbers(&calib["intrinsic"], &calib_path, "intrinsic")?;
    let m = numbers(&calib["extrinsic"], &calib_path, "extrinsic")?;
    let camera = camera_from_k(&k, &image, Distortion::None);
    Ok(LabelledFrame {
        name: format!("sustech/{frame}/{side}"),
        cloud,
        image,
        camera,
        reference: rigid(&m, &calib_path, "extrinsic")?,
        reference_doubtful: side == "right",
    })
}

/// The record layout SUSTechPOINTS' PCD headers declare, which does not
/// match their bytes: followed, it reads x, y, z and intensity right but
/// the timestamp 4 bytes early and the ring 2 bytes late, garbage both.
const SUSTECH_DECLARED_LAYOUT: &str = "FIELDS x y z _ intensity _ timestamp _ ring _\n\
                                       SIZE 4 4 4 1 4 1 8 1 2 1\n\
                                       TYPE F F F U F U F U U U\n\
                                       COUNT 1 1 1 4 1 0 1 6 1 12\n";

/// The layout of their 48-byte records (`../shared/data/real/sustechpoints_example/README.md`):
/// x, y, z f32 at 0, 4, 8; intensity f32 at 16; timestamp f64 at 24 (s); ring u16 at 32.
const SUSTECH_TRUE_LAYOUT: &str = "FIELDS x y z _ intensity _ timestamp ring _\n\
                                   SIZE 4 4 4 1 4 1 8 2 1\n\
                                   TYPE F F F U F U F U U\n\
                                   COUNT 1 1 1 4 1 4 1 1 14\n";

/// `pcd` with its header's layout lines replaced by the true layout where
/// they are, to the byte, the broken declaration; any other file (one
/// whose header was mended) is left as it is.
fn with_sustech_layout(pcd: Vec<u8>) -> Vec<u8> {
    let declared = SUSTECH_DECLARED_LAYOUT.as_bytes();
    let Some(at) = pcd.windows(declared.len()).position(|w| w == declared) else { return pcd };
    [&pcd[..at], SUSTECH_TRUE_LAYOUT.as_bytes(), &pcd[at + declared.len()..]].concat()
}

/// Every frame under a `data/real/`-style folder, in a fixed order.
pub fn discover(real: &Path) -> Result<Vec<LabelledFrame>> {
    let mut frames = Vec::new();
    let kitti = real.join("kitti_object_vis/training");
    for id in ["000000", "000001", "000002"] {
        frames.push(kitti_object(&kitti, id)?);
    }
    let pandar = real.join("opencalib_pandar64");
    for scene in ["ours_1", "ours_3"] {
        frames.push(calibanything(&pandar.join(scene), &format!("pandar64/{scene}"))?);
    }
    frames.push(opencalib_manual(&pandar.join("manual_calib_0"), "pandar64/manual_calib_0")?);
    frames.extend(nuscenes_mmdet3d(&real.join("mmdet3d_nuscenes"))?);
    let sustech = real.join("sustechpoints_example");
    for frame in ["000965", "000970"] {
        for side in ["front", "left", "right"] {
            frames.push(sustechpoints(&sustech, frame, side)?);
        }
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-point PCD as SUSTechPOINTS writes it: the declared header over a true 48-byte record.
    fn sustech_pcd(header_layout: &str) -> Vec<u8> {
        let mut record = [0u8; 48];
        record[0..4].copy_from_slice(&1.5f32.to_le_bytes());
        record[4..8].copy_from_slice(&(-2.0f32).to_le_bytes());
        record[8..12].copy_from_slice(&0.25f32.to_le_bytes());
        record[16..20].copy_from_slice(&77.0f32.to_le_bytes());
        record[24..32].copy_from_slice(&1820.3125f64.to_le_bytes());
        record[32..34].copy_from_slice(&39u16.to_le_bytes());
        let header = format!("VERSION 0.7\n{header_layout}WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary\n");
        [header.as_bytes(), &record].concat()
    }

    #[test]
    fn a_sustech_sweep_reads_its_timestamps_and_rings_by_the_true_layout() {
        let cloud = parse_pcd(&with_sustech_layout(sustech_pcd(SUSTECH_DECLARED_LAYOUT))).unwrap().cloud;
        assert_eq!((cloud.points[0].x, cloud.points[0].y, cloud.points[0].z), (1.5, -2.0, 0.25));
        assert_eq!(cloud.intensity, Some(vec![77.0]));
        assert_eq!(cloud.time, Some(vec![1820.3125]));
        assert_eq!(cloud.ring, Some(vec![39]));
        // Followed as declared, the same bytes give other times and rings.
        let misread = parse_pcd(&sustech_pcd(SUSTECH_DECLARED_LAYOUT)).unwrap().cloud;
        assert_ne!(misread.time, cloud.time);
        assert_ne!(misread.ring, cloud.ring);
        // A header already mended is read as it stands.
        let mended = sustech_pcd(SUSTECH_TRUE_LAYOUT);
        assert_eq!(with_sustech_layout(mended.clone()), mended);
    }
}
