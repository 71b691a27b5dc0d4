//! Every real third-party source in `shared/data/real/` loads through lcec's
//! readers, and its reference extrinsic projects the number of points into the
//! image that `FRAMES.txt` records.

mod common;

use common::{expected_points_in_image, real};
use lcec::cloud::PointCloud;
use lcec::geometry::{extrinsic_from_rt, project_points, CameraModel, Distortion, Extrinsic};
use lcec::io::extrinsic::extrinsic_from_matrix;
use lcec::io::image::read_rgb_image;
use lcec::io::keyvalue::KeyValueText;
use lcec::io::kitti::read_kitti_object_calib;
use lcec::io::pcd::{read_pcd, PcdEncoding};
use lcec::io::raw_cloud::{read_raw_cloud, RawCloudLayout};
use nalgebra::{Matrix3, Matrix4, Vector3};

fn count_in_image(camera: &CameraModel, t: &Extrinsic, cloud: &PointCloud) -> usize {
    project_points(camera, t, &cloud.points).iter().flatten().count()
}

/// The figures are exact: same points, same extrinsic, same image bounds
/// (distortion applied for the Pandar64 camera).
fn assert_count(actual: usize, expected: usize, what: &str) {
    assert_eq!(actual, expected, "{what}: points in the image vs FRAMES.txt");
}

fn pinhole_from_k(k: &[f64], width: u32, height: u32, distortion: Distortion) -> CameraModel {
    CameraModel { distortion, ..CameraModel::pinhole(width, height, k[0], k[4], k[2], k[5]) }
}

fn plumb_bob(d: &[f64]) -> Distortion {
    Distortion::PlumbBob { k1: d[0], k2: d[1], p1: d[2], p2: d[3], k3: d.get(4).copied().unwrap_or(0.0) }
}

fn extrinsic_3x4(values: &[f64]) -> Extrinsic {
    let r = Matrix3::new(
        values[0], values[1], values[2], values[4], values[5], values[6], values[8], values[9], values[10],
    );
    extrinsic_from_rt(&r, &Vector3::new(values[3], values[7], values[11]))
}

#[test]
fn kitti_frames_project_the_recorded_point_counts() {
    for frame in ["000000", "000001", "000002"] {
        let base = real("kitti_object_vis/training");
        let (cloud, drops) =
            read_raw_cloud(&base.join(format!("velodyne/{frame}.bin")), RawCloudLayout::KittiXyzi).unwrap();
        let image = read_rgb_image(&base.join(format!("image_2/{frame}.png"))).unwrap();
        let calib = read_kitti_object_calib(&base.join(format!("calib/{frame}.txt"))).unwrap();
        let camera = calib.camera(image.width(), image.height());
        assert!(drops.total() < cloud.len() / 100);
        assert!(cloud.intensity.as_ref().unwrap().iter().all(|&r| (0.0..=1.0).contains(&r)));
        assert_count(
            count_in_image(&camera, &calib.t_camera_lidar, &cloud),
            expected_points_in_image("kitti_object_vis", frame),
            frame,
        );
    }
}

#[test]
fn pandar64_frames_read_binary_compressed_and_ascii_pcd() {
    for (scene, image_name) in [("ours_1", "calib.jpg"), ("ours_3", "calib.png")] {
        let dir = real(&format!("opencalib_pandar64/{scene}"));
        let pcd = read_pcd(&dir.join("calib.pcd")).unwrap();
        assert_eq!(pcd.encoding, PcdEncoding::BinaryCompressed);
        // The LZF reader agrees point for point with the decoded copy under derived/.
        let (derived, _) = read_raw_cloud(
            &real(&format!("opencalib_pandar64/derived/{scene}_calib.xyzi_f32.bin")),
            RawCloudLayout::KittiXyzi,
        )
        .unwrap();
        assert_eq!(pcd.cloud.points, derived.points);
        assert_eq!(pcd.cloud.intensity, derived.intensity);
        assert!(pcd.cloud.ring.as_ref().unwrap().iter().all(|&r| r <= 63));

        let text = std::fs::read_to_string(dir.join("calib.txt")).unwrap();
        let kv = KeyValueText::parse(&text);
        let k = kv.numbers("K", &[9]).unwrap();
        let d = kv.numbers("D", &[4, 5]).unwrap();
        let t = extrinsic_3x4(&kv.numbers("T", &[12]).unwrap());
        let image = read_rgb_image(&dir.join(image_name)).unwrap();
        let camera = pinhole_from_k(&k, image.width(), image.height(), plumb_bob(&d));
        assert_count(
            count_in_image(&camera, &t, &pcd.cloud),
            expected_points_in_image("opencalib_pandar64", scene),
            scene,
        );
    }

    let dir = real("opencalib_pandar64/manual_calib_0");
    let pcd = read_pcd(&dir.join("0.pcd")).unwrap();
    assert_eq!(pcd.encoding, PcdEncoding::Ascii);
    assert_eq!(pcd.declared_points, 78_238);
    let json = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap()
    };
    let rows = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array().unwrap().iter().flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap())).collect()
    };
    let intrinsic = json("center_camera-intrinsic.json");
    let param = &intrinsic["center_camera-intrinsic"]["param"];
    let k = rows(&param["cam_K"]["data"]);
    let d = rows(&param["cam_dist"]["data"]);
    let extrinsic = json("top_center_lidar-to-center_camera-extrinsic.json");
    let m = rows(&extrinsic["top_center_lidar-to-center_camera-extrinsic"]["param"]["sensor_calib"]["data"]);
    let t = extrinsic_from_matrix(&Matrix4::from_row_slice(&m)).unwrap();
    let image = read_rgb_image(&dir.join("0.png")).unwrap();
    // The JSON claims 1920×1080; the PNG is the truth.
    assert_eq!(image.dimensions(), (1920, 1200));
    let camera = pinhole_from_k(&k, image.width(), image.height(), plumb_bob(&d));
    assert_count(
        count_in_image(&camera, &t, &pcd.cloud),
        expected_points_in_image("opencalib_pandar64", "manual_calib_0"),
        "manual_calib_0",
    );
}

#[test]
fn nuscenes_sweep_projects_into_all_six_cameras() {
    let dir = real("mmdet3d_nuscenes");
    let (cloud, _) = read_raw_cloud(
        &dir.join("n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin"),
        RawCloudLayout::NuScenesXyzir,
    )
    .unwrap();
    assert_eq!(cloud.len(), 34_688);
    assert!(cloud.ring.as_ref().unwrap().iter().all(|&r| r < 32));
    let text = std::fs::read_to_string(dir.join("calib_derived.txt")).unwrap();
    for section in text.split("\n[").skip(1) {
        let (name, body) = section.split_once("]\n").unwrap();
        let kv = KeyValueText::parse(body);
        let image_name = body.lines().find_map(|l| l.strip_prefix("image: ")).unwrap();
        let image = read_rgb_image(&dir.join(image_name)).unwrap();
        let camera = pinhole_from_k(&kv.numbers("K", &[9]).unwrap(), image.width(), image.height(), Distortion::None);
        let t = extrinsic_3x4(&kv.numbers("T_lidar_to_cam", &[12]).unwrap());
        assert_count(count_in_image(&camera, &t, &cloud), expected_points_in_image("mmdet3d_nuscenes", name), name);
    }
}

#[test]
fn sustechpoints_sweeps_read_despite_the_mismatched_header() {
    for frame in ["000965", "000970"] {
        let pcd = read_pcd(&real(&format!("sustechpoints_example/lidar/{frame}.pcd"))).unwrap();
        assert_eq!(pcd.encoding, PcdEncoding::Binary);
        assert_eq!(pcd.trailing_bytes, 3_848, "the junk after the last record is reported");
        let (derived, _) = read_raw_cloud(
            &real(&format!("sustechpoints_example/derived/{frame}.xyzi_f32.bin")),
            RawCloudLayout::KittiXyzi,
        )
        .unwrap();
        assert_eq!(pcd.cloud.points, derived.points, "x, y, z follow the header correctly");
        assert_eq!(pcd.cloud.intensity, derived.intensity);
        for side in ["front", "left", "right"] {
            let calib: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(real(&format!("sustechpoints_example/calib/camera/{side}.json"))).unwrap(),
            )
            .unwrap();
            let numbers = |key: &str| -> Vec<f64> {
                calib[key].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
            };
            let t = extrinsic_from_matrix(&Matrix4::from_row_slice(&numbers("extrinsic"))).unwrap();
            let image = read_rgb_image(&real(&format!("sustechpoints_example/camera/{side}/{frame}.jpg"))).unwrap();
            let camera = pinhole_from_k(&numbers("intrinsic"), image.width(), image.height(), Distortion::None);
            let what = format!("{frame}/{side}");
            assert_count(
                count_in_image(&camera, &t, &pcd.cloud),
                expected_points_in_image("sustechpoints_example", &what),
                &what,
            );
        }
    }
}
