//! Pairs LiDAR windows with camera frames by time.
//!
//! **Policy.** Both sensors' times are mapped onto the host wall clock first
//! (camera: [`lcec_camera::FrameTime::capture`]; LiDAR: sensor time through a
//! minimum-delay clock map, so a free-running Livox counter, PTP or GPS time all
//! work the same). A LiDAR window is paired when it closes, with the received
//! camera frame nearest to the window's centre, if that frame lies within
//! `max_skew`. The frame is consumed, and frames older than it can never be nearer
//! to a later window, so they are dropped and counted as *unpaired frames*, as
//! are frames more than `max_skew` before any window's centre, paired or not
//! (so a camera that has ended leaves nothing waiting). A window with no frame
//! within the skew is dropped and counted as an *unpaired window*. At most
//! `capacity` frames wait; the oldest beyond that is dropped and counted too,
//! so a stalled LiDAR never makes camera frames pile up.

use std::collections::VecDeque;
use std::time::{Duration, SystemTime};

/// What the synchroniser has done.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SyncCounts {
    pub pairs: u64,
    pub unpaired_frames: u64,
    pub unpaired_windows: u64,
}

/// A paired frame and its skew (frame time − window centre, seconds).
#[derive(Debug)]
pub struct Paired<F> {
    pub frame: F,
    pub skew_s: f64,
}

/// The waiting camera frames and the pairing rule.
#[derive(Debug)]
pub struct Synchroniser<F> {
    frames: VecDeque<(SystemTime, F)>,
    capacity: usize,
    max_skew: Duration,
    counts: SyncCounts,
}

fn signed_seconds(a: SystemTime, b: SystemTime) -> f64 {
    match a.duration_since(b) {
        Ok(d) => d.as_secs_f64(),
        Err(e) => -e.duration().as_secs_f64(),
    }
}

impl<F> Synchroniser<F> {
    pub fn new(max_skew: Duration, capacity: usize) -> Self {
        Self { frames: VecDeque::new(), capacity: capacity.max(1), max_skew, counts: SyncCounts::default() }
    }

    /// A camera frame captured at `time` (frames arrive in time order; one that
    /// does not is placed where it belongs).
    pub fn push_frame(&mut self, time: SystemTime, frame: F) {
        let at = self.frames.iter().rposition(|(t, _)| *t <= time).map_or(0, |i| i + 1);
        self.frames.insert(at, (time, frame));
        if self.frames.len() > self.capacity {
            self.frames.pop_front();
            self.counts.unpaired_frames += 1;
        }
    }

    /// The frame for a LiDAR window centred at `centre`, if one is within the
    /// skew. Windows come in time order, so frames more than the skew before
    /// this one's centre can pair with none: they are dropped either way.
    pub fn pair(&mut self, centre: SystemTime) -> Option<Paired<F>> {
        let max_skew_s = self.max_skew.as_secs_f64();
        let expired = self.frames.iter().take_while(|(t, _)| signed_seconds(*t, centre) < -max_skew_s).count();
        self.counts.unpaired_frames += expired as u64;
        self.frames.drain(..expired);
        let nearest = self
            .frames
            .iter()
            .enumerate()
            .min_by(|(_, (a, _)), (_, (b, _))| {
                signed_seconds(*a, centre).abs().total_cmp(&signed_seconds(*b, centre).abs())
            })
            .map(|(i, (t, _))| (i, signed_seconds(*t, centre)));
        match nearest {
            Some((index, skew_s)) if skew_s.abs() <= max_skew_s => {
                self.counts.unpaired_frames += index as u64;
                self.frames.drain(..index);
                let (_, frame) = self.frames.pop_front()?;
                self.counts.pairs += 1;
                Some(Paired { frame, skew_s })
            }
            _ => {
                self.counts.unpaired_windows += 1;
                None
            }
        }
    }

    pub fn counts(&self) -> SyncCounts {
        self.counts
    }

    /// Frames waiting for a window.
    pub fn waiting(&self) -> usize {
        self.frames.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::UNIX_EPOCH;

    fn at(ms: u64) -> SystemTime {
        UNIX_EPOCH + Duration::from_millis(1_000_000 + ms)
    }

    #[test]
    fn windows_take_the_nearest_frame_within_the_skew() {
        let mut sync = Synchroniser::new(Duration::from_millis(30), 8);
        for (ms, id) in [(0, "a"), (100, "b"), (200, "c")] {
            sync.push_frame(at(ms), id);
        }
        let paired = sync.pair(at(110)).unwrap();
        assert_eq!(paired.frame, "b");
        assert!((paired.skew_s + 0.010).abs() < 1e-9, "{}", paired.skew_s);
        // "a" can never be nearer to a later window: dropped, counted.
        assert_eq!(sync.counts(), SyncCounts { pairs: 1, unpaired_frames: 1, unpaired_windows: 0 });
        assert!(sync.pair(at(150)).is_none(), "c is 50 ms away");
        assert_eq!(sync.counts().unpaired_windows, 1);
        assert_eq!(sync.pair(at(190)).unwrap().frame, "c");
        assert_eq!(sync.waiting(), 0);
    }

    #[test]
    fn a_frame_too_old_for_a_window_is_dropped_even_when_none_pairs() {
        let mut sync = Synchroniser::new(Duration::from_millis(30), 8);
        sync.push_frame(at(0), "a");
        sync.push_frame(at(200), "b");
        assert!(sync.pair(at(100)).is_none());
        // "a" lies 100 ms before that window and so before every later one.
        assert_eq!(sync.waiting(), 1);
        assert_eq!(sync.counts(), SyncCounts { pairs: 0, unpaired_frames: 1, unpaired_windows: 1 });
        assert!(sync.pair(at(300)).is_none());
        assert_eq!(sync.waiting(), 0, "so can nothing now");
    }

    #[test]
    fn frames_beyond_capacity_and_out_of_order_frames_are_handled() {
        let mut sync = Synchroniser::new(Duration::from_millis(10), 2);
        sync.push_frame(at(200), 2);
        sync.push_frame(at(100), 1);
        sync.push_frame(at(300), 3);
        assert_eq!(sync.counts().unpaired_frames, 1, "the oldest (100) was dropped");
        assert_eq!(sync.pair(at(205)).unwrap().frame, 2);
        assert_eq!(sync.pair(at(298)).unwrap().frame, 3);
    }
}
