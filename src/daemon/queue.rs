//! A bounded hand-over queue that drops the oldest item when full.
//!
//! Between the async I/O side and the blocking core thread. The core only ever
//! wants the newest data — a pair scored late is worth less than a fresh one — so
//! a full queue discards its oldest item and counts it instead of blocking the
//! producer or growing.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// A bounded, drop-oldest, multi-producer queue with a blocking pop.
#[derive(Debug)]
pub struct DropOldest<T> {
    items: Mutex<VecDeque<T>>,
    ready: Condvar,
    capacity: usize,
    dropped: AtomicU64,
}

impl<T> DropOldest<T> {
    /// A queue holding at most `capacity` (≥ 1) items.
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            items: Mutex::new(VecDeque::with_capacity(capacity)),
            ready: Condvar::new(),
            capacity,
            dropped: AtomicU64::new(0),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, VecDeque<T>> {
        self.items.lock().unwrap_or_else(|poison| poison.into_inner())
    }

    /// Adds an item without blocking; returns `false` when the oldest item was dropped for it.
    pub fn push(&self, item: T) -> bool {
        let mut items = self.lock();
        let room = items.len() < self.capacity;
        if !room {
            items.pop_front();
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        items.push_back(item);
        drop(items);
        self.ready.notify_one();
        room
    }

    /// The oldest item, waiting up to `timeout` for one.
    pub fn pop_timeout(&self, timeout: Duration) -> Option<T> {
        let items = self.lock();
        let (mut items, _) =
            self.ready.wait_timeout_while(items, timeout, |items| items.is_empty()).unwrap_or_else(|p| p.into_inner());
        items.pop_front()
    }

    /// Items dropped so far because the consumer fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn a_full_queue_drops_the_oldest_and_counts_it() {
        let queue = DropOldest::new(2);
        assert!(queue.push(1) && queue.push(2));
        assert!(!queue.push(3));
        assert_eq!((queue.len(), queue.dropped()), (2, 1));
        assert_eq!(queue.pop_timeout(Duration::ZERO), Some(2));
        assert_eq!(queue.pop_timeout(Duration::ZERO), Some(3));
        assert_eq!(queue.pop_timeout(Duration::from_millis(5)), None);
    }

    #[test]
    fn pop_wakes_when_another_thread_pushes() {
        let queue = Arc::new(DropOldest::new(1));
        let producer = Arc::clone(&queue);
        let thread = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            producer.push("pair");
        });
        assert_eq!(queue.pop_timeout(Duration::from_secs(5)), Some("pair"));
        thread.join().unwrap();
    }
}
