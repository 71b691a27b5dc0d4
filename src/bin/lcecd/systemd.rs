//! systemd's notify protocol: `READY=1` after the first synchronised pair (or
//! after `ready_timeout`, so a vehicle parked in the dark still boots), then
//! `WATCHDOG=1` at half the configured `WatchdogSec` — but only while the core
//! thread makes progress, so a stuck pipeline stops the pings and systemd
//! restarts the service. Without `NOTIFY_SOCKET` every call is a no-op.

use std::sync::Arc;
use std::time::Duration;

use lcec::daemon::health::Telemetry;
use sd_notify::NotifyState;
use tokio::sync::{watch, Notify};

use crate::core::Progress;

fn notify(states: &[NotifyState]) {
    if let Err(err) = sd_notify::notify(states) {
        tracing::warn!("sd_notify: {err}");
    }
}

pub fn stopping() {
    notify(&[NotifyState::Stopping]);
}

pub async fn run(
    ready_timeout: Duration,
    first_pair: Arc<Notify>,
    progress: Progress,
    telemetry: Arc<Telemetry>,
    mut shutdown: watch::Receiver<bool>,
) {
    let why = tokio::select! {
        _ = first_pair.notified() => "first synchronised pair",
        _ = tokio::time::sleep(ready_timeout) => "ready timeout",
        _ = shutdown.wait_for(|stop| *stop) => return,
    };
    tracing::info!("ready ({why})");
    notify(&[NotifyState::Ready, NotifyState::Status(why)]);
    let period = sd_notify::watchdog_enabled().map(|d| d / 2).unwrap_or(Duration::from_secs(1));
    // The core loop turns at least every 100 ms; a few seconds without a turn is a hang.
    let stuck_after = Duration::from_secs(5).max(period * 2);
    let mut ticker = tokio::time::interval(period);
    loop {
        tokio::select! {
            _ = ticker.tick() => {}
            _ = shutdown.wait_for(|stop| *stop) => return,
        }
        let status = match telemetry.core() {
            Some(core) => format!("{} (drift evidence {:.1})", core.state.as_str(), core.evidence),
            None => "starting".into(),
        };
        if progress.since_last() < stuck_after {
            notify(&[NotifyState::Watchdog, NotifyState::Status(&status)]);
        } else {
            tracing::error!(
                "the core thread made no progress for {:?}; withholding the watchdog ping",
                progress.since_last()
            );
        }
    }
}
