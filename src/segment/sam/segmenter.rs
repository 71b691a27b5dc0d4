//! The automatic mask generator over the loaded models: [`SamSegmenter`].

use std::path::Path;

use super::super::amg::{
    crop_boxes, low_res_box, low_res_extent, nms, point_grid, remove_small_regions, stability_score, tight_box,
    touches_inner_crop_edge, upsample_mask,
};
use super::super::{Mask, SegmentError, SegmentInput, Segmenter};
use super::model::{PromptBatch, SamModel, LOW_RES_SIDE};
use super::preprocess::{encoder_input, ENCODER_SIDE};
use super::{PixelBox, SamError, SamParams};
use image::RgbImage;

/// A mask as the AMG produces it, before it becomes a [`Mask`].
#[derive(Debug, Clone)]
pub struct SamMask {
    /// Row-major full-image bitmap.
    pub bitmap: Vec<bool>,
    pub bbox: PixelBox,
    pub predicted_iou: f32,
    pub stability: f32,
    /// The prompt point (image pixels).
    pub point: [f64; 2],
    pub crop: PixelBox,
}

/// A mask candidate from the low-res pass: enough to rank it and to decode it again.
struct Candidate {
    point: [f32; 2],
    token: usize,
    iou: f32,
    stability: f32,
    bbox: PixelBox,
}

/// MobileSAM's automatic mask generator as a [`Segmenter`].
pub struct SamSegmenter {
    model: SamModel,
    pub params: SamParams,
}

impl SamSegmenter {
    /// Loads `model_dir/{encoder,decoder}.onnx` and ONNX Runtime, validating
    /// the models' interface.
    pub fn load(model_dir: &Path, params: SamParams) -> Result<Self, SamError> {
        let model = SamModel::load(
            &model_dir.join(&params.encoder_file),
            &model_dir.join(&params.decoder_file),
            params.runtime.as_deref(),
            model_dir,
            params.threads,
        )?;
        Ok(Self { model, params })
    }

    /// How the loaded decoder takes prompts.
    pub fn prompt_batch(&self) -> PromptBatch {
        self.model.prompt_batch
    }

    /// The image embedding of `image` (preprocessed as SAM does) and the
    /// size it was resized to for the encoder.
    pub fn encode(&self, image: &RgbImage) -> Result<(Vec<f32>, (u32, u32)), SamError> {
        let (input, resized) = encoder_input(image);
        Ok((self.model.encode(&input)?, resized))
    }

    /// All masks of `image`, ranked as SAM ranks them (NMS order).
    pub fn generate(&self, image: &RgbImage) -> Result<Vec<SamMask>, SamError> {
        let (width, height) = image.dimensions();
        let amg = &self.params.amg;
        let crops = crop_boxes(width, height, amg.crop_n_layers, amg.crop_overlap_ratio);
        let mut masks = Vec::new();
        for (layer, crop) in &crops {
            let per_side = amg.points_per_side / amg.crop_n_points_downscale_factor.max(1).pow(*layer as u32);
            masks.extend(self.generate_crop(image, crop, per_side.max(1))?);
        }
        if crops.len() > 1 {
            // Across crops the smaller crop wins (SAM scores by 1 / crop area).
            let scores: Vec<f32> =
                masks.iter().map(|m| 1.0 / (m.crop.width() as f32 * m.crop.height() as f32)).collect();
            let boxes: Vec<PixelBox> = masks.iter().map(|m| m.bbox).collect();
            masks = take(masks, &nms(&boxes, &scores, amg.crop_nms_thresh));
        }
        if amg.min_mask_region_area > 0 {
            masks = self.clean_small_regions(masks, width as usize);
        }
        Ok(masks)
    }

    /// One crop: encoder once, the grid in prompt batches, filters and NMS
    /// on low-res logits, then the survivors decoded again at full size.
    fn generate_crop(&self, image: &RgbImage, crop: &PixelBox, per_side: usize) -> Result<Vec<SamMask>, SamError> {
        let amg = &self.params.amg;
        let crop_size = (crop.width(), crop.height());
        let crop_image = image::imageops::crop_imm(image, crop.x0, crop.y0, crop_size.0, crop_size.1).to_image();
        let (embedding, resized) = self.encode(&crop_image)?;
        let to_frame = (resized.0 as f64 / crop_size.0 as f64, resized.1 as f64 / crop_size.1 as f64);
        let points: Vec<[f32; 2]> = point_grid(per_side)
            .iter()
            .map(|p| [(p[0] * crop_size.0 as f64 * to_frame.0) as f32, (p[1] * crop_size.1 as f64 * to_frame.1) as f32])
            .collect();
        let extent = low_res_extent(resized, LOW_RES_SIDE, ENCODER_SIDE);
        let cell = (ENCODER_SIDE / LOW_RES_SIDE) as f64;
        let cell_scale = (cell / to_frame.0, cell / to_frame.1);
        let plane = LOW_RES_SIDE * LOW_RES_SIDE;
        let mut candidates = Vec::new();
        for batch in points.chunks(self.batch_size()) {
            let decoded = self.model.decode(&embedding, batch, crop_size)?;
            for (p, point) in batch.iter().enumerate() {
                for token in multimask_tokens(decoded.tokens) {
                    let k = p * decoded.tokens + token;
                    let iou = decoded.iou[k];
                    if iou <= amg.pred_iou_thresh {
                        continue;
                    }
                    let logits = &decoded.low_res[k * plane..(k + 1) * plane];
                    let stability = stability_score(logits, LOW_RES_SIDE, extent, amg.stability_score_offset);
                    if stability < amg.stability_score_thresh {
                        continue;
                    }
                    let Some(bbox) = low_res_box(logits, LOW_RES_SIDE, extent, cell_scale, crop_size) else {
                        continue;
                    };
                    if touches_inner_crop_edge(&bbox, crop, (image.width(), image.height()), 20) {
                        continue;
                    }
                    candidates.push(Candidate { point: *point, token, iou, stability, bbox });
                }
            }
        }
        let boxes: Vec<PixelBox> = candidates.iter().map(|c| c.bbox).collect();
        let scores: Vec<f32> = candidates.iter().map(|c| c.iou).collect();
        let kept = take(candidates, &nms(&boxes, &scores, amg.box_nms_thresh));
        self.full_resolution(&embedding, kept, crop, resized, image.width(), image.height())
    }

    /// Decodes the kept candidates again and upsamples their logits into
    /// full-image bitmaps (the low-res pass kept none, to bound memory).
    fn full_resolution(
        &self,
        embedding: &[f32],
        kept: Vec<Candidate>,
        crop: &PixelBox,
        resized: (u32, u32),
        width: u32,
        height: u32,
    ) -> Result<Vec<SamMask>, SamError> {
        let crop_size = (crop.width(), crop.height());
        let plane = LOW_RES_SIDE * LOW_RES_SIDE;
        let to_image = (crop_size.0 as f64 / resized.0 as f64, crop_size.1 as f64 / resized.1 as f64);
        let mut masks = Vec::with_capacity(kept.len());
        for batch in kept.chunks(self.batch_size()) {
            let points: Vec<[f32; 2]> = batch.iter().map(|c| c.point).collect();
            let decoded = self.model.decode(embedding, &points, crop_size)?;
            for (p, candidate) in batch.iter().enumerate() {
                let k = p * decoded.tokens + candidate.token;
                let local = upsample_mask(
                    &decoded.low_res[k * plane..(k + 1) * plane],
                    LOW_RES_SIDE,
                    crop_size,
                    resized,
                    ENCODER_SIDE,
                );
                let mut bitmap = vec![false; width as usize * height as usize];
                for (i, &inside) in local.iter().enumerate() {
                    if inside {
                        let (x, y) =
                            (crop.x0 as usize + i % crop_size.0 as usize, crop.y0 as usize + i / crop_size.0 as usize);
                        bitmap[y * width as usize + x] = true;
                    }
                }
                let Some(bbox) = tight_box(&bitmap, width as usize, (width as usize, height as usize), |&b| b) else {
                    continue;
                };
                let point = [
                    crop.x0 as f64 + candidate.point[0] as f64 * to_image.0,
                    crop.y0 as f64 + candidate.point[1] as f64 * to_image.1,
                ];
                masks.push(SamMask {
                    bitmap,
                    bbox,
                    predicted_iou: candidate.iou,
                    stability: candidate.stability,
                    point,
                    crop: *crop,
                });
            }
        }
        Ok(masks)
    }

    /// SAM's post-processing with `min_mask_region_area`: holes and islands
    /// removed, changed masks rank below unchanged ones in a last NMS.
    fn clean_small_regions(&self, masks: Vec<SamMask>, width: usize) -> Vec<SamMask> {
        let amg = &self.params.amg;
        let mut cleaned = Vec::with_capacity(masks.len());
        let mut scores = Vec::with_capacity(masks.len());
        for mut mask in masks {
            let changed = remove_small_regions(&mut mask.bitmap, width, amg.min_mask_region_area);
            let Some(bbox) = tight_box(&mask.bitmap, width, (width, mask.bitmap.len() / width), |&b| b) else {
                continue;
            };
            mask.bbox = bbox;
            scores.push(if changed { 0.0 } else { 1.0 });
            cleaned.push(mask);
        }
        let boxes: Vec<PixelBox> = cleaned.iter().map(|m| m.bbox).collect();
        take(cleaned, &nms(&boxes, &scores, amg.box_nms_thresh.max(amg.crop_nms_thresh)))
    }

    fn batch_size(&self) -> usize {
        match self.model.prompt_batch {
            PromptBatch::Dynamic => self.params.amg.points_per_batch.max(1),
            PromptBatch::One => 1,
        }
    }
}

/// Tokens 1..3 of a multimask decoder (what SAM's `multimask_output=True`
/// returns), or token 0 of a single-mask export.
fn multimask_tokens(tokens: usize) -> std::ops::Range<usize> {
    if tokens == 1 {
        0..1
    } else {
        1..tokens
    }
}

/// The elements of `items` at `indices`, in that order.
fn take<T>(items: Vec<T>, indices: &[usize]) -> Vec<T> {
    let mut slots: Vec<Option<T>> = items.into_iter().map(Some).collect();
    indices.iter().filter_map(|&i| slots[i].take()).collect()
}

impl Segmenter for SamSegmenter {
    /// SAM masks as lcec masks. A 1-channel image (the LIP) is fed as grey
    /// RGB; masks on it are cut to the pixels with LiDAR points.
    fn segment(&self, input: &SegmentInput<'_>) -> Result<Vec<Mask>, SegmentError> {
        let image = match input.channels {
            3 => RgbImage::from_raw(input.width, input.height, input.pixels.to_vec()),
            1 => RgbImage::from_raw(input.width, input.height, input.pixels.iter().flat_map(|&g| [g, g, g]).collect()),
            c => return Err(SegmentError::new("sam", format!("{c}-channel images are not supported"))),
        }
        .ok_or_else(|| SegmentError::new("sam", "pixel buffer does not match the image size"))?;
        let sam_masks = self.generate(&image).map_err(|e| SegmentError::new("sam", e.to_string()))?;
        let total = input.width as f64 * input.height as f64;
        let mut masks = Vec::with_capacity(sam_masks.len());
        for sam in sam_masks {
            let pixels: Vec<usize> = sam.bitmap.iter().enumerate().filter(|(_, &b)| b).map(|(p, _)| p).collect();
            let Some(mut mask) = Mask::from_pixels(input.width, &pixels, self.params.corner_tolerance) else {
                continue;
            };
            if let Some(valid) = input.valid {
                let Some(clipped) =
                    mask.clipped(valid, input.width, self.params.min_valid_fraction, self.params.corner_tolerance)
                else {
                    continue;
                };
                mask = clipped;
            }
            if (mask.area as f64) >= self.params.min_area_fraction * total {
                masks.push(mask);
            }
        }
        Ok(masks)
    }
}
