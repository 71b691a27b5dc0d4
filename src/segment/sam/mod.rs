//! MobileSAM (and SAM-family exports with the same interface) behind the
//! [`Segmenter`] trait, over ONNX Runtime loaded at run time.
//!
//! ONNX Runtime is not linked: `ort`'s `load-dynamic` opens
//! `libonnxruntime.so` when a [`SamSegmenter`] is loaded — from the
//! configured path, `ORT_DYLIB_PATH`, or the model directory — so the binary
//! builds offline everywhere and the weight-free segmenter works without it.
//! A missing or too old library is a [`SamError`] that says how to provide one.
//!
//! The automatic mask generator follows MobileSAM's (`amg` has the pure
//! parts): encoder once per image (and crop), a point grid decoded in prompt
//! batches, predicted-IoU and stability filters and box NMS on the 256×256
//! low-res logits; only the masks that survive are decoded again and
//! upsampled to full resolution.

//!
//! Only the parts that touch ONNX Runtime (`model`, `segmenter`) need the
//! `sam` feature; parameters, errors, preprocessing and [`load_segmenter`]
//! exist in every build, so callers need no feature gates of their own.

#[cfg(feature = "sam")]
mod model;
mod preprocess;
#[cfg(feature = "sam")]
mod segmenter;

use std::path::{Path, PathBuf};

pub use super::amg::{AmgParams, PixelBox};
#[cfg(feature = "sam")]
pub use model::PromptBatch;
pub use preprocess::{encoder_input, resize_bilinear_pil, resized_size};
#[cfg(feature = "sam")]
pub use segmenter::{SamMask, SamSegmenter};

use super::Segmenter;

/// What can go wrong loading or running the SAM segmenter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamError {
    #[error(
        "ONNX Runtime not found (tried: {}). Install the `onnxruntime` wheel (pip install onnxruntime) and point \
         ORT_DYLIB_PATH at its onnxruntime/capi/libonnxruntime.so.*, set `runtime` in the config, or copy the \
         library into {}",
        if tried.is_empty() { "nothing: no path configured, ORT_DYLIB_PATH unset, no libonnxruntime.so* in the model directory".to_string() } else { tried.join("; ") },
        model_dir.display()
    )]
    NoRuntime { tried: Vec<String>, model_dir: PathBuf },
    #[error("ONNX Runtime from {path}: {reason}")]
    Runtime { path: PathBuf, reason: String },
    #[error("{file}: model file not found (see the README's MobileSAM section for how to export it)")]
    MissingModel { file: PathBuf },
    #[error("{file}: cannot load the model: {reason}")]
    Load { file: PathBuf, reason: String },
    #[error("{file}: not a SAM {reason}")]
    Interface { file: PathBuf, reason: String },
    #[error("SAM {stage} failed: {reason}")]
    Inference { stage: &'static str, reason: String },
    #[error("this build has no MobileSAM support: rebuild with the `sam` feature, or use the classic segmenter")]
    NotBuilt,
}

/// Where the models are and how to run them.
#[derive(Debug, Clone, PartialEq)]
pub struct SamParams {
    /// File names inside the model directory.
    pub encoder_file: String,
    pub decoder_file: String,
    /// ONNX Runtime library; `None`: `ORT_DYLIB_PATH`, then the model directory.
    pub runtime: Option<PathBuf>,
    /// Intra-op threads per session.
    pub threads: usize,
    pub amg: AmgParams,
    /// Douglas–Peucker tolerance for mask corners (px), as the graph segmenter's.
    pub corner_tolerance: f64,
    /// Masks covering less than this fraction of the image are dropped.
    pub min_area_fraction: f64,
    /// Of a mask on the LIP, at least this fraction must lie on pixels with
    /// LiDAR points; the rest is cut away.
    pub min_valid_fraction: f64,
}

impl Default for SamParams {
    fn default() -> Self {
        Self {
            encoder_file: "encoder.onnx".into(),
            decoder_file: "decoder.onnx".into(),
            runtime: None,
            threads: 2,
            amg: AmgParams::default(),
            corner_tolerance: crate::segment::GraphSegmenterParams::default().corner_tolerance,
            min_area_fraction: 0.001,
            min_valid_fraction: 0.5,
        }
    }
}

/// MobileSAM from `model_dir` as a boxed [`Segmenter`] (what the CLI and
/// the daemon load); [`SamError::NotBuilt`] in a build without the `sam` feature.
pub fn load_segmenter(model_dir: &Path, params: SamParams) -> Result<Box<dyn Segmenter>, SamError> {
    #[cfg(feature = "sam")]
    return Ok(Box::new(SamSegmenter::load(model_dir, params)?));
    #[cfg(not(feature = "sam"))]
    {
        let _ = (model_dir, params);
        Err(SamError::NotBuilt)
    }
}
