//! `--segmenter classic|sam` and its options, shared by `lcec calibrate` and
//! `lcec ui`.

use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use lcec::segment::{GraphSegmenter, Segmenter};
use std::path::PathBuf;

#[derive(Clone, Copy, ValueEnum)]
pub enum SegmenterChoice {
    /// Weight-free graph segmentation (Felzenszwalb–Huttenlocher).
    Classic,
    /// MobileSAM over ONNX Runtime.
    Sam,
}

#[derive(Args)]
pub struct SegmenterArgs {
    #[arg(long, value_enum, default_value = "classic")]
    pub segmenter: SegmenterChoice,
    /// MobileSAM model directory (encoder.onnx + decoder.onnx; --segmenter sam).
    #[arg(long)]
    pub model_dir: Option<PathBuf>,
    /// libonnxruntime.so for --segmenter sam [default: $ORT_DYLIB_PATH, else one in --model-dir].
    #[arg(long)]
    pub ort_library: Option<PathBuf>,
    /// SAM's automatic mask generator: grid points per side.
    #[arg(long, default_value_t = 16)]
    pub sam_points: usize,
}

impl SegmenterArgs {
    /// The segmenter these options name, loaded (SAM: models and ONNX Runtime).
    pub fn load(&self) -> Result<Box<dyn Segmenter>> {
        match self.segmenter {
            SegmenterChoice::Classic => Ok(Box::new(GraphSegmenter::default())),
            SegmenterChoice::Sam => self.load_sam(),
        }
    }

    fn load_sam(&self) -> Result<Box<dyn Segmenter>> {
        use lcec::segment::sam::{load_segmenter, AmgParams, SamParams};
        let Some(dir) = &self.model_dir else {
            bail!("--segmenter sam needs --model-dir DIR holding encoder.onnx and decoder.onnx (see the README, MobileSAM)");
        };
        anyhow::ensure!((1..=64).contains(&self.sam_points), "--sam-points must be 1..64, got {}", self.sam_points);
        let params = SamParams {
            runtime: self.ort_library.clone(),
            amg: AmgParams { points_per_side: self.sam_points, ..Default::default() },
            ..Default::default()
        };
        Ok(load_segmenter(dir, params)?)
    }
}
