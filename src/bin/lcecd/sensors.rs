//! The I/O side of the pipeline, on tokio: the Livox driver, the camera, and
//! the pairing of LiDAR windows with camera frames (policy in
//! [`lcec::daemon::sync`]). Every hand-over is bounded: driver → pairing
//! (`mpsc`, the driver drops and counts when full), camera → pairing (drops
//! and counts), pairing → core ([`ThinningQueue`], which spreads what it
//! drops). A sensor that fails to open is retried every [`RETRY`] with its
//! reason on health; one that goes silent is noticed by the core from the
//! ages below.
//!
//! A LiDAR recording (`[lidar] replay`) stands in for the network: its
//! packets and the camera's recorded frames are paced from one origin, at
//! the recorded pace or `replay_speed` times faster, and the pairing reads
//! the recording's own clock ([`RecordingClock`]), so they pair as they did
//! when recorded.

use std::net::SocketAddrV4;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result};
use lcec::cloud::PointCloud;
use lcec::daemon::config::{CameraConfig, Config, LidarModel};
use lcec::daemon::health::{ReplayGauge, Telemetry};
use lcec::daemon::queue::ThinningQueue;
use lcec::daemon::supervisor::Pair;
use lcec::daemon::sync::Synchroniser;
use lcec_camera::frame::DeviceClockMap;
use lcec_camera::replay::{Pace, ReplayOptions, ReplayOrigin, ReplaySource, Stamp};
use lcec_camera::{CameraError, Frame, FrameStream, SourceSettings, SourceSpec};
use lcec_livox::accumulate::{Accumulator, Window, WindowEnd};
use lcec_livox::net::{self, DriverMessage, Sdk1Sockets, Sdk2Destinations};
use lcec_livox::replay::{self as lidar_replay, TimedPacket};
use lcec_livox::session::{LidarSelector, SessionConfig};
use lcec_livox::PointBatch;
use nalgebra::Point3;
use tokio::sync::{mpsc, watch, Notify};
use tracing::{info, warn};

/// Wait between attempts to open a sensor that failed.
const RETRY: Duration = Duration::from_secs(2);
/// Camera frames waiting for a LiDAR window.
const WAITING_FRAMES: usize = 8;

async fn stopped(shutdown: &mut watch::Receiver<bool>) {
    let _ = shutdown.wait_for(|stop| *stop).await;
}

/// A recording of the LiDAR's datagrams replayed instead of the network.
pub struct LidarRecording {
    path: PathBuf,
    /// In capture order.
    packets: Vec<TimedPacket>,
    looping: bool,
    /// How many times faster than recorded it is replayed.
    speed: f64,
}

/// A recording's own clock while it is replayed: the recorded time (since
/// the Unix epoch, as its camera's timestamps and the LiDAR's capture times
/// count) that a replay from `recorded` at `at`, `speed` times faster than
/// recorded, has reached. The pairing maps the LiDAR's sensor time onto it
/// and a replayed camera's frames carry their recorded times, so windows
/// pair with frames as recorded at any speed. On the host's clock they
/// would not, sped up: a window's time is mapped by when its last points
/// arrive, a frame's by when it is due, and at k times the pace a skew s
/// reads s/k + (1 − 1/k)·(the window's last point's time after its centre):
/// at 4×, pictures 34 ms before their 0.1 s windows' centres read 27–28 ms
/// after them (measured by the test below, its pairing wired so for the
/// measurement).
#[derive(Debug, Clone, Copy)]
struct RecordingClock {
    at: Instant,
    recorded: Duration,
    speed: f64,
}

impl RecordingClock {
    fn now(&self) -> SystemTime {
        SystemTime::UNIX_EPOCH + self.recorded + self.replayed()
    }

    /// The recorded time replayed since the first datagram.
    fn replayed(&self) -> Duration {
        self.at.elapsed().mul_f64(self.speed)
    }
}

impl LidarRecording {
    /// Reads `[lidar] replay` at start, and the timestamps of the camera
    /// frames recorded beside it: a recording that cannot be read, or a
    /// camera recording that could not be replayed in step with it, stops
    /// the daemon with its path, as a bad configuration does.
    pub fn load(config: &Config) -> Result<Option<Self>> {
        let Some(path) = config.lidar.replay.as_deref() else { return Ok(None) };
        let what = || format!("lidar.replay = {}", path.display());
        let bytes = std::fs::read(path).with_context(what)?;
        let (datagrams, _) = lcec_livox::capture::read_capture(&bytes).with_context(what)?;
        let mut packets: Vec<TimedPacket> =
            datagrams.into_iter().map(|d| TimedPacket { at_ns: d.capture_ns, payload: d.payload }).collect();
        anyhow::ensure!(!packets.is_empty(), "{}: the capture holds no UDP datagrams", what());
        packets.sort_by_key(|p| p.at_ns);
        let (looping, speed) = (config.lidar.replay_loop, config.lidar.replay_speed);
        let recording = Self { path: path.to_path_buf(), packets, looping, speed };
        let source = &config.camera.source;
        let dir =
            source.strip_prefix("dir:").with_context(|| format!("camera.source = {source}: not a dir: replay"))?;
        let camera = ReplaySource::open_dir(Path::new(dir), ReplayOptions::default())
            .with_context(|| format!("camera.source = {source}"))?;
        camera_in_step(camera.recorded_times(), recording.first(), recording.loop_span(), recording.looping)
            .map_err(|reason| anyhow::anyhow!("camera.source = {source}: {reason} ({})", what()))?;
        Ok(Some(recording))
    }

    /// Recorded time (capture clock) of the first datagram: where both replays start.
    fn first(&self) -> Duration {
        Duration::from_nanos(self.packets[0].at_ns)
    }

    /// What one pass of a looped replay adds to the recorded times.
    fn loop_span(&self) -> Duration {
        Duration::from_nanos(lidar_replay::loop_span_ns(&self.packets))
    }
}

/// Whether camera frames recorded at `frames` can be replayed in step with a
/// LiDAR recording of `span` from `first`: some must fall inside it (else
/// none would pair), and in a loop all of them (a pass repeats the LiDAR's
/// span, and a frame beyond it would be due after the next pass's first).
fn camera_in_step(frames: &[Duration], first: Duration, span: Duration, looping: bool) -> Result<(), String> {
    let inside = |t: &Duration| (first..first + span).contains(t);
    let seconds = |t: Duration| format!("{:.3} s", t.as_secs_f64());
    let lidar = format!("the LiDAR recording's {} to {}", seconds(first), seconds(first + span));
    match frames.iter().find(|t| !inside(t)) {
        None => Ok(()),
        Some(_) if !frames.iter().any(inside) => {
            let (a, b) = (frames[0], frames[frames.len() - 1]);
            Err(format!("its frames, recorded {} to {}, lie outside {lidar}: none would pair", seconds(a), seconds(b)))
        }
        Some(&outside) if looping => Err(format!(
            "a frame recorded at {} lies outside {lidar}, which a looped replay repeats: trim the camera's \
             recording to it, or replay once",
            seconds(outside)
        )),
        Some(_) => Ok(()),
    }
}

/// Runs the sensors and the pairing until shutdown; a replay that ends (not
/// looping) notifies `ended`: the LiDAR's at its last datagram, the camera's
/// once the LiDAR has passed its last frame.
pub async fn run(
    config: Config,
    recording: Option<LidarRecording>,
    pairs: Arc<ThinningQueue<Pair>>,
    telemetry: Arc<Telemetry>,
    first_pair: Arc<Notify>,
    ended: Arc<Notify>,
    shutdown: watch::Receiver<bool>,
) {
    let (lidar_tx, lidar_rx) = mpsc::channel(1024);
    let (camera_tx, camera_rx) = mpsc::channel(4);
    let (lidar, recording_clock, camera_replay) = match recording {
        Some(recording) => {
            let clock = RecordingClock { at: Instant::now(), recorded: recording.first(), speed: recording.speed };
            let loop_span = recording.looping.then(|| recording.loop_span());
            let camera_origin = ReplayOrigin { at: clock.at, recorded: clock.recorded, loop_span };
            let camera = CameraReplay { origin: camera_origin, speed: clock.speed };
            let origin = lidar_replay::Origin { at: clock.at.into(), recorded_ns: clock.recorded.as_nanos() as u64 };
            let replay = replay_lidar(recording, origin, lidar_tx, Arc::clone(&telemetry));
            (tokio::spawn(until_shutdown(replay, Arc::clone(&ended), shutdown.clone())), Some(clock), Some(camera))
        }
        None => {
            let live = lidar_loop(config.clone(), lidar_tx, Arc::clone(&telemetry), shutdown.clone());
            (tokio::spawn(live), None, None)
        }
    };
    let camera = tokio::spawn(camera_loop(
        config.camera.clone(),
        camera_replay,
        camera_tx,
        Arc::clone(&telemetry),
        shutdown.clone(),
    ));
    let inputs = Inputs { lidar: lidar_rx, camera: camera_rx, recording: recording_clock };
    if pairing(&config, inputs, pairs, telemetry, first_pair, shutdown).await == PairingEnd::CameraRecordingEnded {
        ended.notify_one();
    }
    let _ = tokio::join!(lidar, camera);
}

/// Runs `replay` until it stops or shutdown; one that stops because its
/// recording ended (`true`) notifies `ended`.
async fn until_shutdown(
    replay: impl std::future::Future<Output = bool>,
    ended: Arc<Notify>,
    mut shutdown: watch::Receiver<bool>,
) {
    tokio::select! {
        recording_ended = replay => if recording_ended { ended.notify_one() },
        () = stopped(&mut shutdown) => {}
    }
}

/// Replays the recording into the pairing, paced from `origin` at its
/// speed: `true` when the recording ended, `false` when the pairing stopped
/// taking it.
async fn replay_lidar(
    recording: LidarRecording,
    origin: lidar_replay::Origin,
    out: mpsc::Sender<DriverMessage>,
    telemetry: Arc<Telemetry>,
) -> bool {
    let (span_s, looping, speed) = (recording.loop_span().as_secs_f64(), recording.looping, recording.speed);
    let datagrams = recording.packets.len();
    info!(path = %recording.path.display(), datagrams, span_s, looping, speed, "lidar: replaying");
    let pace = lidar_replay::Pace::Recorded { speed, origin: Some(origin) };
    let options = lidar_replay::ReplayOptions { pace, looping };
    let (sent, errors) = lidar_replay::replay(&recording.packets, options, &out, &telemetry.lidar).await;
    if out.is_closed() {
        return false;
    }
    info!(sent, errors, "lidar: the recording ended");
    true
}

async fn lidar_loop(
    config: Config,
    out: mpsc::Sender<DriverMessage>,
    telemetry: Arc<Telemetry>,
    mut shutdown: watch::Receiver<bool>,
) {
    let (tap, writer) = match &config.lidar.record {
        None => (None, None),
        Some(path) => match lcec_livox::record::record_pcap(path) {
            Ok((tap, writer)) => {
                info!(path = %path.display(), "recording LiDAR traffic");
                (Some(tap), Some(writer))
            }
            Err(err) => {
                warn!("lidar.record = {}: {err}; not recording", path.display());
                (None, None)
            }
        },
    };
    loop {
        match run_lidar(&config, out.clone(), &telemetry, tap.clone(), shutdown.clone()).await {
            Ok(()) => break,
            Err(err) => {
                warn!("lidar: {err:#}; retrying in {RETRY:?}");
                telemetry.io().last_lidar_error = Some(format!("{err:#}"));
            }
        }
        tokio::select! {
            _ = tokio::time::sleep(RETRY) => {}
            _ = stopped(&mut shutdown) => break,
        }
    }
    if let (Some(tap), Some(writer)) = (tap, writer) {
        let dropped = tap.dropped();
        drop(tap);
        match tokio::task::spawn_blocking(move || writer.join()).await {
            Ok(Ok(Ok(written))) => info!(written, dropped, "LiDAR recording closed"),
            _ => warn!("the LiDAR recording did not close cleanly"),
        }
    }
}

/// Binds the configured sockets and runs the model's driver until shutdown.
async fn run_lidar(
    config: &Config,
    out: mpsc::Sender<DriverMessage>,
    telemetry: &Telemetry,
    tap: Option<lcec_livox::record::Tap>,
    shutdown: watch::Receiver<bool>,
) -> Result<()> {
    let lidar = &config.lidar;
    let counters = Arc::clone(&telemetry.lidar);
    match lidar.model {
        LidarModel::Mid70 => {
            let sockets = Sdk1Sockets::bind(lidar.host_ip, lidar.broadcast_port, lidar.command_port, lidar.data_port)
                .with_context(|| format!("binding lidar sockets on {}", lidar.host_ip))?;
            telemetry.io().granted_receive_buffer = sockets.granted_receive_buffer;
            let selector = match (&lidar.broadcast_code, lidar.ip) {
                (Some(code), _) => {
                    let mut bytes = [0u8; 16];
                    bytes[..code.len()].copy_from_slice(code.as_bytes());
                    LidarSelector::BroadcastCode(bytes)
                }
                (None, Some(ip)) => LidarSelector::Ip(ip.octets()),
                (None, None) => anyhow::bail!("lidar: name the Mid-70 by ip or broadcast_code"),
            };
            let session = SessionConfig {
                lidar_cmd_port: config.lidar_command_port(),
                ..SessionConfig::new(selector, lidar.host_ip.octets())
            };
            let session = sockets.configure(session)?;
            telemetry.io().last_lidar_error = None;
            info!(
                data_port = session.data_port,
                receive_buffer = sockets.granted_receive_buffer,
                "lidar: Mid-70 session started"
            );
            net::run_sdk1(sockets, session, out, counters, tap, shutdown).await?;
        }
        LidarModel::Mid360 => {
            let ip = lidar.ip.context("lidar.ip")?;
            let bind = |port: u16, buffer: usize| match lidar.multicast {
                Some(group) => net::bind_multicast(group, port, lidar.host_ip, buffer)
                    .with_context(|| format!("joining {group}:{port} on {}", lidar.host_ip)),
                None => net::bind_udp(SocketAddrV4::new(lidar.host_ip, port), buffer)
                    .with_context(|| format!("binding {}:{port}", lidar.host_ip)),
            };
            let (points, granted) = bind(lidar.data_port, net::RECEIVE_BUFFER)?;
            let (imu, _) = bind(lidar.imu_port, 1 << 20)?;
            telemetry.io().granted_receive_buffer = granted;
            if lidar.configure {
                let (command, _) = net::bind_udp(SocketAddrV4::new(lidar.host_ip, lidar.command_port), 1 << 16)?;
                let destinations = Sdk2Destinations {
                    host_ip: lidar.multicast.unwrap_or(lidar.host_ip),
                    push_port: command.local_addr()?.port(),
                    point_port: points.local_addr()?.port(),
                    imu_port: imu.local_addr()?.port(),
                };
                let target = SocketAddrV4::new(ip, config.lidar_command_port());
                tokio::spawn(async move {
                    match net::configure_sdk2(&command, target, destinations).await {
                        Ok(state) => info!(work_state = state, "lidar: Mid-360 {target} configured"),
                        // It may still stream to its stored destination; the data ages tell.
                        Err(err) => warn!("lidar: configuring the Mid-360 at {target}: {err}"),
                    }
                });
            }
            telemetry.io().last_lidar_error = None;
            info!(data_port = points.local_addr()?.port(), receive_buffer = granted, "lidar: receiving Mid-360 data");
            net::run_sdk2(points, imu, vec![ip], out, counters, tap, shutdown).await?;
        }
    }
    Ok(())
}

/// A camera recording replayed in step with the LiDAR's: from one origin,
/// at one speed.
#[derive(Debug, Clone, Copy)]
struct CameraReplay {
    origin: ReplayOrigin,
    speed: f64,
}

/// `replay`: where the LiDAR is replayed from a recording too.
fn camera_settings(camera: &CameraConfig, replay: Option<CameraReplay>) -> SourceSettings {
    SourceSettings {
        size: camera.size.map(|[w, h]| (w, h)),
        format: camera.format.as_deref().and_then(|f| f.parse().ok()),
        fps: camera.fps,
        exposure_us: camera.exposure_us,
        gain_db: camera.gain_db,
        #[cfg(feature = "genicam")]
        trigger: camera
            .trigger
            .as_deref()
            .and_then(|t| t.parse().ok())
            .unwrap_or(lcec_camera::genicam::Trigger::FreeRun),
        timeout: Duration::from_secs(2),
        // A replay stands in for a live camera next to live LiDAR data:
        // stamped on delivery. Next to the LiDAR's recording it keeps its
        // recorded times, which the pairing reads the replayed LiDAR's on.
        replay: ReplayOptions {
            pace: Pace::Recorded { speed: replay.map_or(1.0, |replay| replay.speed) },
            looping: camera.replay_loop,
            stamp: if replay.is_some() { Stamp::Recorded } else { Stamp::Arrival },
            fps: camera.fps.unwrap_or(10.0),
            origin: replay.map(|replay| replay.origin),
        },
    }
}

async fn camera_loop(
    camera: CameraConfig,
    replay: Option<CameraReplay>,
    out: mpsc::Sender<Frame>,
    telemetry: Arc<Telemetry>,
    mut shutdown: watch::Receiver<bool>,
) {
    let spec: SourceSpec = match camera.source.parse() {
        Ok(spec) => spec,
        Err(reason) => {
            telemetry.io().last_camera_error = Some(reason);
            return;
        }
    };
    let settings = camera_settings(&camera, replay);
    loop {
        let (spec, settings) = (spec.clone(), settings.clone());
        let opened = tokio::task::spawn_blocking(move || lcec_camera::spec::open(&spec, &settings)).await;
        match opened {
            Ok(Ok(source)) => {
                info!(camera = %camera.source, "camera opened");
                stream_camera(FrameStream::spawn(source, 4), &out, &telemetry, &mut shutdown).await;
                if *shutdown.borrow() {
                    return;
                }
                if replay.is_some() {
                    // In step with a LiDAR recording: its end is the recording's, not a fault to retry.
                    info!(camera = %camera.source, "camera: the recording ended");
                    return;
                }
                warn!(camera = %camera.source, "camera source ended; reopening");
                telemetry.io().last_camera_error = Some(format!("{}: source ended", camera.source));
            }
            Ok(Err(err)) => {
                telemetry.camera_errors.fetch_add(1, Ordering::Relaxed);
                warn!("{err}; retrying in {RETRY:?}");
                telemetry.io().last_camera_error = Some(err.to_string());
            }
            Err(join) => warn!("camera open task: {join}"),
        }
        tokio::select! {
            _ = tokio::time::sleep(RETRY) => {}
            _ = stopped(&mut shutdown) => return,
        }
    }
}

/// Forwards frames until the source ends or shutdown.
async fn stream_camera(
    mut stream: FrameStream,
    out: &mpsc::Sender<Frame>,
    telemetry: &Telemetry,
    shutdown: &mut watch::Receiver<bool>,
) {
    let mut overflowed = 0;
    loop {
        let item = tokio::select! {
            item = stream.next() => item,
            _ = stopped(shutdown) => return,
        };
        match item {
            Some(Ok(frame)) => {
                telemetry.camera_frames.fetch_add(1, Ordering::Relaxed);
                telemetry.camera_device_dropped.fetch_max(frame.dropped, Ordering::Relaxed);
                let now_overflowed = stream.overflowed();
                telemetry.camera_overflow.fetch_add(now_overflowed - overflowed, Ordering::Relaxed);
                overflowed = now_overflowed;
                {
                    let mut io = telemetry.io();
                    io.last_camera_frame = Some(Instant::now());
                    io.last_camera_error = None;
                }
                if out.try_send(frame).is_err() {
                    telemetry.camera_overflow.fetch_add(1, Ordering::Relaxed);
                }
            }
            // A replay's end, not an error; the end of the stream follows.
            Some(Err(CameraError::Ended { .. })) => {}
            Some(Err(err)) => {
                telemetry.camera_errors.fetch_add(1, Ordering::Relaxed);
                warn!("{err}");
                telemetry.io().last_camera_error = Some(err.to_string());
            }
            None => return,
        }
    }
}

/// A window's points, each with its time in seconds from `centre_ns` (the
/// window's centre, what the supervisor deskews from).
fn window_cloud(points: &PointBatch, centre_ns: u64) -> PointCloud {
    PointCloud {
        points: (0..points.len()).map(|i| Point3::new(points.x[i], points.y[i], points.z[i])).collect(),
        intensity: Some(points.reflectivity.iter().map(|&r| f32::from(r)).collect()),
        ring: None,
        time: Some(
            (0..points.len()).map(|i| (i128::from(points.time_ns(i)) - i128::from(centre_ns)) as f64 * 1e-9).collect(),
        ),
        tag: Some(points.tag.clone()),
    }
}

/// What the pairing reads.
struct Inputs {
    lidar: mpsc::Receiver<DriverMessage>,
    camera: mpsc::Receiver<Frame>,
    /// The clock of the recording both sensors are replayed from, which the
    /// pairing reads instead of the host's. Its camera's end is the
    /// recording's: the LiDAR's windows still pair with the frames it left
    /// waiting.
    recording: Option<RecordingClock>,
}

/// Why the pairing stopped.
#[derive(Debug, PartialEq, Eq)]
enum PairingEnd {
    Shutdown,
    /// A sensor task went away (the LiDAR's replay ended, or a camera source could not be parsed).
    InputClosed,
    /// The camera's recording ended, and the last frame it left has had every window it could pair with.
    CameraRecordingEnded,
}

/// Accumulates LiDAR windows, maps their sensor time onto the host clock (a
/// replay's: the recording's) and pairs them with camera frames; pairs go to
/// the core.
async fn pairing(
    config: &Config,
    inputs: Inputs,
    pairs: Arc<ThinningQueue<Pair>>,
    telemetry: Arc<Telemetry>,
    first_pair: Arc<Notify>,
    mut shutdown: watch::Receiver<bool>,
) -> PairingEnd {
    let Inputs { mut lidar, mut camera, recording } = inputs;
    let now = || recording.map_or_else(SystemTime::now, |clock| clock.now());
    let mut camera_ended = false;
    let mut accumulator = Accumulator::new((config.lidar.window_s * 1e9) as u64);
    // Sensor time of any base (free-running, PTP, GPS) onto the host clock; a jump of
    // more than a second (LiDAR restarted, time source changed) starts a new estimate.
    let mut clock = DeviceClockMap::new(Duration::from_secs(1));
    let mut sync = Synchroniser::new(Duration::from_secs_f64(config.sync.max_skew_ms / 1e3), WAITING_FRAMES);
    let mut announced = false;
    loop {
        tokio::select! {
            message = lidar.recv() => match message {
                Some(DriverMessage::Points(timed)) => {
                    {
                        let mut io = telemetry.io();
                        io.last_lidar_data = Some(Instant::now());
                        io.lidar_time_base = Some(format!("{:?}", timed.time.base));
                        io.replay = recording.map(|clock| ReplayGauge {
                            speed: clock.speed,
                            recorded_s: clock.replayed().as_secs_f64(),
                        });
                    }
                    if let Some(jump) = timed.jump {
                        warn!(?jump, base = ?timed.time.base, "lidar sensor clock jumped");
                    }
                    let batch = timed.points;
                    // Windows this batch closes hold earlier data: map them before the
                    // batch updates the clock (it may be the first after a time jump).
                    for (window, end) in accumulator.push(&batch) {
                        if let Some(pair) = pair_window(window, end, &clock, &mut sync, &telemetry) {
                            // Dropped pairs are counted by the queue; the core reports them.
                            pairs.push(pair);
                            if !announced {
                                announced = true;
                                first_pair.notify_one();
                            }
                        }
                    }
                    if let Some(last) = batch.last_time_ns() {
                        clock.capture_time(Duration::from_nanos(last), now());
                    }
                    if camera_ended && sync.waiting() == 0 {
                        info!("camera: its recording's last frame has had its windows; ending the replay");
                        return PairingEnd::CameraRecordingEnded;
                    }
                }
                Some(DriverMessage::Imu(_)) => {}
                Some(DriverMessage::Event(event)) => info!(?event, "lidar"),
                Some(DriverMessage::State(state)) => info!(?state, "lidar session"),
                None => return PairingEnd::InputClosed,
            },
            frame = camera.recv(), if !camera_ended => match frame {
                Some(frame) => sync.push_frame(frame.time.capture, frame),
                None if recording.is_some() => camera_ended = true,
                None => return PairingEnd::InputClosed,
            },
            _ = stopped(&mut shutdown) => return PairingEnd::Shutdown,
        }
    }
}

fn pair_window(
    window: Window,
    end: WindowEnd,
    clock: &DeviceClockMap,
    sync: &mut Synchroniser<Frame>,
    telemetry: &Telemetry,
) -> Option<Pair> {
    telemetry.lidar_windows.fetch_add(1, Ordering::Relaxed);
    if end != WindowEnd::Full {
        telemetry.lidar_time_jumps.fetch_add(1, Ordering::Relaxed);
        warn!(?end, "lidar sensor time jumped; window closed early");
    }
    let centre_ns = window.start_ns / 2 + window.end_ns / 2;
    let centre = clock.to_wall(Duration::from_nanos(centre_ns))?;
    let paired = sync.pair(centre);
    let mut io = telemetry.io();
    io.sync = sync.counts();
    let paired = paired?;
    io.last_skew_s = paired.skew_s;
    drop(io);
    Some(Pair {
        cloud: window_cloud(&window.points, centre_ns),
        image: paired.frame.image,
        sensor_time_ns: centre_ns,
        skew_s: paired.skew_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::RgbImage;
    use lcec_livox::sdk1;

    fn at(ms: u64) -> Duration {
        Duration::from_millis(1_800_000_000_000 + ms)
    }

    /// The recording's capture clock (ns since the Unix epoch) where the
    /// LiDAR's free-running sensor clock reads 0.
    const SENSOR_ZERO_NS: u64 = 1_800_000_000_000_000_000;
    /// Each picture's time before its window's centre (s).
    const PICTURE_BEFORE_S: f64 = 0.034;

    /// 1.5 s of a Mid-70's SDK1 packets (96 points 10 µs apart, each packet
    /// captured as its last point is taken) and, beside them, a camera
    /// directory of ten-a-second frames PICTURE_BEFORE_S before the centres
    /// of the 0.1 s windows the points fall into.
    fn recorded_drive(dir: &Path) -> Vec<TimedPacket> {
        let returns: Vec<sdk1::RawReturn> = (0..96)
            .map(|i| sdk1::RawReturn { xyz_mm: [5000, i * 10, 0], reflectivity: 40, ..Default::default() })
            .collect();
        let packets = (0..1560u64)
            .map(|k| {
                let mut payload = Vec::new();
                sdk1::encode_points(&sdk1::PointHeader::extended_cartesian(k * 960_000), &returns, &[], &mut payload);
                TimedPacket { at_ns: SENSOR_ZERO_NS + k * 960_000 + 950_000, payload }
            })
            .collect();
        let mut listing = String::new();
        for j in 0..15 {
            let name = format!("{j:06}.png");
            RgbImage::new(4, 4).save(dir.join(&name)).unwrap();
            let seconds = SENSOR_ZERO_NS as f64 * 1e-9 + 0.05 + 0.1 * f64::from(j) - PICTURE_BEFORE_S;
            listing.push_str(&format!("{name} {seconds:.6}\n"));
        }
        std::fs::write(dir.join("timestamps.txt"), listing).unwrap();
        packets
    }

    /// Replays [`recorded_drive`] at `speed` through the sensors and the
    /// pairing; the pairs, how long the replay took, and what health last
    /// said of it.
    fn replayed(speed: f64) -> (Vec<Pair>, Duration, Option<ReplayGauge>) {
        let dir = tempfile::tempdir().unwrap();
        let packets = recorded_drive(dir.path());
        let text = format!(
            "[lidar]\nmodel = \"mid70\"\nreplay = \"drive.pcap\"\nreplay_speed = {speed}\n\n\
             [camera]\nsource = \"dir:{}\"\nintrinsics = \"camera.yaml\"\n\n\
             [extrinsic]\ninitial = \"extrinsic.json\"\n\n[state]\ndir = \"state\"\n",
            dir.path().display()
        );
        let config = Config::parse(&text).unwrap();
        let recording = LidarRecording { path: "drive.pcap".into(), packets, looping: false, speed };
        let pairs = Arc::new(ThinningQueue::new(64));
        let telemetry = Arc::new(Telemetry::new(Arc::default()));
        let (_stop, shutdown) = watch::channel(false);
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let started = Instant::now();
        let (output, ended) = (Arc::clone(&pairs), Arc::default());
        runtime.block_on(run(config, Some(recording), output, Arc::clone(&telemetry), Arc::default(), ended, shutdown));
        let took = started.elapsed();
        let replay = telemetry.io().replay;
        (std::iter::from_fn(|| pairs.pop_timeout(Duration::ZERO)).collect(), took, replay)
    }

    #[test]
    fn a_replay_sped_up_pairs_its_windows_with_their_frames_as_recorded() {
        for speed in [1.0, 4.0] {
            let (pairs, took, replay) = replayed(speed);
            // Fourteen windows close (the fifteenth is left open), each paired.
            assert_eq!(pairs.len(), 14, "at {speed}×");
            for pair in &pairs {
                let centre_s = (pair.sensor_time_ns as f64) * 1e-9;
                let picture_s = 0.05 + ((centre_s - 0.05) / 0.1).round() * 0.1 - PICTURE_BEFORE_S;
                // Read on the host's clock, at 4× the skews were +27 to +28 ms.
                let off_ms = (pair.skew_s - (picture_s - centre_s)) * 1e3;
                assert!(off_ms.abs() < 3.0, "at {speed}×: a pair at {centre_s:.3} s is skewed {off_ms:.1} ms off");
            }
            assert!(took.as_secs_f64() < 1.5 / speed + 0.5, "1.5 s replayed at {speed}× took {took:?}");
            // Health says so, at the last datagram 1.497 s into the recording.
            let replay = replay.unwrap_or_else(|| panic!("at {speed}×: no replay on health"));
            assert_eq!(replay.speed, speed);
            assert!((1.49..1.5 + 0.01 * speed).contains(&replay.recorded_s), "at {speed}×: {replay:?}");
        }
    }

    #[test]
    fn a_camera_recording_must_overlap_the_lidars_and_lie_inside_it_to_loop() {
        let span = Duration::from_millis(4800);
        let frames: Vec<Duration> = (0..48).map(|k| at(50 + 100 * k)).collect();
        assert_eq!(camera_in_step(&frames, at(0), span, true), Ok(()));
        // Shorter, or running on past the LiDAR's end: once is fine, a loop is not.
        assert_eq!(camera_in_step(&frames[..20], at(0), span, true), Ok(()));
        let longer: Vec<Duration> = (0..60).map(|k| at(50 + 100 * k)).collect();
        assert_eq!(camera_in_step(&longer, at(0), span, false), Ok(()));
        let err = camera_in_step(&longer, at(0), span, true).unwrap_err();
        assert!(err.starts_with("a frame recorded at 1800000004.850 s lies outside the LiDAR recording's"), "{err}");
        // Recorded on another clock, or another day: nothing would pair.
        let elsewhere: Vec<Duration> = frames.iter().map(|t| *t + Duration::from_secs(3600)).collect();
        let err = camera_in_step(&elsewhere, at(0), span, false).unwrap_err();
        assert!(err.contains("recorded 1800003600.050 s to 1800003604.750 s, lie outside"), "{err}");
        assert!(err.ends_with("1800000000.000 s to 1800000004.800 s: none would pair"), "{err}");
    }
}
