//! Image segmentation into object-level masks, for both the LIP and the RGB
//! image. [`Segmenter`] is the seam: the weight-free [`GraphSegmenter`] is the
//! default; [`sam::SamSegmenter`] runs MobileSAM behind the same trait.

pub mod amg;
mod contour;
mod felzenszwalb;
pub mod sam;

pub use contour::{douglas_peucker, trace_outer_contour};
pub use felzenszwalb::{GraphSegmenter, GraphSegmenterParams, Partition};

use crate::lip::LipImage;
use image::RgbImage;

/// A borrowed 8-bit image with 1 or 3 channels and an optional validity mask
/// (the LIP's empty pixels belong to no mask).
#[derive(Debug, Clone, Copy)]
pub struct SegmentInput<'a> {
    pub width: u32,
    pub height: u32,
    pub channels: usize,
    pub pixels: &'a [u8],
    pub valid: Option<&'a [bool]>,
}

impl<'a> SegmentInput<'a> {
    pub fn rgb(image: &'a RgbImage) -> Self {
        Self { width: image.width(), height: image.height(), channels: 3, pixels: image.as_raw(), valid: None }
    }

    pub fn lip(lip: &'a LipImage, valid: &'a [bool]) -> Self {
        Self { width: lip.width, height: lip.height, channels: 1, pixels: &lip.intensity, valid: Some(valid) }
    }
}

/// Axis-aligned bounding box, inclusive pixel bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BBox {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl BBox {
    pub fn width(&self) -> u32 {
        self.x1 - self.x0 + 1
    }

    pub fn height(&self) -> u32 {
        self.y1 - self.y0 + 1
    }
}

/// One segment: a bitmap over its bounding box plus the geometry C3M uses.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub bbox: BBox,
    /// Row-major bitmap of `bbox.width() × bbox.height()`.
    pub bitmap: Vec<bool>,
    pub area: usize,
    /// Centre of the bounding box (the paper's o), pixels.
    pub centre: [f64; 2],
    /// Corner points of the outer contour (polygon vertices), pixels.
    pub corners: Vec<[f64; 2]>,
}

impl Mask {
    /// True when image pixel (x, y) belongs to the mask.
    pub fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.bbox.x0
            && x <= self.bbox.x1
            && y >= self.bbox.y0
            && y <= self.bbox.y1
            && self.bitmap[((y - self.bbox.y0) * self.bbox.width() + (x - self.bbox.x0)) as usize]
    }

    /// The part of the mask where `valid` (a full-image bitmap of `width`
    /// columns) holds, with its geometry recomputed; `None` when less than
    /// `min_fraction` of the mask remains. C3M compares RGB masks with LIP masks
    /// only over the LIP's coverage: an object half outside the LiDAR's field
    /// of view is half a box in the LIP.
    pub fn clipped(&self, valid: &[bool], width: u32, min_fraction: f64, corner_tolerance: f64) -> Option<Self> {
        let w = self.bbox.width();
        let mut kept = Vec::with_capacity(self.area);
        for y in self.bbox.y0..=self.bbox.y1 {
            for x in self.bbox.x0..=self.bbox.x1 {
                let inside = self.bitmap[((y - self.bbox.y0) * w + (x - self.bbox.x0)) as usize];
                let pixel = y as usize * width as usize + x as usize;
                if inside && valid.get(pixel).copied().unwrap_or(false) {
                    kept.push(pixel);
                }
            }
        }
        if kept.len() == self.area {
            return Some(self.clone());
        }
        if (kept.len() as f64) < min_fraction * self.area as f64 {
            return None;
        }
        Self::from_pixels(width, &kept, corner_tolerance)
    }

    /// Builds a mask from the image pixels of one label, computing its bbox,
    /// area, centre and contour corners (`corner_tolerance` px for Douglas–Peucker).
    pub fn from_pixels(width: u32, pixels: &[usize], corner_tolerance: f64) -> Option<Self> {
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for &p in pixels {
            let (x, y) = ((p % width as usize) as u32, (p / width as usize) as u32);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
        if pixels.is_empty() {
            return None;
        }
        let bbox = BBox { x0, y0, x1, y1 };
        let mut bitmap = vec![false; (bbox.width() * bbox.height()) as usize];
        for &p in pixels {
            let (x, y) = ((p % width as usize) as u32, (p / width as usize) as u32);
            bitmap[((y - y0) * bbox.width() + (x - x0)) as usize] = true;
        }
        let contour = trace_outer_contour(&bitmap, bbox.width() as usize, bbox.height() as usize);
        let corners = douglas_peucker(&contour, corner_tolerance)
            .into_iter()
            .map(|[x, y]| [x + x0 as f64, y + y0 as f64])
            .collect();
        let centre = [(x0 + x1) as f64 / 2.0, (y0 + y1) as f64 / 2.0];
        Some(Self { bbox, bitmap, area: pixels.len(), centre, corners })
    }
}

/// Cuts an image into masks. Implementations are deterministic.
pub trait Segmenter: Send + Sync {
    /// The masks of `image`; an error only when the segmenter itself failed
    /// (a model that cannot run), never for an image without objects.
    fn segment(&self, image: &SegmentInput<'_>) -> Result<Vec<Mask>, SegmentError>;

    /// The masks of `image` when the weight-free segmenter's whole partition
    /// of it is already known (the calibrator makes one for its consistency
    /// score): a segmenter that cuts its masks from such a partition may use
    /// it; the others segment as [`Segmenter::segment`] does.
    fn segment_partitioned(&self, image: &SegmentInput<'_>, partition: &Partition) -> Result<Vec<Mask>, SegmentError> {
        let _ = partition;
        self.segment(image)
    }
}

/// A segmenter could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{segmenter} segmenter: {reason}")]
pub struct SegmentError {
    pub segmenter: &'static str,
    pub reason: String,
}

impl SegmentError {
    pub fn new(segmenter: &'static str, reason: impl Into<String>) -> Self {
        Self { segmenter, reason: reason.into() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_recomputes_geometry_and_drops_mostly_hidden_masks() {
        let width = 20;
        let pixels: Vec<usize> = (2..8).flat_map(|y| (2..12).map(move |x| y * width + x)).collect();
        let mask = Mask::from_pixels(width as u32, &pixels, 0.5).unwrap();
        let valid: Vec<bool> = (0..width * 10).map(|p| p % width < 7).collect();
        let clipped = mask.clipped(&valid, width as u32, 0.3, 0.5).unwrap();
        assert_eq!((clipped.bbox.x0, clipped.bbox.x1, clipped.area), (2, 6, 30));
        assert_eq!(clipped.centre, [4.0, 4.5]);
        let mostly_hidden: Vec<bool> = (0..width * 10).map(|p| p % width < 3).collect();
        assert!(mask.clipped(&mostly_hidden, width as u32, 0.3, 0.5).is_none());
        assert_eq!(mask.clipped(&vec![true; width * 10], width as u32, 0.3, 0.5).unwrap(), mask);
    }
}
