//! The pure parts of SAM's automatic mask generator (MOBILESAM.md 7.5):
//! point grids, crop boxes, the stability score on low-resolution logits,
//! box NMS, low-res → full-res mask upsampling and small-region cleanup.
//! No model in here (and no ONNX Runtime: this module builds without the
//! `sam` feature, so configurations parse everywhere): `SamSegmenter` feeds
//! it what the decoder returned.

/// Parameters of the automatic mask generator, MobileSAM's
/// `SamAutomaticMaskGenerator` defaults (also the `[segmenter.amg]` table of
/// `lcecd.toml`, which rejects unknown keys).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AmgParams {
    /// Grid points per side on crop layer 0 (32 → 1024 prompts).
    pub points_per_side: usize,
    /// Prompts per decoder call when the decoder has a dynamic prompt batch.
    pub points_per_batch: usize,
    /// Keep masks whose predicted IoU is above this (strictly).
    pub pred_iou_thresh: f32,
    /// Keep masks whose stability score is at least this.
    pub stability_score_thresh: f32,
    /// Logit offset of the stability score.
    pub stability_score_offset: f32,
    /// Box IoU above which the lower-scored of two masks is suppressed.
    pub box_nms_thresh: f32,
    /// Extra crop layers (0: the whole image only).
    pub crop_n_layers: usize,
    /// NMS threshold between masks of different crops.
    pub crop_nms_thresh: f32,
    /// Overlap of neighbouring crops, as a fraction of the image's shorter side.
    pub crop_overlap_ratio: f32,
    /// Grid points per side shrink by this factor per crop layer.
    pub crop_n_points_downscale_factor: usize,
    /// Holes and islands smaller than this (px) are removed; 0 disables.
    pub min_mask_region_area: usize,
}

impl Default for AmgParams {
    fn default() -> Self {
        Self {
            points_per_side: 32,
            points_per_batch: 64,
            pred_iou_thresh: 0.88,
            stability_score_thresh: 0.95,
            stability_score_offset: 1.0,
            box_nms_thresh: 0.7,
            crop_n_layers: 0,
            crop_nms_thresh: 0.7,
            crop_overlap_ratio: 512.0 / 1500.0,
            crop_n_points_downscale_factor: 1,
            min_mask_region_area: 0,
        }
    }
}

/// Pixel box, inclusive-exclusive: `[x0, x1) × [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelBox {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl PixelBox {
    pub fn width(&self) -> u32 {
        self.x1 - self.x0
    }

    pub fn height(&self) -> u32 {
        self.y1 - self.y0
    }

    fn area(&self) -> f64 {
        self.width() as f64 * self.height() as f64
    }

    /// Intersection over union of two boxes.
    pub fn iou(&self, other: &Self) -> f64 {
        let w = self.x1.min(other.x1).saturating_sub(self.x0.max(other.x0)) as f64;
        let h = self.y1.min(other.y1).saturating_sub(self.y0.max(other.y0)) as f64;
        let inter = w * h;
        let union = self.area() + other.area() - inter;
        if union > 0.0 {
            inter / union
        } else {
            0.0
        }
    }
}

/// The point grid of one layer: `n × n` points in [0, 1]², x fastest.
pub fn point_grid(n: usize) -> Vec<[f64; 2]> {
    let offset = 1.0 / (2.0 * n as f64);
    let at = |i: usize| if n == 1 { 0.5 } else { offset + i as f64 * (1.0 - 2.0 * offset) / (n - 1) as f64 };
    (0..n).flat_map(|y| (0..n).map(move |x| [at(x), at(y)])).collect()
}

/// Crop boxes of every layer, layer 0 being the whole image; with their layer.
pub fn crop_boxes(width: u32, height: u32, n_layers: usize, overlap_ratio: f32) -> Vec<(usize, PixelBox)> {
    let mut boxes = vec![(0, PixelBox { x0: 0, y0: 0, x1: width, y1: height })];
    let short = width.min(height) as f64;
    for layer in 1..=n_layers {
        let n_crops = 1u32 << layer;
        let overlap = (overlap_ratio as f64 * short * 2.0 / n_crops as f64) as u32;
        let crop = |size: u32| ((overlap * (n_crops - 1) + size) as f64 / n_crops as f64).ceil() as u32;
        let (crop_w, crop_h) = (crop(width), crop(height));
        for i in 0..n_crops {
            for j in 0..n_crops {
                let (x0, y0) = ((crop_w - overlap) * i, (crop_h - overlap) * j);
                boxes.push((layer, PixelBox { x0, y0, x1: (x0 + crop_w).min(width), y1: (y0 + crop_h).min(height) }));
            }
        }
    }
    boxes
}

/// The region of the 256×256 low-res logits that shows the image (the rest
/// is the encoder's padding): cells `[0, width) × [0, height)`.
pub fn low_res_extent(resized: (u32, u32), low_res_side: usize, encoder_side: usize) -> (usize, usize) {
    let cell = encoder_side / low_res_side;
    ((resized.0 as usize).div_ceil(cell), (resized.1 as usize).div_ceil(cell))
}

/// SAM's stability score on one low-res logit map (row-major, `side` wide),
/// over the valid `extent`: |logit > offset| / |logit > −offset|.
pub fn stability_score(logits: &[f32], side: usize, extent: (usize, usize), offset: f32) -> f32 {
    let (mut inner, mut outer) = (0usize, 0usize);
    for row in logits.chunks_exact(side).take(extent.1) {
        for &l in &row[..extent.0] {
            inner += (l > offset) as usize;
            outer += (l > -offset) as usize;
        }
    }
    if outer == 0 {
        0.0
    } else {
        inner as f32 / outer as f32
    }
}

/// Box, in crop pixels, of the low-res cells with positive logits; `None`
/// when there are none. `scale` is crop pixels per low-res cell along x, y.
pub fn low_res_box(
    logits: &[f32],
    side: usize,
    extent: (usize, usize),
    scale: (f64, f64),
    crop: (u32, u32),
) -> Option<PixelBox> {
    tight_box(logits, side, extent, |&l| l > 0.0).map(|cells| PixelBox {
        x0: ((cells.x0 as f64 * scale.0) as u32).min(crop.0 - 1),
        y0: ((cells.y0 as f64 * scale.1) as u32).min(crop.1 - 1),
        x1: ((cells.x1 as f64 * scale.0).ceil() as u32).clamp(1, crop.0),
        y1: ((cells.y1 as f64 * scale.1).ceil() as u32).clamp(1, crop.1),
    })
}

/// Tight box of the cells of a row-major grid (`stride` wide) inside
/// `extent` (columns, rows) for which `inside` holds; `None` when none does.
pub fn tight_box<T>(
    grid: &[T],
    stride: usize,
    extent: (usize, usize),
    inside: impl Fn(&T) -> bool,
) -> Option<PixelBox> {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for (y, row) in grid.chunks_exact(stride).take(extent.1).enumerate() {
        for (x, cell) in row[..extent.0].iter().enumerate() {
            if inside(cell) {
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x + 1);
                y1 = y1.max(y + 1);
            }
        }
    }
    (x0 != usize::MAX).then_some(PixelBox { x0: x0 as u32, y0: y0 as u32, x1: x1 as u32, y1: y1 as u32 })
}

/// Greedy NMS: indices of the boxes kept, best score first; a box is dropped
/// when its IoU with a kept one exceeds `thresh`. Ties keep input order.
pub fn nms(boxes: &[PixelBox], scores: &[f32], thresh: f32) -> Vec<usize> {
    let mut order: Vec<usize> = (0..boxes.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    let mut kept: Vec<usize> = Vec::new();
    for i in order {
        if kept.iter().all(|&k| boxes[k].iou(&boxes[i]) <= thresh as f64) {
            kept.push(i);
        }
    }
    kept
}

/// True when `b` (crop pixels) lies within `tolerance` px of an edge of
/// `crop` that is not also an edge of the image: such a mask was cut by the crop.
pub fn touches_inner_crop_edge(b: &PixelBox, crop: &PixelBox, image: (u32, u32), tolerance: u32) -> bool {
    let (w, h) = (crop.width(), crop.height());
    let near = |value: u32, edge: u32| value.abs_diff(edge) <= tolerance;
    (near(b.x0, 0) && crop.x0 > 0)
        || (near(b.y0, 0) && crop.y0 > 0)
        || (near(b.x1, w) && crop.x1 < image.0)
        || (near(b.y1, h) && crop.y1 < image.1)
}

/// The binary mask over a `crop`-sized region from low-res logits: each
/// pixel samples the logits bilinearly where SAM's two upsampling steps
/// (256 → 1024 frame, then the resized part → crop size) put it, and is in
/// when the logit is above 0.
pub fn upsample_mask(
    logits: &[f32],
    side: usize,
    crop: (u32, u32),
    resized: (u32, u32),
    encoder_side: usize,
) -> Vec<bool> {
    let cell = (encoder_side / side) as f64;
    let fx = resized.0 as f64 / crop.0 as f64 / cell;
    let fy = resized.1 as f64 / crop.1 as f64 / cell;
    let sample_axis = |p: u32, f: f64| {
        let u = ((p as f64 + 0.5) * f - 0.5).clamp(0.0, (side - 1) as f64);
        let i = (u as usize).min(side - 2);
        (i, (u - i as f64) as f32)
    };
    let xs: Vec<(usize, f32)> = (0..crop.0).map(|x| sample_axis(x, fx)).collect();
    let mut mask = Vec::with_capacity(crop.0 as usize * crop.1 as usize);
    for y in 0..crop.1 {
        let (i, ty) = sample_axis(y, fy);
        let (r0, r1) = (&logits[i * side..(i + 1) * side], &logits[(i + 1) * side..(i + 2) * side]);
        for &(j, tx) in &xs {
            let top = r0[j] + (r0[j + 1] - r0[j]) * tx;
            let bottom = r1[j] + (r1[j + 1] - r1[j]) * tx;
            mask.push(top + (bottom - top) * ty > 0.0);
        }
    }
    mask
}

/// Connected components (8-connected) of pixels equal to `value`; labels
/// per pixel (`usize::MAX` for others) and each component's size.
fn components(mask: &[bool], width: usize, value: bool) -> (Vec<usize>, Vec<usize>) {
    let height = mask.len() / width;
    let mut label = vec![usize::MAX; mask.len()];
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    for start in 0..mask.len() {
        if mask[start] != value || label[start] != usize::MAX {
            continue;
        }
        let id = sizes.len();
        let mut size = 0;
        label[start] = id;
        stack.push(start);
        while let Some(p) = stack.pop() {
            size += 1;
            let (x, y) = ((p % width) as i64, (p / width) as i64);
            for (dx, dy) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= width as i64 || ny >= height as i64 {
                    continue;
                }
                let q = ny as usize * width + nx as usize;
                if mask[q] == value && label[q] == usize::MAX {
                    label[q] = id;
                    stack.push(q);
                }
            }
        }
        sizes.push(size);
    }
    (label, sizes)
}

/// SAM's `remove_small_regions`, holes then islands: regions (of the
/// complement, then of the mask) smaller than `area` px are flipped; when every
/// island is small the largest is kept. Returns whether anything changed.
pub fn remove_small_regions(mask: &mut [bool], width: usize, area: usize) -> bool {
    let mut changed = false;
    for value in [false, true] {
        let (label, sizes) = components(mask, width, value);
        let small: Vec<bool> = sizes.iter().map(|&s| s < area).collect();
        let keep_largest = value && !sizes.is_empty() && small.iter().all(|&s| s);
        let largest = sizes.iter().enumerate().max_by_key(|&(i, &s)| (s, std::cmp::Reverse(i))).map(|(i, _)| i);
        for (p, &l) in label.iter().enumerate() {
            if l != usize::MAX && small[l] && !(keep_largest && Some(l) == largest) {
                mask[p] = !value;
                changed = true;
            }
        }
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_matches_the_reference_layout() {
        let g = point_grid(4);
        assert_eq!(g.len(), 16);
        assert_eq!(g[0], [0.125, 0.125]);
        assert_eq!(g[1], [0.375, 0.125], "x varies fastest");
        assert_eq!(g[15], [0.875, 0.875]);
    }

    #[test]
    fn crop_layers_tile_the_image_with_overlap() {
        let boxes = crop_boxes(1500, 1000, 1, 512.0 / 1500.0);
        assert_eq!(boxes.len(), 5);
        assert_eq!(boxes[0].1, PixelBox { x0: 0, y0: 0, x1: 1500, y1: 1000 });
        // overlap = int(512/1500 * 1000 * 2 / 2) = 341; crop_w = ceil((341 + 1500) / 2) = 921.
        assert_eq!(boxes[1].1, PixelBox { x0: 0, y0: 0, x1: 921, y1: 671 });
        assert_eq!(boxes[2].1, PixelBox { x0: 0, y0: 330, x1: 921, y1: 1000 }, "y inner");
        assert_eq!(boxes[4].1, PixelBox { x0: 580, y0: 330, x1: 1500, y1: 1000 });
    }

    #[test]
    fn stability_counts_over_the_valid_region_only() {
        let side = 4;
        let mut logits = vec![-5.0; 16];
        logits[0] = 3.0;
        logits[1] = 0.5; // above −1, below +1
        logits[3] = 9.0; // outside the 2-cell-wide extent
        assert_eq!(stability_score(&logits, side, (2, 2), 1.0), 0.5);
        assert_eq!(stability_score(&[-9.0; 16], side, (4, 4), 1.0), 0.0);
    }

    #[test]
    fn nms_keeps_the_best_of_overlapping_boxes() {
        let a = PixelBox { x0: 0, y0: 0, x1: 10, y1: 10 };
        let b = PixelBox { x0: 1, y0: 0, x1: 11, y1: 10 };
        let c = PixelBox { x0: 50, y0: 50, x1: 60, y1: 60 };
        assert!((a.iou(&b) - 90.0 / 110.0).abs() < 1e-12);
        assert_eq!(nms(&[a, b, c], &[0.9, 0.95, 0.5], 0.7), vec![1, 2]);
        assert_eq!(nms(&[a, b, c], &[0.9, 0.95, 0.5], 0.95), vec![1, 0, 2]);
    }

    #[test]
    fn low_res_box_and_upsampling_agree() {
        let side = 8;
        let mut logits = vec![-10.0f32; side * side];
        for y in 2..4 {
            for x in 1..3 {
                logits[y * side + x] = 10.0;
            }
        }
        // An 8-cell map over a 32-px encoder frame showing a 16×16 crop resized to 32×32.
        let b = low_res_box(&logits, side, (8, 8), (2.0, 2.0), (16, 16)).unwrap();
        assert_eq!(b, PixelBox { x0: 2, y0: 4, x1: 6, y1: 8 });
        let mask = upsample_mask(&logits, side, (16, 16), (32, 32), 32);
        let inside: Vec<usize> = (0..256).filter(|&p| mask[p]).collect();
        assert!(inside.iter().all(|&p| (2..6).contains(&(p % 16)) && (4..8).contains(&(p / 16))), "{inside:?}");
        assert_eq!(inside.len(), 16);
    }

    #[test]
    fn small_holes_and_islands_go() {
        let width = 10;
        let mut mask = vec![false; 100];
        for y in 1..8 {
            for x in 1..8 {
                mask[y * width + x] = true;
            }
        }
        mask[4 * width + 4] = false; // a one-pixel hole
        mask[9 * width + 9] = true; // a one-pixel island
        assert!(remove_small_regions(&mut mask, width, 3));
        assert!(mask[4 * width + 4] && !mask[9 * width + 9]);
        assert_eq!(mask.iter().filter(|&&m| m).count(), 49);
        assert!(!remove_small_regions(&mut mask, width, 3), "nothing left to change");
    }

    #[test]
    fn inner_crop_edges_reject_cut_masks_but_image_edges_do_not() {
        let crop = PixelBox { x0: 0, y0: 0, x1: 921, y1: 671 };
        let at_left = PixelBox { x0: 5, y0: 100, x1: 200, y1: 300 };
        let at_right = PixelBox { x0: 700, y0: 100, x1: 915, y1: 300 };
        assert!(!touches_inner_crop_edge(&at_left, &crop, (1500, 1000), 20), "left is the image's edge");
        assert!(touches_inner_crop_edge(&at_right, &crop, (1500, 1000), 20));
    }
}
