//! Reconnecting with exponential backoff, shared by the device sources.

use std::time::Duration;

use crate::error::CameraError;

/// Reconnect pacing: the first retry after `initial`, doubling up to `max`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    pub initial: Duration,
    pub max: Duration,
}

impl Default for Backoff {
    fn default() -> Self {
        Self { initial: Duration::from_millis(200), max: Duration::from_secs(5) }
    }
}

/// Paces reconnect attempts: the first try right away, each later one after a doubling
/// wait. The caller learns of every failed attempt as a transient
/// [`CameraError::Reconnecting`] so health reporting sees the outage as it happens.
#[derive(Debug, Clone)]
pub struct Reconnector {
    backoff: Backoff,
    attempt: u32,
    retry_in: Duration,
    reconnects: u64,
}

impl Reconnector {
    pub fn new(backoff: Backoff) -> Self {
        Self { backoff, attempt: 0, retry_in: backoff.initial, reconnects: 0 }
    }

    /// Runs one attempt of `connect`, after the due wait.
    pub fn attempt<T>(
        &mut self,
        device: &str,
        connect: impl FnOnce() -> Result<T, CameraError>,
    ) -> Result<T, CameraError> {
        if self.attempt > 0 {
            std::thread::sleep(self.retry_in);
            self.retry_in = (self.retry_in * 2).min(self.backoff.max);
        }
        self.attempt += 1;
        match connect() {
            Ok(value) => {
                self.attempt = 0;
                self.retry_in = self.backoff.initial;
                self.reconnects += 1;
                Ok(value)
            }
            Err(err) => Err(CameraError::Reconnecting {
                device: device.to_string(),
                attempt: self.attempt,
                reason: err.to_string(),
                retry_in: self.retry_in,
            }),
        }
    }

    /// Successful reconnects so far.
    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }
}
