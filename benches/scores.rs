//! The calibration's kernels at one pose, on a scene of the speed bench's
//! kind (`lcec bench speed`: Mid-70, 5.5 s of points, 1200×800; seed 0 here,
//! seed 1 there, so the figures in docs/measurements/calibration.md stay
//! comparable): one NID tally of the fitting samples (alone, and with the
//! consistency score's segment landings, as the judge tallies them) and one
//! edge score, per pyramid level — a calibration runs about a thousand of
//! each (docs/measurements/calibration.md, *Speed*) — (and both in the
//! samples' order before the scorer sorts them), one LIP render and its
//! segmentation, which each iteration of the virtual-camera loop runs in
//! sequence while the other core searches, and the camera image's partition,
//! which the scorer cuts once. `RAYON_NUM_THREADS=1 cargo bench --bench
//! scores` gives the per-thread cost.
use criterion::{criterion_group, criterion_main, Criterion};
use lcec::calibrate::CalibrateParams;
use lcec::consistency::nid_and_unexplained_variance;
use lcec::edges::{edge_score, EdgeImage, EdgeParams, LidarEdges};
use lcec::lip::{render_lip, LipParams};
use lcec::metrics::perturb_in_lidar_frame;
use lcec::refine::{joint_histogram, level_stride, GreyImage, LidarSamples, NidParams};
use lcec::segment::{GraphSegmenter, SegmentInput, Segmenter};
use lcec::sim::{simulate, LidarModel, SimFrame, SimParams};

fn speed_bench_like_scene() -> SimFrame {
    simulate(&SimParams { seed: 0, lidar: LidarModel::Mid70, seconds: Some(5.5), ..Default::default() })
}

fn dense_scores(c: &mut Criterion) {
    let frame = speed_bench_like_scene();
    let nid = NidParams::default();
    let grey = GreyImage::pyramid(&frame.image, nid.blur_sigma, nid.pyramid_levels);
    let edge_params = EdgeParams::default();
    let edge_image = EdgeImage::from_grey(&grey, &edge_params);
    let segments = GraphSegmenter::new(CalibrateParams::default().segments).partition(&SegmentInput::rgb(&frame.image));
    // The calibrator fits on every other sample, kept in image order at its
    // start (`judge::Scorer`), and its searches try poses around that start;
    // the same samples in the cloud's order are benched beside them.
    let start = perturb_in_lidar_frame(&frame.truth, [2.0, -1.0, 1.0], [0.1, 0.0, 0.05]);
    let in_cloud_order = LidarSamples::from_cloud(&frame.cloud, &nid).every_nth(2, 0);
    let fitting = in_cloud_order.in_image_order(&frame.camera, &start);
    let edges_in_cloud_order = LidarEdges::from_cloud(&frame.cloud, &edge_params);
    let edges = edges_in_cloud_order.in_image_order(&frame.camera, &start);
    // Off the truth, as every pose a search tries is.
    let pose = perturb_in_lidar_frame(&frame.truth, [0.5, -0.3, 0.2], [0.02, 0.01, -0.03]);
    for level in [0, 1] {
        let tallied = fitting.points.len().div_ceil(level_stride(level));
        c.bench_function(&format!("nid tally, level {level}, {tallied} samples"), |b| {
            b.iter(|| joint_histogram(&frame.camera, &grey, level, &fitting, &pose, &nid))
        });
        c.bench_function(&format!("nid tally in cloud order, level {level}, {tallied} samples"), |b| {
            b.iter(|| joint_histogram(&frame.camera, &grey, level, &in_cloud_order, &pose, &nid))
        });
        c.bench_function(&format!("nid and consistency tally, level {level}, {tallied} samples"), |b| {
            b.iter(|| nid_and_unexplained_variance(&frame.camera, &grey, &segments, &fitting, &pose, level, &nid))
        });
        c.bench_function(&format!("edge score, level {level}, {} edge points", edges.points.len()), |b| {
            b.iter(|| edge_score(&frame.camera, &edge_image, level, &edges, &pose, &edge_params))
        });
        c.bench_function(
            &format!("edge score in cloud order, level {level}, {} edge points", edges.points.len()),
            |b| b.iter(|| edge_score(&frame.camera, &edge_image, level, &edges_in_cloud_order, &pose, &edge_params)),
        );
    }
}

fn lip_and_its_masks(c: &mut Criterion) {
    let frame = speed_bench_like_scene();
    let pose = perturb_in_lidar_frame(&frame.truth, [0.5, -0.3, 0.2], [0.02, 0.01, -0.03]);
    let params = LipParams::default();
    c.bench_function(&format!("lip render, {} points", frame.cloud.len()), |b| {
        b.iter(|| render_lip(&frame.cloud, &frame.camera, &pose, &params))
    });
    let lip = render_lip(&frame.cloud, &frame.camera, &pose, &params);
    let valid = lip.valid_mask();
    let segmenter = GraphSegmenter::default();
    c.bench_function("lip segmentation (weight-free)", |b| {
        b.iter(|| segmenter.segment(&SegmentInput::lip(&lip, &valid)))
    });
    // The camera image's partition, which the scorer cuts once per calibration.
    let rgb = GraphSegmenter::new(CalibrateParams::default().segments);
    c.bench_function("rgb partition (weight-free)", |b| b.iter(|| rgb.partition(&SegmentInput::rgb(&frame.image))));
}

criterion_group!(benches, dense_scores, lip_and_its_masks);
criterion_main!(benches);
