//! One toolbox session: the loaded frames, the current extrinsic with its undo
//! and redo stacks, and the last automatic calibration. Pure values apart from
//! the calibration thread [`Session::start_calibration`] spawns.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use image::RgbImage;
use nalgebra::{Point2, Point3};
use serde::Deserialize;
use serde_json::{json, Value};

use crate::calibrate::{CalibrateParams, Calibrator, FrameInput, IterationDebug};
use crate::cloud::PointCloud;
use crate::geometry::{CameraModel, Distortion, Extrinsic};
use crate::io::extrinsic::{
    extrinsic_from_matrix, format_extrinsic_json, format_kitti, format_ros_static_transform, format_urdf_joint,
    matrix_rows,
};
use crate::io::image::encode_png;
use crate::lip::{render_lip, LipParams, NO_POINT};
use crate::metrics::{camera_centre_in_lidar, extrinsic_errors, lidar_frame_euler, perturb_in_lidar_frame};
use crate::overlay::{draw_iteration, DebugPicture};
use crate::segment::{GraphSegmenter, Segmenter};

/// Largest single nudge: 10° or 1 m.
const MAX_NUDGE_DEG: f64 = 10.0;
const MAX_NUDGE_M: f64 = 1.0;
/// Undo steps kept.
const MAX_UNDO: usize = 1000;

/// A frame pair loaded into the toolbox.
#[derive(Debug, Clone)]
pub struct UiFrame {
    pub name: String,
    pub image: RgbImage,
    pub cloud: PointCloud,
    pub camera: CameraModel,
    pub truth: Option<Extrinsic>,
}

/// What the toolbox refuses, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SessionError {
    #[error("no frame {0}")]
    NoSuchFrame(usize),
    #[error("no calibration iteration {0} (run the automatic calibration first)")]
    NoSuchIteration(usize),
    #[error("unknown picture {0:?} (lip.png, lip_masks.png, rgb_masks.png, matches.png)")]
    UnknownPicture(String),
    #[error("nothing to undo")]
    NothingToUndo,
    #[error("nothing to redo")]
    NothingToRedo,
    #[error("no automatic result yet")]
    NoAutoResult,
    #[error("reset to {0:?}: use \"initial\" or \"auto\"")]
    UnknownReset(String),
    #[error("amount: {0}")]
    BadAmount(String),
    #[error("T_camera_lidar: {0}")]
    BadMatrix(String),
    #[error("pairs: {0}")]
    Pairs(String),
    #[error("a calibration is already running")]
    Busy,
}

/// The pose parameter a nudge moves (rotations about, translations of the camera
/// centre along, the LiDAR axes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    Roll,
    Pitch,
    Yaw,
    X,
    Y,
    Z,
}

/// Export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    Json,
    Kitti,
    Ros,
    Urdf,
}

impl std::str::FromStr for ExportFormat {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "json" => Ok(Self::Json),
            "kitti" => Ok(Self::Kitti),
            "ros" => Ok(Self::Ros),
            "urdf" => Ok(Self::Urdf),
            _ => Err(format!("format {text:?}: use json, kitti, ros or urdf")),
        }
    }
}

impl ExportFormat {
    pub fn extension(self) -> &'static str {
        match self {
            Self::Json => "json",
            Self::Kitti => "txt",
            Self::Ros => "ros.txt",
            Self::Urdf => "urdf",
        }
    }
}

#[derive(Debug, Clone)]
enum CalibrationStatus {
    Idle,
    Running { started: Instant },
    Done { seconds: f64, diagnostics: Value },
    Failed { seconds: f64, message: String },
}

/// The toolbox's state.
pub struct Session {
    /// Shared with a running calibration thread, which reads them without the session lock.
    frames: Arc<[UiFrame]>,
    images_png: Vec<Vec<u8>>,
    initial: Extrinsic,
    current: Extrinsic,
    undo: Vec<Extrinsic>,
    redo: Vec<Extrinsic>,
    auto: Option<Extrinsic>,
    calibration: CalibrationStatus,
    debug: Vec<IterationDebug>,
    lip: LipParams,
    frame_ids: (String, String),
    /// What automatic calibration segments with (loaded once).
    segmenter: Arc<dyn Segmenter>,
}

fn finite(value: f64) -> Value {
    if value.is_finite() {
        json!(value)
    } else {
        Value::Null
    }
}

impl Session {
    /// A session on `frames` (at least one) starting from `initial`.
    pub fn new(frames: Vec<UiFrame>, initial: Extrinsic) -> Self {
        let images_png = frames.iter().map(|f| encode_png(&image::DynamicImage::ImageRgb8(f.image.clone()))).collect();
        Self {
            frames: frames.into(),
            images_png,
            initial,
            current: initial,
            undo: Vec::new(),
            redo: Vec::new(),
            auto: None,
            calibration: CalibrationStatus::Idle,
            debug: Vec::new(),
            lip: LipParams::default(),
            frame_ids: ("lidar".into(), "camera_optical".into()),
            segmenter: Arc::new(GraphSegmenter::default()),
        }
    }

    /// Automatic calibration segments with `segmenter` instead of the weight-free default.
    pub fn with_segmenter(mut self, segmenter: Arc<dyn Segmenter>) -> Self {
        self.segmenter = segmenter;
        self
    }

    pub fn current(&self) -> Extrinsic {
        self.current
    }

    fn frame(&self, index: usize) -> Result<&UiFrame, SessionError> {
        self.frames.get(index).ok_or(SessionError::NoSuchFrame(index))
    }

    fn errors_json(&self, t: &Extrinsic) -> Value {
        match self.frames.first().and_then(|f| f.truth) {
            Some(truth) => {
                let e = extrinsic_errors(t, &truth);
                json!({ "e_r_deg": e.e_r_deg, "e_t_m": e.e_t_m })
            }
            None => Value::Null,
        }
    }

    fn pose_json(t: &Extrinsic) -> Value {
        let euler = lidar_frame_euler(t).map(f64::to_degrees);
        let centre = camera_centre_in_lidar(t);
        json!({ "yaw_deg": euler.x, "pitch_deg": euler.y, "roll_deg": euler.z, "centre_m": [centre.x, centre.y, centre.z] })
    }

    /// Everything the page shows, as `GET /api/state` returns it.
    pub fn state_json(&self) -> Value {
        let frames: Vec<Value> = self
            .frames
            .iter()
            .map(|f| {
                let c = &f.camera;
                let distortion = match c.distortion {
                    Distortion::None => json!({ "model": "none" }),
                    Distortion::PlumbBob { k1, k2, p1, p2, k3 } => {
                        json!({ "model": "plumb_bob", "k": [k1, k2, p1, p2, k3] })
                    }
                    Distortion::Equidistant { k1, k2, k3, k4 } => {
                        json!({ "model": "equidistant", "k": [k1, k2, k3, k4] })
                    }
                };
                json!({
                    "name": f.name,
                    "width": c.width, "height": c.height,
                    "camera": { "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "distortion": distortion },
                    "points": f.cloud.len(),
                    "has_truth": f.truth.is_some(),
                })
            })
            .collect();
        let calibration = match &self.calibration {
            CalibrationStatus::Idle => json!({ "state": "idle" }),
            CalibrationStatus::Running { started } => {
                json!({ "state": "running", "elapsed_s": started.elapsed().as_secs_f64() })
            }
            CalibrationStatus::Done { seconds, diagnostics } => {
                json!({ "state": "done", "seconds": seconds, "diagnostics": diagnostics, "iterations": self.debug.len() })
            }
            CalibrationStatus::Failed { seconds, message } => {
                json!({ "state": "failed", "seconds": seconds, "message": message })
            }
        };
        json!({
            "frames": frames,
            "T_camera_lidar": matrix_rows(&self.current),
            "pose": Self::pose_json(&self.current),
            "initial": matrix_rows(&self.initial),
            "auto": self.auto.as_ref().map(matrix_rows),
            "errors": {
                "current": self.errors_json(&self.current),
                "initial": self.errors_json(&self.initial),
                "auto": self.auto.as_ref().map(|a| self.errors_json(a)),
            },
            "undo": self.undo.len(),
            "redo": self.redo.len(),
            "calibration": calibration,
        })
    }

    fn replace(&mut self, next: Extrinsic) {
        if self.undo.len() == MAX_UNDO {
            self.undo.remove(0);
        }
        self.undo.push(self.current);
        self.redo.clear();
        self.current = next;
    }

    /// Moves the current extrinsic by `amount` (° or m) about/along `axis` of the LiDAR frame.
    pub fn nudge(&mut self, axis: Axis, amount: f64) -> Result<(), SessionError> {
        let limit = if matches!(axis, Axis::X | Axis::Y | Axis::Z) { MAX_NUDGE_M } else { MAX_NUDGE_DEG };
        if !amount.is_finite() || amount.abs() > limit {
            return Err(SessionError::BadAmount(format!("{amount} is not within ±{limit}")));
        }
        let (mut ypr, mut shift) = ([0.0; 3], [0.0; 3]);
        match axis {
            Axis::Yaw => ypr[0] = amount,
            Axis::Pitch => ypr[1] = amount,
            Axis::Roll => ypr[2] = amount,
            Axis::X => shift[0] = amount,
            Axis::Y => shift[1] = amount,
            Axis::Z => shift[2] = amount,
        }
        let next = perturb_in_lidar_frame(&self.current, ypr, shift);
        self.replace(next);
        Ok(())
    }

    /// Sets the current extrinsic to a matrix (re-orthonormalised).
    pub fn set_matrix(&mut self, rows: &[[f64; 4]; 4]) -> Result<(), SessionError> {
        let m = nalgebra::Matrix4::from_fn(|r, c| rows[r][c]);
        let t = extrinsic_from_matrix(&m).map_err(SessionError::BadMatrix)?;
        self.replace(t);
        Ok(())
    }

    pub fn undo(&mut self) -> Result<(), SessionError> {
        let previous = self.undo.pop().ok_or(SessionError::NothingToUndo)?;
        self.redo.push(std::mem::replace(&mut self.current, previous));
        Ok(())
    }

    pub fn redo(&mut self) -> Result<(), SessionError> {
        let next = self.redo.pop().ok_or(SessionError::NothingToRedo)?;
        self.undo.push(std::mem::replace(&mut self.current, next));
        Ok(())
    }

    /// Back to the initial extrinsic or to the automatic result (undoable).
    pub fn reset(&mut self, to: &str) -> Result<(), SessionError> {
        let target = match to {
            "initial" => self.initial,
            "auto" => self.auto.ok_or(SessionError::NoAutoResult)?,
            other => return Err(SessionError::UnknownReset(other.into())),
        };
        self.replace(target);
        Ok(())
    }

    /// The frame's image as PNG.
    pub fn image_png(&self, index: usize) -> Result<Vec<u8>, SessionError> {
        self.frame(index)?;
        Ok(self.images_png[index].clone())
    }

    /// The frame's points for the page: per point x, y, z (LiDAR frame, m) and
    /// intensity as little-endian f32.
    pub fn points_bin(&self, index: usize) -> Result<Vec<u8>, SessionError> {
        let cloud = &self.frame(index)?.cloud;
        let mut bytes = Vec::with_capacity(cloud.len() * 16);
        for i in 0..cloud.len() {
            let p = cloud.points[i];
            for v in [p.x, p.y, p.z, cloud.intensity_at(i)] {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        Ok(bytes)
    }

    fn lip(&self, index: usize) -> Result<crate::lip::LipImage, SessionError> {
        let frame = self.frame(index)?;
        Ok(render_lip(&frame.cloud, &frame.camera, &self.current, &self.lip))
    }

    /// The LIP at the current extrinsic, as PNG.
    pub fn lip_png(&self, index: usize) -> Result<Vec<u8>, SessionError> {
        Ok(encode_png(&image::DynamicImage::ImageLuma8(self.lip(index)?.to_gray_image())))
    }

    /// A picture of calibration iteration `index` (`lip.png`, `lip_masks.png`, `rgb_masks.png`, `matches.png`).
    pub fn iteration_png(&self, index: usize, picture: &str) -> Result<Vec<u8>, SessionError> {
        let which = DebugPicture::ALL
            .into_iter()
            .find(|p| picture.strip_suffix(".png") == Some(p.stem()))
            .ok_or_else(|| SessionError::UnknownPicture(picture.into()))?;
        let it = self.debug.get(index).ok_or(SessionError::NoSuchIteration(index))?;
        Ok(encode_png(&image::DynamicImage::ImageRgb8(draw_iteration(&self.frames[0].image, it, which))))
    }

    /// Solves PnP from picked pairs: image pixels and LIP pixels, whose points the LIP
    /// at the current extrinsic names. Sets the result as the current extrinsic.
    pub fn solve_pairs(&mut self, index: usize, pairs: &[([f64; 2], [u32; 2])]) -> Result<Value, SessionError> {
        if pairs.len() < 4 {
            return Err(SessionError::Pairs(format!("{} pairs; PnP needs at least 4", pairs.len())));
        }
        let lip = self.lip(index)?;
        let frame = self.frame(index)?;
        let (mut points, mut pixels) = (Vec::new(), Vec::new());
        for (k, (image, [x, y])) in pairs.iter().enumerate() {
            if *x >= lip.width || *y >= lip.height || !image.iter().all(|v| v.is_finite()) {
                return Err(SessionError::Pairs(format!("pair {k}: outside the images")));
            }
            let point = lip.point[lip.index(*x, *y)];
            if point == NO_POINT {
                return Err(SessionError::Pairs(format!("pair {k}: no LiDAR point behind LIP pixel ({x}, {y})")));
            }
            points.push(frame.cloud.points[point as usize].cast::<f64>());
            pixels.push(Point2::new(image[0], image[1]));
        }
        let normalised: Vec<nalgebra::Vector2<f64>> = pixels
            .iter()
            .map(|px| {
                let ray = frame.camera.unproject(px);
                nalgebra::Vector2::new(ray.x / ray.z, ray.y / ray.z)
            })
            .collect();
        // Few hand-picked pairs: EPnP on all of them (no sampling), polished by LM; the
        // current extrinsic is the start when EPnP has no answer (near-planar picks).
        let start = crate::pnp::epnp(&points, &normalised).unwrap_or(self.current);
        let subset: Vec<usize> = (0..points.len()).collect();
        let pose = crate::pnp::refine_lm(&frame.camera, &points, &pixels, &subset, &start, 50);
        let errors: Vec<f64> = points
            .iter()
            .zip(&pixels)
            .map(|(p, px)| {
                frame.camera.project(&(pose * Point3::from(p.coords))).map_or(f64::INFINITY, |q| (q - px).norm())
            })
            .collect();
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        if !mean.is_finite() {
            return Err(SessionError::Pairs("the solution puts picked points behind the camera".into()));
        }
        self.replace(pose);
        Ok(json!({ "pairs": pairs.len(), "mean_error_px": finite(mean), "errors_px": errors }))
    }

    /// Starts the automatic calibration of all frames from the current extrinsic on its
    /// own thread; `state_json` reports progress and the result.
    pub fn start_calibration(session: &Arc<Mutex<Self>>) -> Result<(), SessionError> {
        let (frames, initial, segmenter) = {
            let mut s = session.lock().unwrap_or_else(|p| p.into_inner());
            if matches!(s.calibration, CalibrationStatus::Running { .. }) {
                return Err(SessionError::Busy);
            }
            s.calibration = CalibrationStatus::Running { started: Instant::now() };
            (Arc::clone(&s.frames), s.current, Arc::clone(&s.segmenter))
        };
        let shared = Arc::clone(session);
        std::thread::spawn(move || {
            let started = Instant::now();
            let params = CalibrateParams { keep_debug: true, ..CalibrateParams::default() };
            let calibrator = Calibrator::with_shared_segmenter(params, segmenter);
            let inputs: Vec<FrameInput<'_>> =
                frames.iter().map(|f| FrameInput::new(&f.cloud, &f.image, &f.camera)).collect();
            let result = calibrator.calibrate(&inputs, &initial);
            let seconds = started.elapsed().as_secs_f64();
            let mut s = shared.lock().unwrap_or_else(|p| p.into_inner());
            match result {
                Ok(calibration) => {
                    s.auto = Some(calibration.t_camera_lidar);
                    s.replace(calibration.t_camera_lidar);
                    s.calibration = CalibrationStatus::Done { seconds, diagnostics: calibration.diagnostics_json() };
                    s.debug = calibration.debug;
                }
                Err(err) => s.calibration = CalibrationStatus::Failed { seconds, message: err.to_string() },
            }
        });
        Ok(())
    }

    /// The current extrinsic in `format`.
    pub fn export(&self, format: ExportFormat) -> String {
        let (lidar, camera) = (&self.frame_ids.0, &self.frame_ids.1);
        match format {
            ExportFormat::Json => {
                let extra =
                    json!({ "origin": "manual", "frames": self.frames.iter().map(|f| &f.name).collect::<Vec<_>>() });
                format_extrinsic_json(&self.current, Some(&extra))
            }
            ExportFormat::Kitti => format_kitti(&self.current),
            ExportFormat::Ros => format_ros_static_transform(&self.current, lidar, camera),
            ExportFormat::Urdf => format_urdf_joint(&self.current, lidar, camera),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{simulate, SimParams};

    fn session() -> Session {
        let camera = CameraModel::pinhole(240, 160, 180.0, 180.0, 120.0, 80.0);
        let frame = simulate(&SimParams { seed: 2, seconds: Some(0.2), camera, ..SimParams::default() });
        let initial = perturb_in_lidar_frame(&frame.truth, [2.0, 0.0, 0.0], [0.0; 3]);
        let ui =
            UiFrame { name: "sim".into(), image: frame.image, cloud: frame.cloud, camera, truth: Some(frame.truth) };
        Session::new(vec![ui], initial)
    }

    #[test]
    fn nudges_move_exactly_and_undo_redo_reset_walk_the_history() {
        let mut s = session();
        let start = s.current();
        s.nudge(Axis::Yaw, 1.0).unwrap();
        s.nudge(Axis::Z, 0.05).unwrap();
        let e = extrinsic_errors(&s.current(), &start);
        assert!((e.euler_delta_deg[0] - 1.0).abs() < 1e-9 && (e.translation_delta_m[2] - 0.05).abs() < 1e-12, "{e:?}");
        s.undo().unwrap();
        let e = extrinsic_errors(&s.current(), &start);
        assert!((e.euler_delta_deg[0] - 1.0).abs() < 1e-9 && e.e_t_m < 1e-12);
        s.redo().unwrap();
        assert_eq!(s.redo(), Err(SessionError::NothingToRedo));
        s.reset("initial").unwrap();
        assert_eq!(s.current(), start);
        assert_eq!(s.reset("auto"), Err(SessionError::NoAutoResult));
        assert!(matches!(s.nudge(Axis::Roll, 45.0), Err(SessionError::BadAmount(_))));
        assert!(matches!(s.nudge(Axis::X, f64::NAN), Err(SessionError::BadAmount(_))));
        assert_eq!(s.state_json()["undo"], 3);
    }

    #[test]
    fn picked_pairs_solve_the_pose() {
        let mut s = session();
        let truth = s.frames[0].truth.unwrap();
        // Pick LIP pixels at the current extrinsic and the image pixels the truth puts their points at.
        let lip = s.lip(0).unwrap();
        let frame = &s.frames[0];
        let mut pairs = Vec::new();
        for y in (10..150).step_by(23) {
            for x in (10..230).step_by(37) {
                let point = lip.point[lip.index(x, y)];
                if point == NO_POINT {
                    continue;
                }
                let p = frame.cloud.points[point as usize].cast::<f64>();
                if let Some(px) = frame.camera.project(&(truth * p)) {
                    pairs.push(([px.x, px.y], [x, y]));
                }
            }
        }
        assert!(pairs.len() >= 8, "{} pairs", pairs.len());
        let report = s.solve_pairs(0, &pairs).unwrap();
        let e = extrinsic_errors(&s.current(), &truth);
        assert!(e.e_r_deg < 0.05 && e.e_t_m < 0.01, "{e:?} {report}");
        assert!(matches!(s.solve_pairs(0, &pairs[..3]), Err(SessionError::Pairs(_))));
        assert!(matches!(s.solve_pairs(0, &[([1.0, 1.0], [999, 0]); 4]), Err(SessionError::Pairs(_))));
    }

    #[test]
    fn exports_name_the_formats() {
        let s = session();
        assert!(s.export(ExportFormat::Kitti).starts_with("Tr_velo_to_cam:"));
        assert!(s.export(ExportFormat::Urdf).contains("<joint"));
        let json: Value = serde_json::from_str(&s.export(ExportFormat::Json)).unwrap();
        assert_eq!(json["origin"], "manual");
        assert!("yaml".parse::<ExportFormat>().is_err());
    }
}
