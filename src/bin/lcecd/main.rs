//! `lcecd` — the always-on LiDAR–camera extrinsic service.
//!
//! Wires the pure parts of [`lcec::daemon`] to the world: the Livox driver and
//! the camera on tokio ([`sensors`]), the decision core on its own thread
//! ([`core`]), `/healthz` and `/metrics` over HTTP ([`http`]), and systemd's
//! readiness and watchdog protocol ([`systemd`]).

mod background;
mod core;
mod http;
mod sensors;
mod systemd;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use lcec::calibrate::Calibrator;
use lcec::daemon::config::{Config, SegmenterKind};
use lcec::daemon::health::Telemetry;
use lcec::daemon::queue::{ThinningQueue, PAIR_BACKLOG};
use lcec::daemon::state::{now_unix_s, Persisted, Restore, StateStore};
use lcec::geometry::{CameraModel, Extrinsic};
use lcec::publish::Origin;
use lcec::segment::{GraphSegmenter, Segmenter};
use tracing::{error, info, warn};

/// The always-on LiDAR–camera extrinsic service: monitors drift, recalibrates
/// behind a safety gate, publishes over iceoryx2.
#[derive(Debug, Parser)]
#[command(name = "lcecd", version)]
struct Args {
    /// Configuration file (see config/lcecd.toml).
    #[arg(long, short, default_value = "/etc/lcec/lcecd.toml")]
    config: PathBuf,
    /// Validate FILE (and the intrinsics, extrinsic and LiDAR recording it names) and exit.
    #[arg(long, value_name = "FILE")]
    check_config: Option<PathBuf>,
    /// Log level: error, warn, info, debug, trace.
    #[arg(long, default_value = "info")]
    log: tracing::Level,
}

/// What the configuration's files hold.
struct Inputs {
    camera: CameraModel,
    initial: Extrinsic,
    calibrator: Arc<Calibrator>,
    /// `[lidar] replay`'s recording, read whole at start (the camera's checked against it).
    recording: Option<sensors::LidarRecording>,
}

fn load_inputs(config: &Config) -> Result<Inputs> {
    let camera = lcec::io::intrinsics::read_camera_yaml(&config.camera.intrinsics)
        .with_context(|| format!("camera.intrinsics = {}", config.camera.intrinsics.display()))?;
    let initial = lcec::io::extrinsic::read_extrinsic_json(&config.extrinsic.initial)
        .with_context(|| format!("extrinsic.initial = {}", config.extrinsic.initial.display()))?;
    let recording = sensors::LidarRecording::load(config)?;
    Ok(Inputs { camera, initial, calibrator: Arc::new(calibrator(config)?), recording })
}

/// The calibrator recalibrations use, with the configured segmenter loaded
/// once (for SAM: ONNX Runtime and both models, validated here at start).
fn calibrator(config: &Config) -> Result<Calibrator> {
    let segmenter: Box<dyn Segmenter> = match config.segmenter.kind {
        SegmenterKind::Classic => Box::new(GraphSegmenter::default()),
        SegmenterKind::Sam => {
            let dir = config.segmenter.model_dir.as_deref().context("segmenter.model_dir")?;
            lcec::segment::sam::load_segmenter(dir, config.segmenter.sam_params())
                .with_context(|| format!("segmenter.model_dir = {}", dir.display()))?
        }
    };
    Ok(Calibrator::new(lcec::daemon::gate::recalibration_params(), segmenter))
}

fn check_config(path: &Path) -> Result<()> {
    let config = Config::load(path)?;
    load_inputs(&config)?;
    println!("{}: ok", path.display());
    Ok(())
}

fn init_logging(level: tracing::Level) {
    // Under systemd, journald stamps and colours nothing: plain lines read best there.
    let journald = std::env::var_os("JOURNAL_STREAM").is_some();
    let builder = tracing_subscriber::fmt().with_max_level(level).with_target(false).with_ansi(!journald);
    if journald {
        builder.without_time().init();
    } else {
        builder.init();
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Some(path) = &args.check_config {
        return match check_config(path) {
            Ok(()) => ExitCode::SUCCESS,
            Err(err) => {
                eprintln!("lcecd: {err:#}");
                ExitCode::from(2)
            }
        };
    }
    init_logging(args.log);
    match run(&args.config) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            error!("{err:#}");
            ExitCode::FAILURE
        }
    }
}

/// The extrinsic to serve first: the last accepted one from the state directory, else the
/// configured one. A corrupt state file is reported and set aside, never trusted.
fn extrinsic_at_start(store: Option<&(StateStore, Restore)>, initial: Extrinsic) -> Persisted {
    let configured = Persisted {
        extrinsic: initial,
        origin: Origin::Config,
        accepted_unix_s: now_unix_s(),
        rotation_sigma_deg: None,
        translation_sigma_m: None,
    };
    match store.map(|(_, restore)| restore) {
        Some(Restore::Restored(persisted)) => {
            info!(
                accepted_unix_s = persisted.accepted_unix_s,
                origin = persisted.origin.as_str(),
                "restored the last accepted extrinsic"
            );
            Persisted { origin: Origin::Restored, ..persisted.clone() }
        }
        Some(Restore::Corrupt { reason, moved_to }) => {
            warn!(%reason, moved_to = %moved_to.display(), "state file is corrupt; set aside, serving the configured extrinsic");
            configured
        }
        Some(Restore::Missing) | None => {
            info!("no accepted extrinsic in the state directory; serving the configured one");
            configured
        }
    }
}

fn run(config_path: &Path) -> Result<()> {
    let config = Config::load(config_path)?;
    let inputs = load_inputs(&config)?;
    info!(config = %config_path.display(), lidar = ?config.lidar.model, camera = %config.camera.source, "starting");
    let telemetry = Arc::new(Telemetry::new(Arc::default()));
    let store = match StateStore::open(&config.state.dir) {
        Ok(opened) => Some(opened),
        Err(err) => {
            warn!("{err}; running without persistence");
            telemetry.faults.set("state", Some(err.to_string()));
            None
        }
    };
    let service = extrinsic_at_start(store.as_ref(), inputs.initial);
    let pairs = Arc::new(ThinningQueue::new(PAIR_BACKLOG));
    let (shutdown_tx, shutdown) = tokio::sync::watch::channel(false);

    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let first_pair = Arc::new(tokio::sync::Notify::new());
    let (manual_tx, manual) = std::sync::mpsc::channel();
    let core = core::spawn(core::CoreSetup {
        manual,
        config: config.clone(),
        camera: inputs.camera,
        calibrator: inputs.calibrator,
        service,
        store: store.map(|(store, _)| store),
        pairs: Arc::clone(&pairs),
        telemetry: Arc::clone(&telemetry),
        shutdown: shutdown.clone(),
    })?;
    let progress = core.progress();
    let result = runtime.block_on(async {
        let token = config.health.token.clone().unwrap_or_else(|| {
            let token = lcec::ui::random_token();
            info!(%token, "live page: publishing a manual extrinsic needs this token (set [health] token to fix one)");
            token
        });
        let live = http::Live {
            telemetry: Arc::clone(&telemetry),
            camera: inputs.camera,
            token: token.into(),
            manual: manual_tx,
        };
        let http = http::serve(config.health.bind, live, shutdown.clone()).await?;
        let ended = Arc::new(tokio::sync::Notify::new());
        let sensors = tokio::spawn(sensors::run(
            config.clone(),
            inputs.recording,
            Arc::clone(&pairs),
            Arc::clone(&telemetry),
            Arc::clone(&first_pair),
            Arc::clone(&ended),
            shutdown.clone(),
        ));
        let notifier = tokio::spawn(systemd::run(
            Duration::from_secs_f64(config.systemd.ready_timeout_s),
            first_pair,
            progress,
            Arc::clone(&telemetry),
            shutdown.clone(),
        ));
        tokio::select! {
            () = wait_for_signal() => info!("stopping"),
            () = ended.notified() => info!("the recording ended; stopping"),
        }
        systemd::stopping();
        let _ = shutdown_tx.send(true);
        let _ = tokio::time::timeout(Duration::from_secs(3), async {
            let _ = sensors.await;
            let _ = notifier.await;
            let _ = http.await;
        })
        .await;
        Ok::<(), anyhow::Error>(())
    });
    core.join();
    runtime.shutdown_timeout(Duration::from_secs(1));
    result
}

async fn wait_for_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    match (signal(SignalKind::terminate()), signal(SignalKind::interrupt())) {
        (Ok(mut term), Ok(mut int)) => {
            tokio::select! {
                _ = term.recv() => {}
                _ = int.recv() => {}
            }
        }
        _ => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}
