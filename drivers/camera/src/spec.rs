//! Camera sources named by one string, as the CLI and the daemon's configuration name them:
//! `v4l2:/dev/video0` (or `v4l2:C920`, `v4l2:usb-0000:00:14.0-1`), `genicam:Fake_1`
//! (or an aravis id or IP address), `dir:/data/run1`.

use std::path::PathBuf;
use std::str::FromStr;
use std::time::Duration;

use crate::error::CameraError;
use crate::pixel::PixelFormat;
use crate::replay::{ReplayOptions, ReplaySource};
use crate::source::CameraSource;
use crate::v4l2::{DeviceSelector, V4l2Config, V4l2Source};

/// Which camera to open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceSpec {
    V4l2(DeviceSelector),
    Genicam(String),
    Dir(PathBuf),
}

impl FromStr for SourceSpec {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let (kind, address) = text.split_once(':').ok_or_else(|| {
            format!("camera source {text:?} is not KIND:ADDRESS (v4l2:/dev/video0, genicam:Fake_1, dir:PATH)")
        })?;
        if address.is_empty() {
            return Err(format!("camera source {text:?} has no address after {kind:?}"));
        }
        match kind {
            "v4l2" => Ok(Self::V4l2(DeviceSelector::parse(address))),
            "genicam" => Ok(Self::Genicam(address.to_string())),
            "dir" => Ok(Self::Dir(PathBuf::from(address))),
            _ => Err(format!("camera source {text:?}: unknown kind {kind:?} (v4l2, genicam or dir)")),
        }
    }
}

/// Settings that apply to whichever source is opened; each source uses those it has.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceSettings {
    /// Frame size to negotiate (V4L2 requires one; GenICam keeps the camera's region).
    pub size: Option<(u32, u32)>,
    pub format: Option<PixelFormat>,
    pub fps: Option<f64>,
    pub exposure_us: Option<f64>,
    pub gain_db: Option<f64>,
    #[cfg(feature = "genicam")]
    pub trigger: crate::genicam::Trigger,
    pub timeout: Duration,
    pub replay: ReplayOptions,
}

impl Default for SourceSettings {
    fn default() -> Self {
        Self {
            size: None,
            format: None,
            fps: None,
            exposure_us: None,
            gain_db: None,
            #[cfg(feature = "genicam")]
            trigger: crate::genicam::Trigger::FreeRun,
            timeout: Duration::from_secs(2),
            replay: ReplayOptions::default(),
        }
    }
}

/// Opens the source `spec` names, with `settings`.
pub fn open(spec: &SourceSpec, settings: &SourceSettings) -> Result<Box<dyn CameraSource>, CameraError> {
    let unused = |device: String, setting: &str| CameraError::Config {
        device,
        setting: setting.into(),
        reason: "does not apply to this kind of source".into(),
    };
    match spec {
        SourceSpec::V4l2(selector) => {
            let (width, height) = settings.size.ok_or_else(|| CameraError::Config {
                device: selector.to_string(),
                setting: "size".into(),
                reason: "a V4L2 source needs a frame size (WIDTHxHEIGHT)".into(),
            })?;
            if settings.exposure_us.is_some() || settings.gain_db.is_some() {
                return Err(unused(selector.to_string(), "exposure/gain"));
            }
            let config = V4l2Config {
                format: settings.format,
                fps: settings.fps,
                timeout: settings.timeout,
                ..V4l2Config::new(selector.clone(), width, height)
            };
            Ok(Box::new(V4l2Source::open(config)?))
        }
        #[cfg(feature = "genicam")]
        SourceSpec::Genicam(id) => {
            use crate::genicam::{GenicamConfig, GenicamSource};
            if settings.size.is_some() {
                return Err(unused(format!("genicam:{id}"), "size"));
            }
            let config = GenicamConfig {
                pixel_format: settings.format,
                exposure_us: settings.exposure_us,
                gain_db: settings.gain_db,
                frame_rate: settings.fps,
                trigger: settings.trigger.clone(),
                timeout: settings.timeout,
                ..GenicamConfig::new(id)
            };
            Ok(Box::new(GenicamSource::open(config)?))
        }
        #[cfg(not(feature = "genicam"))]
        SourceSpec::Genicam(id) => Err(CameraError::Config {
            device: format!("genicam:{id}"),
            setting: "kind".into(),
            reason: "this build has no GenICam support (cargo feature `genicam`)".into(),
        }),
        SourceSpec::Dir(path) => {
            let name = format!("dir:{}", path.display());
            for (set, setting) in [
                (settings.size.is_some(), "size"),
                (settings.format.is_some(), "format"),
                (settings.exposure_us.is_some() || settings.gain_db.is_some(), "exposure/gain"),
            ] {
                if set {
                    return Err(unused(name, setting));
                }
            }
            let replay = ReplayOptions { fps: settings.fps.unwrap_or(settings.replay.fps), ..settings.replay };
            Ok(Box::new(ReplaySource::open_dir(path, replay)?))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        assert_eq!("v4l2:/dev/video2".parse(), Ok(SourceSpec::V4l2(DeviceSelector::Path("/dev/video2".into()))));
        assert_eq!("v4l2:C920".parse(), Ok(SourceSpec::V4l2(DeviceSelector::Name("C920".into()))));
        assert_eq!("genicam:Fake_1".parse(), Ok(SourceSpec::Genicam("Fake_1".into())));
        assert_eq!("dir:run/cam".parse(), Ok(SourceSpec::Dir("run/cam".into())));
        assert!("/dev/video0".parse::<SourceSpec>().unwrap_err().contains("KIND:ADDRESS"));
        assert!("usb:1".parse::<SourceSpec>().unwrap_err().contains("unknown kind \"usb\""));
        assert!("dir:".parse::<SourceSpec>().unwrap_err().contains("no address"));
    }

    #[test]
    fn settings_a_source_cannot_use_are_refused() {
        let settings = SourceSettings { size: None, ..SourceSettings::default() };
        let err = open(&"v4l2:/dev/video0".parse().unwrap(), &settings).err().unwrap().to_string();
        assert!(err.contains("size") && err.contains("WIDTHxHEIGHT"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        let spec = SourceSpec::Dir(dir.path().to_path_buf());
        let settings = SourceSettings { format: Some(PixelFormat::Yuyv), ..SourceSettings::default() };
        let err = open(&spec, &settings).err().unwrap().to_string();
        assert!(err.contains("format: does not apply"), "{err}");
    }
}
