//! Mutation fuzzing on stable Rust: every parser of external bytes is fed
//! thousands of corrupted variants of valid inputs (bit flips, truncations,
//! splices, random bytes) and must return `Ok` or a typed error — never panic.
//! Deterministic (fixed seed), so a failure reproduces.

use lcec::cloud::PointCloud;
use lcec::geometry::{CameraModel, Distortion};
use lcec::io::extrinsic::{format_extrinsic_json, parse_extrinsic_json};
use lcec::io::intrinsics::{format_camera_yaml, parse_camera_yaml};
use lcec::io::kitti::parse_kitti_object_calib;
use lcec::io::pcd::{encode_pcd, parse_pcd, PcdEncoding};
use lcec::io::raw_cloud::{parse_raw_cloud, RawCloudLayout};
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

const ROUNDS: usize = 20_000;

fn mutate(rng: &mut Pcg64Mcg, seed: &[u8]) -> Vec<u8> {
    let mut bytes = seed.to_vec();
    for _ in 0..rng.random_range(1..4) {
        match rng.random_range(0..6) {
            0 if !bytes.is_empty() => {
                let i = rng.random_range(0..bytes.len());
                bytes[i] ^= 1 << rng.random_range(0..8);
            }
            1 if !bytes.is_empty() => {
                let n = rng.random_range(0..bytes.len());
                bytes.truncate(n);
            }
            2 => {
                let i = rng.random_range(0..=bytes.len());
                let junk: Vec<u8> = (0..rng.random_range(1..16)).map(|_| rng.random()).collect();
                bytes.splice(i..i, junk);
            }
            3 if !bytes.is_empty() => {
                let i = rng.random_range(0..bytes.len());
                const SYNTAX: &[u8] = b"0123456789 -.\nenaif:[]{}";
                bytes[i] = SYNTAX[rng.random_range(0..SYNTAX.len())];
            }
            4 if bytes.len() > 2 => {
                let (a, b) = (rng.random_range(0..bytes.len()), rng.random_range(0..bytes.len()));
                let (lo, hi) = (a.min(b), a.max(b));
                bytes.drain(lo..hi);
            }
            _ => bytes = (0..rng.random_range(0..64)).map(|_| rng.random()).collect(),
        }
    }
    bytes
}

fn fuzz(seeds: &[Vec<u8>], mut parse: impl FnMut(&[u8])) {
    let mut rng = Pcg64Mcg::seed_from_u64(0x00f0_22ed);
    for seed in seeds {
        parse(seed);
        for _ in 0..ROUNDS {
            parse(&mutate(&mut rng, seed));
        }
    }
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn pcd_parser_survives_mutations() {
    let cloud = PointCloud {
        points: (0..40).map(|i| Point3::new(i as f32, 1.0, -(i as f32) * 0.5)).collect(),
        intensity: Some((0..40).map(|i| i as f32).collect()),
        ring: Some((0..40).map(|i| i as u16 % 4).collect()),
        time: Some((0..40).map(|i| i as f64 * 1e-3).collect()),
        tag: Some((0..40).map(|i| i as u8 * 3).collect()),
    };
    let seeds: Vec<Vec<u8>> = [PcdEncoding::Ascii, PcdEncoding::Binary, PcdEncoding::BinaryCompressed]
        .iter()
        .map(|&e| encode_pcd(&cloud, e))
        .collect();
    fuzz(&seeds, |b| {
        let _ = parse_pcd(b);
    });
}

#[test]
fn raw_cloud_parser_survives_mutations() {
    let seed: Vec<u8> = (0..60).flat_map(|i| (i as f32).to_le_bytes()).collect();
    fuzz(&[seed], |b| {
        let _ = parse_raw_cloud(b, RawCloudLayout::KittiXyzi);
        let _ = parse_raw_cloud(b, RawCloudLayout::NuScenesXyzir);
    });
}

#[test]
fn text_parsers_survive_mutations() {
    let camera = CameraModel {
        distortion: Distortion::PlumbBob { k1: -0.2, k2: 0.05, p1: 0.001, p2: 0.0, k3: 0.0 },
        ..CameraModel::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0)
    };
    let yaml = format_camera_yaml(&camera).into_bytes();
    let json = format_extrinsic_json(&lcec::geometry::canonical_extrinsic(), None).into_bytes();
    let kitti = b"P2: 700 0 600 46 0 700 180 0 0 0 1 0.005\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n".to_vec();
    fuzz(&[yaml], |b| {
        let _ = parse_camera_yaml(&text(b));
    });
    fuzz(&[json], |b| {
        let _ = parse_extrinsic_json(&text(b));
    });
    fuzz(&[kitti], |b| {
        let _ = parse_kitti_object_calib(&text(b));
    });
}

#[test]
fn livox_decoders_survive_mutations() {
    use lcec_livox::{sdk1, sdk2, PointBatch};
    let mut sdk1_frame = Vec::new();
    sdk1::Command::Handshake { host_ip: [127, 0, 0, 1], data_port: 56001, cmd_port: 55501, imu_port: 56001 }
        .encode(3, &mut sdk1_frame);
    let header = sdk1::PointHeader {
        slot: 1,
        id: 1,
        status: 0,
        timestamp_type: 3,
        data_type: sdk1::DataType::DualExtendedSpherical,
        timestamp: [24, 1, 1, 0, 0, 0, 0, 0],
    };
    let returns: Vec<sdk1::RawReturn> = (0..96)
        .map(|i| sdk1::RawReturn { depth_mm: 5000 + i, theta: 9000, phi: 100, reflectivity: 9, ..Default::default() })
        .collect();
    let mut sdk1_points = Vec::new();
    sdk1::encode_points(&header, &returns, &[], &mut sdk1_points);
    let mut sdk2_frame = Vec::new();
    let data = sdk2::set_params_request(&[sdk2::KeyValue::byte(sdk2::key::WORK_TARGET_MODE, 1)]);
    sdk2::encode_frame(
        &sdk2::Frame { seq: 1, cmd_id: sdk2::CMD_SET_PARAMS, cmd_type: 0, sender_type: 0, data: &data },
        &mut sdk2_frame,
    );
    let sdk2_header = sdk2::PointHeader {
        version: 0,
        length: 0,
        time_interval: 4750,
        dot_num: 4,
        udp_cnt: 9,
        frame_cnt: 0,
        data_type: sdk2::DataType::Spherical,
        time_type: 0,
        crc32: 0,
        timestamp_ns: 1,
    };
    let mut sdk2_points = Vec::new();
    sdk2::encode_points(&sdk2_header, &[7u8; 40], true, &mut sdk2_points);
    let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
    let pcap = lcec_livox::capture::write_pcap(&[lcec_livox::capture::Datagram {
        capture_ns: 5,
        source: ([10, 0, 0, 2], 56300),
        destination: ([10, 0, 0, 1], 56301),
        payload: sdk2_points.clone(),
    }]);
    let lvx = lcec_livox::lvx::write_lvx_v1(&[vec![sdk1_points.clone()]]);
    let lvx2 = lcec_livox::lvx::write_lvx2(&[vec![sdk2_points.clone()]]).unwrap_or_default();
    fuzz(&[pcap, lvx, lvx2], |b| {
        let _ = lcec_livox::capture::read_capture(b);
        let _ = lcec_livox::lvx::read_recording(b);
    });
    fuzz(&[sdk1_frame, sdk1_points, sdk2_frame, sdk2_points], |b| {
        batch.clear();
        imu.clear();
        let _ = sdk1::decode_frame(b).map(|f| sdk1::Command::parse(&f));
        let _ = sdk1::decode_points(b, 10_000, &mut batch, &mut imu);
        let _ = sdk1::HeartbeatAck::parse(b);
        if let Ok(frame) = sdk2::decode_frame(b) {
            let _ = sdk2::parse_set_params_request(frame.data);
            let _ = sdk2::parse_inquire_ack(frame.data);
            let _ = sdk2::DiscoveryAck::parse(frame.data);
        }
        let _ = sdk2::parse_inquire_ack(b);
        let _ = sdk2::decode_points(b, &mut batch, &mut imu);
    });
}
