//! The SDK1 session end to end over real UDP sockets on 127.0.0.1, against
//! the emulator: connect and stream, LiDAR stops (silent, then lost), LiDAR
//! restarts (reconnect within 3 s), a host that goes quiet after its handshake
//! is dropped. Bounded in time; loopback only.

use lcec_livox::emulator::{run_sdk1_emulator, EmulatorConfig};
use lcec_livox::net::{run_sdk1, Counters, DriverMessage, Sdk1Sockets};
use lcec_livox::sdk1::RawReturn;
use lcec_livox::session::{LidarSelector, SessionConfig, SessionEvent};
use std::net::{Ipv4Addr, SocketAddrV4};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::timeout;

fn scene() -> Vec<RawReturn> {
    (0..960).map(|i| RawReturn { xyz_mm: [5_000 + i, -1_000, 300], reflectivity: 40, ..Default::default() }).collect()
}

async fn start_emulator(broadcast_port: u16, cmd_port: u16) -> (watch::Sender<bool>, u16) {
    let (stop, stopped) = watch::channel(false);
    let (bound_tx, bound_rx) = oneshot::channel();
    let mut config = EmulatorConfig::loopback(broadcast_port);
    config.bind = SocketAddrV4::new(Ipv4Addr::LOCALHOST, cmd_port);
    tokio::spawn(run_sdk1_emulator(config, scene(), bound_tx, stopped));
    (stop, bound_rx.await.expect("emulator bound"))
}

/// Waits for a message matching `want`, at most `limit`.
async fn wait_for(
    rx: &mut mpsc::Receiver<DriverMessage>,
    limit: Duration,
    want: impl Fn(&DriverMessage) -> bool,
) -> bool {
    timeout(limit, async {
        while let Some(m) = rx.recv().await {
            if want(&m) {
                return true;
            }
        }
        false
    })
    .await
    .unwrap_or(false)
}

#[tokio::test(flavor = "current_thread")]
async fn connects_streams_notices_loss_and_reconnects() {
    let sockets = Sdk1Sockets::bind(Ipv4Addr::LOCALHOST, 0, 0, 0).unwrap();
    assert!(sockets.granted_receive_buffer > 0);
    let broadcast_port = sockets.broadcast.local_addr().unwrap().port();
    let (emulator_stop, lidar_port) = start_emulator(broadcast_port, 0).await;
    let mut config = sockets.configure(SessionConfig::new(LidarSelector::Ip([127, 0, 0, 1]), [127, 0, 0, 1])).unwrap();
    config.lidar_cmd_port = lidar_port;
    let (tx, mut rx) = mpsc::channel(1024);
    let counters = Arc::new(Counters::default());
    let (driver_stop, driver_stopped) = watch::channel(false);
    let driver = tokio::spawn(run_sdk1(sockets, config, tx, counters.clone(), None, driver_stopped));

    assert!(
        wait_for(&mut rx, Duration::from_secs(3), |m| matches!(m, DriverMessage::Event(SessionEvent::Connected))).await,
        "connected"
    );
    assert!(
        wait_for(
            &mut rx,
            Duration::from_secs(2),
            |m| matches!(m, DriverMessage::Points(b) if b.points.len() == 96 && b.points.x[0] >= 5.0 && b.time.base == lcec_livox::TimeBase::NoSync)
        )
        .await,
        "points arrive"
    );

    // The LiDAR goes away: silence first, then the heartbeat loss.
    emulator_stop.send(true).unwrap();
    assert!(
        wait_for(&mut rx, Duration::from_secs(3), |m| matches!(m, DriverMessage::Event(SessionEvent::DataSilent)))
            .await,
        "silence reported"
    );
    assert!(
        wait_for(&mut rx, Duration::from_secs(5), |m| matches!(m, DriverMessage::Event(SessionEvent::Lost { .. })))
            .await,
        "loss reported"
    );

    // It comes back on the same port: reconnected within 3 s.
    let (emulator_stop, _) = start_emulator(broadcast_port, lidar_port).await;
    assert!(
        wait_for(&mut rx, Duration::from_secs(3), |m| matches!(m, DriverMessage::Event(SessionEvent::Connected))).await,
        "reconnected"
    );
    assert!(
        wait_for(&mut rx, Duration::from_secs(3), |m| matches!(
            m,
            DriverMessage::Points(b) if matches!(b.jump, Some(lcec_livox::TimeJump::Backwards(_)))
        ))
        .await,
        "the restarted LiDAR's clock reset is reported with its first batch"
    );
    assert!(counters.points.load(Ordering::Relaxed) >= 96);
    assert_eq!(counters.decode_errors.load(Ordering::Relaxed), 0);

    driver_stop.send(true).unwrap();
    emulator_stop.send(true).unwrap();
    timeout(Duration::from_secs(2), driver).await.expect("driver stops").unwrap().unwrap();
}

/// A host whose handshake timed out before the ACK came goes back to waiting for
/// a broadcast; the LiDAR, handshaken, has stopped broadcasting. It must drop the
/// silent host and broadcast again, or the two wait for each other for ever.
#[tokio::test(flavor = "current_thread")]
async fn a_host_silent_after_its_handshake_is_dropped_and_broadcasts_resume() {
    use lcec_livox::emulator::HOST_LOSS;
    use lcec_livox::sdk1::{decode_frame, Command, FrameKind};
    let bind = || tokio::net::UdpSocket::bind((Ipv4Addr::LOCALHOST, 0));
    let (listener, host_command) = (bind().await.unwrap(), bind().await.unwrap());
    let (_stop, lidar_port) = start_emulator(listener.local_addr().unwrap().port(), 0).await;
    let mut buf = [0u8; 2048];
    timeout(Duration::from_secs(2), listener.recv_from(&mut buf)).await.expect("a first broadcast").unwrap();
    let mut handshake = Vec::new();
    Command::Handshake { host_ip: [127, 0, 0, 1], data_port: 1, cmd_port: 1, imu_port: 1 }.encode(1, &mut handshake);
    host_command.send_to(&handshake, (Ipv4Addr::LOCALHOST, lidar_port)).await.unwrap();
    let (n, _) = timeout(Duration::from_secs(2), host_command.recv_from(&mut buf)).await.expect("ACK").unwrap();
    let ack = decode_frame(&buf[..n]).unwrap();
    assert_eq!((ack.kind, ack.cmd_id, ack.data), (FrameKind::Ack, 0x01, &[0u8][..]));

    // Handshaken: no broadcast while the host could still be alive …
    let started = tokio::time::Instant::now();
    let quiet = timeout(HOST_LOSS - Duration::from_millis(500), async {
        loop {
            let (n, _) = listener.recv_from(&mut buf).await.unwrap();
            if decode_frame(&buf[..n]).is_ok_and(|f| f.kind == FrameKind::Message) {
                return;
            }
        }
    })
    .await;
    assert!(quiet.is_err(), "broadcast {:?} after a handshake", started.elapsed());
    // … then, the host having sent nothing, broadcasts again.
    let resumed = timeout(Duration::from_secs(3), listener.recv_from(&mut buf)).await;
    assert!(resumed.is_ok(), "no broadcast {:?} after the host fell silent", started.elapsed());
}

#[tokio::test(flavor = "current_thread")]
async fn mid360_streams_passively_and_can_be_redirected_with_0x0100() {
    use lcec_livox::emulator::run_sdk2_emulator;
    use lcec_livox::net::{bind_udp, configure_sdk2, run_sdk2, Sdk2Destinations};
    let bind = |port| bind_udp(SocketAddrV4::new(Ipv4Addr::LOCALHOST, port), 1 << 20).unwrap().0;
    let (points_socket, imu_socket, command) = (bind(0), bind(0), bind(0));
    let point_port = points_socket.local_addr().unwrap().port();
    // The emulated LiDAR first streams to a stale destination (another port), as
    // one configured by a previous host would.
    let stale = bind(0);
    let (stop, stopped) = watch::channel(false);
    let (bound_tx, bound_rx) = oneshot::channel();
    tokio::spawn(run_sdk2_emulator(
        SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0),
        SocketAddrV4::new(Ipv4Addr::LOCALHOST, stale.local_addr().unwrap().port()),
        scene(),
        bound_tx,
        stopped,
    ));
    let lidar = SocketAddrV4::new(Ipv4Addr::LOCALHOST, bound_rx.await.unwrap());
    let mut buf = [0u8; 2048];
    let (n, _) = timeout(Duration::from_secs(2), stale.recv_from(&mut buf))
        .await
        .expect("streams to its stored destination")
        .unwrap();
    assert_eq!(n, 1380);

    let (tx, mut rx) = mpsc::channel(4096);
    let counters = Arc::new(Counters::default());
    let (driver_stop, driver_stopped) = watch::channel(false);
    tokio::spawn(run_sdk2(
        points_socket,
        imu_socket,
        vec![Ipv4Addr::LOCALHOST],
        tx,
        counters.clone(),
        None,
        driver_stopped,
    ));
    let destinations = Sdk2Destinations { host_ip: Ipv4Addr::LOCALHOST, push_port: 1, point_port, imu_port: 1 };
    let state = configure_sdk2(&command, lidar, destinations).await.unwrap();
    assert_eq!(state, 1, "SAMPLING");
    assert!(
        wait_for(&mut rx, Duration::from_secs(2), |m| matches!(m, DriverMessage::Points(b) if b.points.len() == 96))
            .await,
        "redirected stream arrives"
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(counters.packets.load(Ordering::Relaxed) > 100, "≈ 2083 packets/s");
    assert_eq!(counters.lost.load(Ordering::Relaxed), 0, "no udp_cnt gaps on loopback");
    driver_stop.send(true).unwrap();
    stop.send(true).unwrap();
}
