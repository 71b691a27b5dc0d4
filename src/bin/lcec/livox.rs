//! `lcec livox`: inspect and convert Livox captures (pcap/pcapng) and
//! recordings (LVX, LVX2). The protocol and data type are read from the
//! packets themselves.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use lcec::cloud::PointCloud;
use lcec::io::pcd::{write_pcd, PcdEncoding};
use lcec_livox::{capture, classify, lvx, sdk1, sdk2, ImuSample, PacketKind, PointBatch};
use nalgebra::Point3;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct LivoxArgs {
    #[command(subcommand)]
    pub what: LivoxCommand,
}

#[derive(Subcommand)]
pub enum LivoxCommand {
    /// Devices, data types, packet counts, gaps and time span of a capture or recording.
    Info { input: PathBuf },
    /// Act as a Livox LiDAR streaming a synthetic scene: a Mid-70 (SDK1, type-2
    /// packets at 100 k points/s) or a Mid-360 (SDK2, type-1 packets at 200 k points/s).
    Emulate {
        /// `mid70` (SDK1: broadcast, handshake, heartbeat) or `mid360` (SDK2:
        /// streams to its stored destination, obeys 0x0100/0x0101).
        #[arg(long, default_value = "mid70")]
        model: String,
        /// Seed of the synthetic scene whose 1 s Mid-70 scan is streamed in a loop.
        #[arg(long, default_value_t = 0)]
        scene: u64,
        /// The emulator's command address (a real Mid-70 listens on :65000).
        #[arg(long, default_value = "127.0.0.1:65000")]
        bind: std::net::SocketAddrV4,
        /// Mid-70: where broadcasts go (the default stays on this machine; on a
        /// vehicle network a real LiDAR uses 255.255.255.255:55000). Mid-360:
        /// its stored point-cloud destination.
        #[arg(long, default_value = "127.0.0.1:55000")]
        broadcast: std::net::SocketAddrV4,
        /// Stop after this many seconds (default: run until killed).
        #[arg(long)]
        duration: Option<f64>,
    },
    /// Convert a capture or recording to a binary PCD (x y z m, intensity = reflectivity, time s).
    Decode {
        input: PathBuf,
        #[arg(long)]
        output: PathBuf,
        /// Keep only the first S seconds of sensor time.
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Record a live LiDAR's traffic to pcap (what `info` and `decode` read): a Mid-70
    /// is found by its broadcast and started; a Mid-360 is received passively.
    Record(RecordArgs),
}

#[derive(Args)]
pub struct RecordArgs {
    /// `mid70` (SDK1 session) or `mid360` (SDK2, passive).
    #[arg(long, default_value = "mid70")]
    model: String,
    /// This computer's address on the sensor network.
    #[arg(long)]
    host_ip: std::net::Ipv4Addr,
    /// The LiDAR's address.
    #[arg(long)]
    lidar_ip: std::net::Ipv4Addr,
    /// Mid-70: the port its broadcasts arrive on.
    #[arg(long, default_value_t = 55000)]
    broadcast_port: u16,
    /// The LiDAR's command port (Mid-70: 65000).
    #[arg(long, default_value_t = lcec_livox::session::LIDAR_COMMAND_PORT)]
    lidar_command_port: u16,
    /// Host data port (Mid-360: its stored destination, 56301; Mid-70: 0 = any).
    #[arg(long, default_value_t = 0)]
    data_port: u16,
    #[arg(long)]
    out: PathBuf,
    /// Stop after this many seconds.
    #[arg(long)]
    seconds: f64,
}

/// A packet to decode, with where it came from.
struct Packet {
    source: String,
    payload: Vec<u8>,
}

fn load(input: &Path) -> Result<(String, Vec<Packet>)> {
    let bytes = std::fs::read(input).with_context(|| format!("reading {}", input.display()))?;
    let context = || format!("decoding {}", input.display());
    if bytes.starts_with(b"livox_tech") {
        let recording = lvx::read_recording(&bytes).with_context(context)?;
        let format = match recording.protocol {
            lvx::Protocol::Sdk1 => format!(
                "LVX v{}.{} (SDK1), {} device(s)",
                recording.version[0], recording.version[1], recording.device_count
            ),
            lvx::Protocol::Sdk2 => format!("LVX2 (SDK2), {} device(s)", recording.device_count),
        };
        let packets =
            recording.packets.into_iter().map(|payload| Packet { source: "recording".into(), payload }).collect();
        Ok((format, packets))
    } else {
        let (datagrams, stats) = capture::read_capture(&bytes).with_context(context)?;
        let format = format!(
            "capture: {} frames, {} UDP datagrams, {} other frames skipped",
            stats.frames, stats.udp, stats.skipped
        );
        let packets = datagrams
            .into_iter()
            .map(|d| {
                let [a, b, c, e] = d.source.0;
                Packet { source: format!("{a}.{b}.{c}.{e}:{}", d.source.1), payload: d.payload }
            })
            .collect();
        Ok((format, packets))
    }
}

/// A decoded point/IMU packet: its kind, sensor time and (SDK2) udp_cnt.
struct Decoded {
    kind: PacketKind,
    time_ns: u64,
    udp_cnt: Option<u16>,
}

/// Decodes one packet of either protocol; `None` for control frames and unknown payloads.
fn decode(
    payload: &[u8],
    points: &mut PointBatch,
    imu: &mut Vec<ImuSample>,
) -> Option<Result<Decoded, lcec_livox::DecodeError>> {
    let kind = classify(payload);
    Some(match kind {
        PacketKind::Sdk1Points(_) => sdk1::decode_points(payload, sdk1::MID70_POINT_INTERVAL_NS, points, imu)
            .map(|s| Decoded { kind, time_ns: s.time.ns, udp_cnt: None }),
        PacketKind::Sdk2Points(_) => sdk2::decode_points(payload, points, imu).map(|s| Decoded {
            kind,
            time_ns: s.header.timestamp_ns,
            udp_cnt: Some(s.header.udp_cnt),
        }),
        _ => return None,
    })
}

pub fn run(args: &LivoxArgs) -> Result<()> {
    match &args.what {
        LivoxCommand::Info { input } => info(input),
        LivoxCommand::Decode { input, output, seconds } => decode_to_pcd(input, output, *seconds),
        LivoxCommand::Emulate { model, scene, bind, broadcast, duration } => {
            emulate(model, *scene, *bind, *broadcast, *duration)
        }
        LivoxCommand::Record(args) => record(args),
    }
}

fn emulate(
    model: &str,
    seed: u64,
    bind: std::net::SocketAddrV4,
    broadcast: std::net::SocketAddrV4,
    duration: Option<f64>,
) -> Result<()> {
    use lcec::sim::{lidar, LidarModel, Scene};
    use lcec_livox::emulator::{run_sdk1_emulator, run_sdk2_emulator, EmulatorConfig};
    let lidar_model: LidarModel = model.parse().map_err(anyhow::Error::msg)?;
    anyhow::ensure!(
        lidar_model != LidarModel::Spin64,
        "--model spin64: only the Livox models mid70 and mid360 are emulated"
    );
    let cloud = lidar::scan(&Scene::generate(seed), lidar_model, 0.0, 1.0, &lidar::LidarNoise::default(), seed);
    let returns: Vec<sdk1::RawReturn> = (0..cloud.len()).map(|i| crate::recording::raw_return(&cloud, i)).collect();
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(async {
        let (stop, stopped) = tokio::sync::watch::channel(false);
        let (bound_tx, bound_rx) = tokio::sync::oneshot::channel();
        let emulator = match lidar_model {
            LidarModel::Mid360 => {
                // A Mid-360 streams to its stored destination; "broadcast" names it here.
                tokio::spawn(run_sdk2_emulator(bind, broadcast, returns, bound_tx, stopped))
            }
            _ => {
                let config =
                    EmulatorConfig { bind, broadcast_to: broadcast, ..EmulatorConfig::loopback(broadcast.port()) };
                tokio::spawn(run_sdk1_emulator(config, returns, bound_tx, stopped))
            }
        };
        let port = bound_rx.await.context("the emulator did not start")?;
        let role = if lidar_model == LidarModel::Mid360 { "streaming to" } else { "broadcasting to" };
        say!(
            "emulating a {lidar_model} (scene {seed}, {} points per second of scan) on {}:{port}, {role} {broadcast}",
            cloud.len(),
            bind.ip()
        );
        if let Some(seconds) = duration {
            tokio::time::sleep(std::time::Duration::from_secs_f64(seconds.max(0.0))).await;
            let _ = stop.send(true);
        }
        emulator.await.context("emulator task")?.with_context(|| format!("emulator on {bind}"))?;
        Ok(())
    })
}

fn record(args: &RecordArgs) -> Result<()> {
    use lcec_livox::net::{self, Counters, Sdk1Sockets};
    use lcec_livox::session::{LidarSelector, SessionConfig};
    use std::net::SocketAddrV4;
    use std::sync::atomic::Ordering;
    anyhow::ensure!(args.seconds.is_finite() && args.seconds > 0.0, "--seconds must be positive, got {}", args.seconds);
    let (tap, writer) =
        lcec_livox::record::record_pcap(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let counters = std::sync::Arc::new(Counters::default());
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(async {
        let (stop, stopped) = tokio::sync::watch::channel(false);
        let (tx, mut rx) = tokio::sync::mpsc::channel(1024);
        let driver = match args.model.as_str() {
            "mid70" => {
                let sockets = Sdk1Sockets::bind(args.host_ip, args.broadcast_port, 0, args.data_port)
                    .with_context(|| format!("binding on {}", args.host_ip))?;
                let session = SessionConfig {
                    lidar_cmd_port: args.lidar_command_port,
                    ..SessionConfig::new(LidarSelector::Ip(args.lidar_ip.octets()), args.host_ip.octets())
                };
                let session = sockets.configure(session)?;
                tokio::spawn(net::run_sdk1(sockets, session, tx, counters.clone(), Some(tap), stopped))
            }
            "mid360" => {
                let (points, _) = net::bind_udp(SocketAddrV4::new(args.host_ip, args.data_port), net::RECEIVE_BUFFER)
                    .with_context(|| format!("binding {}:{}", args.host_ip, args.data_port))?;
                let (imu, _) = net::bind_udp(SocketAddrV4::new(args.host_ip, 0), 1 << 20)?;
                tokio::spawn(net::run_sdk2(points, imu, vec![args.lidar_ip], tx, counters.clone(), Some(tap), stopped))
            }
            other => anyhow::bail!("--model {other}: use mid70 or mid360"),
        };
        let deadline = tokio::time::sleep(std::time::Duration::from_secs_f64(args.seconds));
        tokio::pin!(deadline);
        loop {
            tokio::select! {
                _ = &mut deadline => break,
                message = rx.recv() => if message.is_none() { break },
            }
        }
        let _ = stop.send(true);
        driver.await.context("driver task")?.context("driver")?;
        Ok::<(), anyhow::Error>(())
    })?;
    let written = writer.join().map_err(|_| anyhow::anyhow!("the pcap writer panicked"))??;
    say!(
        "{}: {written} datagrams ({} point packets, {} points)",
        args.out.display(),
        counters.packets.load(Ordering::Relaxed),
        counters.points.load(Ordering::Relaxed)
    );
    Ok(())
}

fn info(input: &Path) -> Result<()> {
    let (format, packets) = load(input)?;
    say!("{}: {format}", input.display());
    let mut kinds: BTreeMap<String, usize> = BTreeMap::new();
    let mut sources: BTreeMap<String, usize> = BTreeMap::new();
    let mut counters: BTreeMap<String, sdk2::UdpCounter> = BTreeMap::new();
    let (mut points, mut imu) = (PointBatch::default(), Vec::new());
    let (mut total_points, mut errors, mut first, mut last) = (0usize, 0usize, u64::MAX, 0u64);
    for packet in &packets {
        *sources.entry(packet.source.clone()).or_default() += 1;
        points.clear();
        match decode(&packet.payload, &mut points, &mut imu) {
            None => *kinds.entry(format!("{:?}", classify(&packet.payload))).or_default() += 1,
            Some(Err(_)) => errors += 1,
            Some(Ok(Decoded { kind, time_ns: time, udp_cnt })) => {
                *kinds.entry(format!("{kind:?}")).or_default() += 1;
                total_points += points.len();
                first = first.min(time);
                last = last.max(time);
                if let Some(cnt) = udp_cnt {
                    counters.entry(packet.source.clone()).or_default().observe(cnt);
                }
            }
        }
    }
    for (source, n) in &sources {
        say!("  source {source}: {n} packets");
    }
    for (kind, n) in &kinds {
        say!("  {kind}: {n} packets");
    }
    say!("  points {total_points}, IMU samples {}, decode errors {errors}", imu.len());
    for (source, c) in &counters {
        say!("  udp_cnt {source}: {} received, {} lost, {} restarts", c.received, c.lost, c.restarts);
    }
    if first <= last {
        say!("  sensor time span {:.3} s (from {} ns)", (last - first) as f64 / 1e9, first);
    }
    Ok(())
}

fn decode_to_pcd(input: &Path, output: &Path, seconds: Option<f64>) -> Result<()> {
    if let Some(s) = seconds {
        anyhow::ensure!(s.is_finite() && s > 0.0, "--seconds must be positive, got {s}");
    }
    let (_, packets) = load(input)?;
    let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
    let mut cloud =
        PointCloud { intensity: Some(Vec::new()), time: Some(Vec::new()), tag: Some(Vec::new()), ..Default::default() };
    let mut start: Option<u64> = None;
    let mut errors = 0;
    for packet in &packets {
        batch.clear();
        match decode(&packet.payload, &mut batch, &mut imu) {
            Some(Ok(_)) => {}
            Some(Err(_)) => {
                errors += 1;
                continue;
            }
            None => continue,
        }
        for i in 0..batch.len() {
            let t0 = *start.get_or_insert(batch.time_ns(i));
            let t = batch.time_ns(i).saturating_sub(t0) as f64 / 1e9;
            if seconds.is_some_and(|s| t > s) {
                continue;
            }
            cloud.points.push(Point3::new(batch.x[i], batch.y[i], batch.z[i]));
            cloud.intensity.as_mut().expect("created with intensity").push(batch.reflectivity[i] as f32);
            cloud.time.as_mut().expect("created with time").push(t);
            cloud.tag.as_mut().expect("created with tag").push(batch.tag[i]);
        }
    }
    anyhow::ensure!(!cloud.is_empty(), "{}: no Livox point packets found ({} decode errors)", input.display(), errors);
    write_pcd(output, &cloud, PcdEncoding::Binary)?;
    say!("wrote {}: {} points ({} decode errors skipped)", output.display(), cloud.len(), errors);
    Ok(())
}
