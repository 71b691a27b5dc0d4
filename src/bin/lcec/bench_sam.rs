//! `lcec bench sam`: automatic-mask-generator time per image with the given
//! SAM models (the stand-in pair from `scripts/sam_standin.py`, or real
//! MobileSAM weights), for several grid sizes, on the synthetic 1200×800 image.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use lcec::segment::sam::{AmgParams, SamParams, SamSegmenter};
use lcec::sim::{simulate, LidarModel, SimParams};

#[derive(Args)]
pub struct SamBenchArgs {
    /// Directory with encoder.onnx and decoder.onnx.
    #[arg(long)]
    pub model_dir: PathBuf,
    /// libonnxruntime.so [default: $ORT_DYLIB_PATH, else one in --model-dir].
    #[arg(long)]
    pub ort_library: Option<PathBuf>,
    /// Grid points per side to time.
    #[arg(long, value_delimiter = ',', default_value = "32,16,8")]
    pub grids: Vec<usize>,
    /// Intra-op threads per ONNX Runtime session.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Images timed per grid (the median is reported).
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
}

pub fn sam(args: &SamBenchArgs) -> Result<()> {
    let frame = simulate(&SimParams { seed: 1, lidar: LidarModel::Mid70, seconds: Some(0.2), ..Default::default() });
    say!(
        "image: synthetic {}×{}; models: {}; {} threads; median of {} runs",
        frame.camera.width,
        frame.camera.height,
        args.model_dir.display(),
        args.threads,
        args.runs.max(1)
    );
    say!("| grid | prompts | decoder batch | masks | encoder ms | AMG total ms |");
    say!("|---|---|---|---|---|---|");
    for &grid in &args.grids {
        let params = SamParams {
            runtime: args.ort_library.clone(),
            threads: args.threads,
            amg: AmgParams { points_per_side: grid, ..Default::default() },
            ..Default::default()
        };
        let sam = SamSegmenter::load(&args.model_dir, params)?;
        let mut runs = Vec::new();
        for _ in 0..args.runs.max(1) {
            let started = Instant::now();
            let masks = sam.generate(&frame.image)?;
            runs.push((started.elapsed().as_secs_f64() * 1e3, masks.len()));
        }
        runs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (total_ms, masks) = runs[runs.len() / 2];
        let started = Instant::now();
        sam.encode(&frame.image)?;
        let encoder_ms = started.elapsed().as_secs_f64() * 1e3;
        say!(
            "| {grid}×{grid} | {} | {:?} | {masks} | {encoder_ms:.0} | {total_ms:.0} |",
            grid * grid,
            sam.prompt_batch()
        );
    }
    Ok(())
}
