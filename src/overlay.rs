//! LiDAR-on-image overlays: the picture a person checks a calibration by.

use crate::cloud::PointCloud;
use crate::geometry::{CameraModel, Extrinsic};
use image::{Rgb, RgbImage};

/// What colours the overlaid points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ColourBy {
    /// Near red through far blue, over the 2nd–98th depth percentiles.
    #[default]
    Depth,
    /// Dark to bright over the 2nd–98th intensity percentiles.
    Intensity,
}

/// Overlay drawing options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OverlayParams {
    pub colour_by: ColourBy,
    /// Half-width of each drawn point square, pixels (0 draws single pixels).
    pub point_radius: u32,
}

impl Default for OverlayParams {
    fn default() -> Self {
        Self { colour_by: ColourBy::Depth, point_radius: 1 }
    }
}

/// Draws `cloud` projected through `t_camera_lidar` onto a copy of `image`,
/// far points first so near ones stay visible.
pub fn draw_overlay(
    image: &RgbImage,
    camera: &CameraModel,
    t_camera_lidar: &Extrinsic,
    cloud: &PointCloud,
    params: &OverlayParams,
) -> RgbImage {
    let mut out = image.clone();
    let mut visible: Vec<(f64, f64, f64, f32)> = cloud
        .points
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let p_camera = t_camera_lidar * p.cast::<f64>();
            let px = camera.project(&p_camera).filter(|px| camera.contains(px))?;
            Some((px.x, px.y, p_camera.z, cloud.intensity_at(i)))
        })
        .collect();
    if visible.is_empty() {
        return out;
    }
    let values: Vec<f64> =
        visible.iter().map(|v| if params.colour_by == ColourBy::Depth { v.2 } else { v.3 as f64 }).collect();
    let (low, high) = percentile_range(&values, 0.02, 0.98);
    visible.sort_by(|a, b| b.2.total_cmp(&a.2));
    for (x, y, depth, intensity) in visible {
        let value = if params.colour_by == ColourBy::Depth { depth } else { intensity as f64 };
        let s = ((value - low) / (high - low).max(1e-9)).clamp(0.0, 1.0);
        let colour = match params.colour_by {
            ColourBy::Depth => rainbow(s),
            ColourBy::Intensity => {
                let g = (40.0 + 215.0 * s) as u8;
                Rgb([g, g, 0])
            }
        };
        draw_square(&mut out, x, y, params.point_radius as i64, colour);
    }
    out
}

fn percentile_range(values: &[f64], low: f64, high: f64) -> (f64, f64) {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
    (at(low), at(high))
}

/// Red (0) → yellow → green → cyan → blue (1).
fn rainbow(s: f64) -> Rgb<u8> {
    let h = 4.0 * s;
    let (r, g, b) = match h as u32 {
        0 => (1.0, h, 0.0),
        1 => (2.0 - h, 1.0, 0.0),
        2 => (0.0, 1.0, h - 2.0),
        _ => (0.0, (4.0 - h).max(0.0), 1.0),
    };
    Rgb([(255.0 * r) as u8, (255.0 * g) as u8, (255.0 * b) as u8])
}

/// A distinct colour per mask index (golden-ratio hue steps).
fn mask_colour(i: usize) -> Rgb<u8> {
    let s = (i as f64 * 0.618_033_988_75).fract();
    let Rgb([r, g, b]) = rainbow(s);
    Rgb([r / 2 + 64, g / 2 + 64, b / 2 + 64])
}

/// Paints masks in distinct colours over a darkened copy of `background`,
/// with their contour corners in white.
pub fn draw_masks(background: &RgbImage, masks: &[crate::segment::Mask]) -> RgbImage {
    let mut out = RgbImage::from_fn(background.width(), background.height(), |x, y| {
        let Rgb([r, g, b]) = *background.get_pixel(x, y);
        Rgb([r / 3, g / 3, b / 3])
    });
    for (i, mask) in masks.iter().enumerate() {
        let colour = mask_colour(i);
        for y in mask.bbox.y0..=mask.bbox.y1 {
            for x in mask.bbox.x0..=mask.bbox.x1 {
                if mask.contains(x, y) {
                    out.put_pixel(x, y, colour);
                }
            }
        }
        for corner in &mask.corners {
            draw_square(&mut out, corner[0], corner[1], 1, Rgb([255, 255, 255]));
        }
    }
    out
}

/// The LIP and the RGB image side by side with a line per 2D–2D match
/// (LIP corner → RGB corner), coloured by match.
pub fn draw_matches(lip: &RgbImage, rgb: &RgbImage, pairs: &[([f64; 2], [f64; 2])]) -> RgbImage {
    let (w, h) = (lip.width().max(rgb.width()), lip.height().max(rgb.height()));
    let mut out = RgbImage::new(2 * w, h);
    image::imageops::overlay(&mut out, lip, 0, 0);
    image::imageops::overlay(&mut out, rgb, w as i64, 0);
    for (i, (a, b)) in pairs.iter().enumerate() {
        let colour = mask_colour(i);
        let (x0, y0, x1, y1) = (a[0], a[1], b[0] + w as f64, b[1]);
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()) as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            draw_square(&mut out, x0 + t * (x1 - x0), y0 + t * (y1 - y0), 0, colour);
        }
        draw_square(&mut out, x0, y0, 2, colour);
        draw_square(&mut out, x1, y1, 2, colour);
    }
    out
}

fn draw_square(image: &mut RgbImage, x: f64, y: f64, radius: i64, colour: Rgb<u8>) {
    let (cx, cy) = (x as i64, y as i64);
    for yy in (cy - radius).max(0)..=(cy + radius).min(image.height() as i64 - 1) {
        for xx in (cx - radius).max(0)..=(cx + radius).min(image.width() as i64 - 1) {
            image.put_pixel(xx as u32, yy as u32, colour);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::canonical_extrinsic;
    use nalgebra::Point3;

    #[test]
    fn draws_points_where_they_project_and_nowhere_else() {
        let camera = CameraModel::pinhole(64, 48, 50.0, 50.0, 32.0, 24.0);
        let cloud = PointCloud {
            points: vec![Point3::new(10.0, 0.0, 0.0), Point3::new(20.0, 2.0, 1.0), Point3::new(-5.0, 0.0, 0.0)],
            ..Default::default()
        };
        let image = RgbImage::new(64, 48);
        let out = draw_overlay(
            &image,
            &camera,
            &canonical_extrinsic(),
            &cloud,
            &OverlayParams { point_radius: 0, ..Default::default() },
        );
        let painted = out.pixels().filter(|p| p.0 != [0, 0, 0]).count();
        assert_eq!(painted, 2);
        assert_eq!(*out.get_pixel(32, 24), rainbow(0.0), "the near point is red");
        // (20, 2, 1) → u = 32 − 50·0.1 = 27, v = 24 − 50·0.05 = 21.5
        assert_eq!(*out.get_pixel(27, 21), rainbow(1.0), "the far point is blue");
    }
}

/// The pictures of one calibration iteration (kept with `CalibrateParams::keep_debug`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DebugPicture {
    /// The LIP of the iteration's virtual camera.
    Lip,
    LipMasks,
    /// The RGB image's masks (the same in every iteration).
    RgbMasks,
    /// LIP and RGB side by side, lines between matched corners.
    Matches,
}

impl DebugPicture {
    pub const ALL: [Self; 4] = [Self::Lip, Self::LipMasks, Self::RgbMasks, Self::Matches];

    /// File stem: `lip`, `lip_masks`, `rgb_masks`, `matches`.
    pub fn stem(self) -> &'static str {
        match self {
            Self::Lip => "lip",
            Self::LipMasks => "lip_masks",
            Self::RgbMasks => "rgb_masks",
            Self::Matches => "matches",
        }
    }
}

/// Draws `picture` of iteration `it` on the calibrated frame's `rgb` image.
pub fn draw_iteration(rgb: &RgbImage, it: &crate::calibrate::IterationDebug, picture: DebugPicture) -> RgbImage {
    let lip = || image::DynamicImage::ImageLuma8(it.lip.to_gray_image()).into_rgb8();
    match picture {
        DebugPicture::Lip => lip(),
        DebugPicture::LipMasks => draw_masks(&lip(), &it.lip_masks),
        DebugPicture::RgbMasks => draw_masks(rgb, &it.rgb_masks),
        DebugPicture::Matches => {
            let pairs: Vec<([f64; 2], [f64; 2])> =
                it.correspondences.iter().map(|c| ([c.lip_pixel.x, c.lip_pixel.y], [c.pixel.x, c.pixel.y])).collect();
            draw_matches(&lip(), rgb, &pairs)
        }
    }
}
