//! The `lcec` command line, end to end, as a user runs it.

use lcec::geometry::Extrinsic;
use lcec::io::extrinsic::{read_extrinsic_json, write_extrinsic_json};
use lcec::io::Frame;
use lcec::metrics::perturb_in_lidar_frame;
use std::path::Path;
use std::process::{Command, Output};

mod common;
use common::lcec;

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn last_json(output: &Output) -> serde_json::Value {
    let text = stdout(output);
    serde_json::from_str(text.lines().last().expect("some output")).expect("last line is JSON")
}

fn simulate(dir: &Path, lidar: &str, seed: &str) {
    let out = lcec(&["sim", "frame", "--seed", seed, "--lidar", lidar, "--seconds", "0.2"], dir);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn sim_then_eval_of_the_truth_reports_zero_errors() {
    let dir = tempfile::tempdir().unwrap();
    simulate(dir.path(), "mid70", "3");
    let frame = Frame::load(&dir.path().join("frame")).expect("sim writes a loadable frame directory");
    assert!(frame.cloud.len() > 10_000);
    let out = lcec(
        &[
            "eval",
            "--estimate",
            "frame/extrinsic_gt.json",
            "--truth",
            "frame/extrinsic_gt.json",
            "--frame",
            "frame",
            "--json",
        ],
        dir.path(),
    );
    assert!(out.status.success());
    let json = last_json(&out);
    for key in ["e_r_deg", "e_t_m", "geodesic_deg", "reprojection_px"] {
        assert!(json[key].as_f64().unwrap().abs() < 1e-6, "{key}: {json}");
    }
}

#[test]
fn eval_reports_a_hand_made_perturbation() {
    let dir = tempfile::tempdir().unwrap();
    simulate(dir.path(), "mid360", "4");
    let truth: Extrinsic = read_extrinsic_json(&dir.path().join("frame/extrinsic_gt.json")).unwrap();
    let estimate = perturb_in_lidar_frame(&truth, [0.0, 1.0, 0.0], [0.0, 0.06, -0.08]);
    write_extrinsic_json(&dir.path().join("estimate.json"), &estimate, None).unwrap();
    let out =
        lcec(&["eval", "--estimate", "estimate.json", "--truth", "frame/extrinsic_gt.json", "--json"], dir.path());
    assert!(out.status.success());
    let json = last_json(&out);
    assert!((json["e_r_deg"].as_f64().unwrap() - 1.0).abs() < 1e-6, "{json}");
    assert!((json["geodesic_deg"].as_f64().unwrap() - 1.0).abs() < 1e-6, "{json}");
    assert!((json["e_t_m"].as_f64().unwrap() - 0.1).abs() < 1e-9, "{json}");
    assert!(stdout(&out).contains("pitch +1.0000°"));
}

#[test]
fn sim_writes_every_lidar_model() {
    let dir = tempfile::tempdir().unwrap();
    for (lidar, has_ring) in [("mid70", false), ("mid360", false), ("spin64", true)] {
        simulate(dir.path(), lidar, "1");
        let frame = Frame::load(&dir.path().join("frame")).unwrap();
        assert_eq!(frame.cloud.ring.is_some(), has_ring, "{lidar}");
        assert!(frame.cloud.time.is_some());
    }
}

#[test]
fn sim_records_a_drive_that_livox_info_reads() {
    let dir = tempfile::tempdir().unwrap();
    let out =
        lcec(&["sim", "drive", "--recording", "--lidar", "mid360", "--seconds", "0.48", "--speed", "5"], dir.path());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout(&out).contains("1000 packets") && stdout(&out).contains("5 camera frames"), "{}", stdout(&out));
    // 96-point packets every 480 µs, stamped by the sensor from 0.
    let info = stdout(&lcec(&["livox", "info", "drive/lidar.pcap"], dir.path()));
    assert!(info.contains("Sdk2Points(CartesianHigh): 1000 packets") && info.contains("decode errors 0"), "{info}");
    assert!(info.contains("sensor time span 0.480 s (from 0 ns)"), "{info}");
    let listing = std::fs::read_to_string(dir.path().join("drive/camera/timestamps.txt")).unwrap();
    let times: Vec<&str> = listing.lines().map(|l| l.split_whitespace().nth(1).unwrap()).collect();
    assert_eq!(times.first(), Some(&"1800000000.050000000"), "mid-way through the first LiDAR window: {listing}");
    assert_eq!(times.len(), 5);
    for file in ["camera/000004.jpg", "camera.yaml", "extrinsic_gt.json"] {
        assert!(dir.path().join("drive").join(file).exists(), "{file}");
    }
    // A shuttle loops: its period holds whole packets and whole frames.
    let out = lcec(&["sim", "x", "--recording", "--shuttle", "3", "--seconds", "5"], dir.path());
    assert!(String::from_utf8_lossy(&out.stderr).contains("must be a multiple of 0.6 s"), "{out:?}");
    let out = lcec(&["sim", "x", "--recording", "--lidar", "spin64"], dir.path());
    assert!(String::from_utf8_lossy(&out.stderr).contains("only the Livox models"), "{out:?}");
    assert!(!lcec(&["sim", "x", "--shuttle", "3"], dir.path()).status.success(), "--shuttle without --recording");
    // A weaving shuttle: its path at most 45° off the line.
    let weave = |m: &str| {
        lcec(
            &["sim", "w", "--recording", "--lidar", "mid360", "--seconds", "0.3", "--shuttle", "1", "--weave", m],
            dir.path(),
        )
    };
    let out = weave("0.1");
    assert!(out.status.success() && stdout(&out).contains("3 camera frames"), "{out:?}");
    let out = weave("0.2");
    assert!(String::from_utf8_lossy(&out.stderr).contains("--weave must be in [0, 0.159] m"), "{out:?}");
    assert!(
        !lcec(&["sim", "x", "--recording", "--weave", "0.1"], dir.path()).status.success(),
        "--weave without --shuttle"
    );
}

#[test]
fn bad_inputs_fail_with_a_message_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("bad.json"), "{\"T_camera_lidar\": [[1, 0]]}").unwrap();
    let out = lcec(&["eval", "--estimate", "bad.json", "--truth", "missing.json"], dir.path());
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("bad.json") && stderr.contains("T_camera_lidar"), "{stderr}");
    let out = lcec(&["sim", "x", "--lidar", "hdl32"], dir.path());
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("hdl32"));
    let out = lcec(&["sim", "x", "--seconds", "0"], dir.path());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--seconds"));
    // Benches refuse settings that cannot learn a baseline before scoring anything.
    for (flag, value) in [
        ("--learning-scenes", "2"),
        ("--learn-frames", "150,3"),
        ("--baseline-batch", "4,0"),
        ("--sighting-distance", "0,nan"),
        ("--slack-by-distance", "0"),
        ("--sighting-turn-deg", "20,-5"),
        ("--turn-deg-per-m", "25"),
    ] {
        let out = lcec(&["bench", "sightings", flag, value], dir.path());
        assert!(!out.status.success());
        assert!(String::from_utf8_lossy(&out.stderr).contains(flag), "{flag}");
    }
    for (flag, value) in [("--drifts", "1.5"), ("--drifts", "1/-0.1"), ("--frames", "0"), ("--window-s", "0")] {
        let out = lcec(&["bench", "recalibration", flag, value], dir.path());
        assert!(!out.status.success());
        assert!(String::from_utf8_lossy(&out.stderr).contains(flag), "{flag} {value}");
    }
}

#[test]
fn export_writes_kitti_ros_and_urdf() {
    let dir = tempfile::tempdir().unwrap();
    simulate(dir.path(), "mid70", "2");
    for (format, marker) in [("kitti", "Tr_velo_to_cam: "), ("ros", " lidar camera_optical"), ("urdf", "<joint ")] {
        let out = lcec(&["export", "frame/extrinsic_gt.json", "--format", format], dir.path());
        assert!(out.status.success());
        assert!(stdout(&out).contains(marker), "{format}: {}", stdout(&out));
    }
}

#[test]
fn demo_calibrates_the_embedded_scene() {
    let dir = tempfile::tempdir().unwrap();
    let out = lcec(&["demo", "--out", "demo"], dir.path());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = stdout(&out);
    let truth = read_extrinsic_json(&dir.path().join("demo/frame/extrinsic_gt.json")).unwrap();
    let result = read_extrinsic_json(&dir.path().join("demo/extrinsic_calibrated.json")).unwrap();
    let errors = lcec::metrics::extrinsic_errors(&result, &truth);
    assert!(errors.geodesic_deg < 0.2 && errors.e_t_m < 0.05, "{errors:?}");
    assert!(text.contains(&format!("geodesic {:.3}°", errors.geodesic_deg)), "{text}");
    for file in ["frame/cloud.pcd", "frame/image.png", "overlay_start.png", "overlay_calibrated.png"] {
        assert!(dir.path().join("demo").join(file).is_file(), "{file}");
    }
}

#[test]
fn calibrate_writes_result_overlay_and_debug_pictures() {
    let dir = tempfile::tempdir().unwrap();
    let out = lcec(&["sim", "frame", "--seed", "2"], dir.path());
    assert!(out.status.success());
    let out = lcec(
        &["calibrate", "frame", "--output", "result.json", "--overlay", "overlay.png", "--debug-dir", "debug"],
        dir.path(),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout(&out).contains("inliers"));
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("result.json")).unwrap()).unwrap();
    assert!(result["inliers"].as_u64().unwrap() > 0 && result["iterations"].as_array().is_some_and(|i| !i.is_empty()));
    assert_eq!(result["initial"]["source"], "the canonical pose (eq. 3)");
    let eval = lcec(&["eval", "--estimate", "result.json", "--truth", "frame/extrinsic_gt.json", "--json"], dir.path());
    let json = last_json(&eval);
    assert!(json["geodesic_deg"].as_f64().unwrap() < 0.2 && json["e_t_m"].as_f64().unwrap() < 0.05, "{json}");
    for file in
        ["overlay.png", "debug/rgb_masks.png", "debug/lip_0.png", "debug/lip_masks_0.png", "debug/matches_0.png"]
    {
        assert!(dir.path().join(file).is_file(), "{file}");
    }
}

#[test]
fn calibrate_failures_exit_non_zero_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = lcec(&["calibrate", "missing", "--output", "result.json"], dir.path());
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing"));
    assert!(!dir.path().join("result.json").exists());
    // Starting at the truth: nothing to improve, so no result is written.
    assert!(lcec(&["sim", "frame", "--seed", "1"], dir.path()).status.success());
    let out =
        lcec(&["calibrate", "frame", "--initial", "frame/extrinsic_gt.json", "--output", "result.json"], dir.path());
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("does not improve"), "{stderr}");
    // The refused candidate is shown, as the four rows of a matrix, not written.
    let after = stderr.split("the refused candidate, not written").nth(1).unwrap_or_default();
    let rows: Vec<&str> = after.lines().filter(|l| l.trim_start().starts_with('[')).collect();
    assert_eq!(rows.len(), 4, "{stderr}");
    assert!(rows[3].contains("0.000000") && rows[3].contains("1.00000"), "{stderr}");
    assert!(!dir.path().join("result.json").exists());
    let out = lcec(&["calibrate", "frame", "--segmenter", "sam"], dir.path());
    assert!(String::from_utf8_lossy(&out.stderr).contains("MobileSAM"));
}

#[test]
fn calibrate_deskews_a_capture_taken_while_driving() {
    let dir = tempfile::tempdir().unwrap();
    assert!(lcec(&["sim", "moving", "--seed", "1", "--speed", "10"], dir.path()).status.success());
    // Given the velocity, and measured from the capture itself.
    let out = lcec(&["calibrate", "moving", "--velocity", "10,0,0", "--output", "given.json"], dir.path());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let eval = lcec(&["eval", "--estimate", "given.json", "--truth", "moving/extrinsic_gt.json", "--json"], dir.path());
    let errors = last_json(&eval);
    assert!(errors["geodesic_deg"].as_f64().unwrap() < 0.2 && errors["e_t_m"].as_f64().unwrap() < 0.05, "{errors}");
    let out = lcec(&["calibrate", "moving", "--velocity", "odometry"], dir.path());
    let said = stdout(&out);
    let measured = said.lines().find(|l| l.contains("measured velocity")).unwrap_or_else(|| panic!("{said}"));
    // "measured velocity VX,VY,VZ m/s, WX,WY,WZ rad/s", printed to 0.01 m/s.
    let linear: Vec<f64> = measured
        .split("velocity ")
        .nth(1)
        .and_then(|v| v.split(' ').next())
        .unwrap()
        .split(',')
        .map(|c| c.parse().unwrap())
        .collect();
    let error = ((linear[0] - 10.0).powi(2) + linear[1].powi(2) + linear[2].powi(2)).sqrt();
    assert!(error < 0.05, "{measured}");
    // Bad velocities and a capture too short to measure one name the problem.
    for (velocity, message) in [("1,2", "three (VX,VY,VZ) or six"), ("fast", "is not `odometry`")] {
        let out = lcec(&["calibrate", "moving", "--velocity", velocity], dir.path());
        assert!(!out.status.success() && stderr(&out).contains(message), "{velocity}: {}", stderr(&out));
    }
    assert!(lcec(&["sim", "short", "--seconds", "0.05"], dir.path()).status.success());
    let out = lcec(&["calibrate", "short", "--velocity", "odometry"], dir.path());
    assert!(stderr(&out).contains("short") && stderr(&out).contains("at least two windows"), "{}", stderr(&out));
    let out = lcec(&["sim", "fast", "--speed", "100"], dir.path());
    assert!(!out.status.success() && stderr(&out).contains("--speed must be within"));
    for seconds in ["0", "16", "nan"] {
        let out = lcec(&["bench", "accuracy", "--no-real", "--seconds", seconds], dir.path());
        assert!(!out.status.success() && stderr(&out).contains("--seconds must be in (0, 15] s"), "{seconds}");
    }
}

#[test]
fn calibrate_a_rig_places_every_camera_by_its_initial_extrinsic() {
    let dir = tempfile::tempdir().unwrap();
    assert!(lcec(&["sim", "frame", "--seed", "2"], dir.path()).status.success());
    // --rig needs each directory's extrinsic_init.json: it places the camera in the rig.
    let out = lcec(&["calibrate", "--rig", "frame", "frame"], dir.path());
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("frame has no extrinsic_init.json"), "{stderr}");
    let truth = read_extrinsic_json(&dir.path().join("frame/extrinsic_gt.json")).unwrap();
    let start = perturb_in_lidar_frame(&truth, [1.0, -1.0, 0.5], [0.06, -0.05, 0.06]);
    write_extrinsic_json(&dir.path().join("frame/extrinsic_init.json"), &start, None).unwrap();
    let out = lcec(&["calibrate", "frame", "--max-correction", "0,0.3"], dir.path());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--max-correction must be two positive numbers"));
    // The same camera twice is a rig whose second camera sits on the first.
    let out = lcec(&["calibrate", "--rig", "frame", "frame", "--output", "result.json"], dir.path());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("result.json")).unwrap()).unwrap();
    let numbers = |m: &serde_json::Value| -> Vec<f64> {
        m.as_array()
            .unwrap()
            .iter()
            .flat_map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()))
            .collect()
    };
    let (other, first) = (numbers(&result["other_cameras"][0]["T_camera_lidar"]), numbers(&result["T_camera_lidar"]));
    assert!(other.iter().zip(&first).all(|(a, b)| (a - b).abs() < 1e-9), "{other:?} vs {first:?}");
    let eval = lcec(&["eval", "--estimate", "result.json", "--truth", "frame/extrinsic_gt.json", "--json"], dir.path());
    let json = last_json(&eval);
    assert!(json["geodesic_deg"].as_f64().unwrap() < 0.2 && json["e_t_m"].as_f64().unwrap() < 0.05, "{json}");
}

mod livox {
    use super::{lcec, stdout};
    use lcec_livox::{capture, lvx, sdk1, sdk2, RawReturn};

    fn returns(x0: i32, y: i32, z: i32, reflectivity: u8) -> Vec<RawReturn> {
        (0..96).map(|i| RawReturn { xyz_mm: [x0 + i, y, z], reflectivity, ..Default::default() }).collect()
    }

    fn sdk2_packet(udp_cnt: u16, t: u64) -> Vec<u8> {
        let mut out = Vec::new();
        sdk2::encode_points(
            &sdk2::PointHeader::cartesian_high(udp_cnt, t),
            &sdk2::cartesian_high_records(&returns(4000, -300, 200, 50)),
            false,
            &mut out,
        );
        out
    }

    fn sdk1_packet(t: u64) -> Vec<u8> {
        let mut out = Vec::new();
        sdk1::encode_points(&sdk1::PointHeader::extended_cartesian(t), &returns(8000, 100, -50, 20), &[], &mut out);
        out
    }

    #[test]
    fn info_and_decode_read_a_pcap_of_mid360_traffic() {
        let dir = tempfile::tempdir().unwrap();
        // 10 packets 480 µs apart with one lost (udp_cnt 5 missing).
        let datagrams: Vec<capture::Datagram> = [0u16, 1, 2, 3, 4, 6, 7, 8, 9, 10]
            .iter()
            .map(|&c| capture::Datagram {
                capture_ns: 1_000 + c as u64,
                source: ([192, 168, 1, 116], 56300),
                destination: ([192, 168, 1, 50], 56301),
                payload: sdk2_packet(c, c as u64 * 480_000),
            })
            .collect();
        std::fs::write(dir.path().join("mid360.pcap"), capture::write_pcap(&datagrams)).unwrap();
        let out = lcec(&["livox", "info", "mid360.pcap"], dir.path());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = stdout(&out);
        assert!(
            text.contains("Sdk2Points(CartesianHigh): 10 packets")
                && text.contains("1 lost")
                && text.contains("points 960"),
            "{text}"
        );
        let out = lcec(&["livox", "decode", "mid360.pcap", "--output", "cloud.pcd", "--seconds", "0.002"], dir.path());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let cloud = lcec::io::pcd::read_pcd(&dir.path().join("cloud.pcd")).unwrap().cloud;
        // Packets start every 0.48 ms and spread their 96 points over 0.475 ms
        // (4948 ns apart): the first four fit in 2 ms whole, of the fifth
        // (from 1.92 ms) points 0..=16.
        assert_eq!(cloud.len(), 4 * 96 + 17);
        assert_eq!(cloud.points[0], nalgebra::Point3::new(4.0, -0.3, 0.2));
        assert_eq!(cloud.intensity.as_ref().unwrap()[0], 50.0);
    }

    #[test]
    fn decode_reads_an_lvx_recording_and_rejects_garbage() {
        let dir = tempfile::tempdir().unwrap();
        let frames = vec![vec![sdk1_packet(0), sdk1_packet(960_000)], vec![sdk1_packet(1_920_000)]];
        std::fs::write(dir.path().join("mid70.lvx"), lvx::write_lvx_v1(&frames)).unwrap();
        let out = lcec(&["livox", "decode", "mid70.lvx", "--output", "cloud.pcd"], dir.path());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(lcec::io::pcd::read_pcd(&dir.path().join("cloud.pcd")).unwrap().cloud.len(), 3 * 96);
        assert!(stdout(&lcec(&["livox", "info", "mid70.lvx"], dir.path())).contains("LVX v1.1 (SDK1)"));
        std::fs::write(dir.path().join("junk.pcap"), b"junk junk junk junk junk junk").unwrap();
        let out = lcec(&["livox", "info", "junk.pcap"], dir.path());
        assert!(!out.status.success());
        assert!(String::from_utf8_lossy(&out.stderr).contains("junk.pcap"));
    }
}

/// Runs `lcec livox emulate` with `args`, its broadcast/destination pointed at
/// a fresh loopback socket, and returns the first datagram it sends there.
fn first_datagram_from_emulator(args: &[&str]) -> (Vec<u8>, std::process::Child) {
    let listener = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    // Generous: the emulator scans its scene before it binds, slow on a loaded machine.
    listener.set_read_timeout(Some(std::time::Duration::from_secs(30))).unwrap();
    let destination = format!("127.0.0.1:{}", listener.local_addr().unwrap().port());
    let child = Command::new(env!("CARGO_BIN_EXE_lcec"))
        .args(["livox", "emulate", "--bind", "127.0.0.1:0", "--broadcast", &destination])
        .args(args)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 2048];
    let (n, _) = listener.recv_from(&mut buf).expect("a datagram within 30 s");
    (buf[..n].to_vec(), child)
}

#[test]
fn livox_emulate_broadcasts_real_sdk1_frames_on_loopback() {
    let (datagram, mut child) = first_datagram_from_emulator(&["--scene", "1", "--duration", "3"]);
    let frame = lcec_livox::sdk1::decode_frame(&datagram).expect("a valid SDK1 frame");
    let command = lcec_livox::sdk1::Command::parse(&frame).unwrap();
    assert!(matches!(command, lcec_livox::sdk1::Command::Broadcast { device_type: 6, .. }), "{command:?}");
    assert!(child.wait().unwrap().success());
}

#[test]
fn livox_emulate_mid360_streams_type_1_packets_to_its_destination() {
    let (datagram, mut child) = first_datagram_from_emulator(&["--model", "mid360", "--scene", "2", "--duration", "2"]);
    assert_eq!(
        lcec_livox::classify(&datagram),
        lcec_livox::PacketKind::Sdk2Points(lcec_livox::sdk2::DataType::CartesianHigh)
    );
    assert!(child.wait().unwrap().success());
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn camera_grab_from_the_fake_genicam_camera_then_replay_the_grab() {
    let dir = tempfile::tempdir().unwrap();
    let out =
        lcec(&["camera", "grab", "genicam:Fake_1", "--count", "3", "--out", "cam", "--format", "Mono8"], dir.path());
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("genicam:Fake_1: 3 frames 512x512"), "{}", stdout(&out));
    let listing = std::fs::read_to_string(dir.path().join("cam/timestamps.txt")).unwrap();
    let rows: Vec<Vec<&str>> =
        listing.lines().filter(|l| !l.starts_with('#')).map(|l| l.split(' ').collect()).collect();
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[2][0], "frame_000002.png");
    assert!(rows.iter().all(|row| row[4] == "Device"));
    let image = image::open(dir.path().join("cam/frame_000000.png")).unwrap().to_rgb8();
    assert_eq!(image.dimensions(), (512, 512));
    assert!(image.pixels().all(|p| p.0[0] == p.0[1] && p.0[1] == p.0[2]), "Mono8 comes out grey");

    // The grab directory is a replay source with the recorded times.
    let out = lcec(&["camera", "grab", "dir:cam", "--count", "3", "--out", "again", "--fast"], dir.path());
    assert!(out.status.success(), "{}", stderr(&out));
    let replayed = std::fs::read_to_string(dir.path().join("again/timestamps.txt")).unwrap();
    let capture = |text: &str| -> Vec<String> {
        text.lines().filter(|l| !l.starts_with('#')).map(|l| l.split(' ').nth(1).unwrap().to_string()).collect()
    };
    assert_eq!(capture(&replayed), capture(&listing), "replay keeps the recorded capture times to the nanosecond");
    let again = image::open(dir.path().join("again/frame_000000.png")).unwrap().to_rgb8();
    assert_eq!(again, image);

    let out = lcec(&["camera", "grab", "dir:cam", "--count", "4", "--out", "more", "--fast"], dir.path());
    assert!(!out.status.success());
    assert!(stderr(&out).contains("after 3 frames: dir:cam: end of recording"), "{}", stderr(&out));
}

#[test]
fn camera_grab_bad_sources_and_settings_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&[&str], &str); 5] = [
        (&["camera", "grab", "/dev/video0", "--out", "x"], "is not KIND:ADDRESS"),
        (
            &["camera", "grab", "v4l2:/dev/video9", "--size", "640x480", "--out", "x"],
            "v4l2:/dev/video9 (/dev/video9): cannot open",
        ),
        (
            &["camera", "grab", "v4l2:/dev/video9", "--out", "x"],
            "v4l2:/dev/video9: size: a V4L2 source needs a frame size",
        ),
        (
            &["camera", "grab", "genicam:Fake_1", "--format", "NV12", "--out", "x"],
            "genicam:Fake_1: pixel_format: YCbCr420_8_YY_CbCr_Semiplanar is not offered",
        ),
        (&["camera", "grab", "genicam:Fake_1", "--trigger", "sometimes", "--out", "x"], "--trigger: unknown trigger"),
    ];
    for (args, expected) in cases {
        let out = lcec(args, dir.path());
        assert!(!out.status.success(), "{args:?}");
        assert!(stderr(&out).contains(expected), "{args:?}: {}", stderr(&out));
    }
    assert!(!dir.path().join("x").exists(), "nothing is written when the source does not open");
}

#[test]
fn camera_list_in_a_private_network_namespace_shows_the_fake_camera() {
    // GenICam discovery broadcasts: run it where the only interface is a private loopback.
    let out = Command::new("unshare")
        .args(["-n", "--", "sh", "-c", "ip link set lo up && exec \"$0\" camera list --fake"])
        .arg(env!("CARGO_BIN_EXE_lcec"))
        .output()
        .expect("unshare runs");
    assert!(out.status.success(), "needs root for `unshare -n`: {}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("genicam:Fake_1  Aravis Fake"), "{text}");
    assert!(text.contains("V4L2 devices:"), "{text}");
}

#[test]
fn camera_grab_undistorts_with_the_given_intrinsics() {
    use lcec::geometry::{CameraModel, Distortion};
    let dir = tempfile::tempdir().unwrap();
    let camera = CameraModel {
        distortion: Distortion::PlumbBob { k1: -0.3, k2: 0.08, p1: 0.0, p2: 0.0, k3: 0.0 },
        ..CameraModel::pinhole(512, 512, 400.0, 400.0, 256.0, 256.0)
    };
    lcec::io::intrinsics::write_camera_yaml(&dir.path().join("cam.yaml"), &camera).unwrap();
    let grab = |out: &str, extra: &[&str]| {
        let mut args = vec!["camera", "grab", "genicam:Fake_1", "--count", "1", "--format", "RGB8", "--out", out];
        args.extend_from_slice(extra);
        lcec(&args, dir.path())
    };
    assert!(grab("raw", &[]).status.success());
    let out = grab("rect", &["--undistort", "cam.yaml"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let raw = image::open(dir.path().join("raw/frame_000000.png")).unwrap().to_rgb8();
    let rect = image::open(dir.path().join("rect/frame_000000.png")).unwrap().to_rgb8();
    assert_eq!(rect.dimensions(), raw.dimensions());
    let differing = raw.pixels().zip(rect.pixels()).filter(|(a, b)| a != b).count();
    assert!(differing > 10_000, "rectification changed only {differing} pixels");

    let small = CameraModel::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
    lcec::io::intrinsics::write_camera_yaml(&dir.path().join("small.yaml"), &small).unwrap();
    let out = grab("bad", &["--undistort", "small.yaml"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("--undistort small.yaml: image is 512x512, the camera model is 640x480"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn watch_prints_the_latest_extrinsic_as_json_to_a_late_subscriber() {
    use lcec::drift::DriftState;
    use lcec::publish::{ExtrinsicMessage, ExtrinsicPublisher, Origin};
    let service = format!("lcec-test/watch/{}", std::process::id());
    let publisher = ExtrinsicPublisher::new(&service).unwrap();
    let extrinsic = perturb_in_lidar_frame(&lcec::geometry::canonical_extrinsic(), [1.0, 0.0, 0.0], [0.1, 0.0, 0.0]);
    let message =
        ExtrinsicMessage::new(4, &extrinsic, None, DriftState::Ok, 0.5, Origin::Restored, 11, 22, ("lidar", "cam"));
    publisher.publish(&message).unwrap();
    // The subscriber starts after the message was sent; the publisher keeps updating connections.
    let child = Command::new(env!("CARGO_BIN_EXE_lcec"))
        .args(["watch", "--service", &service, "--count", "1", "--timeout", "5"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(6);
    let mut child = child;
    while child.try_wait().unwrap().is_none() && std::time::Instant::now() < deadline {
        publisher.update_connections();
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(json["sequence"], 4);
    assert_eq!(json["origin"], "restored");
    let matrix = extrinsic.to_homogeneous();
    assert!((json["T_camera_lidar"][0][3].as_f64().unwrap() - matrix[(0, 3)]).abs() < 1e-12);

    let out = lcec(&["watch", "--service", &format!("{service}-nobody"), "--timeout", "0.3"], Path::new("."));
    assert!(!out.status.success());
    assert!(stderr(&out).contains("0 messages"), "{}", stderr(&out));
}

#[test]
fn livox_record_captures_a_live_mid70_session_that_info_and_decode_read() {
    let dir = tempfile::tempdir().unwrap();
    let broadcast = common::free_udp_port().to_string();
    let mut emulator = Command::new(env!("CARGO_BIN_EXE_lcec"))
        .args(["livox", "emulate", "--scene", "1", "--duration", "60"])
        .args(["--bind", "127.0.0.1:0", "--broadcast", &format!("127.0.0.1:{broadcast}")])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Bound and broadcasting (after scanning its scene) once it names its port.
    let lidar = common::emulator_port(&mut emulator, std::time::Duration::from_secs(30)).unwrap().to_string();
    let record = Command::new(env!("CARGO_BIN_EXE_lcec"))
        .args(["livox", "record", "--host-ip", "127.0.0.1", "--lidar-ip", "127.0.0.1"])
        .args(["--broadcast-port", &broadcast, "--lidar-command-port", &lidar, "--out", "live.pcap", "--seconds", "4"])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let recorded = record.wait_with_output().unwrap();
    let _ = emulator.kill();
    let _ = emulator.wait();
    assert!(recorded.status.success(), "{}", stderr(&recorded));
    let info = lcec(&["livox", "info", "live.pcap"], dir.path());
    let text = stdout(&info);
    assert!(info.status.success() && text.contains("Sdk1Points(ExtendedCartesian)"), "{text}");
    assert!(text.contains("Sdk1Control"), "the session's control frames are recorded too: {text}");
    let decoded = lcec(&["livox", "decode", "live.pcap", "--output", "live.pcd"], dir.path());
    assert!(decoded.status.success(), "{}", stderr(&decoded));
    let cloud = lcec::io::pcd::read_pcd(&dir.path().join("live.pcd")).unwrap().cloud;
    assert!(cloud.len() > 10_000, "{} points decoded from the recording", cloud.len());
    assert_eq!(cloud.tag.as_ref().map(Vec::len), Some(cloud.len()), "the Livox tag is a PCD field");
}
