//! SDK2 over multicast: the Mid-360 emulator streams to a multicast group and the
//! driver receives it through `bind_multicast`, inside a private network namespace
//! (`unshare -n`, `lo` up with multicast and a 224.0.0.0/4 route) so no group
//! traffic can reach the host's real interfaces. The test re-runs itself inside.

use std::net::{Ipv4Addr, SocketAddrV4};
use std::process::Command;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use lcec_livox::emulator::run_sdk2_emulator;
use lcec_livox::net::{bind_multicast, bind_udp, run_sdk2, Counters, DriverMessage};
use lcec_livox::sdk1::RawReturn;

const INSIDE: &str = "LCEC_TEST_IN_NETNS";
const GROUP: Ipv4Addr = Ipv4Addr::new(239, 255, 0, 7);

#[test]
fn a_mid360_streaming_to_a_multicast_group_is_received() {
    if std::env::var_os(INSIDE).is_some() {
        return inside_the_namespace();
    }
    let exe = std::env::current_exe().unwrap();
    let setup = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && \
                 exec \"$0\" --exact \"$1\" --nocapture --test-threads 1";
    let output = Command::new("unshare")
        .args(["-n", "--", "sh", "-c", setup])
        .arg(exe)
        .arg("a_mid360_streaming_to_a_multicast_group_is_received")
        .env(INSIDE, "1")
        .output()
        .expect("`unshare` (util-linux) runs");
    let log = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    assert!(output.status.success(), "inner test failed (needs root for `unshare -n`, and iproute2):\n{log}");
    assert!(log.contains("1 passed"), "the inner test did not run:\n{log}");
}

#[tokio::main(flavor = "current_thread")]
async fn inside_the_namespace() {
    let (points, granted) = bind_multicast(GROUP, 0, Ipv4Addr::LOCALHOST, 1 << 20).unwrap();
    assert!(granted >= 1 << 20);
    let port = points.local_addr().unwrap().port();
    let (imu, _) = bind_udp(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0), 1 << 16).unwrap();
    let (stop, stopped) = tokio::sync::watch::channel(false);
    let scene: Vec<RawReturn> =
        (0..960).map(|i| RawReturn { xyz_mm: [5000, i - 480, 100], reflectivity: 40, ..Default::default() }).collect();
    let (bound, _) = tokio::sync::oneshot::channel();
    let emulator = tokio::spawn(run_sdk2_emulator(
        SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0),
        SocketAddrV4::new(GROUP, port),
        scene,
        bound,
        stopped.clone(),
    ));
    let counters = Arc::new(Counters::default());
    let (tx, mut rx) = tokio::sync::mpsc::channel(1024);
    let driver = tokio::spawn(run_sdk2(points, imu, vec![Ipv4Addr::LOCALHOST], tx, counters.clone(), None, stopped));
    let received = tokio::time::timeout(Duration::from_secs(10), async {
        let mut points = 0;
        while points < 20_000 {
            if let Some(DriverMessage::Points(batch)) = rx.recv().await {
                points += batch.points.len();
            }
        }
        points
    })
    .await
    .expect("multicast points within 10 s");
    assert!(received >= 20_000);
    assert_eq!(counters.lost.load(Ordering::Relaxed), 0);
    stop.send(true).unwrap();
    let _ = driver.await;
    let _ = emulator.await;
    // A unicast address is refused as a group, with the reason.
    let err = bind_multicast(Ipv4Addr::LOCALHOST, 0, Ipv4Addr::LOCALHOST, 1 << 16).unwrap_err();
    assert!(err.to_string().contains("not a multicast group"));
}
