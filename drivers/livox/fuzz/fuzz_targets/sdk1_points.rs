#![no_main]
use lcec_livox::{sdk1, PointBatch};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
    let _ = sdk1::decode_points(data, sdk1::MID70_POINT_INTERVAL_NS, &mut batch, &mut imu);
});
