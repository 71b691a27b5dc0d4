//! End-to-end tests of `lcecd` on loopback: the Livox emulator (`lcec livox
//! emulate`, real SDK1/SDK2 bytes over UDP) and a replay camera of the same
//! synthetic scene feed the real daemon — or, for a rig on the move, a
//! recording of a simulated drive (`lcec sim --recording`) replayed by the
//! daemon itself; the test subscribes over real iceoryx2 shared memory,
//! reads `/healthz` over TCP and systemd's notify protocol on a Unix
//! datagram socket of its own.
//!
//! The scenarios share two cores, so they run one at a time.

use std::cell::{Cell, RefCell};
use std::io::Read;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use lcec::daemon::queue::PAIR_BACKLOG;
use lcec::geometry::Extrinsic;
use lcec::io::extrinsic::{read_extrinsic_json, write_extrinsic_json};
use lcec::metrics::{extrinsic_errors, perturb_in_lidar_frame};
use lcec::publish::{EventKind, ExtrinsicMessage, ExtrinsicSubscriber, Origin};

mod common;
use common::{emulator_port, free_tcp_port, free_udp_port, http, Process};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

const SEED: u64 = 3;
const LIVE_TOKEN: &str = "live-token-123";

/// Where a rig's sensor data comes from.
#[derive(Clone, Copy, PartialEq)]
enum Sensors {
    /// A standing rig: the emulated LiDAR and a looped camera image of one frame.
    Emulated,
    /// A rig driving 3 m forward and back every 4.8 s, weaving 0.1 m to the
    /// side (headings to ±12°, turning at up to 49°/s), replayed from a
    /// recording (looped or not) at `speed` times its pace.
    Recorded { looping: bool, speed: f64 },
}

/// A rig: a simulated frame (camera image, intrinsics, truth), ports and a configuration.
struct Rig {
    dir: tempfile::TempDir,
    truth: Extrinsic,
    model: &'static str,
    sensors: Cell<Sensors>,
    broadcast_port: u16,
    /// The emulated LiDAR's command port: 0 until its first start announces the
    /// port it bound, the same port on a restart.
    lidar_port: Cell<u16>,
    data_port: u16,
    health_port: u16,
    service: String,
    recalibrate: Cell<bool>,
    /// The `[monitor]` lines of the last [`Rig::write_config`].
    extra: RefCell<String>,
}

impl Rig {
    fn new(model: &'static str, initial: impl Fn(&Extrinsic) -> Extrinsic) -> Self {
        Self::with(model, Sensors::Emulated, initial)
    }

    fn with(model: &'static str, sensors: Sensors, initial: impl Fn(&Extrinsic) -> Extrinsic) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let frame = dir.path().join("frame");
        let sim = match sensors {
            Sensors::Emulated => vec!["--seconds", "0.2"],
            Sensors::Recorded { .. } => vec!["--recording", "--shuttle", "3", "--weave", "0.1", "--lidar", model],
        };
        let status = Command::new(env!("CARGO_BIN_EXE_lcec"))
            .args(["sim", "--seed", &SEED.to_string()])
            .args(sim)
            .arg(&frame)
            .stdout(Stdio::null())
            .status()
            .unwrap();
        assert!(status.success());
        if sensors == Sensors::Emulated {
            std::fs::remove_file(frame.join("cloud.pcd")).unwrap();
        }
        let truth = read_extrinsic_json(&frame.join("extrinsic_gt.json")).unwrap();
        write_extrinsic_json(&dir.path().join("initial.json"), &initial(&truth), None).unwrap();
        let service = format!("lcec/test-{}-{}", std::process::id(), free_udp_port());
        let rig = Self {
            dir,
            truth,
            model,
            sensors: Cell::new(sensors),
            broadcast_port: free_udp_port(),
            lidar_port: Cell::new(0),
            data_port: free_udp_port(),
            health_port: free_tcp_port(),
            service,
            recalibrate: Cell::new(true),
            extra: RefCell::new(String::new()),
        };
        rig.write_config("");
        rig
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Writes `lcecd.toml`; `extra` lines land in its last table, `[monitor]`.
    fn write_config(&self, extra: &str) {
        extra.clone_into(&mut self.extra.borrow_mut());
        self.save_config();
    }

    /// Writes `lcecd.toml` from the rig's current settings.
    fn save_config(&self) {
        let (lidar_port, extra) = (self.lidar_port.get(), self.extra.borrow());
        let sensors = match (self.sensors.get(), self.model) {
            (Sensors::Emulated, model) => {
                let lidar = match model {
                    "mid70" => format!("broadcast_port = {}\nlidar_command_port = {lidar_port}", self.broadcast_port),
                    _ => format!("data_port = {}\nlidar_command_port = {lidar_port}", self.data_port),
                };
                format!(
                    r#"[lidar]
model = "{model}"
host_ip = "127.0.0.1"
ip = "127.0.0.1"
{lidar}

[camera]
source = "dir:frame"
intrinsics = "frame/camera.yaml"
fps = 10.0
replay_loop = true"#
                )
            }
            (Sensors::Recorded { looping, speed }, model) => format!(
                r#"[lidar]
model = "{model}"
replay = "frame/lidar.pcap"
replay_loop = {looping}
replay_speed = {speed}

[camera]
source = "dir:frame/camera"
intrinsics = "frame/camera.yaml"
replay_loop = {looping}"#
            ),
        };
        // The emulator and the camera loop one scene, as a fixed installation sees
        // it; the recorded rig drives a 3 m stretch, seen anew every 0.3 m.
        let monitor = match self.sensors.get() {
            Sensors::Emulated => "fixed_scene = true",
            Sensors::Recorded { .. } => "sighting_distance_m = 0.3\nlearn_frames = 20",
        };
        let config = format!(
            r#"
{sensors}

[extrinsic]
initial = "initial.json"

[recalibration]
retry_after_s = 5.0
enabled = {recalibrate}

[publish]
service = "{service}"
heartbeat_s = 0.5

[state]
dir = "state"

[health]
bind = "127.0.0.1:{health}"
token = "{LIVE_TOKEN}"

[systemd]
ready_timeout_s = 20.0

[monitor]
{monitor}
{extra}
"#,
            service = self.service,
            health = self.health_port,
            recalibrate = self.recalibrate.get(),
        );
        std::fs::write(self.path("lcecd.toml"), config).unwrap();
    }

    /// Starts the emulated LiDAR and returns once it is on the network: its first
    /// start binds a free port and the configuration is written with the port it
    /// announces (no port is reserved and released for it); a restart binds that
    /// port again. Its stderr goes to `emulator.log`, which failures show.
    fn emulator(&self) -> Process {
        // A Mid-360's "broadcast" is its stored destination, which the daemon re-points.
        let destination = if self.model == "mid70" { self.broadcast_port } else { free_udp_port() };
        let log = std::fs::OpenOptions::new().create(true).append(true).open(self.path("emulator.log")).unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_lcec"))
            .args(["livox", "emulate", "--model", self.model, "--scene", &SEED.to_string()])
            .args(["--bind", &format!("127.0.0.1:{}", self.lidar_port.get())])
            .args(["--broadcast", &format!("127.0.0.1:{destination}")])
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .unwrap();
        let mut emulator = Process(child);
        let port = emulator_port(&mut emulator.0, Duration::from_secs(30))
            .unwrap_or_else(|why| panic!("{why}\n{}", self.emulator_log()));
        match self.lidar_port.replace(port) {
            0 => self.save_config(),
            before => assert_eq!(before, port, "the restarted emulator bound another port"),
        }
        emulator
    }

    fn emulator_log(&self) -> String {
        std::fs::read_to_string(self.path("emulator.log")).unwrap_or_default()
    }

    /// Starts the daemon with a notify socket of its own; returns it and the socket.
    fn daemon(&self) -> (Process, UnixDatagram) {
        let socket_path = self.path(&format!("notify-{}", free_udp_port()));
        let notify = UnixDatagram::bind(&socket_path).unwrap();
        notify.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        let log = std::fs::OpenOptions::new().create(true).append(true).open(self.path("lcecd.log")).unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_lcecd"))
            .arg("--config")
            .arg(self.path("lcecd.toml"))
            .env("NOTIFY_SOCKET", &socket_path)
            .env("WATCHDOG_USEC", "2000000")
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap();
        (Process(child), notify)
    }

    /// The daemon's log, then the emulator's.
    fn log(&self) -> String {
        let daemon = std::fs::read_to_string(self.path("lcecd.log")).unwrap_or_default();
        format!("{daemon}\n-- emulator --\n{}", self.emulator_log())
    }

    fn health(&self) -> (u16, serde_json::Value) {
        let (code, body) = http_get(self.health_port, "/healthz");
        (code, serde_json::from_str(&body).unwrap())
    }
}

fn http_get(port: u16, path: &str) -> (u16, String) {
    let (code, body) = http(port, "GET", path, None, &[]);
    (code, String::from_utf8_lossy(&body).into_owned())
}

/// Waits for `READY=1` on the notify socket; returns the other notifications seen.
fn wait_ready(notify: &UnixDatagram, rig: &Rig, within: Duration) -> Vec<String> {
    let deadline = Instant::now() + within;
    let mut seen = Vec::new();
    let mut buf = [0u8; 4096];
    while Instant::now() < deadline {
        if let Ok(n) = notify.recv(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]).into_owned();
            let ready = text.lines().any(|l| l == "READY=1");
            seen.push(text);
            if ready {
                return seen;
            }
        }
    }
    panic!("no READY=1 within {within:?}; saw {seen:?}\n{}", rig.log());
}

/// Messages and events received until `until` says stop or `within` passes.
struct Watch {
    subscriber: ExtrinsicSubscriber,
    messages: Vec<ExtrinsicMessage>,
    events: Vec<(EventKind, String)>,
}

impl Watch {
    fn new(service: &str) -> Self {
        Self { subscriber: ExtrinsicSubscriber::new(service).unwrap(), messages: Vec::new(), events: Vec::new() }
    }

    fn poll(&mut self) {
        while let Some(m) = self.subscriber.receive().unwrap() {
            self.messages.push(m);
        }
        while let Some(e) = self.subscriber.receive_event().unwrap() {
            let detail = e.to_json()["detail"].as_str().unwrap_or_default().to_string();
            self.events.push((e.kind().unwrap(), detail));
        }
    }

    fn until(&mut self, within: Duration, mut done: impl FnMut(&Self) -> bool) -> Option<Duration> {
        let started = Instant::now();
        while started.elapsed() < within {
            self.poll();
            if done(self) {
                return Some(started.elapsed());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }

    fn has_event(&self, kind: EventKind) -> bool {
        self.events.iter().any(|(k, _)| *k == kind)
    }
}

fn close_to(a: &Extrinsic, b: &Extrinsic) -> bool {
    let e = extrinsic_errors(a, b);
    e.e_r_deg < 1e-6 && e.e_t_m < 1e-6
}

#[test]
fn a_drifted_extrinsic_is_detected_recalibrated_published_and_restored_after_sigkill() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // 1.5° and 10 cm off, about all axes.
    let drift = |t: &Extrinsic| perturb_in_lidar_frame(t, [1.0, -0.8, 0.75], [0.06, -0.06, 0.05]);
    let rig = Rig::new("mid70", drift);
    let initial = drift(&rig.truth);
    let off = extrinsic_errors(&initial, &rig.truth);
    assert!((off.e_r_deg - 1.5).abs() < 0.1 && (off.e_t_m - 0.1).abs() < 0.01, "{off:?}");
    let _emulator = rig.emulator();
    let (daemon, notify) = rig.daemon();
    wait_ready(&notify, &rig, Duration::from_secs(30));

    let mut watch = Watch::new(&rig.service);
    let first = watch.until(Duration::from_secs(2), |w| !w.messages.is_empty());
    assert!(first.is_some(), "no extrinsic within 2 s of READY\n{}", rig.log());
    let message = watch.messages[0];
    assert_eq!(message.origin(), Some(Origin::Config));
    assert!(close_to(&message.extrinsic(), &initial));
    // The state directory cannot be written (as when the disk is full): a file stands
    // where it was, so every write fails.
    let state = rig.path("state");
    std::fs::remove_dir_all(&state).unwrap();
    std::fs::write(&state, "not a directory").unwrap();

    let corrected =
        watch.until(Duration::from_secs(60), |w| w.messages.iter().any(|m| m.origin() == Some(Origin::Auto)));
    assert!(corrected.is_some(), "no corrected extrinsic within 60 s; events {:?}\n{}", watch.events, rig.log());
    let accepted = *watch.messages.iter().find(|m| m.origin() == Some(Origin::Auto)).unwrap();
    let error = extrinsic_errors(&accepted.extrinsic(), &rig.truth);
    assert!(error.e_r_deg <= 0.3 && error.e_t_m <= 0.05, "corrected extrinsic is off by {error:?}");
    for kind in [EventKind::DriftDetected, EventKind::RecalibrationStarted, EventKind::RecalibrationAccepted] {
        assert!(watch.has_event(kind), "no {kind:?} in {:?}", watch.events);
    }
    // The accepted extrinsic is served although it could not be saved; the fault says so.
    let (code, health) = rig.health();
    assert_eq!((code, &health["origin"]), (503, &serde_json::json!("auto")), "{health}");
    assert!(health["faults"]["state"].as_str().unwrap().contains("state"), "{health}");
    assert!(watch.events.iter().any(|(k, d)| *k == EventKind::Fault && d.starts_with("state:")), "{:?}", watch.events);
    // Space again: the next heartbeat's retry writes the extrinsic and the history.
    std::fs::remove_file(&state).unwrap();
    std::fs::create_dir(&state).unwrap();
    let recovered = watch
        .until(Duration::from_secs(5), |w| w.events.iter().any(|(k, d)| *k == EventKind::Recovered && d == "state"));
    assert!(recovered.is_some(), "{:?}\n{}", watch.events, rig.log());
    let saved = read_extrinsic_json(&rig.path("state/extrinsic.json")).unwrap();
    assert!(close_to(&saved, &accepted.extrinsic()));
    let history = std::fs::read_to_string(rig.path("state/history.jsonl")).unwrap();
    assert!(history.lines().any(|l| l.contains("\"decision\":\"accepted\"")), "{history}");
    let (code, health) = rig.health();
    assert_eq!((code, &health["origin"]), (200, &serde_json::json!("auto")), "{health}");

    // SIGKILL (no chance to clean up), then restart: the accepted extrinsic is restored.
    drop(daemon);
    let (_daemon, notify) = rig.daemon();
    wait_ready(&notify, &rig, Duration::from_secs(30));
    let mut watch = Watch::new(&rig.service);
    watch.until(Duration::from_secs(2), |w| !w.messages.is_empty());
    let restored = watch.messages.first().expect("no message after the restart");
    assert_eq!(restored.origin(), Some(Origin::Restored));
    assert!(close_to(&restored.extrinsic(), &accepted.extrinsic()));
}

#[test]
fn a_correct_extrinsic_is_left_alone_and_an_outage_is_reported_and_recovered() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let rig = Rig::new("mid70", |t| *t);
    let emulator = rig.emulator();
    let (_daemon, notify) = rig.daemon();
    let notifications = wait_ready(&notify, &rig, Duration::from_secs(30));
    assert!(notifications.iter().all(|n| !n.contains("WATCHDOG=1")), "watchdog before READY: {notifications:?}");
    let mut watch = Watch::new(&rig.service);

    // Unperturbed data: heartbeats only, never a recalibration.
    watch.until(Duration::from_secs(30), |_| false);
    assert!(watch.messages.len() >= 30, "{} heartbeats in 30 s", watch.messages.len());
    assert!(watch.messages.iter().all(|m| m.origin() == Some(Origin::Config) && close_to(&m.extrinsic(), &rig.truth)));
    assert!(watch.events.is_empty(), "events on a correct extrinsic: {:?}", watch.events);
    let (code, health) = rig.health();
    assert_eq!((code, health["status"].as_str()), (200, Some("ok")), "{health}");
    assert_eq!(health["state"], "ok", "{health}");
    assert_eq!(health["lidar_time_base"], "NoSync", "the emulator's clock is free-running: {health}");
    let mut pings = 0;
    let mut buf = [0u8; 4096];
    while let Ok(n) = notify.recv(&mut buf) {
        pings += usize::from(String::from_utf8_lossy(&buf[..n]).contains("WATCHDOG=1"));
    }
    assert!(pings >= 10, "{pings} watchdog pings in 30 s at WatchdogSec=2");

    // The LiDAR goes away for 5 s: a fault on health and events; then it returns.
    drop(emulator);
    let faulted = watch.until(Duration::from_secs(5), |w| w.has_event(EventKind::Fault));
    assert!(faulted.is_some(), "no fault event; {:?}\n{}", watch.events, rig.log());
    let (code, health) = rig.health();
    assert_eq!(code, 503, "{health}");
    assert!(health["faults"]["lidar"].as_str().unwrap().contains("no LiDAR data"), "{health}");
    std::thread::sleep(Duration::from_secs(5).saturating_sub(faulted.unwrap()));
    let _emulator = rig.emulator();
    let recovered = watch.until(Duration::from_secs(15), |w| w.has_event(EventKind::Recovered));
    assert!(recovered.is_some(), "no recovery; {:?}\n{}", watch.events, rig.log());
    let pairs_before = rig.health().1["sync"]["pairs"].as_u64().unwrap();
    std::thread::sleep(Duration::from_secs(2));
    let (code, health) = rig.health();
    assert_eq!(code, 200, "{health}");
    assert!(health["sync"]["pairs"].as_u64().unwrap() > pairs_before, "pairs stopped after the restart: {health}");
    // Heartbeats kept coming through the outage, with the same extrinsic.
    assert!(watch.messages.iter().all(|m| close_to(&m.extrinsic(), &rig.truth)));

    // The camera goes away (its images vanish, as a device node does when unplugged).
    let (image, hidden) = (rig.path("frame/image.png"), rig.path("image.png.away"));
    std::fs::rename(&image, &hidden).unwrap();
    let faulted = watch.until(Duration::from_secs(6), |w| {
        w.events.iter().any(|(k, d)| *k == EventKind::Fault && d.starts_with("camera:"))
    });
    assert!(faulted.is_some(), "no camera fault; {:?}\n{}", watch.events, rig.log());
    assert_eq!(rig.health().0, 503);
    std::fs::rename(&hidden, &image).unwrap();
    let recovered = watch
        .until(Duration::from_secs(10), |w| w.events.iter().any(|(k, d)| *k == EventKind::Recovered && d == "camera"));
    assert!(recovered.is_some(), "no camera recovery; {:?}\n{}", watch.events, rig.log());

    // A subscriber process that dies without cleaning up: the daemon goes on publishing
    // and removes what the dead process left in the service.
    let mut subscriber = Command::new(env!("CARGO_BIN_EXE_lcec"))
        .args(["watch", "--service", &rig.service])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = [0u8; 64];
    subscriber.stdout.as_mut().unwrap().read_exact(&mut line).unwrap();
    subscriber.kill().unwrap();
    subscriber.wait().unwrap();
    let received = watch.messages.len();
    watch.until(Duration::from_secs(3), |_| false);
    assert!(watch.messages.len() > received, "publishing stopped after a subscriber crashed");
    let dead = dead_iceoryx2_nodes();
    assert_eq!(dead, 0, "{dead} dead iceoryx2 nodes left after 3 s of heartbeats");
    let late = Watch::new(&rig.service).until(Duration::from_secs(2), |w| !w.messages.is_empty());
    assert!(late.is_some(), "a new subscriber gets nothing after the crash");
}

fn dead_iceoryx2_nodes() -> usize {
    use iceoryx2::prelude::*;
    let mut dead = 0;
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        if matches!(state, NodeState::Dead(_)) {
            dead += 1;
        }
        CallbackProgression::Continue
    })
    .unwrap();
    dead
}

#[test]
fn a_drifted_extrinsic_is_recalibrated_while_the_rig_drives_and_a_replay_ends_the_daemon() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let drift = |t: &Extrinsic| perturb_in_lidar_frame(t, [1.0, -0.8, 0.75], [0.06, -0.06, 0.05]);
    let rig = Rig::with("mid70", Sensors::Recorded { looping: true, speed: 1.0 }, drift);
    let (daemon, notify) = rig.daemon();
    wait_ready(&notify, &rig, Duration::from_secs(30));

    // The daemon follows the weaving rig (up to 1.96 m/s mid-way, at rest at
    // either end, its pictures 32–36 ms before the windows' centres),
    // detects the drift, and recalibrates from windows taken while it drives.
    let mut watch = Watch::new(&rig.service);
    let (mut fastest, mut last_health) = (0.0f64, Instant::now());
    let corrected = watch.until(Duration::from_secs(90), |w| {
        if last_health.elapsed() > Duration::from_millis(300) {
            last_health = Instant::now();
            fastest = fastest.max(rig.health().1["odometry"]["speed_mps"].as_f64().unwrap_or(0.0));
        }
        w.messages.iter().any(|m| m.origin() == Some(Origin::Auto))
    });
    assert!(corrected.is_some(), "no corrected extrinsic within 90 s; events {:?}\n{}", watch.events, rig.log());
    let accepted = *watch.messages.iter().find(|m| m.origin() == Some(Origin::Auto)).unwrap();
    let error = extrinsic_errors(&accepted.extrinsic(), &rig.truth);
    assert!(error.e_r_deg <= 0.3 && error.e_t_m <= 0.05, "corrected extrinsic is off by {error:?}\n{}", rig.log());
    for kind in [EventKind::DriftDetected, EventKind::RecalibrationStarted, EventKind::RecalibrationAccepted] {
        assert!(watch.has_event(kind), "no {kind:?} in {:?}", watch.events);
    }
    // Every pair the core took (those it fell behind on are dropped and counted) was followed.
    let (_, live) = http_get(rig.health_port, "/api/live");
    let live: serde_json::Value = serde_json::from_str(&live).unwrap();
    let (odometry, pairs) = (&live["odometry"], live["sync"]["pairs"].as_u64().unwrap());
    let dropped = live["counters"]["pairs_dropped"].as_u64().unwrap();
    let in_a_row = live["counters"]["pairs_dropped_in_a_row_max"].as_u64().unwrap();
    assert!(in_a_row <= dropped, "{live}");
    assert!(live["counters"]["pairs_waiting"].as_u64().unwrap() <= PAIR_BACKLOG as u64, "{live}");
    assert_eq!(odometry["failed"], 0, "{live}");
    // Up to PAIR_BACKLOG + 1 pairs are not yet followed: those waiting in the queue, one in hand.
    let not_yet = PAIR_BACKLOG as u64 + 1;
    assert!(odometry["registered"].as_u64().unwrap() + dropped + not_yet >= pairs, "every pair followed: {live}");
    // A gap bridged is a pair registered after pairs the core dropped or
    // windows left without a frame (none lost, above).
    let unpaired = live["sync"]["unpaired_windows"].as_u64().unwrap();
    assert!(odometry["across_gaps"].as_u64().unwrap() <= dropped + unpaired, "{live}");
    assert!((1.5..2.2).contains(&fastest), "fastest speed on health {fastest} m/s, the drive's 1.96 m/s");
    assert_eq!(live["replay"]["speed"], 1.0, "a replay at the recorded pace: {live}");
    drop(daemon);

    // Not looping, the replay ends after its 4.8 s, and the daemon with it:
    // at four times the pace, 1.2 s (READY comes at the first pair, 0.1 s in).
    rig.sensors.set(Sensors::Recorded { looping: false, speed: 4.0 });
    rig.save_config();
    let took = replay_once(&rig);
    assert!(took < Duration::from_secs(3), "4.8 s replayed at 4× ended {took:?} after READY\n{}", rig.log());
    let log = rig.log();
    assert!(log.contains("lidar: the recording ended") && log.contains("the recording ended; stopping"), "{log}");

    // A camera recording that ends first (its frames of the first 2 s kept)
    // ends the replay once the LiDAR has passed its last frame (at 4× too).
    for k in 20..48 {
        std::fs::remove_file(rig.path(&format!("frame/camera/{k:06}.jpg"))).unwrap();
    }
    let daemon_log = || std::fs::read_to_string(rig.path("lcecd.log")).unwrap();
    let before = daemon_log().len();
    replay_once(&rig);
    let log = &daemon_log()[before..];
    assert!(log.contains("camera: its recording's last frame has had its windows"), "{log}");
    assert!(!log.contains("lidar: the recording ended") && log.contains("the recording ended; stopping"), "{log}");
}

/// Runs the daemon on the rig's recording, not looped, until it ends by
/// itself (exit 0); how long after READY.
fn replay_once(rig: &Rig) -> Duration {
    let (mut daemon, notify) = rig.daemon();
    wait_ready(&notify, rig, Duration::from_secs(30));
    let started = Instant::now();
    let status = loop {
        if let Some(status) = daemon.0.try_wait().unwrap() {
            break status;
        }
        assert!(started.elapsed() < Duration::from_secs(20), "still running 20 s after READY\n{}", rig.log());
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(status.success(), "{status}\n{}", rig.log());
    started.elapsed()
}

#[test]
fn a_mid360_is_configured_and_monitored() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let drift = |t: &Extrinsic| perturb_in_lidar_frame(t, [1.0, -0.8, 0.75], [0.06, -0.06, 0.05]);
    let rig = Rig::new("mid360", drift);
    rig.recalibrate.set(false);
    rig.write_config("");
    let _emulator = rig.emulator();
    let (_daemon, notify) = rig.daemon();
    let notifications = wait_ready(&notify, &rig, Duration::from_secs(30));
    assert!(notifications.iter().any(|n| n.contains("first synchronised pair")), "{notifications:?}\n{}", rig.log());
    let mut watch = Watch::new(&rig.service);
    watch.until(Duration::from_secs(8), |_| false);
    assert!(!watch.messages.is_empty());
    let (_, metrics) = http_get(rig.health_port, "/metrics");
    let value = |name: &str| {
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(name).and_then(|v| v.trim().parse::<f64>().ok()))
            .unwrap_or_else(|| panic!("{name} missing in\n{metrics}"))
    };
    assert!(value("lcecd_lidar_points_total") > 100_000.0, "{metrics}");
    assert!(value("lcecd_sync_pairs_total") > 10.0, "{metrics}");
    assert!(value("lcecd_monitor_frames_total{result=\"scored\"}") > 5.0, "{metrics}");
    assert!(value("lcecd_monitor_sightings_total") >= 1.0, "{metrics}");
    assert_eq!(value("lcecd_lidar_drops_total{kind=\"udp_cnt_gap\"}"), 0.0, "{metrics}");
    assert!(rig.log().contains("configured"), "{}", rig.log());

    // The live page: its HTML, the drift plot's data, the overlay.
    let (code, page) = http_get(rig.health_port, "/");
    assert!(code == 200 && page.contains("lcecd"), "{code} {page}");
    let (_, live) = http_get(rig.health_port, "/api/live");
    let live: serde_json::Value = serde_json::from_str(&live).unwrap();
    assert!(!live["drift_history"].as_array().unwrap().is_empty(), "{live}");
    assert_eq!(live["state"], "degraded", "recalibration is off: the drift stays reported");
    let (code, png) = http(rig.health_port, "GET", "/api/live/overlay.png", None, &[]);
    assert_eq!((code, &png[1..4]), (200, &b"PNG"[..]));

    // A manual extrinsic from the live page goes through the gate: the token is required,
    // a correct one is accepted and published with origin manual.
    let body = serde_json::json!({ "T_camera_lidar": lcec::io::extrinsic::matrix_rows(&rig.truth) });
    let (code, _) = http(rig.health_port, "POST", "/api/publish", Some(&body), &[]);
    assert_eq!(code, 401);
    let (code, answer) = http(rig.health_port, "POST", "/api/publish", Some(&body), &[("x-lcec-token", LIVE_TOKEN)]);
    assert_eq!(code, 202, "{}", String::from_utf8_lossy(&answer));
    let published =
        watch.until(Duration::from_secs(20), |w| w.messages.iter().any(|m| m.origin() == Some(Origin::Manual)));
    assert!(published.is_some(), "{:?}\n{}", watch.events, rig.log());
    let manual = *watch.messages.iter().find(|m| m.origin() == Some(Origin::Manual)).unwrap();
    assert!(close_to(&manual.extrinsic(), &rig.truth));
    let (_, live) = http_get(rig.health_port, "/api/live");
    assert!(live.contains("\"decision\":\"accepted\"") && live.contains("\"origin\":\"manual\""), "{live}");
    let history = std::fs::read_to_string(rig.path("state/history.jsonl")).unwrap();
    assert!(history.contains("\"origin\":\"manual\""), "{history}");
}

#[test]
fn check_config_names_the_bad_key() {
    let rig = Rig::new("mid70", |t| *t);
    let run = |path: &Path| Command::new(env!("CARGO_BIN_EXE_lcecd")).arg("--check-config").arg(path).output().unwrap();
    let ok = run(&rig.path("lcecd.toml"));
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    rig.write_config("cusum_slack = -1.0\n");
    let bad = run(&rig.path("lcecd.toml"));
    assert_eq!(bad.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(stderr.contains("lcecd.toml: monitor.cusum_slack: must be a positive number, got -1"), "{stderr}");
    std::fs::write(rig.path("initial.json"), "{\"T_camera_lidar\": [[1, 0]]}").unwrap();
    rig.write_config("");
    let bad = run(&rig.path("lcecd.toml"));
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(stderr.contains("extrinsic.initial") && stderr.contains("initial.json"), "{stderr}");
    // A recording to replay that is not there (this rig has none).
    write_extrinsic_json(&rig.path("initial.json"), &rig.truth, None).unwrap();
    rig.sensors.set(Sensors::Recorded { looping: false, speed: 1.0 });
    rig.save_config();
    let bad = run(&rig.path("lcecd.toml"));
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && stderr.contains("lidar.replay") && stderr.contains("lidar.pcap"), "{stderr}");
}

#[test]
fn check_config_names_a_camera_recording_out_of_step_with_the_lidars() {
    // A short recording (0.6 s) written over the standing rig's frame is enough to check.
    let rig = Rig::new("mid70", |t| *t);
    let status = Command::new(env!("CARGO_BIN_EXE_lcec"))
        .args(["sim", "--recording", "--seconds", "0.6", "--seed", &SEED.to_string()])
        .arg(rig.path("frame"))
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    rig.sensors.set(Sensors::Recorded { looping: true, speed: 1.0 });
    rig.save_config();
    let run = || Command::new(env!("CARGO_BIN_EXE_lcecd")).arg("--check-config").arg(rig.path("lcecd.toml")).output();
    let ok = run().unwrap();
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    // The camera's times an hour later: nothing would pair.
    let listing = rig.path("frame/camera/timestamps.txt");
    let shifted: String = std::fs::read_to_string(&listing)
        .unwrap()
        .lines()
        .map(|line| {
            let (name, seconds) = line.split_once(' ').unwrap();
            format!("{name} {:.6}\n", seconds.parse::<f64>().unwrap() + 3600.0)
        })
        .collect();
    std::fs::write(&listing, shifted).unwrap();
    let bad = run().unwrap();
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("camera.source = dir:") && stderr.contains("none would pair"), "{stderr}");
    assert!(stderr.contains("lidar.replay = ") && stderr.contains("lidar.pcap"), "{stderr}");
}
