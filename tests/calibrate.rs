//! The calibration core end to end on synthetic scenes with exact ground truth,
//! and every way it must refuse to answer.

use lcec::calibrate::{CalibrateParams, CalibrationError, Calibrator, FrameInput, Refusal};
use lcec::cloud::PointCloud;
use lcec::deskew::{deskew, RigVelocity};
use lcec::geometry::{canonical_extrinsic, Extrinsic};
use lcec::metrics::{extrinsic_errors, perturb_in_lidar_frame, ExtrinsicErrors};
use lcec::segment::GraphSegmenter;
use lcec::sim::{random_mounting, simulate, LidarModel, SimFrame, SimParams};
use nalgebra::Vector3;

fn frame(seed: u64, lidar: LidarModel, extrinsic: Option<Extrinsic>) -> SimFrame {
    simulate(&SimParams { seed, lidar, extrinsic, ..Default::default() })
}

fn input(f: &SimFrame) -> FrameInput<'_> {
    FrameInput::new(&f.cloud, &f.image, &f.camera)
}

/// About 4 000 of the frame's points, as a single sweep of a 32-beam LiDAR gives a camera.
fn sparse_sweep(f: &SimFrame) -> PointCloud {
    let keep: Vec<usize> = (0..f.cloud.len()).step_by(f.cloud.len() / 4000).collect();
    f.cloud.select(&keep)
}

/// The errors of a default calibration from the canonical pose of the bench
/// suite's scene `seed` of `lidar` (`seconds` of points, as the suite takes).
fn bench_scene_errors(seed: u64, lidar: LidarModel, seconds: f64) -> ExtrinsicErrors {
    let f = simulate(&SimParams { seed, lidar, seconds: Some(seconds), ..Default::default() });
    let c = Calibrator::default().calibrate(&[input(&f)], &canonical_extrinsic()).expect("calibrates");
    extrinsic_errors(&c.t_camera_lidar, &f.truth)
}

#[test]
fn calibrates_fixed_mid70_seeds_from_the_canonical_pose_within_targets() {
    // Targets of the calibration issue: ≤ 0.2° and ≤ 0.05 m (the README's
    // table gives the whole 20-seed suite, failures included).
    for seed in [1, 2, 5] {
        let f = frame(seed, LidarModel::Mid70, None);
        let c = Calibrator::default().calibrate(&[input(&f)], &canonical_extrinsic()).expect("calibrates");
        let e = extrinsic_errors(&c.t_camera_lidar, &f.truth);
        assert!(e.geodesic_deg <= 0.2 && e.e_t_m <= 0.05, "seed {seed}: {e:?}");
        assert!(c.final_nid.unwrap() < c.start_nid.unwrap());
        assert!(c.inliers >= 8 && c.rotation_sigma_deg.iter().all(|s| s.is_finite() && *s > 0.0));
        assert!(c.iterations.iter().any(|it| it.inliers > 0), "C3M contributed: {:?}", c.best_iteration);
    }
}

#[test]
fn a_capture_taken_while_driving_calibrates_once_deskewed() {
    // Mid-70 seed 1, 1 s of points while the rig drives 10 m forward; the
    // picture at the window's centre. As measured (each point from where the
    // rig was at its time) the scene is smeared over those 10 m and the
    // calibration misses (docs/measurements/driving.md, *Calibrating while
    // driving*: 0.60° / 0.46 m); deskewed by the rig's velocity into the
    // picture's instant, it is within the standing targets.
    let (speed, seconds) = (10.0, 1.0);
    let f = simulate(&SimParams { seed: 1, seconds: Some(seconds), speed_mps: speed, ..Default::default() });
    let calibrate = |cloud: &PointCloud| {
        let input = FrameInput::new(cloud, &f.image, &f.camera);
        Calibrator::default()
            .calibrate(&[input], &canonical_extrinsic())
            .map(|c| extrinsic_errors(&c.t_camera_lidar, &f.truth))
    };
    let velocity = RigVelocity { linear: Vector3::new(speed, 0.0, 0.0), angular: Vector3::zeros() };
    let deskewed = deskew(&f.cloud, &velocity, seconds / 2.0).expect("the sim times its points");
    let fixed = calibrate(&deskewed).expect("calibrates");
    assert!(fixed.geodesic_deg <= 0.2 && fixed.e_t_m <= 0.05, "deskewed: {fixed:?}");
    if let Ok(raw) = calibrate(&f.cloud) {
        assert!(raw.e_t_m > 2.0 * fixed.e_t_m, "as measured: {raw:?}, deskewed: {fixed:?}");
    }
}

#[test]
fn is_not_drawn_to_a_pose_that_puts_points_on_the_sky() {
    // Mid-70 seed 10 (1 s, as in the bench suite): NID alone is lower 22° from
    // the truth — points on the uniform sky — than at it, and the calibrator
    // refused the scene before the edge score joined the judge.
    let e = bench_scene_errors(10, LidarModel::Mid70, 1.0);
    assert!(e.geodesic_deg <= 0.2 && e.e_t_m <= 0.05, "{e:?}");
}

#[test]
fn the_nid_polish_does_not_walk_a_judged_result_out_of_the_target() {
    // Mid-70 seed 16 (1 s, as in the bench suite): the judged finish ends at
    // 0.058° / 0.030 m, and NID alone walked it 0.14 m along a shallow valley
    // to 0.22° / 0.115 m, a pose the judge scores worse (`polish_free_walk_m`).
    let e = bench_scene_errors(16, LidarModel::Mid70, 1.0);
    assert!(e.geodesic_deg <= 0.2 && e.e_t_m <= 0.05, "{e:?}");
}

#[test]
fn the_valley_scan_swings_a_result_out_of_the_shift_yaw_valley() {
    // spin64 seed 11 (one revolution, as in the bench suite): every search
    // stopped 1.9° / 0.16 m along the valley of a sideways shift and a yaw
    // (yaw +1.9°, camera centre 0.15 m aside), where the judge scores the
    // truth better; the valley scan brings it within (`ValleyScan`).
    let e = bench_scene_errors(11, LidarModel::Spin64, 0.1);
    assert!(e.geodesic_deg <= 0.5 && e.e_t_m <= 0.05, "{e:?}");
}

#[test]
fn without_coarse_search_the_first_lip_is_rendered_at_the_initial_extrinsic() {
    let f = frame(1, LidarModel::Mid70, None);
    let params = CalibrateParams { coarse_search: None, max_iterations: 1, ..Default::default() };
    let calibrator = Calibrator::new(params, Box::new(GraphSegmenter::default()));
    let iterations = match calibrator.calibrate(&[input(&f)], &canonical_extrinsic()) {
        Ok(c) => c.iterations,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(iterations[0].virtual_pose, canonical_extrinsic());
}

#[test]
fn recalibrates_a_drifted_extrinsic() {
    // The daemon's case: start from the extrinsic in service, off by 1.5° / 10 cm.
    let f = frame(2, LidarModel::Mid70, None);
    let start = perturb_in_lidar_frame(&f.truth, [1.0, -1.0, 0.5], [0.06, -0.05, 0.06]);
    let c = Calibrator::default().calibrate(&[input(&f)], &start).expect("calibrates");
    let e = extrinsic_errors(&c.t_camera_lidar, &f.truth);
    assert!(e.geodesic_deg <= 0.2 && e.e_t_m <= 0.05, "{e:?}");
}

#[test]
fn solves_several_frames_of_one_rig_jointly() {
    let truth = random_mounting(40);
    let (a, b) = (frame(11, LidarModel::Mid70, Some(truth)), frame(12, LidarModel::Mid70, Some(truth)));
    let c = Calibrator::default().calibrate(&[input(&a), input(&b)], &canonical_extrinsic()).expect("calibrates");
    let e = extrinsic_errors(&c.t_camera_lidar, &truth);
    assert!(e.geodesic_deg <= 0.3 && e.e_t_m <= 0.08, "{e:?}");
    let single =
        Calibrator::default().calibrate(&[input(&a)], &canonical_extrinsic()).map(|c| c.correspondences).unwrap_or(0);
    assert!(c.correspondences > single, "pooled {} vs single {single}", c.correspondences);
}

#[test]
fn refuses_to_return_something_no_better_than_the_start() {
    let f = frame(1, LidarModel::Mid70, None);
    match Calibrator::default().calibrate(&[input(&f)], &f.truth) {
        Err(CalibrationError::Refused { reason: Refusal::NoImprovement { start_nid, result_nid, .. }, candidate }) => {
            assert!(result_nid > start_nid - 0.002);
            // What was refused is still reported: here the search stayed by the truth.
            let e = extrinsic_errors(&candidate, &f.truth);
            assert!(e.geodesic_deg < 0.3 && e.e_t_m < 0.05, "{e:?}");
        }
        other => panic!("starting at the truth must not claim an improvement: {:?}", other.map(|c| c.t_camera_lidar)),
    }
}

#[test]
fn refuses_a_result_it_cannot_verify() {
    // A sparse cloud (as a single sweep of a 32-beam LiDAR gives a camera):
    // too few points in each validation quarter to show any gain over the start.
    let f = frame(1, LidarModel::Mid70, None);
    let sparse = sparse_sweep(&f);
    let start = perturb_in_lidar_frame(&f.truth, [2.0, -1.0, 0.5], [0.05, 0.0, -0.05]);
    let err = Calibrator::default()
        .calibrate(&[FrameInput { cloud: &sparse, ..input(&f) }], &start)
        .map(|c| c.t_camera_lidar)
        .unwrap_err();
    assert!(
        matches!(err, CalibrationError::Refused { reason: Refusal::Unverifiable { min_points: 800 }, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("accumulate"), "{err}");
}

#[test]
fn the_cameras_of_one_rig_verify_what_one_camera_cannot() {
    // The sparse sweep of the test above, seen by the camera being calibrated
    // and by a second camera of the rig turned 25° to the side: each alone has
    // too few validation points, together they have enough.
    let f = frame(1, LidarModel::Mid70, None);
    let sparse = sparse_sweep(&f);
    let from_primary = Extrinsic::rotation(Vector3::y() * 25f64.to_radians());
    let side = frame(1, LidarModel::Mid70, Some(from_primary * f.truth));
    let start = perturb_in_lidar_frame(&f.truth, [2.0, -1.0, 0.5], [0.05, 0.0, -0.05]);
    let primary = FrameInput { cloud: &sparse, ..input(&f) };
    let other = FrameInput { cloud: &sparse, from_primary: Some(from_primary), ..input(&side) };
    let c = Calibrator::default().calibrate(&[primary, other], &start).expect("calibrates");
    let e = extrinsic_errors(&c.t_camera_lidar, &f.truth);
    assert!(e.geodesic_deg <= 0.5 && e.e_t_m <= 0.1, "{e:?}");
    // The other camera's extrinsic follows from the rig.
    let e_side = extrinsic_errors(&other.pose(&c.t_camera_lidar), &side.truth);
    assert!((e_side.geodesic_deg - e.geodesic_deg).abs() < 1e-6, "{e_side:?}");
    // The second camera alone gives no answer either (its search ends on a
    // false minimum 13.6° off, refused as implausible).
    let alone = FrameInput { from_primary: None, ..other };
    let result = Calibrator::default().calibrate(&[alone], &(from_primary * start)).map(|c| c.t_camera_lidar);
    assert!(result.is_err(), "{result:?}");
}

#[test]
fn rejects_bad_input_with_a_reason() {
    let f = frame(1, LidarModel::Mid70, None);
    let empty = PointCloud::default();
    let calibrator = Calibrator::default();
    assert_eq!(calibrator.calibrate(&[], &canonical_extrinsic()).unwrap_err(), CalibrationError::NoFrames);
    let err = calibrator.calibrate(&[FrameInput { cloud: &empty, ..input(&f) }], &canonical_extrinsic()).unwrap_err();
    assert_eq!(err, CalibrationError::EmptyCloud { frame: 0 });
    // Looking backwards: nothing of the (forward) cloud is in view.
    let backwards = perturb_in_lidar_frame(&canonical_extrinsic(), [180.0, 0.0, 0.0], [0.0; 3]);
    let cloud_ahead =
        PointCloud { points: f.cloud.points.iter().copied().filter(|p| p.x > 0.5).collect(), ..Default::default() };
    let err = calibrator.calibrate(&[FrameInput { cloud: &cloud_ahead, ..input(&f) }], &backwards).unwrap_err();
    assert_eq!(err, CalibrationError::NoOverlap { frame: 0 });
    assert!(err.to_string().contains("initial guess"));
    // A featureless view: flat image, constant intensity.
    let flat = image::RgbImage::from_pixel(f.camera.width, f.camera.height, image::Rgb([90, 90, 90]));
    let constant = PointCloud { intensity: Some(vec![10.0; f.cloud.len()]), ..f.cloud.clone() };
    let err =
        calibrator.calibrate(&[FrameInput::new(&constant, &flat, &f.camera)], &canonical_extrinsic()).unwrap_err();
    assert!(
        matches!(
            err,
            CalibrationError::NoMasks { .. }
                | CalibrationError::TooFewCorrespondences { .. }
                | CalibrationError::Refused { reason: Refusal::NoImprovement { .. }, .. }
        ),
        "{err}"
    );
    // Frames of different cameras cannot be pooled.
    let other = simulate(&SimParams {
        seed: 1,
        camera: lcec::geometry::CameraModel::pinhole(600, 400, 450.0, 450.0, 300.0, 200.0),
        ..Default::default()
    });
    assert_eq!(
        calibrator.calibrate(&[input(&f), input(&other)], &canonical_extrinsic()).unwrap_err(),
        CalibrationError::MixedCameras { frame: 1 }
    );
    // ... unless they are cameras of one rig; but the first frame must be of the camera calibrated.
    let of_rig = FrameInput { from_primary: Some(Extrinsic::identity()), ..input(&other) };
    let err = calibrator.calibrate(&[of_rig, input(&f)], &canonical_extrinsic()).unwrap_err();
    assert_eq!(err, CalibrationError::NoPrimaryFrame);
}
