//! The LiDAR intensity projection (LIP): what a virtual camera with the real
//! camera's intrinsics, at pose ^V_L T, would see of the cloud's intensities
//! (paper, section III-A).
//!
//! A plain z-buffer is too sparse to segment (≈ 0.3 points per pixel for 1 s of
//! Mid-70, ≈ 0.1 for a Mid-360) and lets background points shine through the
//! gaps between foreground points. So, in order:
//! 1. **z-buffer**: the nearest point per pixel wins;
//! 2. **point spacing**: the fraction of occupied pixels per 16×16 tile gives
//!    the local spacing between points, in pixels;
//! 3. **occlusion culling**: a point is background seen through a gap when
//!    nearer points surround it (in at least three of the four quadrants)
//!    within twice the local spacing; it is removed;
//! 4. **nearest-point filling**: every empty pixel takes the nearest surviving
//!    point (an exact Euclidean distance transform), but only within
//!    `fill_scale ×` the spacing of that point's tile, so the fill adapts to
//!    density, leaves the sky empty and splits gaps between a near and a far
//!    surface at their midline instead of smearing one over the other;
//! 5. **histogram equalisation** of the intensities of the filled pixels.
//!
//! Every pixel keeps the index of the 3D point behind it, so a 2D match in the
//! LIP lifts to an exact 3D point.

use crate::cloud::PointCloud;
use crate::geometry::{CameraModel, Extrinsic};
use image::GrayImage;
use rayon::prelude::*;

/// Marks a LIP pixel with no point behind it.
pub const NO_POINT: u32 = u32::MAX;

/// LIP rendering parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LipParams {
    /// A point is occluded when nearer points lie in ≥ 3 quadrants around it at
    /// depths below `(1 − occlusion_depth_ratio) ×` its own. 0.1 separates
    /// objects from walls behind them and tolerates a ground plane's slope.
    pub occlusion_depth_ratio: f32,
    /// Fill radius as a multiple of the local point spacing. 1.5 closes the
    /// gaps of a regular pattern without growing objects noticeably.
    pub fill_scale: f32,
    /// Upper bound of the fill radius (px), whatever the density.
    pub max_fill_radius: f32,
    /// Side of the tiles over which the point spacing is estimated (px).
    pub tile: usize,
}

impl Default for LipParams {
    fn default() -> Self {
        Self { occlusion_depth_ratio: 0.1, fill_scale: 1.5, max_fill_radius: 12.0, tile: 16 }
    }
}

/// A rendered LIP image with per-pixel depth and point index.
#[derive(Debug, Clone, PartialEq)]
pub struct LipImage {
    pub width: u32,
    pub height: u32,
    /// Equalised intensity, 1–255 where a point is behind the pixel, 0 elsewhere.
    pub intensity: Vec<u8>,
    /// Depth (m, virtual camera z) of the point behind each pixel, 0 where none.
    pub depth: Vec<f32>,
    /// Index into the cloud of the point behind each pixel, [`NO_POINT`] where none.
    pub point: Vec<u32>,
    /// Points that survived the z-buffer and occlusion culling (before filling).
    pub direct_points: usize,
}

impl LipImage {
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    /// The cloud index behind pixel (x, y), if any.
    pub fn point_at(&self, x: u32, y: u32) -> Option<u32> {
        (x < self.width && y < self.height).then(|| self.point[self.index(x, y)]).filter(|&p| p != NO_POINT)
    }

    /// Fraction of the image with a point behind it.
    pub fn coverage(&self) -> f64 {
        self.point.iter().filter(|&&p| p != NO_POINT).count() as f64 / self.point.len().max(1) as f64
    }

    /// Which pixels carry a point.
    pub fn valid_mask(&self) -> Vec<bool> {
        self.point.iter().map(|&p| p != NO_POINT).collect()
    }

    pub fn to_gray_image(&self) -> GrayImage {
        GrayImage::from_raw(self.width, self.height, self.intensity.clone()).expect("buffer sized width × height")
    }
}

/// Renders the LIP of `cloud` for a virtual camera with `camera`'s intrinsics
/// at `t_virtual_lidar` (LiDAR → virtual camera).
pub fn render_lip(
    cloud: &PointCloud,
    camera: &CameraModel,
    t_virtual_lidar: &Extrinsic,
    params: &LipParams,
) -> LipImage {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut depth = vec![f32::INFINITY; w * h];
    let mut point = vec![NO_POINT; w * h];
    // 1. z-buffer
    let projector = camera.projector(t_virtual_lidar, 1.0);
    for (i, p) in cloud.points.iter().enumerate() {
        let Some((px, z)) = projector.pixel_and_depth(&p.cast::<f64>()).filter(|(px, _)| camera.contains(px)) else {
            continue;
        };
        let pixel = px.y as usize * w + px.x as usize;
        let z = z as f32;
        if z < depth[pixel] {
            depth[pixel] = z;
            point[pixel] = i as u32;
        }
    }
    // 2. local spacing per tile
    let spacing = TileSpacing::of_occupied(&point, w, h, params.tile);
    // 3. occlusion culling
    let nearer_factor = 1.0 - params.occlusion_depth_ratio;
    let nearest_in_block = BlockMinimum::of(&depth, w, h);
    let occluded: Vec<usize> = point
        .par_chunks(w)
        .enumerate()
        .flat_map_iter(|(y, row)| {
            let (spacing, depth, nearest_in_block) = (&spacing, &depth, &nearest_in_block);
            row.iter().enumerate().filter(|&(_, &p)| p != NO_POINT).filter_map(move |(x, _)| {
                let radius = (2.0 * spacing.at(x, y)).ceil().clamp(1.0, params.max_fill_radius) as usize;
                // Nothing nearer anywhere around: not occluded, without a scan.
                let threshold = depth[y * w + x] * nearer_factor;
                if nearest_in_block.around(x, y, radius) >= threshold {
                    return None;
                }
                is_occluded(depth, w, h, x, y, radius as i64, threshold).then_some(y * w + x)
            })
        })
        .collect();
    for pixel in occluded {
        point[pixel] = NO_POINT;
        depth[pixel] = f32::INFINITY;
    }
    let direct_points = point.iter().filter(|&&p| p != NO_POINT).count();
    // 4. nearest-point filling, limited by the source's local spacing
    let nearest = nearest_source(&point, w, h, params.max_fill_radius.ceil() as usize);
    let mut filled_point = vec![NO_POINT; w * h];
    let mut filled_depth = vec![0.0f32; w * h];
    filled_point.par_chunks_mut(w).zip(filled_depth.par_chunks_mut(w)).zip(nearest.par_chunks(w)).enumerate().for_each(
        |(y, ((points, depths), sources))| {
            for (x, source) in sources.iter().enumerate() {
                let Some((sx, sy)) = source.get() else { continue };
                let (dx, dy) = (x as f32 - sx as f32, y as f32 - sy as f32);
                let limit = (params.fill_scale * spacing.at(sx, sy)).clamp(1.0, params.max_fill_radius);
                if dx * dx + dy * dy <= limit * limit {
                    points[x] = point[sy * w + sx];
                    depths[x] = depth[sy * w + sx];
                }
            }
        },
    );
    // 5. histogram equalisation of the filled intensities
    let intensity = equalise(&filled_point, cloud);
    LipImage {
        width: camera.width,
        height: camera.height,
        intensity,
        depth: filled_depth,
        point: filled_point,
        direct_points,
    }
}

/// Mean spacing between occupied pixels (px) per tile: 1/√(occupied fraction).
/// Empty tiles get the largest spacing any tile has (they are filled only from
/// their neighbours' points, whose own spacing then applies). Looked up
/// through per-row and per-column tables rather than by dividing a pixel
/// index: the occlusion test and the fill ask for every pixel.
struct TileSpacing {
    spacing: Vec<f32>,
    /// Index of the first tile of each pixel row's band of tiles.
    row_start: Vec<usize>,
    /// Tile column of each pixel column.
    column_tile: Vec<usize>,
}

impl TileSpacing {
    fn of_occupied(point: &[u32], w: usize, h: usize, tile: usize) -> Self {
        let (tw, th) = (w.div_ceil(tile), h.div_ceil(tile));
        let row_start: Vec<usize> = (0..h).map(|y| (y / tile) * tw).collect();
        let column_tile: Vec<usize> = (0..w).map(|x| x / tile).collect();
        let mut counts = vec![0usize; tw * th];
        for (row, &start) in point.chunks(w).zip(&row_start) {
            for (&p, &column) in row.iter().zip(&column_tile) {
                counts[start + column] += usize::from(p != NO_POINT);
            }
        }
        let spacing: Vec<f32> = counts
            .iter()
            .enumerate()
            .map(|(t, &c)| {
                let (tx, ty) = (t % tw, t / tw);
                let area = (tile.min(w - tx * tile) * tile.min(h - ty * tile)) as f32;
                if c == 0 {
                    f32::NAN
                } else {
                    (area / c as f32).sqrt()
                }
            })
            .collect();
        let widest = spacing.iter().copied().filter(|s| s.is_finite()).fold(1.0f32, f32::max);
        let spacing = spacing.into_iter().map(|s| if s.is_finite() { s } else { widest }).collect();
        Self { spacing, row_start, column_tile }
    }

    /// The spacing of the tile holding pixel (x, y).
    fn at(&self, x: usize, y: usize) -> f32 {
        self.spacing[self.row_start[y] + self.column_tile[x]]
    }
}

/// The nearest depth in each 8 × 8 block of pixels: whether anything nearer
/// than a depth lies within a radius of a pixel, answered from at most
/// (⌈2r/8⌉ + 1)² blocks, for the occlusion test to skip the pixels (most,
/// on any surface) that have no nearer point around at all.
struct BlockMinimum {
    minimum: Vec<f32>,
    columns: usize,
    w: usize,
    h: usize,
}

impl BlockMinimum {
    const SIDE: usize = 8;

    fn of(depth: &[f32], w: usize, h: usize) -> Self {
        let (columns, rows) = (w.div_ceil(Self::SIDE), h.div_ceil(Self::SIDE));
        let mut minimum = vec![f32::INFINITY; columns * rows];
        for (y, row) in depth.chunks(w).enumerate() {
            let band = &mut minimum[(y / Self::SIDE) * columns..][..columns];
            for (block, pixels) in band.iter_mut().zip(row.chunks(Self::SIDE)) {
                *block = pixels.iter().copied().fold(*block, f32::min);
            }
        }
        Self { minimum, columns, w, h }
    }

    /// The nearest depth over the blocks that hold every pixel within
    /// `radius` (per axis) of (`x`, `y`): at most the nearest in that square.
    fn around(&self, x: usize, y: usize, radius: usize) -> f32 {
        let (x0, x1) = (x.saturating_sub(radius) / Self::SIDE, (x + radius).min(self.w - 1) / Self::SIDE);
        let (y0, y1) = (y.saturating_sub(radius) / Self::SIDE, (y + radius).min(self.h - 1) / Self::SIDE);
        (y0..=y1)
            .flat_map(|by| self.minimum[by * self.columns + x0..=by * self.columns + x1].iter().copied())
            .fold(f32::INFINITY, f32::min)
    }
}

/// True when points nearer than `threshold` lie in at least three of the
/// four quadrants around pixel (`x`, `y`) within `radius`. A quadrant
/// reaching past the image border counts as nearer: what lies beyond is
/// unknown, and a foreground lattice's phase would otherwise leave a strip of
/// background along every border. At least one nearer point must have been
/// seen, though.
fn is_occluded(depth: &[f32], w: usize, h: usize, x: usize, y: usize, radius: i64, threshold: f32) -> bool {
    let (x0, y0) = (x as i64, y as i64);
    let (left_out, right_out) = (x0 - radius < 0, x0 + radius >= w as i64);
    let (top_out, bottom_out) = (y0 - radius < 0, y0 + radius >= h as i64);
    // Quadrants as (columns, rows) offset ranges: dx < 0 or ≥ 0, dy < 0 or ≥ 0.
    let quadrants = [
        (-radius..=-1, -radius..=-1, left_out || top_out),
        (-radius..=-1, 0..=radius, left_out || bottom_out),
        (0..=radius, -radius..=-1, right_out || top_out),
        (0..=radius, 0..=radius, right_out || bottom_out),
    ];
    let has_nearer = |columns: &std::ops::RangeInclusive<i64>, rows: &std::ops::RangeInclusive<i64>| {
        let (ya, yb) = ((y0 + rows.start()).max(0), (y0 + rows.end()).min(h as i64 - 1));
        let (xa, xb) = ((x0 + columns.start()).max(0), (x0 + columns.end()).min(w as i64 - 1));
        if xa > xb {
            return false;
        }
        (ya..=yb).any(|y| {
            let row = &depth[y as usize * w..(y as usize + 1) * w];
            // The pixel itself is never nearer than its own threshold.
            row[xa as usize..=xb as usize].iter().any(|&d| d < threshold)
        })
    };
    // Each quadrant is scanned only until the answer is known: three nearer
    // quadrants (with one seen) decide yes, two clear ones decide no.
    let (mut nearer, mut clear, mut seen) = (0, 0, false);
    for (columns, rows, outside) in &quadrants {
        if *outside && seen {
            nearer += 1;
        } else if has_nearer(columns, rows) {
            nearer += 1;
            seen = true;
        } else if *outside {
            nearer += 1;
        } else {
            clear += 1;
        }
        if clear >= 2 {
            return false;
        }
        if nearer >= 3 && seen {
            return true;
        }
    }
    false
}

/// For every pixel, the occupied pixel nearest to it (Euclidean) if one lies
/// within `radius` px, exactly; ties go to the upper row, then the left
/// column. An exact Euclidean distance transform (Felzenszwalb and
/// Huttenlocher, "Distance transforms of sampled functions", 2012) that keeps
/// the argument of its minimum: first, per row, the nearest occupied column;
/// then, per column, the lower envelope of the parabolas `(y − row)² + dx²`
/// those rows give, read off top to bottom. Each pass is linear in the pixels
/// whatever the radius, where a search outward from every empty pixel costs
/// as many rows as the gap is wide. Rows run in parallel in the first pass,
/// strips of columns in the second.
fn nearest_source(point: &[u32], w: usize, h: usize, radius: usize) -> Vec<Source> {
    // Nearest occupied column in the same row, per pixel (ties to the left).
    let mut row_nearest = vec![NO_POINT; w * h];
    row_nearest.par_chunks_mut(w).zip(point.par_chunks(w)).for_each(|(out, row)| {
        let mut last = NO_POINT;
        for (x, slot) in out.iter_mut().enumerate() {
            if row[x] != NO_POINT {
                last = x as u32;
            }
            *slot = last;
        }
        let mut next = NO_POINT;
        for (x, slot) in out.iter_mut().enumerate().rev() {
            if row[x] != NO_POINT {
                next = x as u32;
            }
            let left = *slot;
            if next != NO_POINT && (left == NO_POINT || next - (x as u32) < (x as u32) - left) {
                *slot = next;
            }
        }
    });
    // Strips of columns: one strip's rows share cache lines.
    const STRIP: usize = 32;
    let strips: Vec<Vec<Source>> = (0..w.div_ceil(STRIP))
        .into_par_iter()
        .map(|strip| {
            let columns = strip * STRIP..((strip + 1) * STRIP).min(w);
            let mut out = vec![Source::NONE; columns.len() * h];
            let mut envelope = LowerEnvelope::with_capacity(h);
            for (c, x) in columns.clone().enumerate() {
                envelope.clear();
                for y in 0..h {
                    let column = row_nearest[y * w + x];
                    if column != NO_POINT {
                        envelope.push(y as i64, (column as i64 - x as i64).pow(2));
                    }
                }
                for (y, row, offset) in envelope.minima(h) {
                    if (y - row).pow(2) + offset <= (radius * radius) as i64 {
                        let column = row_nearest[row as usize * w + x];
                        out[y as usize * columns.len() + c] = Source { x: column, y: row as u32 };
                    }
                }
            }
            out
        })
        .collect();
    let mut nearest = vec![Source::NONE; w * h];
    for (strip, out) in strips.iter().enumerate() {
        let (x0, columns) = (strip * STRIP, out.len() / h.max(1));
        for (y, row) in out.chunks(columns).enumerate() {
            nearest[y * w + x0..y * w + x0 + columns].copy_from_slice(row);
        }
    }
    nearest
}

/// The occupied pixel a pixel is filled from; [`Source::NONE`] for none
/// within reach. Column and row apart, so that the fill needs no division to
/// measure its distance.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Source {
    x: u32,
    y: u32,
}

impl Source {
    const NONE: Source = Source { x: NO_POINT, y: NO_POINT };

    fn get(self) -> Option<(usize, usize)> {
        (self.x != NO_POINT).then_some((self.x as usize, self.y as usize))
    }
}

/// The lower envelope of the parabolas `(y − row)² + offset`, pushed in
/// increasing `row`: for every `y`, the row whose parabola is lowest there,
/// the upper (smaller) row on a tie. Intersections are kept as exact
/// fractions, so ties are decided exactly.
struct LowerEnvelope {
    /// `(row, offset)` of the parabolas on the envelope, top to bottom.
    parabolas: Vec<(i64, i64)>,
    /// Where each parabola takes over from the one before, as
    /// `(numerator, denominator)` with a positive denominator; unused for the first.
    starts: Vec<(i64, i64)>,
}

impl LowerEnvelope {
    fn with_capacity(capacity: usize) -> Self {
        Self { parabolas: Vec::with_capacity(capacity), starts: Vec::with_capacity(capacity) }
    }

    fn clear(&mut self) {
        self.parabolas.clear();
        self.starts.clear();
    }

    fn push(&mut self, row: i64, offset: i64) {
        while let Some(&(last_row, last_offset)) = self.parabolas.last() {
            // Where the new parabola gets lower than the last one's.
            let start = ((offset + row * row) - (last_offset + last_row * last_row), 2 * (row - last_row));
            let hidden = self.parabolas.len() > 1 && {
                let last_start = self.starts[self.starts.len() - 1];
                start.0 * last_start.1 <= last_start.0 * start.1
            };
            if !hidden {
                self.parabolas.push((row, offset));
                self.starts.push(start);
                return;
            }
            self.parabolas.pop();
            self.starts.pop();
        }
        self.parabolas.push((row, offset));
        self.starts.push((0, 1));
    }

    /// `(y, row, offset)` of the lowest parabola at every `y` in `0..h`;
    /// nothing when the envelope is empty.
    fn minima(&self, h: usize) -> impl Iterator<Item = (i64, i64, i64)> + '_ {
        let mut k = 0;
        (0..h as i64).filter(|_| !self.parabolas.is_empty()).map(move |y| {
            // A parabola takes over strictly after its start: the upper one keeps the tie.
            while k + 1 < self.parabolas.len() && self.starts[k + 1].0 < y * self.starts[k + 1].1 {
                k += 1;
            }
            let (row, offset) = self.parabolas[k];
            (y, row, offset)
        })
    }
}

/// Histogram-equalised intensity (1–255) of the pixels with a point; 0 elsewhere.
fn equalise(point: &[u32], cloud: &PointCloud) -> Vec<u8> {
    const BINS: usize = 1024;
    // Every pass runs in parallel: the minimum, maximum and bin counts are
    // the same in any order.
    let intensities = point.par_iter().filter(|&&p| p != NO_POINT).map(|&p| cloud.intensity_at(p as usize));
    let (lo, hi) = intensities
        .fold(|| (f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
        .reduce(|| (f32::INFINITY, f32::NEG_INFINITY), |a, b| (a.0.min(b.0), a.1.max(b.1)));
    if !lo.is_finite() {
        return vec![0; point.len()];
    }
    let span = (hi - lo).max(1e-6);
    // Bin per pixel; BINS marks a pixel without a point.
    let bins: Vec<u16> = point
        .par_iter()
        .map(|&p| match (p != NO_POINT).then(|| cloud.intensity_at(p as usize)) {
            Some(v) if !v.is_nan() => (((v - lo) / span) * (BINS - 1) as f32).round() as u16,
            _ => BINS as u16,
        })
        .collect();
    let histogram = bins
        .par_chunks(1 << 14)
        .map(|chunk| {
            let mut histogram = [0usize; BINS + 1];
            for &b in chunk {
                histogram[b as usize] += 1;
            }
            histogram
        })
        .reduce(
            || [0usize; BINS + 1],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(a, b)| *a += b);
                a
            },
        );
    let total: usize = histogram[..BINS].iter().sum();
    // Each bin's output level, computed once rather than per pixel.
    let mut level = [0u8; BINS + 1];
    let mut running = 0;
    for (out, h) in level[..BINS].iter_mut().zip(histogram) {
        running += h;
        *out = (1.0 + 254.0 * running as f32 / total as f32).round() as u8;
    }
    bins.par_iter().map(|&b| level[b as usize]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::canonical_extrinsic;
    use nalgebra::Point3;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn camera() -> CameraModel {
        CameraModel::pinhole(40, 30, 20.0, 20.0, 20.0, 15.0)
    }

    /// A wall at `x` metres filling the view, sampled every `step` metres, with intensity `value`.
    fn wall(x: f32, step: f32, value: f32, cloud: &mut PointCloud) {
        let mut y = -30.0;
        while y <= 30.0 {
            let mut z = -25.0;
            while z <= 25.0 {
                cloud.points.push(Point3::new(x, y, z));
                cloud.intensity.get_or_insert_with(Vec::new).push(value);
                z += step;
            }
            y += step;
        }
    }

    #[test]
    fn nearest_point_wins_and_indices_lift_to_points() {
        let cloud = PointCloud {
            points: vec![Point3::new(10.0, 0.0, 0.0), Point3::new(5.0, 0.0, 0.0)],
            intensity: Some(vec![10.0, 200.0]),
            ..Default::default()
        };
        let lip = render_lip(&cloud, &camera(), &canonical_extrinsic(), &LipParams::default());
        assert_eq!(lip.point_at(20, 15), Some(1), "the nearer point wins the z-buffer");
        assert_eq!(lip.depth[lip.index(20, 15)], 5.0);
    }

    #[test]
    fn fills_sparse_wall_completely_but_not_the_empty_sky() {
        let mut cloud = PointCloud::default();
        wall(20.0, 2.0, 50.0, &mut cloud); // ≈ 2 px spacing at 20 m with f = 20
        cloud.points.retain(|p| p.z < 0.0); // only the lower half has points
        cloud.intensity = Some(vec![50.0; cloud.points.len()]);
        let lip = render_lip(&cloud, &camera(), &canonical_extrinsic(), &LipParams::default());
        let lower = (20..30).all(|y| (0..40).all(|x| lip.point_at(x, y).is_some()));
        assert!(lower, "the wall's half is filled without holes");
        assert!((0..10).all(|y| (0..40).all(|x| lip.point_at(x, y).is_none())), "the sky stays empty");
    }

    #[test]
    fn culls_background_seen_through_foreground_gaps() {
        let mut cloud = PointCloud::default();
        wall(10.0, 1.0, 200.0, &mut cloud); // foreground, 2 px spacing
        wall(30.0, 0.5, 20.0, &mut cloud); // dense background behind it
        let lip = render_lip(&cloud, &camera(), &canonical_extrinsic(), &LipParams::default());
        let background = lip.point.iter().filter(|&&p| p != NO_POINT && cloud.points[p as usize].x > 20.0).count();
        assert_eq!(background, 0, "no background pixel survives inside the foreground wall");
    }

    #[test]
    fn equalisation_spreads_intensities() {
        let mut cloud = PointCloud::default();
        wall(10.0, 0.5, 0.0, &mut cloud);
        let n = cloud.points.len();
        cloud.intensity = Some((0..n).map(|i| if i < n / 2 { 1.0 } else { 2.0 }).collect());
        let lip = render_lip(&cloud, &camera(), &canonical_extrinsic(), &LipParams::default());
        let values: std::collections::BTreeSet<u8> = lip.intensity.iter().copied().collect();
        assert!(values.contains(&255) && values.iter().any(|&v| (100..160).contains(&v)), "{values:?}");
    }

    #[test]
    fn a_block_minimum_is_never_above_the_nearest_depth_of_the_square_it_covers() {
        let (w, h) = (37, 21);
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        let depth: Vec<f32> = (0..w * h)
            .map(|_| if rng.random_bool(0.3) { rng.random_range(1.0..50.0) } else { f32::INFINITY })
            .collect();
        let blocks = BlockMinimum::of(&depth, w, h);
        for radius in [0, 1, 3, 12] {
            for (y, x) in (0..h).flat_map(|y| (0..w).map(move |x| (y, x))) {
                let nearest = (y.saturating_sub(radius)..=(y + radius).min(h - 1))
                    .flat_map(|yy| (x.saturating_sub(radius)..=(x + radius).min(w - 1)).map(move |xx| (yy, xx)))
                    .map(|(yy, xx)| depth[yy * w + xx])
                    .fold(f32::INFINITY, f32::min);
                assert!(blocks.around(x, y, radius) <= nearest, "({x}, {y}), radius {radius}");
            }
        }
    }

    #[test]
    fn nearest_source_matches_brute_force_ties_included() {
        let (w, h) = (23, 17);
        let scattered = [(2, 3), (20, 1), (11, 15), (5, 9), (17, 12)];
        // A lattice puts many pixels at the same distance from two or four points.
        let lattice: Vec<(usize, usize)> =
            (0..w).step_by(4).flat_map(|x| (1..h).step_by(4).map(move |y| (x, y))).collect();
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let random: Vec<(usize, usize)> = (0..40).map(|_| (rng.random_range(0..w), rng.random_range(0..h))).collect();
        for points in [&scattered[..], &lattice, &random] {
            let mut point = vec![NO_POINT; w * h];
            for &(x, y) in points {
                point[y * w + x] = 1;
            }
            for radius in [0, 1, 4, h] {
                let nearest = nearest_source(&point, w, h, radius);
                for (pixel, source) in nearest.iter().enumerate() {
                    let d = |s: usize| {
                        ((pixel % w) as i64 - (s % w) as i64).pow(2) + ((pixel / w) as i64 - (s / w) as i64).pow(2)
                    };
                    // The nearest within the radius; on a tie the upper row, then the left column.
                    let expected = (0..w * h)
                        .filter(|&s| point[s] != NO_POINT && d(s) <= (radius * radius) as i64)
                        .min_by_key(|&s| (d(s), s / w, s % w));
                    let got = source.get().map(|(x, y)| y * w + x);
                    assert_eq!(got, expected, "pixel {pixel}, radius {radius}");
                }
            }
        }
    }
}
