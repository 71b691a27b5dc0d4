#![no_main]
use lcec_livox::{sdk1, sdk2};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(frame) = sdk1::decode_frame(data) {
        let _ = sdk1::Command::parse(&frame);
        let _ = sdk1::HeartbeatAck::parse(frame.data);
    }
    if let Ok(frame) = sdk2::decode_frame(data) {
        let _ = sdk2::parse_set_params_request(frame.data);
        let _ = sdk2::parse_inquire_ack(frame.data);
        let _ = sdk2::DiscoveryAck::parse(frame.data);
        let _ = sdk2::SetParamsAck::parse(frame.data);
    }
    let _ = sdk2::parse_inquire_ack(data);
    let _ = sdk2::parse_set_params_request(data);
});
