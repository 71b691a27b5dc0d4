//! Loopback load test: twice a Mid-360's line rate (≈ 4170 packets/s of 96
//! points) for 10 s into the SDK2 receiver. Every `udp_cnt` gap the driver
//! counts must be a datagram the kernel reports having dropped, and the
//! process's memory must stay flat. Loopback only, bounded to ~11 s.

use lcec_livox::net::{bind_udp, run_sdk2, Counters, DriverMessage, RECEIVE_BUFFER};
use lcec_livox::{sdk2, RawReturn};
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// UDP receive-buffer drops on this host so far (`/proc/net/snmp`).
fn kernel_receive_drops() -> u64 {
    let snmp = std::fs::read_to_string("/proc/net/snmp").unwrap_or_default();
    let mut udp = snmp.lines().filter(|l| l.starts_with("Udp:"));
    let (Some(names), Some(values)) = (udp.next(), udp.next()) else { return 0 };
    let column = names.split_whitespace().position(|n| n == "RcvbufErrors");
    column.and_then(|c| values.split_whitespace().nth(c)).and_then(|v| v.parse().ok()).unwrap_or(0)
}

fn resident_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    statm.split_whitespace().nth(1).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0) * 4096
}

#[test]
fn twice_mid360_line_rate_for_10_s_loses_nothing_the_kernel_does_not_report() {
    const PACKETS_PER_SECOND: u64 = 2 * 200_000 / 96;
    const SECONDS: u64 = 10;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let (points_socket, granted) =
        runtime.block_on(async { bind_udp(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0), RECEIVE_BUFFER) }).unwrap();
    let (imu_socket, _) =
        runtime.block_on(async { bind_udp(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0), 1 << 16) }).unwrap();
    let target = points_socket.local_addr().unwrap();
    println!("receive buffer granted: {granted} B");

    let sender = std::thread::spawn(move || {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let returns: Vec<RawReturn> = (0..96)
            .map(|i| RawReturn { xyz_mm: [4000 + i, -300, 200], reflectivity: 50, ..Default::default() })
            .collect();
        let records = sdk2::cartesian_high_records(&returns);
        let mut packet = Vec::new();
        let start = Instant::now();
        let mut sent = 0u64;
        while start.elapsed() < Duration::from_secs(SECONDS) {
            let due = start.elapsed().as_micros() as u64 * PACKETS_PER_SECOND / 1_000_000;
            while sent < due {
                let header = sdk2::PointHeader::cartesian_high(sent as u16, sent * 240_000);
                sdk2::encode_points(&header, &records, false, &mut packet);
                let _ = socket.send_to(&packet, target);
                sent += 1;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        sent
    });

    let drops_before = kernel_receive_drops();
    let counters = Arc::new(Counters::default());
    let (received_points, rss_early, rss_late) = runtime.block_on(async {
        let (tx, mut rx) = tokio::sync::mpsc::channel(256);
        let (stop, stopped) = tokio::sync::watch::channel(false);
        let driver = tokio::spawn(run_sdk2(
            points_socket,
            imu_socket,
            vec![Ipv4Addr::LOCALHOST],
            tx,
            counters.clone(),
            None,
            stopped,
        ));
        let started = Instant::now();
        let (mut points, mut rss_early) = (0usize, 0u64);
        while started.elapsed() < Duration::from_secs(SECONDS + 1) {
            if rss_early == 0 && started.elapsed() > Duration::from_secs(2) {
                rss_early = resident_bytes();
            }
            if let Ok(Some(DriverMessage::Points(batch))) =
                tokio::time::timeout(Duration::from_millis(100), rx.recv()).await
            {
                points += batch.points.len();
            }
        }
        let rss_late = resident_bytes();
        stop.send(true).unwrap();
        driver.await.unwrap().unwrap();
        (points, rss_early, rss_late)
    });
    let sent = sender.join().unwrap();
    let kernel_drops = kernel_receive_drops() - drops_before;
    let lost = counters.lost.load(Ordering::Relaxed);
    let packets = counters.packets.load(Ordering::Relaxed);
    println!(
        "sent {sent}, received {packets}, udp_cnt losses {lost}, kernel drops {kernel_drops}, dropped batches {}",
        counters.dropped_batches.load(Ordering::Relaxed)
    );
    assert!(sent >= PACKETS_PER_SECOND * SECONDS * 9 / 10, "the sender kept up: {sent}");
    assert!(lost <= kernel_drops, "{lost} losses but the kernel reports {kernel_drops} drops");
    assert!(
        sent - packets <= kernel_drops,
        "{} packets missing but the kernel reports {kernel_drops} drops",
        sent - packets
    );
    assert!(received_points > 0);
    assert!(rss_late < rss_early + (32 << 20), "memory grew from {rss_early} to {rss_late} B");
}
