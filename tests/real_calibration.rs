//! Calibration on real third-party data: the nuScenes rig's six cameras
//! around one 32-beam sweep, solved jointly from `lcec bench accuracy`'s
//! start 3 (its reference perturbed by 3° / 0.15 m, seed 3003). The pooled
//! validation NID gains less there than the 0.005 margin set on single
//! frames; the guard returns it because the judge scores it decisively
//! better than the start with no held-out NID lost (`min_judged_gain`).

mod common;

use common::real;
use lcec::calibrate::{CalibrateParams, CalibrationError, Calibrator, FrameInput, Refusal};
use lcec::io::datasets;
use lcec::metrics::{extrinsic_errors, perturb_randomly};
use lcec::segment::GraphSegmenter;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

#[test]
fn the_nuscenes_rig_is_returned_within_1_degree_and_0_1_m_through_the_judged_gain() {
    let frames = datasets::nuscenes_mmdet3d(&real("mmdet3d_nuscenes")).unwrap();
    let primary = frames[0].reference;
    let inputs =
        FrameInput::rig_placed_by(frames.iter().map(|f| (FrameInput::new(&f.cloud, &f.image, &f.camera), f.reference)));
    let start = perturb_randomly(&primary, 3.0, 0.15, &mut Pcg64Mcg::seed_from_u64(3003));
    // The bench's recalibration: a trust region of twice the perturbation.
    let mut params = CalibrateParams::default();
    params.nid.max_rotation_deg = 6.0;
    params.nid.max_translation_m = 0.3;
    let calibrate = |params: CalibrateParams| {
        Calibrator::new(params, Box::new(GraphSegmenter::default())).calibrate(&inputs, &start)
    };
    let result = calibrate(params).expect("the rig's answer is returned");
    let errors = extrinsic_errors(&result.t_camera_lidar, &primary);
    assert!(errors.geodesic_deg < 1.0 && errors.e_t_m < 0.1, "{errors:?}");
    // The NID margin alone refuses the same answer.
    let nid_only = CalibrateParams { min_judged_gain: f64::INFINITY, ..params };
    match calibrate(nid_only) {
        Err(CalibrationError::Refused {
            reason: Refusal::NoImprovement { judged_gain: Some(gain), .. },
            candidate,
        }) => {
            assert!(gain >= 10.0, "judged {gain:.1} better");
            assert_eq!(candidate, result.t_camera_lidar);
        }
        other => panic!("expected the NID margin to refuse it, got {other:?}"),
    }
}
