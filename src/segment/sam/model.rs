//! The encoder/decoder ONNX pair behind ONNX Runtime: loading, interface
//! validation against MOBILESAM.md 7.3–7.4, and the two calls.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::environment::Environment;
use ort::session::{OutputSelector, RunOptions, Session};
use ort::value::{Tensor, TensorRef, ValueType};

use super::SamError;

/// Encoder output / decoder input: 1×256×64×64.
pub const EMBEDDING_SHAPE: [usize; 4] = [1, 256, 64, 64];
/// Side of the decoder's low-res logits.
pub const LOW_RES_SIDE: usize = 256;

/// Where the ONNX Runtime library is looked for, in order.
fn library_candidates(explicit: Option<&Path>, model_dir: &Path) -> Vec<PathBuf> {
    let mut candidates = Vec::new();
    if let Some(path) = explicit {
        candidates.push(path.to_path_buf());
    }
    if let Some(path) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        candidates.push(PathBuf::from(path));
    }
    let mut in_dir: Vec<PathBuf> = std::fs::read_dir(model_dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("libonnxruntime.so")))
        .collect();
    in_dir.sort();
    candidates.extend(in_dir);
    candidates
}

/// The process's one ONNX Runtime environment. The library is loaded once
/// per process (a second, different path is ignored by ort), so the first
/// successful load wins; a failed load can be retried with another path.
fn environment(explicit: Option<&Path>, model_dir: &Path) -> Result<Environment, SamError> {
    static ENVIRONMENT: OnceLock<Environment> = OnceLock::new();
    if let Some(environment) = ENVIRONMENT.get() {
        return Ok(environment.clone());
    }
    let candidates = library_candidates(explicit, model_dir);
    let mut failures = Vec::new();
    for path in &candidates {
        match ort::init_from(path) {
            Ok(builder) => {
                let environment = builder
                    .with_name("lcec")
                    .build()
                    .map_err(|e| SamError::Runtime { path: path.clone(), reason: e.to_string() })?;
                return Ok(ENVIRONMENT.get_or_init(|| environment).clone());
            }
            Err(e) => failures.push(format!("{}: {e}", path.display())),
        }
    }
    Err(SamError::NoRuntime { tried: failures, model_dir: model_dir.to_path_buf() })
}

/// How the decoder takes prompts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PromptBatch {
    /// `point_coords` is [B, N, 2] with B dynamic: one call for many prompts.
    Dynamic,
    /// The official export: [1, N, 2], one call per prompt.
    One,
}

/// Decoder output for a batch of prompts.
pub struct Decoded {
    /// Predicted IoU per prompt and mask token.
    pub iou: Vec<f32>,
    /// Low-res logits, prompts × tokens × 256 × 256.
    pub low_res: Vec<f32>,
    /// Mask tokens per prompt (4 for the multimask export, 1 for `--return-single-mask`).
    pub tokens: usize,
}

/// A loaded encoder/decoder pair. Sessions are created once and reused; ort
/// runs need `&mut Session`, so each sits behind a mutex.
pub struct SamModel {
    encoder: Mutex<Session>,
    decoder: Mutex<Session>,
    pub prompt_batch: PromptBatch,
    mask_input_batched: bool,
    tokens: usize,
}

/// What one tensor of the interface must look like: `None` dims are free.
struct Expected {
    name: &'static str,
    dims: &'static [Option<i64>],
}

const fn dims<const N: usize>(d: &'static [Option<i64>; N]) -> &'static [Option<i64>] {
    d
}

const ENCODER_INPUTS: &[Expected] =
    &[Expected { name: "input_image", dims: dims(&[Some(1), Some(3), Some(1024), Some(1024)]) }];
const ENCODER_OUTPUTS: &[Expected] =
    &[Expected { name: "image_embeddings", dims: dims(&[Some(1), Some(256), Some(64), Some(64)]) }];
const DECODER_INPUTS: &[Expected] = &[
    Expected { name: "image_embeddings", dims: dims(&[Some(1), Some(256), Some(64), Some(64)]) },
    Expected { name: "point_coords", dims: dims(&[None, None, Some(2)]) },
    Expected { name: "point_labels", dims: dims(&[None, None]) },
    Expected { name: "mask_input", dims: dims(&[None, Some(1), Some(256), Some(256)]) },
    Expected { name: "has_mask_input", dims: dims(&[Some(1)]) },
    Expected { name: "orig_im_size", dims: dims(&[Some(2)]) },
];
const DECODER_OUTPUTS: &[Expected] = &[
    Expected { name: "iou_predictions", dims: dims(&[None, None]) },
    Expected { name: "low_res_masks", dims: dims(&[None, None, Some(256), Some(256)]) },
];

/// Checks that every expected tensor is there, float32, with matching dims
/// (a symbolic dim, -1, matches anything); returns each one's dims.
fn check_interface(
    file: &Path,
    kind: &'static str,
    actual: &[(String, ValueType)],
    expected: &[Expected],
) -> Result<Vec<Vec<i64>>, SamError> {
    let bad = |reason: String| SamError::Interface { file: file.to_path_buf(), reason };
    expected
        .iter()
        .map(|e| {
            let (_, ty) = actual.iter().find(|(n, _)| n == e.name).ok_or_else(|| {
                let names: Vec<&str> = actual.iter().map(|(n, _)| n.as_str()).collect();
                bad(format!("no {kind} named `{}` (it has {names:?})", e.name))
            })?;
            let (Some(shape), Some(element)) = (ty.tensor_shape(), ty.tensor_type()) else {
                return Err(bad(format!("{kind} `{}` is not a tensor", e.name)));
            };
            if element != ort::value::TensorElementType::Float32 {
                return Err(bad(format!("{kind} `{}` is {element:?}, expected float32", e.name)));
            }
            let got: Vec<i64> = shape.iter().copied().collect();
            let fits = got.len() == e.dims.len()
                && got.iter().zip(e.dims).all(|(&g, want)| g < 0 || want.is_none_or(|w| w == g));
            if !fits {
                let want: Vec<String> = e.dims.iter().map(|d| d.map_or("?".into(), |v| v.to_string())).collect();
                return Err(bad(format!("{kind} `{}` has shape {got:?}, expected [{}]", e.name, want.join(", "))));
            }
            Ok(got)
        })
        .collect()
}

fn outlets(list: &[ort::value::Outlet]) -> Vec<(String, ValueType)> {
    list.iter().map(|o| (o.name().to_string(), o.dtype().clone())).collect()
}

impl SamModel {
    /// Loads and validates `encoder` and `decoder`, loading ONNX Runtime first
    /// (from `runtime`, `ORT_DYLIB_PATH` or `model_dir`).
    pub fn load(
        encoder: &Path,
        decoder: &Path,
        runtime: Option<&Path>,
        model_dir: &Path,
        threads: usize,
    ) -> Result<Self, SamError> {
        for file in [encoder, decoder] {
            if !file.is_file() {
                return Err(SamError::MissingModel { file: file.to_path_buf() });
            }
        }
        let environment = environment(runtime, model_dir)?;
        let open = |file: &Path| -> Result<Session, SamError> {
            let failed = |e: ort::Error| SamError::Load { file: file.to_path_buf(), reason: e.to_string() };
            Session::builder(&environment)
                .map_err(failed)?
                .with_intra_threads(threads.max(1))
                .map_err(|e| failed(e.into()))?
                .with_inter_threads(1)
                .map_err(|e| failed(e.into()))?
                .commit_from_file(file)
                .map_err(failed)
        };
        let (encoder_session, decoder_session) = (open(encoder)?, open(decoder)?);
        check_interface(encoder, "input", &outlets(encoder_session.inputs()), ENCODER_INPUTS)?;
        check_interface(encoder, "output", &outlets(encoder_session.outputs()), ENCODER_OUTPUTS)?;
        let inputs = check_interface(decoder, "input", &outlets(decoder_session.inputs()), DECODER_INPUTS)?;
        let outputs = check_interface(decoder, "output", &outlets(decoder_session.outputs()), DECODER_OUTPUTS)?;
        let prompt_batch = match inputs[1][0] {
            1 => PromptBatch::One,
            d if d < 0 => PromptBatch::Dynamic,
            d => {
                return Err(SamError::Interface {
                    file: decoder.to_path_buf(),
                    reason: format!("point_coords has a fixed prompt batch of {d}; export it with 1 or a dynamic axis"),
                })
            }
        };
        let tokens = match outputs[1][1] {
            t @ (1 | 4) => t as usize,
            t if t < 0 => 4,
            t => {
                return Err(SamError::Interface {
                    file: decoder.to_path_buf(),
                    reason: format!("low_res_masks has {t} mask tokens, expected 4 (multimask) or 1"),
                })
            }
        };
        Ok(Self {
            encoder: Mutex::new(encoder_session),
            decoder: Mutex::new(decoder_session),
            prompt_batch,
            mask_input_batched: inputs[3][0] != 1,
            tokens,
        })
    }

    /// The image embedding (1×256×64×64) of a preprocessed 1×3×1024×1024 input.
    pub fn encode(&self, input: &[f32]) -> Result<Vec<f32>, SamError> {
        let run = || -> ort::Result<Vec<f32>> {
            let tensor = TensorRef::from_array_view(([1usize, 3, 1024, 1024], input))?;
            let mut session = self.encoder.lock().unwrap_or_else(|p| p.into_inner());
            let outputs = session.run(ort::inputs!["input_image" => tensor])?;
            let (shape, data) = outputs["image_embeddings"].try_extract_tensor::<f32>()?;
            if shape.iter().map(|&d| d as usize).ne(EMBEDDING_SHAPE) {
                return Err(ort::Error::new(format!("image_embeddings came back as {shape:?}")));
            }
            Ok(data.to_vec())
        };
        run().map_err(|e| SamError::Inference { stage: "encoder", reason: e.to_string() })
    }

    /// Decodes one foreground point per prompt (in the 1024 frame) against
    /// `embedding`, for a crop of `crop_size` (width, height). Only the
    /// low-res logits and IoUs are computed: the full-size `masks` output
    /// (4×H×W floats per prompt) is not requested.
    pub fn decode(&self, embedding: &[f32], points: &[[f32; 2]], crop_size: (u32, u32)) -> Result<Decoded, SamError> {
        let b = points.len();
        let run = || -> ort::Result<Decoded> {
            // Each prompt is its point plus SAM's padding point (0, 0) labelled -1.
            let coords: Vec<f32> = points.iter().flat_map(|p| [p[0], p[1], 0.0, 0.0]).collect();
            let labels: Vec<f32> = points.iter().flat_map(|_| [1.0, -1.0]).collect();
            let mask_batch = if self.mask_input_batched { b } else { 1 };
            let inputs = ort::inputs![
                "image_embeddings" => TensorRef::from_array_view((EMBEDDING_SHAPE, embedding))?,
                "point_coords" => Tensor::from_array(([b, 2, 2], coords))?,
                "point_labels" => Tensor::from_array(([b, 2], labels))?,
                "mask_input" => Tensor::from_array(([mask_batch, 1, LOW_RES_SIDE, LOW_RES_SIDE], vec![0f32; mask_batch * LOW_RES_SIDE * LOW_RES_SIDE]))?,
                "has_mask_input" => Tensor::from_array(([1usize], vec![0f32]))?,
                "orig_im_size" => Tensor::from_array(([2usize], vec![crop_size.1 as f32, crop_size.0 as f32]))?,
            ];
            let options = RunOptions::new()?
                .with_outputs(OutputSelector::no_default().with("iou_predictions").with("low_res_masks"));
            let mut session = self.decoder.lock().unwrap_or_else(|p| p.into_inner());
            let outputs = session.run_with_options(inputs, &options)?;
            let (iou_shape, iou) = outputs["iou_predictions"].try_extract_tensor::<f32>()?;
            let (mask_shape, low_res) = outputs["low_res_masks"].try_extract_tensor::<f32>()?;
            let expected_masks = [b as i64, self.tokens as i64, LOW_RES_SIDE as i64, LOW_RES_SIDE as i64];
            if iou_shape[..] != [b as i64, self.tokens as i64] || mask_shape[..] != expected_masks {
                return Err(ort::Error::new(format!(
                    "decoder returned iou_predictions {iou_shape:?} and low_res_masks {mask_shape:?} for {b} prompts"
                )));
            }
            Ok(Decoded { iou: iou.to_vec(), low_res: low_res.to_vec(), tokens: self.tokens })
        };
        run().map_err(|e| SamError::Inference { stage: "decoder", reason: e.to_string() })
    }
}
