//! `lcec sim --recording`: a simulated drive written as the sensors would have
//! logged it — the LiDAR's datagrams (real SDK1/SDK2 point packets) as a pcap,
//! stamped as a host receives them, and the camera's frames as a replay
//! directory with `timestamps.txt` — what `lcecd` replays with `[lidar]
//! replay` and a `dir:` camera, and what `lcec livox info/decode` read.
//!
//! Times: the LiDAR's clock runs from 0 at the recording's start (a Livox
//! without time sync); the host's (pcap stamps, camera times) from
//! [`RECORDING_EPOCH_S`]. Each packet is stamped as received just after its
//! last point; camera frames are taken at 10 Hz, mid-way between LiDAR window
//! boundaries.

use std::f64::consts::TAU;
use std::path::Path;

use anyhow::{Context, Result};
use image::codecs::jpeg::JpegEncoder;
use lcec::cloud::PointCloud;
use lcec::io::extrinsic::write_extrinsic_json;
use lcec::io::intrinsics::write_camera_yaml;
use lcec::sim::scene::{ROAD_HALF_WIDTH_M, ROAD_SAMPLE_M};
use lcec::sim::{default_camera, lidar, random_mounting, render, LidarModel, RenderParams, Scene};
use lcec_livox::capture::{append_pcap_record, pcap_header, Datagram};
use lcec_livox::{sdk1, sdk2, RawReturn};
use nalgebra::{Isometry3, Point3};
use rayon::prelude::*;

/// The host clock's reading at the recording's start (2027-01-15 08:00 UTC):
/// fixed, so a recording is the same file for the same arguments.
pub const RECORDING_EPOCH_S: u64 = 1_800_000_000;
/// Camera frames per second.
const CAMERA_HZ: f64 = 10.0;
/// Points in one Livox point packet, either protocol.
const POINTS_PER_PACKET: usize = 96;
/// From a packet's last point to its arrival at the host.
const NETWORK_DELAY_NS: u64 = 100_000;
const JPEG_QUALITY: u8 = 90;

/// How the rig moves during the recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Drive {
    /// Straight ahead at this speed (m/s).
    Straight { speed_mps: f64 },
    /// Forward `length_m` and back again over the recording
    /// ([`lidar::shuttle`]), along a path that curves to the left and back,
    /// `2 · weave_m` out mid-way, heading along it
    /// ([`lidar::weaving_shuttle`]; 0: straight).
    Shuttle { length_m: f64, weave_m: f64 },
}

/// What `lcec sim --recording` writes.
#[derive(Debug, Clone, Copy)]
pub struct RecordingParams {
    pub seed: u64,
    pub lidar: LidarModel,
    pub seconds: f64,
    pub drive: Drive,
}

/// What was written, for the summary line.
pub struct Written {
    pub packets: usize,
    pub points: usize,
    pub frames: usize,
}

/// The packet interval of a Livox model (ns): 96 points at its point rate.
fn packet_interval_ns(model: LidarModel) -> Result<u64> {
    match model {
        LidarModel::Mid70 | LidarModel::Mid360 => Ok((POINTS_PER_PACKET as f64 * 1e9 / model.point_rate()) as u64),
        LidarModel::Spin64 => anyhow::bail!("--lidar spin64: only the Livox models mid70 and mid360 are recorded"),
    }
}

/// Checks the recording's length: whole packets and whole camera frames, and
/// for a shuttle (which loops) both a whole number of times in one period, so
/// that a looped replay of the LiDAR and of the camera stay in step.
fn check_length(params: &RecordingParams, packet_ns: u64) -> Result<(usize, usize)> {
    let seconds = params.seconds;
    anyhow::ensure!(
        seconds.is_finite() && seconds > 0.0 && seconds <= 60.0,
        "--seconds must be in (0, 60], got {seconds}"
    );
    let packets = (seconds * 1e9 / packet_ns as f64).round() as usize;
    let frames = (seconds * CAMERA_HZ).round() as usize;
    if let Drive::Shuttle { length_m, weave_m } = params.drive {
        anyhow::ensure!(
            length_m.is_finite() && length_m > 0.0 && length_m <= 20.0,
            "--shuttle must be in (0, 20] m, got {length_m}"
        );
        // Beyond L/2π the path would head more than 45° off the shuttle's line.
        let max_weave_m = length_m / std::f64::consts::TAU;
        anyhow::ensure!(
            weave_m.is_finite() && (0.0..=max_weave_m).contains(&weave_m),
            "--weave must be in [0, {max_weave_m:.3}] m for a {length_m} m shuttle (at most 45° off its line), \
             got {weave_m}"
        );
        let frame_ns = (1e9 / CAMERA_HZ) as u64;
        let step_ns = packet_ns / gcd(packet_ns, frame_ns) * frame_ns;
        let period_ns = (seconds * 1e9).round() as u64;
        anyhow::ensure!(
            period_ns % step_ns == 0,
            "--seconds {seconds}: a {} shuttle's period must be a multiple of {} s (whole packets and whole \
             camera frames), so that its looped replay stays in step",
            params.lidar,
            step_ns as f64 / 1e9
        );
    }
    Ok((packets, frames))
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// A cloud point as a Livox return (integer millimetres, reflectivity 0–255).
pub fn raw_return(cloud: &PointCloud, i: usize) -> RawReturn {
    let p = cloud.points[i];
    let mm = |v: f32| (v * 1000.0).round() as i32;
    RawReturn {
        xyz_mm: [mm(p.x), mm(p.y), mm(p.z)],
        reflectivity: cloud.intensity_at(i).clamp(0.0, 255.0) as u8,
        ..Default::default()
    }
}

/// The cloud's returns in shot order, one slot per shot, a shot without a
/// return left as the wire's "no return" (all zero): packet `k` then holds
/// exactly the shots of its time span.
fn shot_slots(cloud: &PointCloud, model: LidarModel, shots: usize) -> Vec<RawReturn> {
    let mut slots = vec![RawReturn::default(); shots];
    let times = cloud.time.as_deref().expect("the simulator times every point");
    for (i, t) in times.iter().enumerate() {
        let shot = (t * model.point_rate()).round() as usize;
        if let Some(slot) = slots.get_mut(shot) {
            *slot = raw_return(cloud, i);
        }
    }
    slots
}

/// One point packet of `model`'s protocol: the `index`-th of the recording.
fn point_packet(model: LidarModel, index: usize, sensor_ns: u64, returns: &[RawReturn], out: &mut Vec<u8>) {
    out.clear();
    match model {
        LidarModel::Mid360 => {
            let header = sdk2::PointHeader::cartesian_high(index as u16, sensor_ns);
            sdk2::encode_points(&header, &sdk2::cartesian_high_records(returns), false, out);
        }
        _ => sdk1::encode_points(&sdk1::PointHeader::extended_cartesian(sensor_ns), returns, &[], out),
    }
}

/// Where the datagrams come from and go to: each protocol's factory addresses.
fn endpoints(model: LidarModel) -> (([u8; 4], u16), ([u8; 4], u16)) {
    let (lidar, host) = ([192, 168, 1, 100], [192, 168, 1, 50]);
    match model {
        LidarModel::Mid360 => ((lidar, 56300), (host, 56301)),
        _ => ((lidar, 65000), (host, 56001)),
    }
}

/// Simulates the drive and writes `dir/lidar.pcap`, `dir/camera/` (JPEG
/// frames and `timestamps.txt`), `dir/camera.yaml` and `dir/extrinsic_gt.json`.
pub fn write_recording(dir: &Path, params: &RecordingParams) -> Result<Written> {
    let packet_ns = packet_interval_ns(params.lidar)?;
    let (packets, frames) = check_length(params, packet_ns)?;
    let rig = move |t: f64| match params.drive {
        Drive::Straight { speed_mps } => Isometry3::translation(speed_mps * t, 0.0, 0.0),
        Drive::Shuttle { length_m, weave_m } => lidar::weaving_shuttle(length_m, weave_m, params.seconds)(t),
    };
    let scene = match params.drive {
        // A driving rig keeps to a road (`Scene::with_road`), a standing one sees the world as laid out.
        Drive::Straight { speed_mps } => Scene::generate(params.seed).with_road_driven(0.0, speed_mps * params.seconds),
        // The shuttle goes out and back once a recording, at most π·L a period fast along its
        // line and, heading at most 45° off it, √2 times that along its path: 2π·L over the
        // period's samples keeps them within `ROAD_SAMPLE_M`.
        Drive::Shuttle { length_m, .. } => {
            let samples = (TAU * length_m / ROAD_SAMPLE_M).ceil() as usize;
            let at = |k: usize| Point3::from(rig(params.seconds * k as f64 / samples as f64).translation.vector);
            Scene::generate(params.seed).with_road((0..=samples).map(at), ROAD_HALF_WIDTH_M)
        }
    };
    let (camera, truth) = (default_camera(), random_mounting(params.seed));
    let camera_dir = dir.join("camera");
    std::fs::create_dir_all(&camera_dir).with_context(|| format!("creating {}", camera_dir.display()))?;

    let shots = packets * POINTS_PER_PACKET;
    let seconds = shots as f64 / params.lidar.point_rate();
    let noise = lidar::LidarNoise::default();
    let cloud = lidar::scan_from(&scene, params.lidar, 0.0, seconds, &noise, params.seed, rig);
    let slots = shot_slots(&cloud, params.lidar, shots);
    let (lidar_at, host_at) = endpoints(params.lidar);
    let mut pcap = pcap_header();
    let mut datagram = Datagram { capture_ns: 0, source: lidar_at, destination: host_at, payload: Vec::new() };
    for (k, returns) in slots.chunks(POINTS_PER_PACKET).enumerate() {
        let sensor_ns = k as u64 * packet_ns;
        point_packet(params.lidar, k, sensor_ns, returns, &mut datagram.payload);
        let last_point_ns = sensor_ns + packet_ns * (POINTS_PER_PACKET as u64 - 1) / POINTS_PER_PACKET as u64;
        datagram.capture_ns = RECORDING_EPOCH_S * 1_000_000_000 + last_point_ns + NETWORK_DELAY_NS;
        append_pcap_record(&datagram, &mut pcap);
    }
    let pcap_path = dir.join("lidar.pcap");
    std::fs::write(&pcap_path, pcap).with_context(|| format!("writing {}", pcap_path.display()))?;

    let frame_times: Vec<f64> = (0..frames).map(|k| (k as f64 + 0.5) / CAMERA_HZ).collect();
    frame_times.par_iter().enumerate().try_for_each(|(k, &t)| -> Result<()> {
        // The camera where the rig then is: T_camera_scene = T_camera_lidar · (the rig's pose at t)⁻¹.
        let image = render::render_camera(
            &scene,
            &camera,
            &(truth * rig(t).inverse()),
            &RenderParams::default(),
            params.seed ^ k as u64,
        );
        let path = camera_dir.join(format!("{k:06}.jpg"));
        let file = std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        JpegEncoder::new_with_quality(std::io::BufWriter::new(file), JPEG_QUALITY)
            .encode_image(&image)
            .with_context(|| format!("writing {}", path.display()))
    })?;
    let listing: String = frame_times
        .iter()
        .enumerate()
        .map(|(k, t)| {
            let ns = RECORDING_EPOCH_S * 1_000_000_000 + (t * 1e9).round() as u64;
            format!("{k:06}.jpg {}.{:09}\n", ns / 1_000_000_000, ns % 1_000_000_000)
        })
        .collect();
    let listing_path = camera_dir.join("timestamps.txt");
    std::fs::write(&listing_path, listing).with_context(|| format!("writing {}", listing_path.display()))?;
    write_camera_yaml(&dir.join("camera.yaml"), &camera)?;
    write_extrinsic_json(&dir.join("extrinsic_gt.json"), &truth, None)?;
    Ok(Written { packets, points: cloud.len(), frames })
}
