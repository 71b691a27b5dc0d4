//! Replay sources: a directory of images, or frames held in memory, delivered like a camera.
//!
//! Timestamps of a directory come from, in order of precedence:
//! 1. `timestamps.txt` beside the images, either `NAME SECONDS [...]` per line (what
//!    `lcec camera grab` writes; extra columns are ignored), or one time per line in
//!    image-name order: `SECONDS` or KITTI raw's `YYYY-MM-DD HH:MM:SS.fffffffff` (UTC);
//! 2. the file names, when every stem is a time: `1700000000.125.png` (seconds) or
//!    `1700000000125000000.png` (16 or more digits: nanoseconds, as ROS bag exports write);
//! 3. otherwise a nominal rate (`ReplayOptions::fps`), the first frame at time zero.
//!
//! `#` starts a comment in `timestamps.txt`. Images are PNG or JPEG, taken in name order.
#![forbid(unsafe_code)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use image::RgbImage;

use crate::error::CameraError;
use crate::frame::{Frame, FrameTime, SensorClock};
use crate::source::CameraSource;

/// How fast a replay delivers its frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// At the recorded intervals, scaled by `speed` (2.0 = twice as fast).
    Recorded { speed: f64 },
    /// Each frame as soon as it is asked for.
    AsFastAsPossible,
}

/// Which time a replayed frame reports as its capture time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stamp {
    /// The recorded time (for offline work on a recording).
    Recorded,
    /// The time of delivery, so a replay can stand in for a live camera next
    /// to live sensors: at the recorded pace, the instant the frame was due
    /// (a live camera's frame is stamped at exposure, not when a reader
    /// happens to take it), else when it was handed over.
    Arrival,
}

/// Where a replay at the recorded pace stands: the frame recorded at
/// `recorded` (a directory's timestamps: since the Unix epoch) is due at
/// `at`. Replays of one recording — its camera frames here, its LiDAR
/// packets in `lcec-livox` — given one origin stay in step, however long
/// each takes to open.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReplayOrigin {
    pub at: Instant,
    pub recorded: Duration,
    /// The other replay's loop span: a looping replay in step with it loops
    /// on that span instead of its own, so that every pass stays in step
    /// however the two recordings' first and last times differ.
    pub loop_span: Option<Duration>,
}

/// Options shared by every replay source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOptions {
    pub pace: Pace,
    /// Start again from the first frame after the last; times keep increasing.
    pub looping: bool,
    pub stamp: Stamp,
    /// Frame rate assumed when a directory has no timestamps.
    pub fps: f64,
    /// At the recorded pace: when each frame is due; `None` paces from the
    /// first frame, delivered as soon as it is asked for.
    pub origin: Option<ReplayOrigin>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self { pace: Pace::Recorded { speed: 1.0 }, looping: false, stamp: Stamp::Recorded, fps: 10.0, origin: None }
    }
}

enum Frames {
    Files(Vec<PathBuf>),
    Memory(Vec<RgbImage>),
}

impl Frames {
    fn len(&self) -> usize {
        match self {
            Self::Files(files) => files.len(),
            Self::Memory(images) => images.len(),
        }
    }
}

/// Frames from a directory or from memory, paced and stamped as configured.
pub struct ReplaySource {
    name: String,
    frames: Frames,
    /// Recorded time of each frame, relative to nothing in particular (increasing).
    times: Vec<Duration>,
    options: ReplayOptions,
    /// Time added per completed loop: the recording's span plus one frame interval.
    loop_span: Duration,
    next: usize,
    delivered: u64,
    started: Option<Instant>,
}

impl ReplaySource {
    /// A directory of PNG/JPEG images, timestamps as the module documentation describes.
    pub fn open_dir(dir: &Path, options: ReplayOptions) -> Result<Self, CameraError> {
        let name = format!("dir:{}", dir.display());
        validate_options(&name, &options)?;
        let config = |setting: &str, reason: String| CameraError::Config {
            device: name.clone(),
            setting: setting.to_string(),
            reason,
        };
        let entries = std::fs::read_dir(dir).map_err(|source| CameraError::Open { device: name.clone(), source })?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|entry| entry.ok().map(|e| e.path()))
            .filter(|path| {
                let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
                matches!(ext.as_str(), "png" | "jpg" | "jpeg")
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(config("images", format!("{} holds no .png or .jpg images", dir.display())));
        }
        let listing = dir.join("timestamps.txt");
        let times = if listing.exists() {
            let text = std::fs::read_to_string(&listing).map_err(|source| CameraError::Io {
                device: name.clone(),
                operation: "reading timestamps.txt",
                source,
            })?;
            times_from_listing(&text, &files).map_err(|reason| config("timestamps.txt", reason))?
        } else if let Some(times) = times_from_names(&files) {
            times
        } else {
            nominal_times(files.len(), options.fps)
        };
        if let Some(i) = times.windows(2).position(|w| w[1] <= w[0]) {
            let reason =
                format!("timestamps must increase, but {} is not after {}", files[i + 1].display(), files[i].display());
            return Err(config("timestamps", reason));
        }
        Ok(Self::new(name, Frames::Files(files), times, options))
    }

    /// Frames held in memory at a fixed interval: a video-like sequence for tests and demos.
    pub fn from_images(
        name: &str,
        images: Vec<RgbImage>,
        interval: Duration,
        options: ReplayOptions,
    ) -> Result<Self, CameraError> {
        validate_options(name, &options)?;
        if images.is_empty() || interval.is_zero() {
            return Err(CameraError::Config {
                device: name.to_string(),
                setting: "frames".into(),
                reason: "a sequence needs at least one image and a non-zero interval".into(),
            });
        }
        let times = (0..images.len() as u32).map(|i| interval * i).collect();
        Ok(Self::new(name.to_string(), Frames::Memory(images), times, options))
    }

    fn new(name: String, frames: Frames, times: Vec<Duration>, options: ReplayOptions) -> Self {
        let interval = match times.as_slice() {
            [.., a, b] => (*b - *a).max(Duration::from_micros(1)),
            _ => Duration::from_secs_f64(1.0 / options.fps),
        };
        let own_span = times[times.len() - 1] - times[0] + interval;
        let loop_span = options.origin.and_then(|origin| origin.loop_span).unwrap_or(own_span);
        Self { name, frames, times, options, loop_span, next: 0, delivered: 0, started: None }
    }

    /// Number of distinct frames in one pass.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether a pass holds no frames (never true for a source that opened).
    pub fn is_empty(&self) -> bool {
        self.frames.len() == 0
    }

    /// Each frame's recorded time, in order (a directory's timestamps: since the Unix epoch).
    pub fn recorded_times(&self) -> &[Duration] {
        &self.times
    }

    fn load(&self, index: usize) -> Result<RgbImage, CameraError> {
        match &self.frames {
            Frames::Memory(images) => Ok(images[index].clone()),
            Frames::Files(files) => {
                image::open(&files[index]).map(|image| image.to_rgb8()).map_err(|err| CameraError::Config {
                    device: self.name.clone(),
                    setting: "image".into(),
                    reason: format!("{}: {err}", files[index].display()),
                })
            }
        }
    }
}

fn validate_options(name: &str, options: &ReplayOptions) -> Result<(), CameraError> {
    let bad = |setting: &str, reason: &str| {
        Err(CameraError::Config { device: name.to_string(), setting: setting.into(), reason: reason.into() })
    };
    if let Pace::Recorded { speed } = options.pace {
        if !(speed.is_finite() && speed > 0.0) {
            return bad("speed", "must be a positive number");
        }
    }
    if !(options.fps.is_finite() && options.fps > 0.0) {
        return bad("fps", "must be a positive number");
    }
    Ok(())
}

impl CameraSource for ReplaySource {
    fn name(&self) -> &str {
        &self.name
    }

    fn next_frame(&mut self) -> Result<Frame, CameraError> {
        let count = self.frames.len();
        let pass = self.delivered / count as u64;
        if pass > 0 && !self.options.looping {
            return Err(CameraError::Ended { device: self.name.clone() });
        }
        let index = self.next;
        let recorded = self.times[index] - self.times[0] + self.loop_span * pass as u32;
        let sensor = self.times[0] + recorded;
        // Decoded before the wait, so that it is handed over when due.
        let image = self.load(index)?;
        let due = match self.options.pace {
            Pace::Recorded { speed } => Some(match self.options.origin {
                Some(origin) if sensor >= origin.recorded => origin.at + (sensor - origin.recorded).div_f64(speed),
                Some(origin) => origin.at.checked_sub((origin.recorded - sensor).div_f64(speed)).unwrap_or(origin.at),
                None => *self.started.get_or_insert_with(Instant::now) + recorded.div_f64(speed),
            }),
            Pace::AsFastAsPossible => None,
        };
        if let Some(wait) = due.and_then(|due| due.checked_duration_since(Instant::now())) {
            std::thread::sleep(wait);
        }
        let received = SystemTime::now();
        let capture = match (self.options.stamp, due) {
            (Stamp::Recorded, _) => UNIX_EPOCH + sensor,
            (Stamp::Arrival, Some(due)) => received - Instant::now().saturating_duration_since(due),
            (Stamp::Arrival, None) => received,
        };
        let frame = Frame {
            image,
            sequence: self.delivered,
            dropped: 0,
            time: FrameTime { sensor: Some(sensor), clock: SensorClock::Recorded, received, capture },
            exposure_us: None,
            gain_db: None,
        };
        self.delivered += 1;
        self.next = (index + 1) % count;
        Ok(frame)
    }
}

fn nominal_times(count: usize, fps: f64) -> Vec<Duration> {
    (0..count).map(|i| Duration::from_secs_f64(i as f64 / fps)).collect()
}

/// Seconds (`12.5`) or a KITTI raw date-time (`2011-09-26 13:02:25.964389445`, UTC).
fn parse_time(text: &str) -> Option<Duration> {
    if let Some(time) = parse_decimal_seconds(text) {
        return Some(time);
    }
    let (date, time) = text.split_once(' ')?;
    let mut ymd = date.split('-').map(str::parse::<i64>);
    let (year, month, day) = (ymd.next()?.ok()?, ymd.next()?.ok()?, ymd.next()?.ok()?);
    let mut hms = time.trim().split(':');
    let (hour, minute) = (hms.next()?.parse::<u64>().ok()?, hms.next()?.parse::<u64>().ok()?);
    let second = parse_decimal_seconds(hms.next()?)?;
    if !(1..=12).contains(&month) || !(1..=31).contains(&day) || hour > 23 || minute > 59 || second.as_secs() > 60 {
        return None;
    }
    let days = days_from_civil(year, month, day);
    let whole = u64::try_from(days).ok()? * 86_400 + hour * 3600 + minute * 60;
    Some(Duration::from_secs(whole) + second)
}

/// `SECONDS[.FRACTION]` exactly to the nanosecond (an f64 would lose the last digits of
/// an epoch time).
fn parse_decimal_seconds(text: &str) -> Option<Duration> {
    let (whole, fraction) = text.split_once('.').unwrap_or((text, ""));
    if whole.is_empty() || !whole.bytes().all(|b| b.is_ascii_digit()) || !fraction.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let digits: String = fraction.chars().chain(std::iter::repeat('0')).take(9).collect();
    Some(Duration::new(whole.parse().ok()?, digits.parse().ok()?))
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm).
fn days_from_civil(year: i64, month: i64, day: i64) -> i64 {
    let year = if month <= 2 { year - 1 } else { year };
    let era = year.div_euclid(400);
    let year_of_era = year - era * 400;
    let day_of_year = (153 * (month + if month > 2 { -3 } else { 9 }) + 2) / 5 + day - 1;
    let day_of_era = year_of_era * 365 + year_of_era / 4 - year_of_era / 100 + day_of_year;
    era * 146_097 + day_of_era - 719_468
}

fn times_from_listing(text: &str, files: &[PathBuf]) -> Result<Vec<Duration>, String> {
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .map(|(i, line)| (i + 1, line.split('#').next().unwrap_or("").trim()))
        .filter(|(_, line)| !line.is_empty())
        .collect();
    let file_name = |path: &PathBuf| path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_string();
    // One time per line, in image order.
    if lines.iter().all(|(_, line)| parse_time(line).is_some()) {
        if lines.len() != files.len() {
            return Err(format!("{} times listed for {} images", lines.len(), files.len()));
        }
        return Ok(lines.iter().filter_map(|(_, line)| parse_time(line)).collect());
    }
    // NAME SECONDS per line.
    let mut by_name = std::collections::HashMap::new();
    for (number, line) in &lines {
        let mut fields = line.split_whitespace();
        let (Some(name), Some(time)) = (fields.next(), fields.next()) else {
            return Err(format!("line {number}: expected `NAME SECONDS`, found {line:?}"));
        };
        let time = parse_time(time).ok_or_else(|| format!("line {number}: {time:?} is not a time in seconds"))?;
        by_name.insert(name.to_string(), time);
    }
    files
        .iter()
        .map(|file| {
            by_name.get(&file_name(file)).copied().ok_or_else(|| format!("no time listed for {}", file_name(file)))
        })
        .collect()
}

fn times_from_names(files: &[PathBuf]) -> Option<Vec<Duration>> {
    files
        .iter()
        .map(|file| {
            let stem = file.file_stem()?.to_str()?;
            if stem.len() >= 16 && stem.bytes().all(|b| b.is_ascii_digit()) {
                return Some(Duration::from_nanos(stem.parse().ok()?));
            }
            if stem.contains('.') {
                return parse_time(stem);
            }
            None
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_images(dir: &Path, names: &[&str]) {
        for (i, name) in names.iter().enumerate() {
            RgbImage::from_pixel(4, 3, image::Rgb([i as u8, 0, 0])).save(dir.join(name)).unwrap();
        }
    }

    fn fast() -> ReplayOptions {
        ReplayOptions { pace: Pace::AsFastAsPossible, ..ReplayOptions::default() }
    }

    fn drain(source: &mut ReplaySource) -> Vec<Frame> {
        std::iter::from_fn(|| source.next_frame().ok()).take(100).collect()
    }

    #[test]
    fn kitti_datetimes_and_plain_seconds() {
        assert_eq!(parse_time("1.5"), Some(Duration::from_millis(1500)));
        let t = parse_time("2011-09-26 13:02:25.964389445").unwrap();
        // 2011-09-26 is day 15243 since the epoch.
        assert_eq!(t.as_secs(), 15_243 * 86_400 + 13 * 3600 + 2 * 60 + 25);
        assert_eq!(t.subsec_nanos(), 964_389_445);
        assert_eq!(parse_time("1797096930.440140963"), Some(Duration::new(1_797_096_930, 440_140_963)));
        assert_eq!(parse_time("-1.0"), None);
        assert_eq!(parse_time("2011-13-26 13:02:25"), None);
    }

    #[test]
    fn listing_with_names_sets_times_and_order() {
        let dir = tempfile::tempdir().unwrap();
        write_images(dir.path(), &["a.png", "b.png", "c.png"]);
        std::fs::write(dir.path().join("timestamps.txt"), "# file time\nb.png 10.1\na.png 10.0 extra\nc.png 10.25\n")
            .unwrap();
        let mut source = ReplaySource::open_dir(dir.path(), fast()).unwrap();
        let frames = drain(&mut source);
        assert_eq!(frames.len(), 3);
        let capture: Vec<f64> =
            frames.iter().map(|f| f.time.capture.duration_since(UNIX_EPOCH).unwrap().as_secs_f64()).collect();
        assert!((capture[0] - 10.0).abs() < 1e-9 && (capture[2] - 10.25).abs() < 1e-9, "{capture:?}");
        assert_eq!(frames[1].image.get_pixel(0, 0).0[0], 1, "b.png is the second image");
        assert!(matches!(source.next_frame(), Err(CameraError::Ended { .. })));
    }

    #[test]
    fn names_as_times_and_nominal_rate() {
        let dir = tempfile::tempdir().unwrap();
        write_images(dir.path(), &["1700000000000000000.png", "1700000000050000000.png"]);
        let frames = drain(&mut ReplaySource::open_dir(dir.path(), fast()).unwrap());
        let gap = frames[1].time.sensor.unwrap() - frames[0].time.sensor.unwrap();
        assert_eq!(gap, Duration::from_millis(50));

        let plain = tempfile::tempdir().unwrap();
        write_images(plain.path(), &["x.png", "y.png"]);
        let options = ReplayOptions { fps: 4.0, ..fast() };
        let frames = drain(&mut ReplaySource::open_dir(plain.path(), options).unwrap());
        assert_eq!(frames[1].time.sensor, Some(Duration::from_millis(250)));
    }

    #[test]
    fn looping_keeps_times_increasing() {
        let images = vec![RgbImage::new(2, 2); 3];
        let options = ReplayOptions { looping: true, ..fast() };
        let mut source = ReplaySource::from_images("seq:test", images, Duration::from_millis(100), options).unwrap();
        let frames: Vec<Frame> = (0..7).map(|_| source.next_frame().unwrap()).collect();
        let sensor: Vec<u128> = frames.iter().map(|f| f.time.sensor.unwrap().as_millis()).collect();
        assert_eq!(sensor, [0, 100, 200, 300, 400, 500, 600]);
        assert_eq!(frames[6].sequence, 6);
    }

    #[test]
    fn a_replay_in_step_with_another_loops_on_its_span() {
        // Three frames 100 ms apart would loop every 300 ms; in step with a
        // recording that spans 450 ms they loop every 450 ms.
        let images = vec![RgbImage::new(2, 2); 3];
        let origin =
            ReplayOrigin { at: Instant::now(), recorded: Duration::ZERO, loop_span: Some(Duration::from_millis(450)) };
        let options = ReplayOptions { looping: true, origin: Some(origin), ..fast() };
        let mut source = ReplaySource::from_images("seq:in-step", images, Duration::from_millis(100), options).unwrap();
        let sensor: Vec<u128> = (0..7).map(|_| source.next_frame().unwrap().time.sensor.unwrap().as_millis()).collect();
        assert_eq!(sensor, [0, 100, 200, 450, 550, 650, 900]);
    }

    #[test]
    fn recorded_pace_waits_between_frames() {
        let images = vec![RgbImage::new(2, 2); 4];
        let options =
            ReplayOptions { pace: Pace::Recorded { speed: 2.0 }, stamp: Stamp::Arrival, ..Default::default() };
        let mut source = ReplaySource::from_images("seq:paced", images, Duration::from_millis(40), options).unwrap();
        let start = Instant::now();
        let frames = drain(&mut source);
        let elapsed = start.elapsed();
        // Three intervals of 40 ms at double speed: 60 ms.
        assert!(elapsed >= Duration::from_millis(60) && elapsed < Duration::from_millis(400), "{elapsed:?}");
        let spacing = frames[3].time.capture.duration_since(frames[0].time.capture).unwrap();
        // Stamped when due: the pace itself, whatever the sleeps overshot.
        let off = spacing.as_secs_f64() - 0.060;
        assert!(off.abs() < 1e-3, "arrival stamps follow the pace: {spacing:?}");
    }

    #[test]
    fn an_origin_sets_when_each_frame_is_due_and_stamped() {
        let images = vec![RgbImage::new(2, 2); 3];
        // Frames recorded at 0, 50 and 100 ms; recorded time 50 ms falls 80 ms
        // from now: the first frame is a past one (due 30 ms from now), the
        // others 80 and 130 ms from now.
        let (now, wall) = (Instant::now(), SystemTime::now());
        let origin =
            ReplayOrigin { at: now + Duration::from_millis(80), recorded: Duration::from_millis(50), loop_span: None };
        let options = ReplayOptions { stamp: Stamp::Arrival, origin: Some(origin), ..Default::default() };
        let mut source = ReplaySource::from_images("seq:origin", images, Duration::from_millis(50), options).unwrap();
        for due_ms in [30, 80, 130] {
            let frame = source.next_frame().unwrap();
            let delivered = now.elapsed();
            assert!(delivered >= Duration::from_millis(due_ms), "delivered at {delivered:?}, due at {due_ms} ms");
            let stamp = frame.time.capture.duration_since(wall).unwrap().as_secs_f64() * 1e3;
            assert!((stamp - due_ms as f64).abs() < 5.0, "stamped {stamp:.1} ms, due at {due_ms} ms");
        }
        // Asked for late, a frame is handed over at once, stamped when it was due.
        std::thread::sleep(Duration::from_millis(100));
        let mut late =
            ReplaySource::from_images("seq:late", vec![RgbImage::new(2, 2)], Duration::from_millis(50), options)
                .unwrap();
        let frame = late.next_frame().unwrap();
        let stamp = frame.time.capture.duration_since(wall).unwrap().as_secs_f64() * 1e3;
        assert!((stamp - 30.0).abs() < 5.0, "a late frame stamped {stamp:.1} ms, due at 30 ms");
    }

    #[test]
    fn bad_directories_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let err = ReplaySource::open_dir(dir.path(), fast()).err().unwrap().to_string();
        assert!(err.contains("no .png or .jpg"), "{err}");
        write_images(dir.path(), &["a.png", "b.png"]);
        std::fs::write(dir.path().join("timestamps.txt"), "a.png 1.0\nb.png soon\n").unwrap();
        let err = ReplaySource::open_dir(dir.path(), fast()).err().unwrap().to_string();
        assert!(err.contains("timestamps.txt") && err.contains("line 2"), "{err}");
        std::fs::write(dir.path().join("timestamps.txt"), "a.png 2.0\nb.png 1.0\n").unwrap();
        let err = ReplaySource::open_dir(dir.path(), fast()).err().unwrap().to_string();
        assert!(err.contains("must increase") && err.contains("b.png"), "{err}");
        std::fs::write(dir.path().join("timestamps.txt"), "1.0\n").unwrap();
        let err = ReplaySource::open_dir(dir.path(), fast()).err().unwrap().to_string();
        assert!(err.contains("1 times listed for 2 images"), "{err}");
        let err = ReplaySource::open_dir(&dir.path().join("missing"), fast()).err().unwrap().to_string();
        assert!(err.contains("missing") && err.contains("cannot open"), "{err}");
        let options = ReplayOptions { pace: Pace::Recorded { speed: 0.0 }, ..fast() };
        let err = ReplaySource::open_dir(dir.path(), options).err().unwrap().to_string();
        assert!(err.contains("speed"), "{err}");
        std::fs::remove_file(dir.path().join("timestamps.txt")).unwrap();
        std::fs::write(dir.path().join("b.png"), b"not a png").unwrap();
        let mut source = ReplaySource::open_dir(dir.path(), fast()).unwrap();
        source.next_frame().unwrap();
        let err = source.next_frame().unwrap_err().to_string();
        assert!(err.contains("b.png"), "{err}");
    }
}
