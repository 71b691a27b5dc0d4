//! `lcec camera`: list cameras and grab frames from any camera source to PNGs.
//!
//! The grab directory is itself a replay source (`dir:DIR`): its `timestamps.txt`
//! lists `NAME CAPTURE_S RECEIVED_S SENSOR_S CLOCK SEQUENCE DROPPED`.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use lcec::io::intrinsics::read_camera_yaml;
use lcec::undistort::Undistorter;
use lcec_camera::replay::{Pace, ReplayOptions};
use lcec_camera::spec::{self, SourceSettings, SourceSpec};
use lcec_camera::v4l2::{self, kernel::KernelBackend};
use lcec_camera::PixelFormat;
use std::io::Write as _;
use std::path::PathBuf;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

#[derive(Args)]
pub struct CameraArgs {
    #[command(subcommand)]
    pub what: CameraCommand,
}

#[derive(Subcommand)]
pub enum CameraCommand {
    /// V4L2 devices and GenICam cameras present. GenICam discovery broadcasts on every
    /// network interface (GigE Vision); `--no-genicam` skips it.
    List {
        #[arg(long)]
        no_genicam: bool,
        /// Also list aravis's in-process fake camera (`Fake_1`).
        #[arg(long)]
        fake: bool,
    },
    /// Grab frames from SOURCE into PNGs plus `timestamps.txt`.
    Grab(GrabArgs),
}

#[derive(Args)]
pub struct GrabArgs {
    /// `v4l2:/dev/videoN` (or `v4l2:NAME`, `v4l2:BUS_ID`), `genicam:ID` (`genicam:Fake_1`
    /// needs no camera), or `dir:PATH`.
    pub source: String,
    #[arg(long, default_value_t = 10)]
    pub count: usize,
    #[arg(long)]
    pub out: PathBuf,
    /// Frame size WIDTHxHEIGHT (required for V4L2).
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    /// Pixel format: a V4L2 FourCC (YUYV, MJPG, NV12, RGB3, GREY, RGGB…) or GenICam name (Mono8, BayerRG8…).
    #[arg(long)]
    pub format: Option<PixelFormat>,
    #[arg(long)]
    pub fps: Option<f64>,
    /// GenICam: exposure time in µs.
    #[arg(long)]
    pub exposure_us: Option<f64>,
    /// GenICam: gain in dB.
    #[arg(long)]
    pub gain_db: Option<f64>,
    /// GenICam: `free`, `software`, or a line such as `Line1`.
    #[arg(long, default_value = "free")]
    pub trigger: String,
    /// Seconds to wait for one frame.
    #[arg(long, default_value_t = 2.0)]
    pub timeout: f64,
    /// Replay sources: deliver as fast as possible instead of at the recorded pace.
    #[arg(long)]
    pub fast: bool,
    /// Rectify every frame with this camera's intrinsics (ROS/OpenCV YAML: plumb_bob or
    /// equidistant) before writing it.
    #[arg(long)]
    pub undistort: Option<PathBuf>,
}

fn parse_size(text: &str) -> Result<(u32, u32), String> {
    let parse = |v: &str| v.trim().parse::<u32>().ok().filter(|&v| v > 0);
    match text.split_once(['x', 'X']).map(|(w, h)| (parse(w), parse(h))) {
        Some((Some(w), Some(h))) => Ok((w, h)),
        _ => Err(format!("{text:?} is not WIDTHxHEIGHT")),
    }
}

pub fn run(args: &CameraArgs) -> Result<()> {
    match &args.what {
        CameraCommand::List { no_genicam, fake } => list(*no_genicam, *fake),
        CameraCommand::Grab(grab_args) => grab(grab_args),
    }
}

fn list(no_genicam: bool, fake: bool) -> Result<()> {
    let v4l2_devices = v4l2::list(&KernelBackend);
    say!("V4L2 devices: {}", v4l2_devices.len());
    for (path, identity) in &v4l2_devices {
        say!("  v4l2:{}  {} ({}, driver {})", path.display(), identity.card, identity.bus, identity.driver);
    }
    if no_genicam {
        return Ok(());
    }
    list_genicam(fake)
}

#[cfg(feature = "genicam")]
fn list_genicam(fake: bool) -> Result<()> {
    use lcec_camera::genicam;
    if fake {
        genicam::enable_fake_interface();
    }
    let cameras = genicam::list();
    say!("GenICam cameras: {}", cameras.len());
    for camera in &cameras {
        say!("  genicam:{}  {} {} ({}, {})", camera.id, camera.vendor, camera.model, camera.protocol, camera.address);
    }
    Ok(())
}

#[cfg(not(feature = "genicam"))]
fn list_genicam(_fake: bool) -> Result<()> {
    say!("GenICam cameras: not built in (cargo feature `genicam`)");
    Ok(())
}

fn settings(args: &GrabArgs) -> Result<SourceSettings> {
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        bail!("--timeout must be a positive number of seconds, got {}", args.timeout);
    }
    let pace = if args.fast { Pace::AsFastAsPossible } else { Pace::Recorded { speed: 1.0 } };
    #[cfg(not(feature = "genicam"))]
    if args.trigger != "free" {
        bail!("--trigger applies to GenICam cameras, which this build does not include");
    }
    Ok(SourceSettings {
        size: args.size,
        format: args.format,
        fps: args.fps,
        exposure_us: args.exposure_us,
        gain_db: args.gain_db,
        #[cfg(feature = "genicam")]
        trigger: args.trigger.parse().map_err(|e: String| anyhow::anyhow!("--trigger: {e}"))?,
        timeout: Duration::from_secs_f64(args.timeout),
        replay: ReplayOptions { pace, ..ReplayOptions::default() },
    })
}

/// Seconds since the Unix epoch with nanosecond digits.
fn seconds(time: SystemTime) -> String {
    let since = time.duration_since(UNIX_EPOCH).unwrap_or_default();
    format!("{}.{:09}", since.as_secs(), since.subsec_nanos())
}

/// Transient errors (a stalled or replugged camera) in a row before grabbing gives up.
const MAX_ERRORS_IN_A_ROW: usize = 10;

fn grab(args: &GrabArgs) -> Result<()> {
    let spec: SourceSpec = args.source.parse().map_err(anyhow::Error::msg)?;
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    let undistorter = match &args.undistort {
        Some(path) => Some((path, Undistorter::new(&read_camera_yaml(path)?))),
        None => None,
    };
    let mut source = spec::open(&spec, &settings(args)?)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let listing_path = args.out.join("timestamps.txt");
    let mut listing =
        std::fs::File::create(&listing_path).with_context(|| format!("creating {}", listing_path.display()))?;
    writeln!(listing, "# name capture_s received_s sensor_s clock sequence dropped")?;
    let mut errors_in_a_row = 0;
    let mut summary = None;
    for index in 0..args.count {
        let frame = loop {
            match source.next_frame() {
                Ok(frame) => break frame,
                Err(err) if err.is_transient() && errors_in_a_row < MAX_ERRORS_IN_A_ROW => {
                    errors_in_a_row += 1;
                    eprintln!("warning: {err}");
                }
                Err(err) => return Err(err).with_context(|| format!("after {index} frames")),
            }
        };
        errors_in_a_row = 0;
        let name = format!("frame_{index:06}.png");
        let path = args.out.join(&name);
        let image = match &undistorter {
            Some((intrinsics, undistorter)) => {
                undistorter.apply(&frame.image).with_context(|| format!("--undistort {}", intrinsics.display()))?
            }
            None => frame.image,
        };
        image.save(&path).with_context(|| format!("writing {}", path.display()))?;
        summary = Some((image.dimensions(), frame.dropped));
        let sensor = frame.time.sensor.map_or("-".to_string(), |d| format!("{}.{:09}", d.as_secs(), d.subsec_nanos()));
        writeln!(
            listing,
            "{name} {} {} {sensor} {:?} {} {}",
            seconds(frame.time.capture),
            seconds(frame.time.received),
            frame.time.clock,
            frame.sequence,
            frame.dropped
        )?;
    }
    listing.sync_all()?;
    if let Some(((width, height), dropped)) = summary {
        say!(
            "{}: {} frames {width}x{height} into {} ({dropped} dropped by the device)",
            source.name(),
            args.count,
            args.out.display(),
        );
    }
    Ok(())
}
