//! The SDK1 session end to end over real UDP sockets on 127.0.0.1, against
//! the emulator: connect and stream, LiDAR stops (silent, then lost), LiDAR
//! restarts (reconnect within 3 s). Bounded in time; loopback only.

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
    let driver = tokio::spawn(run_sdk1(sockets, config, tx, counters.clone(), driver_stopped));

    assert!(
        wait_for(&mut rx, Duration::from_secs(3), |m| matches!(m, DriverMessage::Event(SessionEvent::Connected))).await,
        "connected"
    );
    assert!(
        wait_for(
            &mut rx,
            Duration::from_secs(2),
            |m| matches!(m, DriverMessage::Points(b) if b.len() == 96 && b.x[0] >= 5.0)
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
    assert!(counters.points.load(Ordering::Relaxed) >= 96);
    assert_eq!(counters.decode_errors.load(Ordering::Relaxed), 0);

    driver_stop.send(true).unwrap();
    emulator_stop.send(true).unwrap();
    timeout(Duration::from_secs(2), driver).await.expect("driver stops").unwrap().unwrap();
}
