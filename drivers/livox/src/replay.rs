//! Replays captured or recorded packets into the same [`DriverMessage`]
//! stream a live driver produces — at the recorded pace (capture timestamps,
//! optionally sped up) or as fast as the consumer takes them.

use crate::net::DriverMessage;
use crate::points::PointBatch;
use crate::{classify, sdk1, sdk2, PacketKind};
use std::time::Duration;
use tokio::sync::mpsc;

/// How fast to replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// As recorded, divided by `speed` (1.0 = real time).
    Recorded { speed: f64 },
    /// Back to back, waiting only for the consumer.
    AsFastAsPossible,
}

/// One packet to replay: when it was captured (ns, any epoch) and its bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TimedPacket {
    pub at_ns: u64,
    pub payload: Vec<u8>,
}

/// Decodes and sends every point/IMU packet — the same `DriverMessage` stream a
/// live driver yields, sensor times and jumps included (one recording is taken
/// as one sensor); control frames and unknown payloads are skipped. Returns (packets sent, packets that failed to decode).
/// Stops early when the consumer goes away.
pub async fn replay(packets: &[TimedPacket], pace: Pace, out: &mpsc::Sender<DriverMessage>) -> (usize, usize) {
    let (mut sent, mut errors) = (0, 0);
    let start = tokio::time::Instant::now();
    let t0 = packets.first().map_or(0, |p| p.at_ns);
    let mut tracker = crate::points::TimeTracker::default();
    for packet in packets {
        if let Pace::Recorded { speed } = pace {
            let offset = packet.at_ns.saturating_sub(t0) as f64 / speed.max(1e-6);
            tokio::time::sleep_until(start + Duration::from_nanos(offset as u64)).await;
        }
        let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
        let decoded = match classify(&packet.payload) {
            PacketKind::Sdk1Points(_) => {
                sdk1::decode_points(&packet.payload, sdk1::MID70_POINT_INTERVAL_NS, &mut batch, &mut imu)
                    .map(|s| s.time)
            }
            PacketKind::Sdk2Points(_) => {
                sdk2::decode_points(&packet.payload, &mut batch, &mut imu).map(|s| s.header.time())
            }
            _ => continue,
        };
        let Ok(time) = decoded else {
            errors += 1;
            continue;
        };
        let message = if imu.is_empty() {
            DriverMessage::Points(crate::points::TimedBatch { points: batch, time, jump: tracker.observe(time) })
        } else {
            DriverMessage::Imu(imu)
        };
        if out.send(message).await.is_err() {
            break;
        }
        sent += 1;
    }
    (sent, errors)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn packets(n: u64, spacing_ns: u64) -> Vec<TimedPacket> {
        let returns: Vec<crate::RawReturn> = (0..96)
            .map(|i| crate::RawReturn { xyz_mm: [1000 + i, 0, 0], reflectivity: 1, ..Default::default() })
            .collect();
        let records = sdk2::cartesian_high_records(&returns);
        (0..n)
            .map(|k| {
                let mut payload = Vec::new();
                sdk2::encode_points(&sdk2::PointHeader::cartesian_high(k as u16, k), &records, false, &mut payload);
                TimedPacket { at_ns: 1_000_000_000 + k * spacing_ns, payload }
            })
            .collect()
    }

    #[tokio::test(start_paused = true)]
    async fn recorded_pace_follows_the_capture_times() {
        let (tx, mut rx) = mpsc::channel(64);
        let all = packets(11, 100_000_000); // 1 s of packets, 100 ms apart
        let started = tokio::time::Instant::now();
        let task = tokio::spawn(async move { replay(&all, Pace::Recorded { speed: 2.0 }, &tx).await });
        let mut received = 0;
        while rx.recv().await.is_some() {
            received += 1;
        }
        assert_eq!(task.await.unwrap(), (11, 0));
        assert_eq!(received, 11);
        let elapsed = started.elapsed();
        assert!(
            elapsed >= Duration::from_millis(500) && elapsed < Duration::from_millis(520),
            "{elapsed:?} at 2× speed"
        );
    }

    #[tokio::test(start_paused = true)]
    async fn as_fast_as_possible_does_not_wait_and_counts_bad_packets() {
        let (tx, mut rx) = mpsc::channel(64);
        // Control frames and unknown payloads are skipped, not errors.
        let mut control = Vec::new();
        sdk2::encode_frame(
            &sdk2::Frame { seq: 1, cmd_id: sdk2::CMD_DISCOVERY, cmd_type: 0, sender_type: 0, data: &[] },
            &mut control,
        );
        let mut all = packets(5, 1_000_000_000);
        all[2].payload[5] = 95; // dot_num no longer matches the length: a bad SDK2 packet
        all.push(TimedPacket { at_ns: 0, payload: control });
        let started = tokio::time::Instant::now();
        let (sent, errors) = replay(&all, Pace::AsFastAsPossible, &tx).await;
        drop(tx);
        assert_eq!((sent, errors), (4, 1));
        assert!(started.elapsed() < Duration::from_millis(1));
        let mut n = 0;
        while rx.recv().await.is_some() {
            n += 1;
        }
        assert_eq!(n, 4);
    }
}
