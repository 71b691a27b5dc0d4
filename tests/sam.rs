//! MobileSAM segmentation end to end over the real ONNX Runtime, with the
//! stand-in encoder/decoder `scripts/sam_standin.py` builds (the real weights
//! cannot be fetched here): loading, interface checks, preprocessing, prompt
//! batching (dynamic and batch-1 decoders), AMG filters and NMS.
//!
//! Needs `ORT_DYLIB_PATH` (libonnxruntime from the PyPI `onnxruntime` wheel)
//! and a Python with the `onnx` package (`LCEC_SAM_PYTHON`, else `python3`).
//! `.ci/run` provides both; elsewhere the tests skip loudly when either is
//! missing, and fail when `CI` is set.
#![cfg(feature = "sam")]

mod common;
use common::lcec;

use std::path::{Path, PathBuf};
use std::process::Command;

use image::{Rgb, RgbImage};
use lcec::segment::sam::{AmgParams, PromptBatch, SamError, SamParams, SamSegmenter};
use lcec::segment::{SegmentInput, Segmenter};

fn python() -> PathBuf {
    std::env::var_os("LCEC_SAM_PYTHON").map(PathBuf::from).unwrap_or_else(|| "python3".into())
}

/// Says loudly why a test does not run, and returns `None`; under CI a
/// missing test environment is a failure instead.
fn missing<T>(what: String) -> Option<T> {
    assert!(std::env::var_os("CI").is_none(), "CI must provide the SAM test environment: {what}");
    eprintln!("\n!!! SKIPPED: {what} — run scripts/sam-test-env.sh (see README, MobileSAM) !!!\n");
    None
}

/// Runs `scripts/SCRIPT ARGS...` with the test Python; `None` (after saying
/// why) when it cannot run.
fn python_script(script: &str, args: &[&std::ffi::OsStr]) -> Option<()> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts").join(script);
    match Command::new(python()).arg(&script).args(args).output() {
        Ok(out) if out.status.success() => Some(()),
        Ok(out) => missing(format!("{} failed: {}", script.display(), String::from_utf8_lossy(&out.stderr).trim())),
        Err(e) => missing(format!("cannot run {}: {e}", python().display())),
    }
}

/// The stand-in models in a fresh directory, or `None` (after saying why)
/// when ONNX Runtime or the `onnx` package is genuinely absent outside CI.
fn standin_models(batch_one: bool) -> Option<tempfile::TempDir> {
    match std::env::var_os("ORT_DYLIB_PATH") {
        Some(p) if Path::new(&p).is_file() => {}
        _ => return missing("ORT_DYLIB_PATH does not name libonnxruntime".into()),
    }
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec![dir.path().as_os_str()];
    if batch_one {
        args.push("--batch-one".as_ref());
    }
    python_script("sam_standin.py", &args)?;
    Some(dir)
}

const WIDTH: u32 = 1280;

/// Grey background with three flat-coloured boxes; returns the image and
/// each box's pixel set. 1280 px wide, the image is resized by 0.8 for the
/// encoder, so the stand-in's 16-px embedding cells are 20 image px: the
/// boxes sit on that grid, and each cell is one colour.
fn shapes_image() -> (RgbImage, Vec<Vec<bool>>) {
    let (w, h) = (WIDTH, 960u32);
    let mut image = RgbImage::from_pixel(w, h, Rgb([90, 90, 90]));
    let shapes = [
        ([100, 100, 460, 360], [220, 40, 40]),
        ([640, 120, 1000, 440], [40, 60, 230]),
        ([300, 560, 1020, 760], [40, 200, 60]),
    ];
    let mut truth = Vec::new();
    for ([x0, y0, x1, y1], colour) in &shapes {
        let mut pixels = vec![false; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                if (*x0..*x1).contains(&x) && (*y0..*y1).contains(&y) {
                    image.put_pixel(x, y, Rgb(*colour));
                    pixels[(y * w + x) as usize] = true;
                }
            }
        }
        truth.push(pixels);
    }
    (image, truth)
}

fn iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count() as f64;
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count() as f64;
    inter / union
}

fn params(points_per_side: usize) -> SamParams {
    SamParams { amg: AmgParams { points_per_side, ..Default::default() }, ..Default::default() }
}

#[test]
fn one_mask_per_flat_shape_with_the_dynamic_batch_decoder() {
    let Some(models) = standin_models(false) else { return };
    let sam = SamSegmenter::load(models.path(), params(16)).unwrap();
    assert_eq!(sam.prompt_batch(), PromptBatch::Dynamic);
    let (image, truth) = shapes_image();
    let masks = sam.generate(&image).unwrap();
    for (i, shape) in truth.iter().enumerate() {
        let best = masks.iter().map(|m| iou(&m.bitmap, shape)).fold(0.0, f64::max);
        assert!(best > 0.95, "shape {i}: best mask IoU {best:.3}");
    }
    // Three shapes and the background; NMS leaves no duplicates.
    assert_eq!(masks.len(), 4, "{:?}", masks.iter().map(|m| m.bbox).collect::<Vec<_>>());
    assert!(masks.iter().all(|m| m.predicted_iou > 0.88 && m.stability >= 0.95));
    // The same through the Segmenter trait: lcec masks with geometry.
    let lcec_masks = sam.segment(&SegmentInput::rgb(&image)).unwrap();
    assert_eq!(lcec_masks.len(), 4);
    assert!(lcec_masks.iter().all(|m| m.corners.len() >= 3));
}

#[test]
fn the_official_batch_one_export_gives_the_same_masks() {
    let (Some(dynamic), Some(one)) = (standin_models(false), standin_models(true)) else { return };
    let a = SamSegmenter::load(dynamic.path(), params(8)).unwrap();
    let b = SamSegmenter::load(one.path(), params(8)).unwrap();
    assert_eq!(b.prompt_batch(), PromptBatch::One);
    let (image, _) = shapes_image();
    let (ma, mb) = (a.generate(&image).unwrap(), b.generate(&image).unwrap());
    assert!(!ma.is_empty());
    assert_eq!(ma.iter().map(|m| m.bbox).collect::<Vec<_>>(), mb.iter().map(|m| m.bbox).collect::<Vec<_>>());
}

#[test]
fn filters_and_crop_layers_change_what_survives() {
    let Some(models) = standin_models(false) else { return };
    let (image, truth) = shapes_image();
    // Above every token's predicted IoU (0.97 at most): nothing survives.
    let mut strict = params(8);
    strict.amg.pred_iou_thresh = 0.98;
    assert!(SamSegmenter::load(models.path(), strict).unwrap().generate(&image).unwrap().is_empty());
    // One crop layer: shapes are still found, and masks cut by an inner crop edge are gone.
    let mut cropped = params(8);
    cropped.amg.crop_n_layers = 1;
    let masks = SamSegmenter::load(models.path(), cropped).unwrap().generate(&image).unwrap();
    for (i, shape) in truth.iter().enumerate() {
        let best = masks.iter().map(|m| iou(&m.bitmap, shape)).fold(0.0, f64::max);
        assert!(best > 0.9, "shape {i} with crops: best IoU {best:.3}");
    }
}

#[test]
fn the_lip_is_segmented_only_where_it_has_points() {
    let Some(models) = standin_models(false) else { return };
    let sam = SamSegmenter::load(models.path(), params(16)).unwrap();
    let (_, truth) = shapes_image();
    // A LIP-like grey image: the boxes bright, the rest dark.
    let grey: Vec<u8> = (0..truth[0].len())
        .map(|p| {
            if truth[0][p] {
                220
            } else if truth[1][p] {
                140
            } else {
                30
            }
        })
        .collect();
    // Only the left half has LiDAR points.
    let valid: Vec<bool> = (0..grey.len()).map(|p| p % (WIDTH as usize) < 600).collect();
    let input = SegmentInput { width: WIDTH, height: 960, channels: 1, pixels: &grey, valid: Some(&valid) };
    let masks = sam.segment(&input).unwrap();
    assert!(!masks.is_empty());
    assert!(masks.iter().all(|m| m.bbox.x1 < 600), "masks stay on valid pixels");
    let red = &truth[0];
    assert!(masks.iter().any(|m| m.area.abs_diff(red.iter().filter(|&&b| b).count()) < 3000), "the red box");
}

#[test]
fn bad_model_directories_are_named_errors() {
    let Some(models) = standin_models(false) else { return };
    let empty = tempfile::tempdir().unwrap();
    match SamSegmenter::load(empty.path(), SamParams::default()) {
        Err(SamError::MissingModel { file }) => assert!(file.ends_with("encoder.onnx")),
        other => panic!("{:?}", other.err()),
    }
    // The encoder where the decoder should be: the interface check names what is wrong.
    let swapped = SamParams { decoder_file: "encoder.onnx".into(), ..Default::default() };
    let err = SamSegmenter::load(models.path(), swapped).err().expect("refused");
    let text = err.to_string();
    assert!(matches!(err, SamError::Interface { .. }), "{text}");
    assert!(text.contains("encoder.onnx") && text.contains("image_embeddings"), "{text}");
    // Not an ONNX file at all.
    std::fs::write(empty.path().join("encoder.onnx"), b"not a model").unwrap();
    std::fs::write(empty.path().join("decoder.onnx"), b"not a model").unwrap();
    let err = SamSegmenter::load(empty.path(), SamParams::default()).err().expect("refused");
    assert!(matches!(err, SamError::Load { .. }), "{err}");
}

#[test]
fn calibrate_with_sam_runs_the_real_runtime_and_explains_a_missing_one() {
    let Some(models) = standin_models(false) else { return };
    let dir = tempfile::tempdir().unwrap();
    assert!(lcec(&["sim", "frame", "--seed", "2"], dir.path()).status.success());
    let model_dir = models.path().to_str().unwrap();
    let stderr = |out: &std::process::Output| String::from_utf8_lossy(&out.stderr).to_string();

    let out = lcec(&["calibrate", "frame", "--segmenter", "sam"], dir.path());
    assert!(!out.status.success() && stderr(&out).contains("--model-dir"), "{}", stderr(&out));

    let args = ["calibrate", "frame", "--segmenter", "sam", "--model-dir", model_dir, "--output", "r.json"];
    let out = Command::new(env!("CARGO_BIN_EXE_lcec"))
        .args(args)
        .current_dir(dir.path())
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .output()
        .unwrap();
    let text = stderr(&out);
    assert!(!out.status.success(), "{text}");
    assert!(text.contains("ONNX Runtime not found") && text.contains("pip install onnxruntime"), "{text}");
    assert!(!dir.path().join("r.json").exists(), "no result without a segmenter");

    // With the runtime: the whole pipeline runs on the stand-in's masks. The
    // stand-in is no MobileSAM, so the calibration may be refused, but only
    // with a calibration message, never a crash or a runtime error.
    let out = lcec(&args, dir.path());
    let text = stderr(&out);
    assert!(!text.contains("panicked") && !text.contains("SAM decoder failed"), "{text}");
    assert_eq!(out.status.success(), dir.path().join("r.json").exists(), "{text}");
    if !out.status.success() {
        assert!(text.contains("calibration failed"), "{text}");
    }
}

#[test]
fn preprocessing_resizes_exactly_as_pillow() {
    let dir = tempfile::tempdir().unwrap();
    // Noise plus gradients: every tap weight matters.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let image = RgbImage::from_fn(1200, 800, |x, y| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let n = (state >> 56) as u32;
        Rgb([((x / 5 + n) % 256) as u8, ((y / 3 + n / 2) % 256) as u8, (n ^ (x + y)) as u8])
    });
    let small = image::imageops::crop_imm(&image, 0, 0, 300, 200).to_image();
    for (name, source, (w, h)) in
        [("down", &image, (1024, 683)), ("up", &small, (1024, 683)), ("odd", &image, (517, 233))]
    {
        let (src, dst) = (dir.path().join(format!("{name}_in.png")), dir.path().join(format!("{name}_out.png")));
        source.save(&src).unwrap();
        let (ws, hs) = (w.to_string(), h.to_string());
        let args = [src.as_os_str(), dst.as_os_str(), ws.as_ref(), hs.as_ref()];
        if python_script("pil_resize.py", &args).is_none() {
            return;
        }
        let pillow = image::open(&dst).unwrap().to_rgb8();
        let ours = lcec::segment::sam::resize_bilinear_pil(source, w, h);
        let differing = pillow.as_raw().iter().zip(ours.as_raw()).filter(|(a, b)| a != b).count();
        assert_eq!(differing, 0, "{name}: {differing} bytes differ from Pillow");
    }
}

#[test]
fn lcecd_check_config_loads_and_validates_the_sam_segmenter() {
    let Some(models) = standin_models(false) else { return };
    let dir = tempfile::tempdir().unwrap();
    assert!(lcec(&["sim", "frame", "--seed", "2"], dir.path()).status.success());
    let config = |model_dir: &Path| {
        let text = format!(
            "[lidar]\nmodel = \"mid70\"\nhost_ip = \"127.0.0.1\"\nip = \"127.0.0.1\"\n\n\
             [camera]\nsource = \"dir:frame\"\nintrinsics = \"frame/camera.yaml\"\n\n\
             [extrinsic]\ninitial = \"frame/extrinsic_gt.json\"\n\n[state]\ndir = \"state\"\n\n\
             [segmenter]\nkind = \"sam\"\nmodel_dir = \"{}\"\n\n[segmenter.amg]\npoints_per_side = 8\n",
            model_dir.display()
        );
        let path = dir.path().join("lcecd.toml");
        std::fs::write(&path, text).unwrap();
        Command::new(env!("CARGO_BIN_EXE_lcecd")).arg("--check-config").arg(&path).output().unwrap()
    };
    let ok = config(models.path());
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    let empty = tempfile::tempdir().unwrap();
    let bad = config(empty.path());
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("segmenter.model_dir") && stderr.contains("encoder.onnx"), "{stderr}");
}

#[test]
fn the_web_toolbox_calibrates_with_sam() {
    use common::{free_tcp_port, http, wait_for_port, Process};
    let Some(models) = standin_models(false) else { return };
    let dir = tempfile::tempdir().unwrap();
    assert!(lcec(&["sim", "frame", "--seed", "2"], dir.path()).status.success());
    let refused = lcec(&["ui", "frame", "--segmenter", "sam"], dir.path());
    assert!(!refused.status.success() && String::from_utf8_lossy(&refused.stderr).contains("--model-dir"));
    let port = free_tcp_port();
    let _ui = Process(
        Command::new(env!("CARGO_BIN_EXE_lcec"))
            .args(["ui", "frame", "--segmenter", "sam", "--model-dir"])
            .arg(models.path())
            .args(["--bind", &format!("127.0.0.1:{port}"), "--token", "sam-test-token"])
            .current_dir(dir.path())
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    wait_for_port(port, std::time::Duration::from_secs(30), "lcec ui");
    let (status, _) = http(port, "POST", "/api/calibrate", None, &[]);
    assert_eq!(status, 200);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    let calibration = loop {
        let state: serde_json::Value = serde_json::from_slice(&http(port, "GET", "/api/state", None, &[]).1).unwrap();
        let calibration = state["calibration"].clone();
        if calibration["state"] != "running" {
            break calibration;
        }
        assert!(std::time::Instant::now() < deadline, "calibration still running");
        std::thread::sleep(std::time::Duration::from_millis(200));
    };
    // The stand-in is no MobileSAM: a refused calibration is fine, a segmenter failure is not.
    assert!(calibration["state"] == "done" || calibration["state"] == "failed", "{calibration}");
    assert!(!calibration.to_string().contains("segmenter"), "{calibration}");
}
