#![no_main]
use lcec_livox::capture;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = capture::read_capture(data);
});
