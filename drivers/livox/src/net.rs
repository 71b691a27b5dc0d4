//! The thin async layer: UDP sockets (socket2 for the receive buffer, tokio
//! for I/O) around the sans-IO [`Session`]; it only shuttles bytes, time and
//! decoded batches. Addresses and ports all come from configuration — tests
//! use 127.0.0.1 only.

use crate::points::{ImuSample, PointBatch, SensorTime, TimeTracker, TimedBatch};
use crate::record::Tap;
use crate::sdk1;
use crate::session::{Session, SessionConfig, SessionEvent, SessionState};
use std::io;
use std::net::{Ipv4Addr, SocketAddrV4};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

/// The receive buffer the driver asks for: a Mid-360 at line rate fills 8 MB in ~40 ms.
pub const RECEIVE_BUFFER: usize = 8 << 20;

/// A bound UDP socket and the receive buffer the kernel actually granted
/// (Linux caps it at `net.core.rmem_max` and reports twice the request).
pub fn bind_udp(addr: SocketAddrV4, receive_buffer: usize) -> io::Result<(UdpSocket, usize)> {
    let (socket, granted) = udp_socket(receive_buffer)?;
    socket.bind(&addr.into())?;
    Ok((UdpSocket::from_std(socket.into())?, granted))
}

/// A socket receiving a multicast `group` on `port`, joined on the interface that
/// has the address `interface` (a Mid-360 whose destination is a group, so several
/// hosts receive one stream). Bound to the group address, so unicast traffic to
/// the same port on this host is not mixed in.
pub fn bind_multicast(
    group: Ipv4Addr,
    port: u16,
    interface: Ipv4Addr,
    receive_buffer: usize,
) -> io::Result<(UdpSocket, usize)> {
    if !group.is_multicast() {
        return Err(io::Error::new(io::ErrorKind::InvalidInput, format!("{group} is not a multicast group")));
    }
    let (socket, granted) = udp_socket(receive_buffer)?;
    socket.bind(&SocketAddrV4::new(group, port).into())?;
    socket.join_multicast_v4(&group, &interface)?;
    Ok((UdpSocket::from_std(socket.into())?, granted))
}

/// A non-blocking, address-reusing UDP socket with the receive buffer the kernel granted.
fn udp_socket(receive_buffer: usize) -> io::Result<(socket2::Socket, usize)> {
    use socket2::{Domain, Protocol, Socket, Type};
    let socket = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))?;
    socket.set_reuse_address(true)?;
    socket.set_recv_buffer_size(receive_buffer)?;
    let granted = socket.recv_buffer_size()?;
    socket.set_nonblocking(true)?;
    Ok((socket, granted))
}

/// The IPv4 address a socket is bound to (what a recording names as the destination).
fn local_v4(socket: &UdpSocket) -> SocketAddrV4 {
    match socket.local_addr() {
        Ok(std::net::SocketAddr::V4(a)) => a,
        _ => SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0),
    }
}

/// Counters of one driver, shared with whoever reports health.
#[derive(Debug, Default)]
pub struct Counters {
    pub packets: AtomicU64,
    pub points: AtomicU64,
    pub imu_samples: AtomicU64,
    pub decode_errors: AtomicU64,
    /// Datagrams from an address other than the connected LiDAR's.
    pub foreign: AtomicU64,
    /// Batches dropped because the consumer was slow.
    pub dropped_batches: AtomicU64,
    /// Datagrams the sensor sent that never arrived (SDK2 `udp_cnt` gaps).
    pub lost: AtomicU64,
}

impl Counters {
    fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }
}

/// The stream every point source yields — a live SDK1/SDK2 driver ([`run_sdk1`],
/// [`run_sdk2`]) or a replayed capture or recording ([`crate::replay::replay`]) —
/// so a consumer (the accumulator, the daemon) never knows which it reads.
pub type PointSource = mpsc::Receiver<DriverMessage>;

/// What the driver hands its consumer.
#[derive(Debug, Clone)]
pub enum DriverMessage {
    /// A packet's points with their sensor time (never host time) and any clock jump.
    Points(TimedBatch),
    Imu(Vec<ImuSample>),
    Event(SessionEvent),
    State(SessionState),
}

/// The three sockets of an SDK1 host: broadcast listener, commands, data.
pub struct Sdk1Sockets {
    pub broadcast: UdpSocket,
    pub command: UdpSocket,
    pub data: UdpSocket,
    /// Receive buffer granted on the data socket.
    pub granted_receive_buffer: usize,
}

impl Sdk1Sockets {
    /// Binds on `ip`: broadcast listener on `broadcast_port` (55000 on a vehicle),
    /// command and data sockets on the given ports (0 picks free ones).
    pub fn bind(ip: Ipv4Addr, broadcast_port: u16, cmd_port: u16, data_port: u16) -> io::Result<Self> {
        let (broadcast, _) = bind_udp(SocketAddrV4::new(ip, broadcast_port), 1 << 16)?;
        let (command, _) = bind_udp(SocketAddrV4::new(ip, cmd_port), 1 << 16)?;
        let (data, granted_receive_buffer) = bind_udp(SocketAddrV4::new(ip, data_port), RECEIVE_BUFFER)?;
        Ok(Self { broadcast, command, data, granted_receive_buffer })
    }

    fn port(socket: &UdpSocket) -> io::Result<u16> {
        Ok(socket.local_addr()?.port())
    }

    /// Fills in the ports actually bound (the handshake tells the LiDAR).
    pub fn configure(&self, mut config: SessionConfig) -> io::Result<SessionConfig> {
        config.cmd_port = Self::port(&self.command)?;
        config.data_port = Self::port(&self.data)?;
        config.imu_port = config.data_port;
        Ok(config)
    }
}

/// Runs an SDK1 session until `shutdown` turns true: discovery, handshake,
/// heartbeat and reconnect via [`Session`]; point/IMU packets from the
/// connected LiDAR decoded into batches on `out` (bounded: a full channel
/// drops the batch and counts it, so a slow consumer never grows memory).
pub async fn run_sdk1(
    sockets: Sdk1Sockets,
    config: SessionConfig,
    out: mpsc::Sender<DriverMessage>,
    counters: Arc<Counters>,
    tap: Option<Tap>,
    mut shutdown: watch::Receiver<bool>,
) -> io::Result<()> {
    let mut session = Session::new(config);
    let mut tracker = TimeTracker::default();
    let (broadcast_at, command_at, data_at) =
        (local_v4(&sockets.broadcast), local_v4(&sockets.command), local_v4(&sockets.data));
    let (mut b1, mut b2, mut b3) = (vec![0u8; 2048], vec![0u8; 2048], vec![0u8; 2048]);
    let mut state = session.state();
    loop {
        let deadline = session
            .poll_timeout()
            .map(Instant::from_std)
            .unwrap_or_else(|| Instant::now() + std::time::Duration::from_secs(1));
        tokio::select! {
            r = sockets.broadcast.recv_from(&mut b1) => {
                if let Ok((n, std::net::SocketAddr::V4(from))) = r {
                    if let Some(tap) = &tap { tap.offer(from, broadcast_at, &b1[..n]) }
                    session.handle_datagram(std::time::Instant::now(), (from.ip().octets(), from.port()), &b1[..n]);
                }
            }
            r = sockets.command.recv_from(&mut b2) => {
                if let Ok((n, std::net::SocketAddr::V4(from))) = r {
                    if let Some(tap) = &tap { tap.offer(from, command_at, &b2[..n]) }
                    session.handle_datagram(std::time::Instant::now(), (from.ip().octets(), from.port()), &b2[..n]);
                }
            }
            r = sockets.data.recv_from(&mut b3) => {
                if let Ok((n, std::net::SocketAddr::V4(from))) = r {
                    if session.lidar_ip() != Some(from.ip().octets()) {
                        Counters::add(&counters.foreign, 1);
                    } else {
                        Counters::add(&counters.packets, 1);
                        if let Some(tap) = &tap { tap.offer(from, data_at, &b3[..n]) }
                        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
                        match sdk1::decode_points(&b3[..n], sdk1::MID70_POINT_INTERVAL_NS, &mut batch, &mut imu) {
                            Ok(summary) => {
                                session.handle_data(std::time::Instant::now());
                                deliver(&out, &counters, summary.points, batch, imu, summary.time, &mut tracker);
                            }
                            Err(_) => Counters::add(&counters.decode_errors, 1),
                        }
                    }
                }
            }
            _ = tokio::time::sleep_until(deadline) => session.handle_timeout(std::time::Instant::now()),
            _ = shutdown.changed() => {
                session.close();
                flush(&sockets.command, &mut session).await;
                return Ok(());
            }
        }
        flush(&sockets.command, &mut session).await;
        while let Some(event) = session.poll_event() {
            let _ = out.try_send(DriverMessage::Event(event));
        }
        if session.state() != state {
            state = session.state();
            let _ = out.try_send(DriverMessage::State(state));
        }
    }
}

/// Counts a decoded packet and hands it on without ever blocking the receive
/// loop: a full channel drops the batch and counts the drop. Point packets'
/// times go through the sensor's `tracker`, so jumps travel with the batch.
fn deliver(
    out: &mpsc::Sender<DriverMessage>,
    counters: &Counters,
    points: usize,
    batch: PointBatch,
    imu: Vec<ImuSample>,
    time: SensorTime,
    tracker: &mut TimeTracker,
) {
    Counters::add(&counters.points, points as u64);
    Counters::add(&counters.imu_samples, imu.len() as u64);
    let message = if imu.is_empty() {
        DriverMessage::Points(TimedBatch { points: batch, time, jump: tracker.observe(time) })
    } else {
        DriverMessage::Imu(imu)
    };
    if out.try_send(message).is_err() {
        Counters::add(&counters.dropped_batches, 1);
    }
}

async fn flush(socket: &UdpSocket, session: &mut Session) {
    while let Some(t) = session.poll_transmit() {
        let destination = SocketAddrV4::new(Ipv4Addr::from(t.destination.0), t.destination.1);
        // A failed send is retried by the protocol itself (heartbeats, rediscovery).
        let _ = socket.send_to(&t.payload, destination).await;
    }
}

/// Receives SDK2 point and IMU packets passively (a Mid-360 streams to its
/// stored destination without any command), accepting only datagrams from
/// `lidars`, tracking `udp_cnt` losses per LiDAR into `counters.lost`.
pub async fn run_sdk2(
    points_socket: UdpSocket,
    imu_socket: UdpSocket,
    lidars: Vec<Ipv4Addr>,
    out: mpsc::Sender<DriverMessage>,
    counters: Arc<Counters>,
    tap: Option<Tap>,
    mut shutdown: watch::Receiver<bool>,
) -> io::Result<()> {
    let (points_at, imu_at) = (local_v4(&points_socket), local_v4(&imu_socket));
    let mut udp_counters: std::collections::HashMap<Ipv4Addr, crate::sdk2::UdpCounter> =
        std::collections::HashMap::new();
    let mut trackers: std::collections::HashMap<Ipv4Addr, TimeTracker> = std::collections::HashMap::new();
    let (mut b1, mut b2) = (vec![0u8; 2048], vec![0u8; 2048]);
    loop {
        let (n, from, from_points) = tokio::select! {
            r = points_socket.recv_from(&mut b1) => match r { Ok((n, std::net::SocketAddr::V4(from))) => (n, from, true), _ => continue },
            r = imu_socket.recv_from(&mut b2) => match r { Ok((n, std::net::SocketAddr::V4(from))) => (n, from, false), _ => continue },
            _ = shutdown.changed() => return Ok(()),
        };
        if !lidars.contains(from.ip()) {
            Counters::add(&counters.foreign, 1);
            continue;
        }
        Counters::add(&counters.packets, 1);
        let payload = if from_points { &b1[..n] } else { &b2[..n] };
        if let Some(tap) = &tap {
            tap.offer(from, if from_points { points_at } else { imu_at }, payload);
        }
        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
        match crate::sdk2::decode_points(payload, &mut batch, &mut imu) {
            Ok(summary) => {
                if from_points {
                    let lost = udp_counters.entry(*from.ip()).or_default().observe(summary.header.udp_cnt);
                    Counters::add(&counters.lost, lost);
                }
                let tracker = trackers.entry(*from.ip()).or_default();
                deliver(&out, &counters, summary.points, batch, imu, summary.header.time(), tracker);
            }
            Err(_) => Counters::add(&counters.decode_errors, 1),
        }
    }
}

/// Where a Mid-360 should send its streams (0x0100 keys 0x0005–0x0007).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sdk2Destinations {
    pub host_ip: Ipv4Addr,
    pub push_port: u16,
    pub point_port: u16,
    pub imu_port: u16,
}

/// Pins a Mid-360's destinations and puts it into SAMPLING with 0x0100, then
/// reads its work state back with 0x0101. Retries three times, 1 s apart.
pub async fn configure_sdk2(
    command: &UdpSocket,
    lidar: SocketAddrV4,
    destinations: Sdk2Destinations,
) -> io::Result<u8> {
    use crate::sdk2::{self, key, KeyValue};
    let ip = destinations.host_ip.octets();
    let entries = [
        KeyValue::host_destination(key::STATE_INFO_HOST, ip, destinations.push_port, 56200),
        KeyValue::host_destination(key::POINT_CLOUD_HOST, ip, destinations.point_port, 56300),
        KeyValue::host_destination(key::IMU_HOST, ip, destinations.imu_port, 56400),
        KeyValue::byte(key::WORK_TARGET_MODE, 1),
    ];
    let request = |seq: u32, cmd_id: u16, data: &[u8]| {
        let mut out = Vec::new();
        sdk2::encode_frame(&sdk2::Frame { seq, cmd_id, cmd_type: 0, sender_type: 0, data }, &mut out);
        out
    };
    let exchange = |bytes: Vec<u8>, seq: u32, cmd_id: u16| async move {
        let mut buf = vec![0u8; 2048];
        for _ in 0..3 {
            command.send_to(&bytes, lidar).await?;
            let reply = tokio::time::timeout(std::time::Duration::from_secs(1), async {
                loop {
                    let (n, from) = command.recv_from(&mut buf).await?;
                    if from != std::net::SocketAddr::V4(lidar) {
                        continue;
                    }
                    if let Ok(frame) = sdk2::decode_frame(&buf[..n]) {
                        if frame.cmd_type == 1 && frame.cmd_id == cmd_id && frame.seq == seq {
                            return Ok::<Vec<u8>, io::Error>(frame.data.to_vec());
                        }
                    }
                }
            })
            .await;
            if let Ok(reply) = reply {
                return reply;
            }
        }
        Err(io::Error::new(
            io::ErrorKind::TimedOut,
            format!("no acknowledgement of command {cmd_id:#06x} from {lidar}"),
        ))
    };
    let ack = exchange(request(1, sdk2::CMD_SET_PARAMS, &sdk2::set_params_request(&entries)), 1, sdk2::CMD_SET_PARAMS)
        .await?;
    let ack = sdk2::SetParamsAck::parse(&ack).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
    if ack.ret_code != 0 {
        return Err(io::Error::other(format!(
            "{lidar} refused the configuration: return code {:#04x} on key {:#06x}",
            ack.ret_code, ack.error_key
        )));
    }
    let reply = exchange(
        request(2, sdk2::CMD_INQUIRE_PARAMS, &sdk2::inquire_request(&[key::CURRENT_WORK_STATE])),
        2,
        sdk2::CMD_INQUIRE_PARAMS,
    )
    .await?;
    let (_, entries) = sdk2::parse_inquire_ack(&reply).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
    entries
        .iter()
        .find(|e| e.key == key::CURRENT_WORK_STATE)
        .and_then(|e| e.value.first().copied())
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidData, format!("{lidar} did not report its work state")))
}
