#![no_main]
use lcec_livox::lvx;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = lvx::read_recording(data);
});
