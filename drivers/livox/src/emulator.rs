//! An SDK1 LiDAR on a socket: broadcasts itself, answers handshake, heartbeat
//! and sampling commands with real frames, and streams type-2 point packets at
//! the Mid-70's 100 k points/s — so session tests run the real protocol over
//! real sockets. The broadcast address is configuration: tests send it to
//! 127.0.0.1, never to 255.255.255.255 on real interfaces.
//!
//! Like a LiDAR, it forgets a host that stops talking: the protocol requires a
//! heartbeat at least once a second (LIVOX.md A.2), so a host silent for
//! [`HOST_LOSS`] is dropped and broadcasting resumes. Without this, a host whose
//! handshake timed out before the ACK came (a loaded machine) would wait for a
//! broadcast that never comes again.

use crate::net::bind_udp;
use crate::sdk1::{self, decode_frame, encode_frame, Command, Frame, FrameKind, HeartbeatAck, RawReturn};
use std::io;
use std::net::{Ipv4Addr, SocketAddrV4};
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::Instant;

/// How long a connected host may send nothing before the emulator drops it —
/// the host side's loss timeout (SDK: 3 s), mirrored.
pub const HOST_LOSS: Duration = Duration::from_secs(3);

/// The emulated sensor's clock (no time sync: nanoseconds since power-on). Packets
/// are stamped on it one packet span apart, as a real LiDAR's are, and sent when
/// their time has come — so sensor time tracks real time however the send timer
/// jitters, and packets sent in one burst never overlap in time.
#[derive(Debug, Default)]
struct SensorClock {
    next_ns: u64,
}

impl SensorClock {
    /// The stamps of the packets due by `elapsed`. After a pause of more than 100 ms
    /// (not sampling, or the process stalled) the clock has run on without data.
    fn due(&mut self, elapsed: Duration, span_ns: u64) -> impl Iterator<Item = u64> {
        let now_ns = elapsed.as_nanos() as u64;
        if now_ns.saturating_sub(self.next_ns) > 100_000_000 {
            self.next_ns = now_ns;
        }
        let first = self.next_ns;
        let count = now_ns.saturating_sub(first) / span_ns.max(1);
        self.next_ns += count * span_ns;
        (0..count).map(move |k| first + k * span_ns)
    }
}

/// Emulator parameters.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    /// Address the emulator's command socket binds (the "LiDAR IP").
    pub bind: SocketAddrV4,
    /// Where broadcasts go (a vehicle network would use 255.255.255.255:55000).
    pub broadcast_to: SocketAddrV4,
    pub broadcast_code: [u8; 16],
    /// 6 = Mid-70.
    pub device_type: u8,
    pub points_per_second: u32,
}

impl EmulatorConfig {
    pub fn loopback(broadcast_port: u16) -> Self {
        Self {
            bind: SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0),
            broadcast_to: SocketAddrV4::new(Ipv4Addr::LOCALHOST, broadcast_port),
            broadcast_code: *b"3GGDJ6K00100191\0",
            device_type: 6,
            points_per_second: 100_000,
        }
    }
}

/// Runs the emulator until `shutdown` turns true, streaming `scene` (returns
/// in integer mm, looped) once sampling starts. Returns the bound command port
/// through `bound` as soon as it is known.
pub async fn run_sdk1_emulator(
    config: EmulatorConfig,
    scene: Vec<RawReturn>,
    bound: tokio::sync::oneshot::Sender<u16>,
    mut shutdown: watch::Receiver<bool>,
) -> io::Result<()> {
    let (socket, _) = bind_udp(config.bind, 1 << 16)?;
    let _ = bound.send(socket.local_addr()?.port());
    let mut broadcast_timer = tokio::time::interval(Duration::from_secs(1));
    // Send packets in bursts every 10 ms (timer resolution), keeping the average rate.
    let burst = Duration::from_millis(10);
    let mut stream_timer = tokio::time::interval(burst);
    let mut host_data: Option<SocketAddrV4> = None;
    let (mut sampling, mut last_heard) = (false, Instant::now());
    let (mut buf, mut out, mut frame_out) = (vec![0u8; 2048], Vec::new(), Vec::new());
    let mut cursor = 0usize;
    let packet_span_ns = 96 * 1_000_000_000 / u64::from(config.points_per_second.max(1));
    let (mut clock, started) = (SensorClock::default(), Instant::now());
    let mut seq = 0u16;
    loop {
        tokio::select! {
            _ = broadcast_timer.tick() => {
                if host_data.is_some() && last_heard.elapsed() > HOST_LOSS {
                    host_data = None;
                    sampling = false;
                }
                if host_data.is_none() {
                    seq = seq.wrapping_add(1);
                    Command::Broadcast { broadcast_code: config.broadcast_code, device_type: config.device_type }.encode(seq, &mut frame_out);
                    let _ = socket.send_to(&frame_out, config.broadcast_to).await;
                }
            }
            r = socket.recv_from(&mut buf) => {
                let Ok((n, std::net::SocketAddr::V4(from))) = r else { continue };
                let Ok(frame) = decode_frame(&buf[..n]) else { continue };
                if frame.kind != FrameKind::Command {
                    continue;
                }
                last_heard = Instant::now();
                let reply: Vec<u8> = match Command::parse(&frame) {
                    Ok(Command::Handshake { host_ip, data_port, .. }) => {
                        host_data = Some(SocketAddrV4::new(Ipv4Addr::from(host_ip), data_port));
                        vec![0]
                    }
                    Ok(Command::Heartbeat) => HeartbeatAck { ret_code: 0, work_state: if sampling { 2 } else { 1 }, feature: 0, status: 0 }.payload(),
                    Ok(Command::Sampling(on)) => {
                        sampling = on;
                        vec![0]
                    }
                    Ok(Command::Disconnect) => {
                        host_data = None;
                        sampling = false;
                        vec![0]
                    }
                    Ok(_) => vec![0],
                    Err(_) => vec![1],
                };
                encode_frame(&Frame { kind: FrameKind::Ack, seq: frame.seq, cmd_set: frame.cmd_set, cmd_id: frame.cmd_id, data: &reply }, &mut frame_out);
                let _ = socket.send_to(&frame_out, from).await;
            }
            _ = stream_timer.tick() => {
                let (Some(host), true, false) = (host_data, sampling, scene.is_empty()) else { continue };
                for sensor_ns in clock.due(started.elapsed(), packet_span_ns) {
                    let returns: Vec<RawReturn> = (0..96).map(|k| scene[(cursor + k) % scene.len()]).collect();
                    cursor = (cursor + 96) % scene.len();
                    let header = sdk1::PointHeader::extended_cartesian(sensor_ns);
                    sdk1::encode_points(&header, &returns, &[], &mut out);
                    let _ = socket.send_to(&out, host).await;
                }
            }
            _ = shutdown.changed() => return Ok(()),
        }
    }
}

/// A Mid-360 (SDK2) on a socket: answers discovery, 0x0100 and 0x0101 with
/// real frames and streams type-1 packets (96 points, `udp_cnt` counting) at
/// 200 k points/s to its stored point destination while in SAMPLING — which
/// it is from the start, as a real Mid-360 after boot.
pub async fn run_sdk2_emulator(
    bind: SocketAddrV4,
    initial_destination: SocketAddrV4,
    scene: Vec<RawReturn>,
    bound: tokio::sync::oneshot::Sender<u16>,
    mut shutdown: watch::Receiver<bool>,
) -> io::Result<()> {
    use crate::sdk2::{self, key, DiscoveryAck, KeyValue, SetParamsAck};
    let (socket, _) = bind_udp(bind, 1 << 16)?;
    let _ = bound.send(socket.local_addr()?.port());
    let burst = Duration::from_millis(10);
    let mut stream_timer = tokio::time::interval(burst);
    let mut destination = initial_destination;
    let mut work_state = 1u8; // SAMPLING
    let (mut buf, mut out, mut frame_out) = (vec![0u8; 2048], Vec::new(), Vec::new());
    let (mut cursor, mut udp_cnt) = (0usize, 0u16);
    // 96 points per 480 µs: 200 k points/s.
    let (packet_span_ns, mut clock) = (480_000u64, SensorClock::default());
    let started = Instant::now();
    loop {
        tokio::select! {
            r = socket.recv_from(&mut buf) => {
                let Ok((n, std::net::SocketAddr::V4(from))) = r else { continue };
                let Ok(frame) = sdk2::decode_frame(&buf[..n]) else { continue };
                if frame.cmd_type != 0 {
                    continue;
                }
                let reply = match frame.cmd_id {
                    sdk2::CMD_DISCOVERY => DiscoveryAck { ret_code: 0, device_type: 9, serial: *b"47MDL9F0050B16\0\0", lidar_ip: bind.ip().octets(), cmd_port: socket.local_addr()?.port() }.payload(),
                    sdk2::CMD_SET_PARAMS => match sdk2::parse_set_params_request(frame.data) {
                        Ok(entries) => {
                            for e in &entries {
                                match (e.key, e.value.as_slice()) {
                                    (key::POINT_CLOUD_HOST, [a, b, c, d, p0, p1, ..]) => destination = SocketAddrV4::new(Ipv4Addr::new(*a, *b, *c, *d), u16::from_le_bytes([*p0, *p1])),
                                    (key::WORK_TARGET_MODE, [mode]) => work_state = *mode,
                                    _ => {}
                                }
                            }
                            SetParamsAck { ret_code: 0, error_key: 0 }.payload()
                        }
                        Err(_) => SetParamsAck { ret_code: 0x03, error_key: 0 }.payload(),
                    },
                    sdk2::CMD_INQUIRE_PARAMS => sdk2::inquire_ack(0, &[KeyValue::byte(key::CURRENT_WORK_STATE, work_state)]),
                    _ => continue,
                };
                sdk2::encode_frame(&sdk2::Frame { seq: frame.seq, cmd_id: frame.cmd_id, cmd_type: 1, sender_type: 1, data: &reply }, &mut frame_out);
                let _ = socket.send_to(&frame_out, from).await;
            }
            _ = stream_timer.tick() => {
                if work_state != 1 || scene.is_empty() {
                    continue;
                }
                for sensor_ns in clock.due(started.elapsed(), packet_span_ns) {
                    let returns: Vec<RawReturn> = (0..96).map(|k| scene[(cursor + k) % scene.len()]).collect();
                    cursor = (cursor + 96) % scene.len();
                    let header = sdk2::PointHeader::cartesian_high(udp_cnt, sensor_ns);
                    sdk2::encode_points(&header, &sdk2::cartesian_high_records(&returns), false, &mut out);
                    udp_cnt = udp_cnt.wrapping_add(1);
                    let _ = socket.send_to(&out, destination).await;
                }
            }
            _ = shutdown.changed() => return Ok(()),
        }
    }
}
