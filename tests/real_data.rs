//! Every real third-party source in `shared/data/real/` loads through lcec's
//! readers, and its reference extrinsic projects exactly the number of points
//! into the image that `FRAMES.txt` records (distortion applied for Pandar64).

mod common;

use common::{expected_points_in_image, real};
use lcec::geometry::project_points;
use lcec::io::datasets::{self, LabelledFrame};
use lcec::io::pcd::{read_pcd, PcdEncoding};
use lcec::io::raw_cloud::{read_raw_cloud, RawCloudLayout};

fn points_in_image(frame: &LabelledFrame) -> usize {
    project_points(&frame.camera, &frame.reference, &frame.cloud.points).iter().flatten().count()
}

#[test]
fn kitti_frames_project_the_recorded_point_counts() {
    for id in ["000000", "000001", "000002"] {
        let frame = datasets::kitti_object(&real("kitti_object_vis/training"), id).unwrap();
        assert!(frame.cloud.intensity.as_ref().unwrap().iter().all(|&r| (0.0..=1.0).contains(&r)));
        assert_eq!(points_in_image(&frame), expected_points_in_image("kitti_object_vis", id), "{id}");
    }
}

#[test]
fn pandar64_frames_read_binary_compressed_and_ascii_pcd() {
    for scene in ["ours_1", "ours_3"] {
        let pcd = read_pcd(&real(&format!("opencalib_pandar64/{scene}/calib.pcd"))).unwrap();
        assert_eq!(pcd.encoding, PcdEncoding::BinaryCompressed);
        // The LZF reader agrees point for point with the decoded copy under derived/.
        let derived = real(&format!("opencalib_pandar64/derived/{scene}_calib.xyzi_f32.bin"));
        let (derived, _) = read_raw_cloud(&derived, RawCloudLayout::KittiXyzi).unwrap();
        assert_eq!(pcd.cloud.points, derived.points);
        assert_eq!(pcd.cloud.intensity, derived.intensity);
        assert!(pcd.cloud.ring.as_ref().unwrap().iter().all(|&r| r <= 63));
        let frame = datasets::calibanything(&real(&format!("opencalib_pandar64/{scene}")), scene).unwrap();
        assert_eq!(points_in_image(&frame), expected_points_in_image("opencalib_pandar64", scene), "{scene}");
    }
    let pcd = read_pcd(&real("opencalib_pandar64/manual_calib_0/0.pcd")).unwrap();
    assert_eq!((pcd.encoding, pcd.declared_points), (PcdEncoding::Ascii, 78_238));
    let frame = datasets::opencalib_manual(&real("opencalib_pandar64/manual_calib_0"), "manual").unwrap();
    assert_eq!((frame.camera.width, frame.camera.height), (1920, 1200), "the PNG's size, not the JSON's 1080");
    assert_eq!(points_in_image(&frame), expected_points_in_image("opencalib_pandar64", "manual_calib_0"));
}

#[test]
fn nuscenes_sweep_projects_into_all_six_cameras() {
    let frames = datasets::nuscenes_mmdet3d(&real("mmdet3d_nuscenes")).unwrap();
    assert_eq!(frames.len(), 6);
    for frame in &frames {
        assert_eq!(frame.cloud.len(), 34_688);
        assert!(frame.cloud.ring.as_ref().unwrap().iter().all(|&r| r < 32));
        let camera = frame.name.strip_prefix("nuscenes/").unwrap();
        assert_eq!(points_in_image(frame), expected_points_in_image("mmdet3d_nuscenes", camera), "{camera}");
    }
}

#[test]
fn sustechpoints_sweeps_read_despite_the_mismatched_header() {
    for id in ["000965", "000970"] {
        let pcd = read_pcd(&real(&format!("sustechpoints_example/lidar/{id}.pcd"))).unwrap();
        assert_eq!(pcd.encoding, PcdEncoding::Binary);
        assert_eq!(pcd.trailing_bytes, 3_848, "the junk after the last record is reported");
        let derived = real(&format!("sustechpoints_example/derived/{id}.xyzi_f32.bin"));
        let (derived, _) = read_raw_cloud(&derived, RawCloudLayout::KittiXyzi).unwrap();
        assert_eq!(pcd.cloud.points, derived.points, "x, y, z follow the header correctly");
        assert_eq!(pcd.cloud.intensity, derived.intensity);
        // The reader decodes the records' true layout: one ~0.1 s sweep of
        // timestamps (FRAMES.txt: 1820.302–1820.401 s for 000965) and rings 0–39,
        // where the header's layout gives neither.
        let frame = datasets::sustechpoints(&real("sustechpoints_example"), id, "front").unwrap();
        assert_eq!(frame.cloud.points, derived.points);
        let (first, last) = frame.cloud.time_span().unwrap();
        assert!((1820.0..1821.0).contains(&first) && (0.095..0.105).contains(&(last - first)), "{id}: {first}..{last}");
        let rings = frame.cloud.ring.as_ref().unwrap();
        assert_eq!(rings.iter().max(), Some(&39), "{id}: 40 beams");
        assert!(
            pcd.cloud.time.unwrap().iter().any(|t| !(1820.0..1821.0).contains(t)),
            "the header's layout misreads them"
        );
        for side in ["front", "left", "right"] {
            let frame = datasets::sustechpoints(&real("sustechpoints_example"), id, side).unwrap();
            assert_eq!(frame.reference_doubtful, side == "right");
            let what = format!("{id}/{side}");
            assert_eq!(points_in_image(&frame), expected_points_in_image("sustechpoints_example", &what), "{what}");
        }
    }
}

#[test]
fn discover_finds_every_real_frame() {
    let frames = datasets::discover(&common::shared_dir().join("data/real")).unwrap();
    assert_eq!(frames.len(), 3 + 3 + 6 + 6);
}
