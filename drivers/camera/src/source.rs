//! The one interface the daemon reads cameras through.
//!
//! Drivers are blocking by nature (V4L2's `DQBUF`, aravis's buffer pop, a replay
//! sleeping until a frame is due), so a driver implements the small blocking
//! [`CameraSource`]; [`FrameStream`] runs it on its own thread and hands frames to
//! async code through a bounded queue that drops the oldest frame when the
//! consumer falls behind. A calibration that stalls for a second therefore never
//! makes the camera thread block or memory grow, and the consumer always sees the
//! newest frames.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;

use tokio::sync::Notify;

use crate::error::CameraError;
use crate::frame::Frame;

/// A camera, or anything that delivers frames like one.
pub trait CameraSource: Send {
    /// The source as the user named it (`v4l2:/dev/video0`, `genicam:Fake_1`, `dir:run1`),
    /// used in every error and log line.
    fn name(&self) -> &str;

    /// Blocks until the next frame. A [transient](CameraError::is_transient) error
    /// (unplugged, stalled, one corrupt frame) leaves the source usable: calling again
    /// reconnects or waits for the next frame. Any other error is final.
    fn next_frame(&mut self) -> Result<Frame, CameraError>;
}

struct Shared {
    queue: Mutex<VecDeque<Result<Frame, CameraError>>>,
    ready: Notify,
    stop: AtomicBool,
    finished: AtomicBool,
    overflowed: AtomicU64,
}

/// Frames from a [`CameraSource`] running on its own thread, as an async stream.
pub struct FrameStream {
    name: String,
    shared: Arc<Shared>,
    worker: Option<thread::JoinHandle<()>>,
}

impl FrameStream {
    /// Starts pulling from `source` at once. `capacity` (≥ 1) bounds the frames held for a
    /// slow consumer; beyond it the oldest is dropped and counted in [`Self::overflowed`].
    pub fn spawn(mut source: Box<dyn CameraSource>, capacity: usize) -> Self {
        let capacity = capacity.max(1);
        let name = source.name().to_string();
        let shared = Arc::new(Shared {
            queue: Mutex::new(VecDeque::with_capacity(capacity)),
            ready: Notify::new(),
            stop: AtomicBool::new(false),
            finished: AtomicBool::new(false),
            overflowed: AtomicU64::new(0),
        });
        let worker_shared = Arc::clone(&shared);
        let worker = thread::Builder::new()
            .name(format!("camera {name}"))
            .spawn(move || {
                let shared = worker_shared;
                while !shared.stop.load(Ordering::Acquire) {
                    let item = source.next_frame();
                    let last = matches!(&item, Err(err) if !err.is_transient());
                    {
                        let mut queue = shared.queue.lock().unwrap_or_else(|poison| poison.into_inner());
                        if queue.len() == capacity {
                            queue.pop_front();
                            shared.overflowed.fetch_add(1, Ordering::Relaxed);
                        }
                        queue.push_back(item);
                    }
                    shared.ready.notify_one();
                    if last {
                        break;
                    }
                }
                shared.finished.store(true, Ordering::Release);
                shared.ready.notify_one();
            })
            .ok();
        if worker.is_none() {
            shared.finished.store(true, Ordering::Release);
        }
        Self { name, shared, worker }
    }

    /// The source's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The next frame or transient error; `None` once the source has ended (after its
    /// final error has been delivered).
    pub async fn next(&mut self) -> Option<Result<Frame, CameraError>> {
        loop {
            let notified = self.shared.ready.notified();
            if let Some(item) = self.shared.queue.lock().unwrap_or_else(|poison| poison.into_inner()).pop_front() {
                return Some(item);
            }
            if self.shared.finished.load(Ordering::Acquire) {
                // The worker may have pushed its last item between the pop and this check.
                return self.shared.queue.lock().unwrap_or_else(|poison| poison.into_inner()).pop_front();
            }
            notified.await;
        }
    }

    /// Frames dropped because the consumer fell behind.
    pub fn overflowed(&self) -> u64 {
        self.shared.overflowed.load(Ordering::Relaxed)
    }
}

impl Drop for FrameStream {
    /// Asks the worker to stop after its current frame; does not wait for a blocked driver.
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(worker) = self.worker.take() {
            if worker.is_finished() {
                let _ = worker.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::replay::{Pace, ReplayOptions, ReplaySource};

    fn sequence(frames: usize, looping: bool) -> Box<dyn CameraSource> {
        let images = vec![image::RgbImage::new(2, 2); frames];
        let options = ReplayOptions { pace: Pace::AsFastAsPossible, looping, ..ReplayOptions::default() };
        Box::new(ReplaySource::from_images("seq:test", images, Duration::from_millis(10), options).unwrap())
    }

    #[tokio::test]
    async fn delivers_every_frame_then_the_final_error_then_ends() {
        let mut stream = FrameStream::spawn(sequence(3, false), 8);
        for expected in 0..3 {
            assert_eq!(stream.next().await.unwrap().unwrap().sequence, expected);
        }
        assert!(matches!(stream.next().await, Some(Err(CameraError::Ended { .. }))));
        assert!(stream.next().await.is_none());
        assert_eq!(stream.overflowed(), 0);
    }

    #[tokio::test]
    async fn a_slow_consumer_gets_the_newest_frames_and_a_count_of_the_rest() {
        let mut stream = FrameStream::spawn(sequence(4, true), 2);
        tokio::time::sleep(Duration::from_millis(100)).await;
        let dropped = stream.overflowed();
        let first = stream.next().await.unwrap().unwrap();
        let second = stream.next().await.unwrap().unwrap();
        assert!(dropped > 10, "only {dropped} dropped");
        // The queue holds the newest frames: all older ones were the dropped ones.
        assert!(first.sequence >= dropped, "frame {} survived {dropped} drops", first.sequence);
        assert!(second.sequence > first.sequence);
    }
}
