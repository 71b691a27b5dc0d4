//! `lcec watch`: subscribe to the daemon's extrinsic service and print one JSON
//! line per message (and per event with `--events`).

use anyhow::{bail, Result};
use clap::Args;
use lcec::publish::{ExtrinsicSubscriber, DEFAULT_SERVICE};
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct WatchArgs {
    /// The iceoryx2 service (lcecd.toml `[publish] service`).
    #[arg(long, default_value = DEFAULT_SERVICE)]
    pub service: String,
    /// Also print the events service's messages (`{"event": …}` lines).
    #[arg(long)]
    pub events: bool,
    /// Exit after this many lines.
    #[arg(long)]
    pub count: Option<usize>,
    /// Exit with an error when this many seconds pass without the count reached.
    #[arg(long)]
    pub timeout: Option<f64>,
}

pub fn run(args: &WatchArgs) -> Result<()> {
    let subscriber = ExtrinsicSubscriber::new(&args.service)?;
    let deadline = match args.timeout {
        Some(t) if t.is_finite() && t > 0.0 => Some(Instant::now() + Duration::from_secs_f64(t)),
        Some(t) => bail!("--timeout must be a positive number of seconds, got {t}"),
        None => None,
    };
    let mut printed = 0;
    loop {
        while let Some(message) = subscriber.receive()? {
            say!("{}", message.to_json());
            printed += 1;
            if args.count.is_some_and(|n| printed >= n) {
                return Ok(());
            }
        }
        while let Some(event) = subscriber.receive_event()?.filter(|_| args.events) {
            say!("{}", event.to_json());
            printed += 1;
            if args.count.is_some_and(|n| printed >= n) {
                return Ok(());
            }
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            bail!("{printed} messages on {} before the timeout", args.service);
        }
        subscriber.wait(Duration::from_millis(20));
    }
}
