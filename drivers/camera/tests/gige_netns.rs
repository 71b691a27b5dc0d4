//! GenICam over real GigE Vision: aravis's `arv-fake-gv-camera-0.8` (Debian package
//! `aravis-tools`) answers GVCP and streams GVSP on loopback, inside a private network
//! namespace so discovery broadcasts never reach the host's real interfaces.
//!
//! The test re-runs itself under `unshare -n` (needs root or user namespaces, as CI has):
//! the outer half only sets up the namespace, the inner half does the work.
#![cfg(feature = "genicam")]

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use lcec_camera::genicam::{self, Backoff, GenicamConfig, GenicamSource};
use lcec_camera::{CameraError, CameraSource, PixelFormat, SensorClock};

const INSIDE: &str = "LCEC_TEST_IN_NETNS";
const FAKE_CAMERA: &str = "arv-fake-gv-camera-0.8";

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn fake_gige_vision_camera_on_loopback_in_a_network_namespace() {
    if std::env::var_os(INSIDE).is_some() {
        return inside_the_namespace();
    }
    let exe = std::env::current_exe().unwrap();
    let output = Command::new("unshare")
        .args(["-n", "--", "sh", "-c", "ip link set lo up && exec \"$0\" --exact \"$1\" --nocapture --test-threads 1"])
        .arg(exe)
        .arg("fake_gige_vision_camera_on_loopback_in_a_network_namespace")
        .env(INSIDE, "1")
        .output()
        .expect("`unshare` (util-linux) runs");
    let log = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    assert!(output.status.success(), "inner test failed (needs root for `unshare -n`, and {FAKE_CAMERA}):\n{log}");
    assert!(log.contains("1 passed"), "the inner test did not run:\n{log}");
}

fn start_fake_camera() -> Killed {
    let camera = Command::new(FAKE_CAMERA)
        .args(["-i", "127.0.0.1", "-s", "LCEC01"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|err| panic!("{FAKE_CAMERA} (Debian package aravis-tools) must be installed: {err}"));
    Killed(camera)
}

fn inside_the_namespace() {
    let camera = start_fake_camera();

    // Discovery is safe here: the only interface is this namespace's loopback.
    let deadline = Instant::now() + Duration::from_secs(10);
    let found = loop {
        let found = genicam::list();
        if found.iter().any(|d| d.protocol == "GigEVision") || Instant::now() > deadline {
            break found;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let device =
        found.iter().find(|d| d.protocol == "GigEVision").unwrap_or_else(|| panic!("not discovered: {found:?}"));
    assert!(device.id.contains("LCEC01"), "{device:?}");
    assert_eq!(device.address, "127.0.0.1");

    let config = GenicamConfig {
        pixel_format: Some(PixelFormat::Grey),
        frame_rate: Some(20.0),
        timeout: Duration::from_secs(1),
        lost_after_timeouts: 2,
        reconnect: Backoff { initial: Duration::from_millis(100), max: Duration::from_millis(400) },
        ..GenicamConfig::new(&device.id)
    };
    let mut source = GenicamSource::open(config).expect("opens the fake GigE Vision camera");
    let frames: Vec<_> = (0..5).map(|_| source.next_frame().expect("a frame over GVSP")).collect();
    for pair in frames.windows(2) {
        assert!(pair[1].time.sensor > pair[0].time.sensor);
    }
    assert_eq!(frames[0].time.clock, SensorClock::Device);
    assert_eq!(frames[0].image.dimensions(), (512, 512));
    let spread = frames[4].time.capture.duration_since(frames[0].time.capture).unwrap();
    // Five frames at 20 fps span four intervals of 50 ms; the host stamps
    // capture times with a little jitter (149.994 ms was seen), so the floor
    // allows 10 ms of it — still above the 133 ms that 30 fps would give.
    assert!(spread >= Duration::from_millis(140) && spread <= Duration::from_millis(400), "{spread:?}");

    // The camera loses power: timeouts, then the loss is reported.
    drop(camera);
    let mut errors = Vec::new();
    loop {
        let err = source.next_frame().expect_err("no frames from a dead camera");
        assert!(err.is_transient(), "{err}");
        let lost = matches!(err, CameraError::Disconnected { .. });
        errors.push(err);
        if lost {
            break;
        }
        assert!(errors.len() < 5, "{errors:?}");
    }
    assert!(matches!(errors[0], CameraError::Timeout { .. }), "{errors:?}");
    // It comes back: failed reopen attempts are reported until it answers, then frames flow.
    let _camera = start_fake_camera();
    let deadline = Instant::now() + Duration::from_secs(15);
    let frame = loop {
        match source.next_frame() {
            Ok(frame) => break frame,
            Err(err) if err.is_transient() && Instant::now() < deadline => {}
            Err(err) => panic!("camera did not come back: {err}"),
        }
    };
    assert_eq!(frame.sequence, 5, "our sequence continues across the reconnect");
    assert_eq!(source.reconnects(), 1);
}
