use super::fake::{FakeBackend, FakeSpec};
use super::*;
use crate::pixel::BayerPattern;

fn config(width: u32, height: u32) -> V4l2Config {
    V4l2Config {
        reconnect: Backoff { initial: Duration::from_millis(1), max: Duration::from_millis(4) },
        timeout: Duration::from_millis(20),
        ..V4l2Config::new(DeviceSelector::parse("/dev/video0"), width, height)
    }
}

fn open(spec: FakeSpec, config: V4l2Config) -> (V4l2Source, FakeBackend) {
    let backend = FakeBackend::new(spec);
    let source = V4l2Source::open_with(config, Box::new(backend.clone())).expect("opens");
    (source, backend)
}

fn max_difference(a: &image::RgbImage, b: &image::RgbImage) -> u8 {
    a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| x.abs_diff(*y)).max().unwrap_or(0)
}

#[test]
fn prefers_uncompressed_and_sets_what_was_asked() {
    let (mut source, backend) = open(FakeSpec::default(), config(64, 48));
    let negotiated = source.negotiated().unwrap().clone();
    assert_eq!(negotiated.format, PixelFormat::Yuyv, "YUYV is preferred over MJPEG");
    assert_eq!((negotiated.width, negotiated.height, negotiated.stride), (64, 48, 128));
    assert_eq!(backend.log().buffers_requested, vec![4]);
    let frame = source.next_frame().unwrap();
    assert_eq!(frame.image.dimensions(), (64, 48));
    assert_eq!(frame.time.clock, SensorClock::Monotonic);
    // YUYV halves chroma horizontally: the round trip stays within a few levels on a smooth scene.
    assert!(max_difference(&frame.image, &FakeBackend::scene(64, 48, 0)) <= 6);
}

#[test]
fn every_format_round_trips_through_real_layouts_with_padded_lines() {
    let formats = [
        PixelFormat::Rgb24,
        PixelFormat::Bgr24,
        PixelFormat::Yuyv,
        PixelFormat::Uyvy,
        PixelFormat::Nv12,
        PixelFormat::Bayer(BayerPattern::Grbg),
        PixelFormat::Mjpeg,
    ];
    for format in formats {
        let spec = FakeSpec { formats: vec![(format, vec![(32, 24)])], line_padding: 16, ..FakeSpec::default() };
        let (mut source, _) = open(spec, V4l2Config { format: Some(format), ..config(32, 24) });
        let frame = source.next_frame().unwrap();
        let worst = max_difference(&frame.image, &FakeBackend::scene(32, 24, 0));
        let bound = match format {
            PixelFormat::Rgb24 | PixelFormat::Bgr24 => 0,
            PixelFormat::Bayer(_) => 12,
            _ => 14,
        };
        assert!(worst <= bound, "{format}: differs by {worst}");
    }
}

#[test]
fn frame_rate_is_set_and_checked() {
    let (source, backend) = open(FakeSpec::default(), V4l2Config { fps: Some(15.0), ..config(32, 24) });
    assert_eq!(source.negotiated().unwrap().fps, Some(15.0));
    assert_eq!(backend.log().frame_rate, Some(15.0));
    let backend = FakeBackend::new(FakeSpec::default());
    let err = V4l2Source::open_with(V4l2Config { fps: Some(60.0), ..config(32, 24) }, Box::new(backend)).err().unwrap();
    assert_eq!(err.to_string(), "v4l2:/dev/video0: fps: asked for 60 fps, the driver set 30");
    let spec = FakeSpec { frame_rates: Vec::new(), ..FakeSpec::default() };
    let backend = FakeBackend::new(spec);
    let err = V4l2Source::open_with(V4l2Config { fps: Some(30.0), ..config(32, 24) }, Box::new(backend)).err().unwrap();
    assert!(err.to_string().contains("cannot set a frame rate"), "{err}");
}

#[test]
fn unsupported_requests_name_the_setting_and_the_offer() {
    let fails = |config: V4l2Config| {
        let backend = FakeBackend::new(FakeSpec::default());
        V4l2Source::open_with(config, Box::new(backend)).err().unwrap().to_string()
    };
    assert_eq!(
        fails(V4l2Config { format: Some(PixelFormat::Nv12), ..config(64, 48) }),
        "v4l2:/dev/video0: format: NV12 is not offered; the device offers MJPG, YUYV"
    );
    assert_eq!(
        fails(config(1280, 720)),
        "v4l2:/dev/video0: size: 1280x720 is not offered in YUYV; offered: 64x48, 32x24"
    );
    assert!(fails(V4l2Config { buffers: 1, ..config(64, 48) }).contains("buffers: 1 is outside"));
    assert!(fails(config(0, 48)).contains("size: 0x48"));
    let missing = fails(V4l2Config { device: DeviceSelector::parse("/dev/video7"), ..config(64, 48) });
    assert!(missing.starts_with("v4l2:/dev/video7 (/dev/video7): cannot open"), "{missing}");
}

#[test]
fn driver_substitution_is_caught() {
    // A driver that lists a size in ENUM_FRAMESIZES but S_FMT picks another must not pass silently.
    struct Substituting(Box<dyn V4l2Device>);
    impl V4l2Device for Substituting {
        fn identity(&self) -> std::io::Result<DeviceIdentity> {
            self.0.identity()
        }
        fn formats(&self) -> std::io::Result<Vec<[u8; 4]>> {
            self.0.formats()
        }
        fn frame_sizes(&self, _: [u8; 4]) -> std::io::Result<device::FrameSizes> {
            // Claims any size; S_FMT then falls back to what the camera really has.
            Ok(device::FrameSizes::Stepwise { min: (16, 16), max: (4096, 4096), step: (16, 8) })
        }
        fn set_format(&mut self, requested: &V4l2Format) -> std::io::Result<V4l2Format> {
            self.0.set_format(requested)
        }
        fn set_frame_rate(&mut self, fps: f64) -> std::io::Result<Option<f64>> {
            self.0.set_frame_rate(fps)
        }
        fn start(&mut self, buffers: u32) -> std::io::Result<()> {
            self.0.start(buffers)
        }
        fn dequeue(&mut self, timeout: Duration) -> std::io::Result<device::Dequeued<'_>> {
            self.0.dequeue(timeout)
        }
    }
    let backend = FakeBackend::new(FakeSpec::default());
    let mut device = Substituting(backend.open(std::path::Path::new("/dev/video0")).unwrap());
    let err = negotiate("v4l2:/dev/video0", "/dev/video0".into(), &mut device, &config(640, 480)).unwrap_err();
    assert_eq!(err.to_string(), "v4l2:/dev/video0: format: asked for YUYV 640x480, the driver set YUYV 64x48");
}

#[test]
fn lost_frames_are_counted_from_sequence_gaps() {
    let spec = FakeSpec { lost_sequences: vec![2, 3, 6], ..FakeSpec::default() };
    let (mut source, _) = open(spec, config(32, 24));
    let dropped: Vec<u64> = (0..5).map(|_| source.next_frame().unwrap().dropped).collect();
    // Driver sequences 0 1 4 5 7: two lost before 4, one before 7.
    assert_eq!(dropped, [0, 0, 2, 2, 3]);
}

#[test]
fn unplug_reports_then_reconnects_with_backoff() {
    let spec = FakeSpec { unplug_after: Some(3), absent_for_opens: 2, ..FakeSpec::default() };
    let (mut source, backend) = open(spec, config(32, 24));
    for expected in 0..3 {
        assert_eq!(source.next_frame().unwrap().sequence, expected);
    }
    let err = source.next_frame().unwrap_err();
    assert!(matches!(err, CameraError::Disconnected { .. }) && err.is_transient(), "{err}");
    assert!(err.to_string().contains("No such device"), "{err}");
    let retries: Vec<(u32, Duration)> = (0..2)
        .map(|_| match source.next_frame() {
            Err(CameraError::Reconnecting { attempt, retry_in, .. }) => (attempt, retry_in),
            other => panic!("expected a failed reconnect, got {other:?}"),
        })
        .collect();
    assert_eq!(retries, [(1, Duration::from_millis(1)), (2, Duration::from_millis(2))]);
    // Back: the stream continues, our sequence keeps counting, the driver's restarts without
    // being mistaken for a loss.
    let frame = source.next_frame().unwrap();
    assert_eq!((frame.sequence, frame.dropped), (3, 0));
    assert_eq!(source.reconnects(), 1);
    let log = backend.log();
    assert_eq!((log.opens, log.failed_opens), (2, 2));
    assert_eq!(log.formats_set.len(), 2, "the format is negotiated again after the replug");
}

#[test]
fn stalled_camera_times_out_then_recovers() {
    let spec = FakeSpec { stall_dequeues: 2, ..FakeSpec::default() };
    let (mut source, _) = open(spec, config(32, 24));
    for _ in 0..2 {
        let err = source.next_frame().unwrap_err();
        assert!(matches!(err, CameraError::Timeout { .. }) && err.is_transient(), "{err}");
    }
    assert_eq!(source.next_frame().unwrap().sequence, 0);
}

#[test]
fn devices_are_found_by_name_or_bus_id() {
    for selector in ["fake uvc", "usb-fake-1"] {
        let backend = FakeBackend::new(FakeSpec::default());
        let source = V4l2Source::open_with(
            V4l2Config { device: DeviceSelector::parse(selector), ..config(32, 24) },
            Box::new(backend),
        )
        .unwrap();
        assert_eq!(source.negotiated().unwrap().path, std::path::Path::new("/dev/video0"));
    }
    let backend = FakeBackend::new(FakeSpec::default());
    let err = V4l2Source::open_with(
        V4l2Config { device: DeviceSelector::parse("C920"), ..config(32, 24) },
        Box::new(backend),
    )
    .err()
    .unwrap();
    assert_eq!(
        err.to_string(),
        "v4l2:C920: device: no device has bus id or name \"C920\"; found: /dev/video0 (Fake UVC Camera, usb-fake-1)"
    );
    let listed = list(&FakeBackend::new(FakeSpec::default()));
    assert_eq!(listed.len(), 1);
    assert_eq!(listed[0].1.card, "Fake UVC Camera");
}
