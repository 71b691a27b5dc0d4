#![no_main]
use lcec_livox::{sdk2, PointBatch};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
    let _ = sdk2::decode_points(data, &mut batch, &mut imu);
});
