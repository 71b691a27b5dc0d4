//! A bounded hand-over queue that, when full, thins what waits rather than
//! dropping its oldest.
//!
//! Between the async I/O side and the blocking core thread. The core follows
//! the rig pair by pair (`crate::follow`): a pair it never sees is a gap the
//! next registration bridges by prediction, and a prediction's reach is
//! short. Across three or five pairs dropped in a row the weaving drive of
//! `lcecd`'s tests registered within 0.2 m on 32 of 32 starts, across nine on
//! 26, across twelve on 20 (to 3.4 m off, reading twice the rig's speed).
//! Where the core stalls — a calibration sharing its cores, a pair scored
//! slowly — a drop-oldest queue of two hands it the pair before the stall and
//! then the last two, everything between lost in one run. This queue instead
//! drops the waiting item whose loss leaves the shortest run of items lost
//! in a row, so the same losses fall evenly: a stall of twelve pairs costs
//! runs of one rather than one run of ten. It neither blocks the producer
//! nor grows.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::Duration;

/// How many pairs wait for `lcecd`'s core at most. Enough that a stall of
/// two seconds at a 10 Hz LiDAR (20 pairs) loses runs of at most three,
/// which the follower bridges, where a drop-oldest queue of two lost 18 in
/// a row; few enough that a core behind by all of them scores a pair 0.8 s
/// late (an extrinsic in service is published at once whatever the
/// backlog), and they hold eight images (about 23 MB at 1200×800).
pub const PAIR_BACKLOG: usize = 8;

/// An item waiting, and how many were dropped in a row just before it.
#[derive(Debug)]
struct Waiting<T> {
    item: T,
    dropped_before: u64,
}

#[derive(Debug)]
struct Queue<T> {
    waiting: VecDeque<Waiting<T>>,
    /// The longest run dropped before an item handed out.
    longest_run: u64,
}

/// A bounded, thinning, multi-producer queue with a blocking pop (module docs).
#[derive(Debug)]
pub struct ThinningQueue<T> {
    queue: Mutex<Queue<T>>,
    ready: Condvar,
    capacity: usize,
    dropped: AtomicU64,
}

impl<T> ThinningQueue<T> {
    /// A queue holding at most `capacity` (≥ 1) items.
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            queue: Mutex::new(Queue { waiting: VecDeque::with_capacity(capacity), longest_run: 0 }),
            ready: Condvar::new(),
            capacity,
            dropped: AtomicU64::new(0),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Queue<T>> {
        self.queue.lock().unwrap_or_else(|poison| poison.into_inner())
    }

    /// Adds an item without blocking; returns `false` when a waiting item was
    /// dropped for it: of those, the one whose loss joins the shortest runs
    /// dropped before and after it, the oldest of equals (the stalest).
    pub fn push(&self, item: T) -> bool {
        let mut queue = self.lock();
        let room = queue.waiting.len() < self.capacity;
        let mut dropped_before = 0;
        if !room {
            let waiting = &queue.waiting;
            let run_if_dropped =
                |k: usize| waiting[k].dropped_before + waiting.get(k + 1).map_or(0, |next| next.dropped_before);
            let victim = (0..waiting.len()).min_by_key(|&k| run_if_dropped(k)).unwrap_or(0);
            if let Some(lost) = queue.waiting.remove(victim) {
                let run = lost.dropped_before + 1;
                match queue.waiting.get_mut(victim) {
                    Some(next) => next.dropped_before += run,
                    None => dropped_before = run,
                }
            }
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        queue.waiting.push_back(Waiting { item, dropped_before });
        drop(queue);
        self.ready.notify_one();
        room
    }

    /// The oldest item, waiting up to `timeout` for one.
    pub fn pop_timeout(&self, timeout: Duration) -> Option<T> {
        let queue = self.lock();
        let (mut queue, _) = self
            .ready
            .wait_timeout_while(queue, timeout, |queue| queue.waiting.is_empty())
            .unwrap_or_else(|p| p.into_inner());
        let Waiting { item, dropped_before } = queue.waiting.pop_front()?;
        queue.longest_run = queue.longest_run.max(dropped_before);
        Some(item)
    }

    /// Items dropped so far because the consumer fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The most items dropped in a row before one handed out: the longest
    /// gap the consumer had to bridge.
    pub fn longest_run_dropped(&self) -> u64 {
        self.lock().longest_run
    }

    pub fn len(&self) -> usize {
        self.lock().waiting.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn drain<T>(queue: &ThinningQueue<T>) -> Vec<T> {
        std::iter::from_fn(|| queue.pop_timeout(Duration::ZERO)).collect()
    }

    #[test]
    fn a_full_queue_drops_an_item_and_counts_it() {
        let queue = ThinningQueue::new(2);
        assert!(queue.push(1) && queue.push(2));
        assert!(!queue.push(3));
        assert_eq!((queue.len(), queue.dropped()), (2, 1));
        assert_eq!(drain(&queue), [2, 3]);
        assert_eq!(queue.longest_run_dropped(), 1);
        assert_eq!(queue.pop_timeout(Duration::from_millis(5)), None);
    }

    /// The runs dropped in a row before each item handed out.
    fn runs_before(first: u64, handed_out: &[u64]) -> Vec<u64> {
        std::iter::once(&first).chain(handed_out).zip(handed_out).map(|(a, b)| b - a - 1).collect()
    }

    #[test]
    fn a_stall_loses_items_evenly_not_in_one_run() {
        // The consumer takes item 0, then stalls while 1..=stall arrive.
        for stall in 1..=120u64 {
            let queue = ThinningQueue::new(PAIR_BACKLOG);
            queue.push(0);
            assert_eq!(drain(&queue), [0]);
            for k in 1..=stall {
                queue.push(k);
            }
            let handed_out = drain(&queue);
            let kept = stall.min(PAIR_BACKLOG as u64);
            assert_eq!((handed_out.len() as u64, queue.dropped()), (kept, stall - kept));
            assert_eq!(handed_out.last(), Some(&stall), "the newest is kept");
            // Spread quite evenly, runs of (stall − 8) / 8 (a drop-oldest
            // queue: one run of stall − 8), the greedy choice within twice that.
            let even = (stall - kept).div_ceil(PAIR_BACKLOG as u64);
            let runs = runs_before(0, &handed_out);
            assert!(runs.iter().all(|&run| run <= 2 * even), "a stall of {stall}: runs {runs:?}");
            assert_eq!(queue.longest_run_dropped(), runs.iter().copied().max().unwrap_or(0));
        }
        // Twenty pairs (two seconds at 10 Hz) lose runs of at most three.
        let queue = ThinningQueue::new(PAIR_BACKLOG);
        (1..=20).for_each(|k| _ = queue.push(k));
        assert_eq!(runs_before(0, &drain(&queue)).into_iter().max(), Some(3));
    }

    #[test]
    fn a_consumer_at_a_third_of_the_pace_loses_two_in_three_evenly() {
        let queue = ThinningQueue::new(4);
        let mut handed_out = Vec::new();
        for k in 0..300u64 {
            queue.push(k);
            if k % 3 == 2 {
                handed_out.extend(queue.pop_timeout(Duration::ZERO));
            }
        }
        assert_eq!(handed_out.len(), 100);
        let runs = runs_before(0, &handed_out[1..]);
        assert!(runs.iter().all(|&run| run <= 2), "in order, none lost three in a row: {runs:?}");
    }

    #[test]
    fn pop_wakes_when_another_thread_pushes() {
        let queue = Arc::new(ThinningQueue::new(1));
        let producer = Arc::clone(&queue);
        let thread = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            producer.push("pair");
        });
        assert_eq!(queue.pop_timeout(Duration::from_secs(5)), Some("pair"));
        thread.join().unwrap();
    }
}
