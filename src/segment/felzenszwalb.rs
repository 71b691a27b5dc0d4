//! The weight-free default segmenter: graph-based segmentation after
//! Felzenszwalb & Huttenlocher (IJCV 2004), with size limits.
//!
//! The image is downscaled (segmentation needs objects, not pixels, and this
//! keeps a 1200×800 image under ~50 ms), smoothed, and turned into an
//! 8-connected graph whose edge weights are colour distances. Edges are merged
//! in increasing weight while the weight stays below both components' internal
//! difference plus `k / size` — the FH criterion that adapts to texture. Small
//! and thin components (the bands smoothing leaves along hard edges) are then
//! merged into their most similar neighbour, and masks
//! outside the area limits are dropped (tiny ones are noise, huge ones are
//! ground or sky and carry no corner worth matching).

use super::{Mask, SegmentError, SegmentInput, Segmenter};
use crate::imgproc::gaussian_blur;
use rayon::prelude::*;

/// Parameters of [`GraphSegmenter`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraphSegmenterParams {
    /// Integer downscale factor before segmenting (masks are returned at full resolution).
    pub downscale: u32,
    /// Gaussian smoothing σ (px, at the downscaled resolution). 0.8 as in FH.
    pub sigma: f32,
    /// FH scale k (grey levels × pixels): larger gives larger segments.
    pub k: f32,
    /// Components below this many (downscaled) pixels merge into a neighbour.
    pub min_size: usize,
    /// Masks covering less than this fraction of the image are dropped.
    pub min_area_fraction: f64,
    /// Masks covering more than this fraction of the image are dropped.
    pub max_area_fraction: f64,
    /// Douglas–Peucker tolerance for contour corners (full-resolution px).
    pub corner_tolerance: f64,
}

impl Default for GraphSegmenterParams {
    fn default() -> Self {
        Self {
            downscale: 2,
            sigma: 0.8,
            k: 400.0,
            min_size: 60,
            min_area_fraction: 0.0008,
            max_area_fraction: 0.2,
            corner_tolerance: 4.0,
        }
    }
}

/// Felzenszwalb–Huttenlocher segmentation with region merging and size limits.
#[derive(Debug, Clone, Default)]
pub struct GraphSegmenter {
    pub params: GraphSegmenterParams,
}

impl GraphSegmenter {
    pub fn new(params: GraphSegmenterParams) -> Self {
        Self { params }
    }
}

/// A graph edge from pixel `a` to one of its four forward neighbours, packed
/// into one `u64` whose order is that of (weight, a, b): the weight's bits
/// (non-negative floats order like their bit patterns), then `a`, then the
/// neighbour, numbered in increasing `b`. Sorting a million of these is
/// what the union–find waits for; one word each sorts and streams faster
/// than a tuple compared field by field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Edge(u64);

impl Edge {
    fn new(weight: f32, a: u32, neighbour: usize) -> Self {
        debug_assert!(weight >= 0.0 && a < 1 << 30 && neighbour < 4, "{weight} {a} {neighbour}");
        Self((u64::from(weight.to_bits()) << 32) | (u64::from(a) << 2) | neighbour as u64)
    }

    fn weight(self) -> f32 {
        f32::from_bits((self.0 >> 32) as u32)
    }
}

/// Sorts edges made in increasing (a, b) — as a graph's are, row by row —
/// into (weight, a, b) order: a stable sort by weight alone keeps (a, b)
/// among equal weights, and a radix sort (LSD, linear in the edges) does
/// that in a fraction of a comparison sort's time on a million edges.
fn sort_made_in_pixel_order(edges: &mut [Edge]) {
    debug_assert!(edges.windows(2).all(|pair| pair[0].0 as u32 <= pair[1].0 as u32), "edges not in pixel order");
    radsort::sort_by_key(edges, |edge| edge.weight());
}

/// The 8-connected pixel grid of a segmentation, `columns` wide: each pixel
/// links to its right, lower-left, lower and lower-right neighbours (in
/// increasing index), which covers every pair once.
struct Graph {
    columns: usize,
}

impl Graph {
    fn neighbour(&self, a: u32, neighbour: usize) -> u32 {
        let c = self.columns as u32;
        a + [1, c - 1, c, c + 1][neighbour]
    }

    /// The two pixels an edge joins.
    fn ends(&self, edge: Edge) -> (u32, u32) {
        let a = (edge.0 as u32) >> 2;
        (a, self.neighbour(a, (edge.0 & 3) as usize))
    }
}

struct DisjointSet {
    parent: Vec<u32>,
    size: Vec<u32>,
    internal: Vec<f32>,
    /// Bounding box (x0, y0, x1, y1) of each root's component.
    bbox: Vec<[u16; 4]>,
}

impl DisjointSet {
    fn new(width: usize, n: usize) -> Self {
        let bbox =
            (0..n).map(|i| [(i % width) as u16, (i / width) as u16, (i % width) as u16, (i / width) as u16]).collect();
        Self { parent: (0..n as u32).collect(), size: vec![1; n], internal: vec![0.0; n], bbox }
    }

    /// A component too small, or so thin (area below three times its bounding box's
    /// half-perimeter) that it is a ring along an edge rather than an object:
    /// smoothing turns every hard edge into such bands, one or two pixels wide.
    fn is_fragment(&self, root: u32, min_size: usize) -> bool {
        let [x0, y0, x1, y1] = self.bbox[root as usize];
        let half_perimeter = (x1 - x0 + 1) as u32 + (y1 - y0 + 1) as u32;
        let size = self.size[root as usize];
        size < min_size as u32 || size < 3 * half_perimeter
    }

    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let grandparent = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = grandparent;
            x = grandparent;
        }
        x
    }

    fn union(&mut self, a: u32, b: u32, weight: f32) -> u32 {
        let (big, small) = if self.size[a as usize] >= self.size[b as usize] { (a, b) } else { (b, a) };
        self.parent[small as usize] = big;
        self.size[big as usize] += self.size[small as usize];
        self.internal[big as usize] = weight.max(self.internal[big as usize]).max(self.internal[small as usize]);
        let (a, b) = (self.bbox[big as usize], self.bbox[small as usize]);
        self.bbox[big as usize] = [a[0].min(b[0]), a[1].min(b[1]), a[2].max(b[2]), a[3].max(b[3])];
        big
    }
}

impl Segmenter for GraphSegmenter {
    /// Never fails: every input has a segmentation, possibly empty.
    fn segment(&self, input: &SegmentInput<'_>) -> Result<Vec<Mask>, SegmentError> {
        Ok(self.masks(input))
    }

    /// Cuts the masks from `partition` when it was made as this segmenter
    /// would make it, rather than segmenting the image a second time.
    fn segment_partitioned(&self, input: &SegmentInput<'_>, partition: &Partition) -> Result<Vec<Mask>, SegmentError> {
        let (a, b) = (&self.params, &partition.params);
        let same_cut = a.downscale == b.downscale && a.sigma == b.sigma && a.k == b.k && a.min_size == b.min_size;
        Ok(if same_cut { self.masks_of(partition, input.valid) } else { self.masks(input) })
    }
}

/// The whole segmentation before any area limit: every pixel's component.
///
/// Kept at the resolution it was cut at (each label covers `downscale ×
/// downscale` image pixels): a quarter of the memory of a full-resolution
/// map, so the consistency score's random look-ups mostly hit the cache.
#[derive(Debug, Clone, PartialEq)]
pub struct Partition {
    /// Size of the image (full resolution).
    pub width: u32,
    pub height: u32,
    /// Row-major component of each downscaled pixel, numbered densely from
    /// 0; [`Partition::NONE`] where most of the pixel's image pixels were invalid.
    labels: Vec<u32>,
    /// Columns of `labels` (`width / downscale`; the last `width mod
    /// downscale` image columns, and rows likewise, belong to no component).
    columns: usize,
    /// Number of components.
    pub count: usize,
    /// The parameters it was cut with (only those before the area limits matter).
    pub params: GraphSegmenterParams,
}

impl Partition {
    /// The label of pixels in no component.
    pub const NONE: u32 = u32::MAX;

    /// A partition of a `width × height` image from labels of its
    /// `columns`-wide downscaled grid (by `params.downscale`).
    pub fn from_labels(
        width: u32,
        height: u32,
        columns: usize,
        labels: Vec<u32>,
        params: GraphSegmenterParams,
    ) -> Self {
        let count = labels.iter().filter(|&&l| l != Self::NONE).map(|&l| l as usize + 1).max().unwrap_or(0);
        Self { width, height, labels, columns, count, params }
    }

    /// The component at image pixel (x, y), if any.
    #[inline]
    pub fn label(&self, x: u32, y: u32) -> Option<u32> {
        let f = self.params.downscale.max(1);
        // The dense scores ask this for every sample they project: a shift
        // for the usual power-of-two downscale, not two divisions (which
        // made `lcec bench speed` 3 % slower, in four alternations of four:
        // medians 0.435–0.451 s against 0.415–0.429 s).
        let (column, row) = if f.is_power_of_two() {
            let shift = f.trailing_zeros();
            ((x >> shift) as usize, (y >> shift) as usize)
        } else {
            ((x / f) as usize, (y / f) as usize)
        };
        if column >= self.columns {
            return None;
        }
        let label = *self.labels.get(row * self.columns + column)?;
        (label != Self::NONE).then_some(label)
    }
}

impl GraphSegmenter {
    /// The masks of `input` (the infallible form of [`Segmenter::segment`]):
    /// the components of [`GraphSegmenter::partition`] within the area limits.
    pub fn masks(&self, input: &SegmentInput<'_>) -> Vec<Mask> {
        self.masks_of(&self.partition(input), input.valid)
    }

    /// The components of `partition` within the area limits, as masks of the
    /// image pixels where `valid` (full resolution) holds.
    fn masks_of(&self, partition: &Partition, valid: Option<&[bool]>) -> Vec<Mask> {
        let p = &self.params;
        let (w, h) = (partition.width as usize, partition.height as usize);
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); partition.count];
        for y in 0..h {
            for x in 0..w {
                let full = y * w + x;
                let Some(label) = partition.label(x as u32, y as u32) else { continue };
                if valid.is_none_or(|v| v[full]) {
                    members[label as usize].push(full);
                }
            }
        }
        let total = (w * h) as f64;
        members
            .into_par_iter()
            .filter(|pixels| {
                let fraction = pixels.len() as f64 / total;
                fraction >= p.min_area_fraction && fraction <= p.max_area_fraction
            })
            .filter_map(|pixels| Mask::from_pixels(partition.width, &pixels, p.corner_tolerance))
            .collect()
    }

    /// Every component of `input`, however small or large: what the masks are
    /// cut from, and what [`crate::consistency`] explains LiDAR reflectivity by.
    pub fn partition(&self, input: &SegmentInput<'_>) -> Partition {
        let p = &self.params;
        let f = p.downscale.max(1) as usize;
        let (w, h) = (input.width as usize, input.height as usize);
        let (sw, sh) = (w / f, h / f);
        if sw < 2 || sh < 2 {
            return Partition::from_labels(input.width, input.height, sw, vec![Partition::NONE; sw * sh], *p);
        }
        // Edges pack a pixel index into 30 bits (a 32 k × 32 k grid); no
        // camera comes near, and memory would run out first.
        assert!(sw * sh < 1 << 30, "image of {w}×{h} px too large to segment");
        let (channels, valid) = downscale(input, f, sw, sh);
        let smoothed: Vec<Vec<f32>> = channels.par_iter().map(|c| gaussian_blur(c, sw, sh, p.sigma)).collect();
        let diff = |a: usize, b: usize| smoothed.iter().map(|c| (c[a] - c[b]).powi(2)).sum::<f32>().sqrt();

        // 8-connected graph over valid pixels (rows in parallel, order kept).
        let graph = Graph { columns: sw };
        let mut edges: Vec<Edge> = (0..sh)
            .into_par_iter()
            .flat_map_iter(|y| {
                let mut row = Vec::with_capacity(sw * 4);
                for x in 0..sw {
                    let a = y * sw + x;
                    if !valid[a] {
                        continue;
                    }
                    let below = y + 1 < sh;
                    let neighbours = [x + 1 < sw, below && x > 0, below, below && x + 1 < sw];
                    for (neighbour, _) in neighbours.iter().enumerate().filter(|(_, &exists)| exists) {
                        let b = graph.neighbour(a as u32, neighbour) as usize;
                        if valid[b] {
                            row.push(Edge::new(diff(a, b), a as u32, neighbour));
                        }
                    }
                }
                row
            })
            .collect();
        sort_made_in_pixel_order(&mut edges);

        let mut sets = DisjointSet::new(sw, sw * sh);
        for &edge in &edges {
            let (a, b) = graph.ends(edge);
            let (ra, rb) = (sets.find(a), sets.find(b));
            if ra == rb {
                continue;
            }
            let weight = edge.weight();
            let threshold_a = sets.internal[ra as usize] + p.k / sets.size[ra as usize] as f32;
            let threshold_b = sets.internal[rb as usize] + p.k / sets.size[rb as usize] as f32;
            if weight <= threshold_a.min(threshold_b) {
                sets.union(ra, rb, weight);
            }
        }
        merge_fragments(&mut sets, &graph, &edges, &smoothed, p.min_size);

        // Labels numbered in the order of the components' roots.
        let mut is_root = vec![false; sw * sh];
        for small in (0..sw * sh).filter(|&small| valid[small]) {
            is_root[sets.find(small as u32) as usize] = true;
        }
        let mut dense = vec![Partition::NONE; sw * sh];
        for (count, (label, _)) in dense.iter_mut().zip(&is_root).filter(|(_, &root)| root).enumerate() {
            *label = count as u32;
        }
        let labels = (0..sw * sh)
            .map(|small| if valid[small] { dense[sets.find(small as u32) as usize] } else { Partition::NONE })
            .collect();
        Partition::from_labels(input.width, input.height, sw, labels, *p)
    }
}

/// Merges every fragment into the neighbouring component of most similar mean
/// colour, in rounds until none is left (or no fragment has a neighbour).
///
/// Each round costs what is left to merge, not the image: only the edges
/// between two components can merge anything (the FH pass leaves about a
/// tenth of them), so only those are kept, in their sorted order, which
/// decides ties; and each component's channel sums are kept up to date
/// through the merges instead of being summed again.
fn merge_fragments(sets: &mut DisjointSet, graph: &Graph, edges: &[Edge], channels: &[Vec<f32>], min_size: usize) {
    let n = sets.parent.len();
    let roots: Vec<u32> = (0..n as u32).map(|pixel| sets.find(pixel)).collect();
    let mut sums = vec![[0.0f64; 3]; n];
    for (pixel, &root) in roots.iter().enumerate() {
        for (c, channel) in channels.iter().enumerate() {
            sums[root as usize][c] += channel[pixel] as f64;
        }
    }
    let mut crossing: Vec<(u32, u32)> = edges
        .par_iter()
        .map(|&edge| graph.ends(edge))
        .filter(|&(a, b)| roots[a as usize] != roots[b as usize])
        .collect();
    for _round in 0..8 {
        let mean = |sets: &DisjointSet, root: u32| -> [f64; 3] {
            let size = sets.size[root as usize] as f64;
            sums[root as usize].map(|s| s / size)
        };
        let mut best: std::collections::BTreeMap<u32, (f64, u32)> = std::collections::BTreeMap::new();
        let mut still_crossing = Vec::with_capacity(crossing.len());
        for &(a, b) in &crossing {
            let (ra, rb) = (sets.find(a), sets.find(b));
            if ra == rb {
                continue;
            }
            still_crossing.push((a, b));
            for (fragment, other) in [(ra, rb), (rb, ra)] {
                if sets.is_fragment(fragment, min_size) {
                    let (mf, mo) = (mean(sets, fragment), mean(sets, other));
                    let distance: f64 = mf.iter().zip(mo).map(|(x, y)| (x - y).powi(2)).sum();
                    let entry = best.entry(fragment).or_insert((f64::INFINITY, other));
                    if distance < entry.0 {
                        *entry = (distance, other);
                    }
                }
            }
        }
        crossing = still_crossing;
        if best.is_empty() {
            return;
        }
        for (fragment, (_, other)) in best {
            let (ra, rb) = (sets.find(fragment), sets.find(other));
            if ra != rb {
                let internal = sets.internal[ra as usize].max(sets.internal[rb as usize]);
                let (sa, sb) = (sums[ra as usize], sums[rb as usize]);
                let merged = sets.union(ra, rb, internal);
                sums[merged as usize] = [sa[0] + sb[0], sa[1] + sb[1], sa[2] + sb[2]];
            }
        }
    }
}

/// Box-filter downscale of each channel; a downscaled pixel is valid when most
/// of its source pixels are.
fn downscale(input: &SegmentInput<'_>, f: usize, sw: usize, sh: usize) -> (Vec<Vec<f32>>, Vec<bool>) {
    let w = input.width as usize;
    let mut channels = vec![vec![0.0f32; sw * sh]; input.channels];
    let mut valid = vec![true; sw * sh];
    for sy in 0..sh {
        for sx in 0..sw {
            let mut sums = [0.0f32; 3];
            let mut count = 0usize;
            for y in sy * f..(sy + 1) * f {
                for x in sx * f..(sx + 1) * f {
                    let full = y * w + x;
                    if input.valid.is_some_and(|v| !v[full]) {
                        continue;
                    }
                    count += 1;
                    for (c, sum) in sums.iter_mut().enumerate().take(input.channels) {
                        *sum += input.pixels[full * input.channels + c] as f32;
                    }
                }
            }
            let small = sy * sw + sx;
            valid[small] = 2 * count > f * f;
            for (c, channel) in channels.iter_mut().enumerate() {
                channel[small] = if count > 0 { sums[c] / count as f32 } else { 0.0 };
            }
        }
    }
    (channels, valid)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    fn shapes_image() -> RgbImage {
        // Grey background, a red rectangle and a blue rectangle.
        RgbImage::from_fn(200, 120, |x, y| {
            if (20..80).contains(&x) && (20..70).contains(&y) {
                Rgb([220, 30, 30])
            } else if (110..180).contains(&x) && (40..100).contains(&y) {
                Rgb([30, 40, 210])
            } else {
                Rgb([120, 120, 120])
            }
        })
    }

    #[test]
    fn packed_edges_sort_as_weight_then_pixels() {
        let graph = Graph { columns: 7 };
        let weights = [0.0f32, 0.5, 3.25, 0.5, 255.0, 1e-7, 0.5];
        let mut edges = Vec::new();
        for (i, &weight) in weights.iter().enumerate() {
            for neighbour in 0..4 {
                edges.push(Edge::new(weight, (i * 9 % 13) as u32 + 1, neighbour));
            }
        }
        let unpack = |edges: &[Edge]| -> Vec<(f32, u32, u32)> {
            edges
                .iter()
                .map(|&e| {
                    let (a, b) = graph.ends(e);
                    (e.weight(), a, b)
                })
                .collect()
        };
        let mut tuples = unpack(&edges);
        assert!(tuples.iter().all(|t| weights.contains(&t.0) && t.2 > t.1), "weights and ends survive packing");
        edges.sort_unstable();
        tuples.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
        let sorted = unpack(&edges);
        assert_eq!(sorted, tuples);
    }

    #[test]
    fn edges_made_in_pixel_order_sort_by_weight_into_the_full_order() {
        // Few distinct weights, so most ties are broken by the pixels.
        let mut edges: Vec<Edge> = (0..5000u32)
            .flat_map(|a| (0..4).map(move |n| Edge::new(((a * 7 + n as u32 * 3) % 11) as f32 * 0.5, a, n)))
            .collect();
        let mut expected = edges.clone();
        expected.sort_unstable();
        sort_made_in_pixel_order(&mut edges);
        assert_eq!(edges, expected);
    }

    #[test]
    fn flat_shapes_give_one_mask_each() {
        let segmenter = GraphSegmenter::new(GraphSegmenterParams { max_area_fraction: 0.5, ..Default::default() });
        let image = shapes_image();
        let masks = segmenter.masks(&SegmentInput::rgb(&image));
        assert_eq!(masks.len(), 2, "background exceeds the area limit; the two shapes remain");
        let red = masks.iter().find(|m| m.contains(50, 45)).expect("a mask on the red shape");
        assert!((red.bbox.x0 as i64 - 20).abs() <= 2 && (red.bbox.x1 as i64 - 79).abs() <= 2, "{:?}", red.bbox);
        assert!((red.area as i64 - 60 * 50).abs() < 300, "area {}", red.area);
        assert_eq!(red.corners.len(), 4, "{:?}", red.corners);
        assert!(masks.iter().any(|m| m.contains(150, 70)));
    }

    #[test]
    fn a_label_is_that_of_the_downscaled_pixel_under_it_at_any_downscale() {
        for downscale in [1, 2, 3, 4] {
            let (width, height) = (13u32, 7u32);
            let (columns, rows) = ((width / downscale) as usize, (height / downscale) as usize);
            let labels: Vec<u32> = (0..(columns * rows) as u32).collect();
            let params = GraphSegmenterParams { downscale, ..Default::default() };
            let partition = Partition::from_labels(width, height, columns, labels, params);
            for (x, y) in (0..width + 2).flat_map(|x| (0..height + 2).map(move |y| (x, y))) {
                let (column, row) = ((x / downscale) as usize, (y / downscale) as usize);
                let expected = (column < columns && row < rows).then(|| (row * columns + column) as u32);
                assert_eq!(partition.label(x, y), expected, "({x}, {y}) at downscale {downscale}");
            }
        }
    }

    #[test]
    fn the_partition_covers_every_pixel_and_the_masks_are_cut_from_it() {
        let image = shapes_image();
        let input = SegmentInput::rgb(&image);
        let segmenter = GraphSegmenter::new(GraphSegmenterParams { max_area_fraction: 0.5, ..Default::default() });
        let partition = segmenter.partition(&input);
        // Background and two shapes; no area limit applies to the partition.
        assert_eq!(partition.count, 3);
        let background = partition.label(5, 5).unwrap();
        assert_eq!(partition.label(199, 119), Some(background));
        assert_ne!(partition.label(50, 45), Some(background));
        assert_ne!(partition.label(150, 70), partition.label(50, 45));
        assert_eq!(partition.label(200, 0), None, "outside the image");
        // Masks cut from a partition made the same way are the masks; one cut
        // otherwise (a k so large that the whole image is one component) is not used.
        let masks = segmenter.masks(&input);
        assert_eq!(masks.len(), 2);
        assert_eq!(segmenter.segment_partitioned(&input, &partition).unwrap(), masks);
        let other = GraphSegmenter::new(GraphSegmenterParams { k: 1e9, ..Default::default() }).partition(&input);
        assert_eq!(other.count, 1);
        assert_eq!(segmenter.segment_partitioned(&input, &other).unwrap(), masks);
    }

    #[test]
    fn invalid_pixels_belong_to_no_mask_and_output_is_deterministic() {
        let image = shapes_image();
        let valid: Vec<bool> = (0..200 * 120).map(|i| i % 200 < 100).collect();
        let gray: Vec<u8> = image.pixels().map(|p| p.0[0]).collect();
        let input = SegmentInput { width: 200, height: 120, channels: 1, pixels: &gray, valid: Some(&valid) };
        let segmenter = GraphSegmenter::new(GraphSegmenterParams { max_area_fraction: 0.5, ..Default::default() });
        let masks = segmenter.masks(&input);
        assert!(masks.iter().all(|m| m.bbox.x1 < 100));
        assert_eq!(masks, segmenter.masks(&input));
    }
}
