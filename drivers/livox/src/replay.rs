//! Replays captured or recorded packets into the same [`DriverMessage`]
//! stream a live driver produces — at the recorded pace (capture timestamps,
//! optionally sped up, optionally in step with another replay of the same
//! recording) or as fast as the consumer takes them, once or in a loop.

use crate::net::{Counters, DriverMessage};
use crate::points::{PointBatch, TimeTracker, TimedBatch};
use crate::{classify, sdk1, sdk2, PacketKind};
use std::sync::atomic::Ordering;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;

/// How fast to replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// As recorded, divided by `speed` (1.0 = real time); from `origin`, or
    /// from the first packet at the moment the replay starts.
    Recorded { speed: f64, origin: Option<Origin> },
    /// Back to back, waiting only for the consumer.
    AsFastAsPossible,
}

/// Where a replay at the recorded pace stands: recorded time `recorded_ns`
/// (the capture clock, ns) is replayed at `at`. Replays of one recording —
/// its LiDAR packets here, its camera frames in `lcec-camera` — given one
/// origin stay in step, however long each takes to start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Origin {
    pub at: Instant,
    pub recorded_ns: u64,
}

/// How to replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOptions {
    pub pace: Pace,
    /// Start again after the last packet, with capture and sensor times
    /// running on by the recording's span (its first to last packet plus the
    /// last interval), as a sensor's clock would: a recording of one period
    /// of a periodic scene loops without a seam.
    pub looping: bool,
}

/// One packet to replay: when it was captured (ns, any epoch) and its bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TimedPacket {
    pub at_ns: u64,
    pub payload: Vec<u8>,
}

/// Decodes and sends every point/IMU packet — the same `DriverMessage` stream a
/// live driver yields, sensor times and jumps included (one recording is taken
/// as one sensor), counted into `counters` as the live driver counts;
/// control frames and unknown payloads are skipped. Returns (packets sent,
/// packets that failed to decode), over every pass of a loop. Stops when the
/// packets are done (never, looping, unless there are none) or the consumer
/// goes away; it waits for the consumer rather than drop (a recording has no
/// line rate to keep up with).
pub async fn replay(
    packets: &[TimedPacket],
    options: ReplayOptions,
    out: &mpsc::Sender<DriverMessage>,
    counters: &Counters,
) -> (usize, usize) {
    let (mut sent, mut errors) = (0, 0);
    let Some(first) = packets.first() else { return (sent, errors) };
    let span_ns = loop_span_ns(packets);
    let (start, t0) = match options.pace {
        Pace::Recorded { origin: Some(origin), .. } => (origin.at, origin.recorded_ns),
        _ => (Instant::now(), first.at_ns),
    };
    let mut tracker = TimeTracker::default();
    for pass in 0u64.. {
        let shift_ns = pass * span_ns;
        for packet in packets {
            if let Pace::Recorded { speed, .. } = options.pace {
                let offset = (packet.at_ns + shift_ns).saturating_sub(t0) as f64 / speed.max(1e-6);
                tokio::time::sleep_until(start + Duration::from_nanos(offset as u64)).await;
            }
            let decoded = decode(&packet.payload, shift_ns, &mut tracker);
            if decoded.is_some() {
                counters.packets.fetch_add(1, Ordering::Relaxed);
            }
            match decoded {
                Some(Ok(message)) => {
                    count_samples(counters, &message);
                    if out.send(message).await.is_err() {
                        return (sent, errors);
                    }
                    sent += 1;
                }
                Some(Err(())) => {
                    counters.decode_errors.fetch_add(1, Ordering::Relaxed);
                    errors += 1;
                }
                None => {}
            }
        }
        // A recording with nothing to send would loop without ever waiting.
        if !options.looping || sent == 0 {
            break;
        }
    }
    (sent, errors)
}

/// A decoded packet's points or IMU samples, counted as the live driver counts them.
fn count_samples(counters: &Counters, message: &DriverMessage) {
    let (counter, n) = match message {
        DriverMessage::Points(timed) => (&counters.points, timed.points.len()),
        DriverMessage::Imu(samples) => (&counters.imu_samples, samples.len()),
        _ => return,
    };
    counter.fetch_add(n as u64, Ordering::Relaxed);
}

/// What one pass of a loop adds to the times: first to last packet plus the
/// last interval (1 ms for a recording of one packet). Another replay in
/// step with this one loops on it too.
pub fn loop_span_ns(packets: &[TimedPacket]) -> u64 {
    match packets {
        [first, .., before_last, last] => {
            last.at_ns.saturating_sub(first.at_ns) + last.at_ns.saturating_sub(before_last.at_ns).max(1)
        }
        _ => 1_000_000,
    }
}

/// A point or IMU packet as the live driver would hand it on, its sensor
/// times `shift_ns` later; `None` for control frames and unknown payloads.
fn decode(payload: &[u8], shift_ns: u64, tracker: &mut TimeTracker) -> Option<Result<DriverMessage, ()>> {
    let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
    let decoded = match classify(payload) {
        PacketKind::Sdk1Points(_) => {
            sdk1::decode_points(payload, sdk1::MID70_POINT_INTERVAL_NS, &mut batch, &mut imu).map(|s| s.time)
        }
        PacketKind::Sdk2Points(_) => sdk2::decode_points(payload, &mut batch, &mut imu).map(|s| s.header.time()),
        _ => return None,
    };
    let Ok(mut time) = decoded else { return Some(Err(())) };
    time.ns += shift_ns;
    batch.delay(shift_ns);
    for sample in &mut imu {
        sample.time_ns += shift_ns;
    }
    Some(Ok(if imu.is_empty() {
        DriverMessage::Points(TimedBatch { points: batch, time, jump: tracker.observe(time) })
    } else {
        DriverMessage::Imu(imu)
    }))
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
        let task = tokio::spawn(async move {
            replay(
                &all,
                ReplayOptions { pace: Pace::Recorded { speed: 2.0, origin: None }, looping: false },
                &tx,
                &Counters::default(),
            )
            .await
        });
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

    fn times_of(message: DriverMessage) -> (u64, Option<crate::TimeJump>, u64) {
        match message {
            DriverMessage::Points(timed) => (timed.time.ns, timed.jump, timed.points.time_ns(0)),
            other => panic!("{other:?}"),
        }
    }

    #[tokio::test(start_paused = true)]
    async fn a_looped_replay_runs_its_times_on_by_the_recordings_span() {
        let (tx, mut rx) = mpsc::channel(64);
        let all = packets(3, 100_000_000); // sensor times 0, 1, 2 ns; captured 100 ms apart
        let options = ReplayOptions { pace: Pace::Recorded { speed: 1.0, origin: None }, looping: true };
        let started = tokio::time::Instant::now();
        let task = tokio::spawn(async move { replay(&all, options, &tx, &Counters::default()).await });
        let mut seen = Vec::new();
        for _ in 0..7 {
            seen.push(times_of(rx.recv().await.unwrap()));
        }
        drop(rx);
        // One pass spans 300 ms: the second starts 100 ms after the first's last packet.
        let span = 300_000_000;
        let expected: Vec<u64> = (0..7).map(|k| k / 3 * span + k % 3).collect();
        assert_eq!(seen.iter().map(|s| s.0).collect::<Vec<_>>(), expected);
        assert_eq!(seen.iter().map(|s| s.2).collect::<Vec<_>>(), expected, "point times run on with the header's");
        assert!(seen.iter().all(|s| s.1.is_none()), "a seamless loop is no clock jump: {seen:?}");
        let elapsed = started.elapsed();
        assert!(elapsed >= Duration::from_millis(600) && elapsed < Duration::from_millis(620), "{elapsed:?}");
        assert_eq!(task.await.unwrap().1, 0, "the loop ends when the consumer goes");
    }

    #[tokio::test(start_paused = true)]
    async fn an_origin_places_the_recording_on_the_replay_clock() {
        let (tx, mut rx) = mpsc::channel(64);
        let all = packets(2, 100_000_000);
        // Recorded time 0.5 s before the first packet falls 1 s from now: the
        // first packet is due 1.5 s from now, the second 0.1 s later.
        let now = tokio::time::Instant::now();
        let origin = Origin { at: now + Duration::from_secs(1), recorded_ns: 500_000_000 };
        let options = ReplayOptions { pace: Pace::Recorded { speed: 1.0, origin: Some(origin) }, looping: false };
        tokio::spawn(async move { replay(&all, options, &tx, &Counters::default()).await });
        rx.recv().await.unwrap();
        let first = now.elapsed();
        rx.recv().await.unwrap();
        let second = now.elapsed();
        assert!(first >= Duration::from_millis(1500) && first < Duration::from_millis(1510), "{first:?}");
        assert!(second >= Duration::from_millis(1600) && second < Duration::from_millis(1610), "{second:?}");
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
        let counters = Counters::default();
        let options = ReplayOptions { pace: Pace::AsFastAsPossible, looping: false };
        let (sent, errors) = replay(&all, options, &tx, &counters).await;
        drop(tx);
        assert_eq!((sent, errors), (4, 1));
        let n = |c: &std::sync::atomic::AtomicU64| c.load(Ordering::Relaxed);
        assert_eq!((n(&counters.packets), n(&counters.points), n(&counters.decode_errors)), (5, 4 * 96, 1));
        assert!(started.elapsed() < Duration::from_millis(1));
        let mut n = 0;
        while rx.recv().await.is_some() {
            n += 1;
        }
        assert_eq!(n, 4);
    }
}
