//! The in-memory LiDAR point cloud every reader produces and every stage consumes.

use nalgebra::Point3;

/// Points in the **LiDAR** frame (metres), structure-of-arrays.
///
/// Optional channels are either absent or exactly as long as `points`.
/// Positions are `f32`: a millimetre at 10 km fits, and a dense accumulated
/// Livox cloud (millions of points) stays at 12 B per point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub points: Vec<Point3<f32>>,
    /// Reflectivity or intensity in the source's own units (Livox: 0–255,
    /// KITTI: 0–1); consumers normalise.
    pub intensity: Option<Vec<f32>>,
    /// Laser ring (beam) index of spinning LiDARs.
    pub ring: Option<Vec<u16>>,
    /// Per-point time (seconds, the source's own clock).
    pub time: Option<Vec<f64>>,
    /// Livox tag byte (noise confidence bits, return number) where the source has one.
    pub tag: Option<Vec<u8>>,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The points at `indices`, in that order, with every channel.
    pub fn select(&self, indices: &[usize]) -> PointCloud {
        PointCloud {
            points: pick(&self.points, indices),
            intensity: pick_channel(&self.intensity, indices),
            ring: pick_channel(&self.ring, indices),
            time: pick_channel(&self.time, indices),
            tag: pick_channel(&self.tag, indices),
        }
    }

    /// The earliest and the latest point time; `None` without times (or points).
    pub fn time_span(&self) -> Option<(f64, f64)> {
        let times = self.time.as_ref().filter(|t| !t.is_empty())?;
        Some(times.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &t| (a.min(t), b.max(t))))
    }

    /// Intensity of point `i`, or 0 when the cloud has none.
    pub fn intensity_at(&self, i: usize) -> f32 {
        self.intensity.as_ref().map_or(0.0, |v| v[i])
    }

    /// Appends `other`'s points as they are (the same frame, the same clock),
    /// keeping each channel both clouds carry and dropping the others.
    pub fn extend_from(&mut self, other: &PointCloud) {
        self.points.extend_from_slice(&other.points);
        extend_channel(&mut self.intensity, &other.intensity);
        extend_channel(&mut self.ring, &other.ring);
        extend_channel(&mut self.time, &other.time);
        extend_channel(&mut self.tag, &other.tag);
    }
}

/// A per-point channel of a merged cloud: extended where both clouds carry
/// it, dropped where the one added does not.
pub(crate) fn extend_channel<T: Copy>(into: &mut Option<Vec<T>>, from: &Option<Vec<T>>) {
    match (into.as_mut(), from) {
        (Some(a), Some(b)) => a.extend_from_slice(b),
        _ => *into = None,
    }
}

/// The values at `indices`, in that order.
pub fn pick<T: Copy>(values: &[T], indices: &[usize]) -> Vec<T> {
    indices.iter().map(|&i| values[i]).collect()
}

fn pick_channel<T: Copy>(channel: &Option<Vec<T>>, indices: &[usize]) -> Option<Vec<T>> {
    channel.as_deref().map(|values| pick(values, indices))
}

/// Points a reader dropped while loading, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DropCounts {
    /// x, y or z was NaN or infinite (spinning LiDARs mark missing returns so).
    pub non_finite: usize,
    /// x = y = z = 0 exactly (Livox marks missing returns so).
    pub zero: usize,
}

impl DropCounts {
    pub fn total(&self) -> usize {
        self.non_finite + self.zero
    }
}

/// Builds a cloud point by point, dropping invalid points and counting why.
///
/// Readers feed every decoded point through [`CloudBuilder::push`], so the
/// drop policy (non-finite, all-zero) lives in one place.
#[derive(Debug, Default)]
pub struct CloudBuilder {
    cloud: PointCloud,
    drops: DropCounts,
}

impl CloudBuilder {
    pub fn new(capacity: usize, intensity: bool, ring: bool, time: bool) -> Self {
        Self {
            cloud: PointCloud {
                points: Vec::with_capacity(capacity),
                intensity: intensity.then(|| Vec::with_capacity(capacity)),
                ring: ring.then(|| Vec::with_capacity(capacity)),
                time: time.then(|| Vec::with_capacity(capacity)),
                tag: None,
            },
            drops: DropCounts::default(),
        }
    }

    /// Keeps a tag channel too (see [`CloudBuilder::push_tagged`]).
    pub fn with_tag(mut self) -> Self {
        self.cloud.tag = Some(Vec::with_capacity(self.cloud.points.capacity()));
        self
    }

    /// Adds a point; `intensity`, `ring` and `time` are ignored for channels the
    /// builder was not created with.
    pub fn push(&mut self, xyz: [f64; 3], intensity: f64, ring: f64, time: f64) {
        self.push_tagged(xyz, intensity, ring, time, 0);
    }

    /// [`CloudBuilder::push`] with a tag byte (ignored without [`CloudBuilder::with_tag`]).
    pub fn push_tagged(&mut self, xyz: [f64; 3], intensity: f64, ring: f64, time: f64, tag: u8) {
        if !xyz.iter().all(|c| c.is_finite()) {
            self.drops.non_finite += 1;
            return;
        }
        if xyz == [0.0; 3] {
            self.drops.zero += 1;
            return;
        }
        self.cloud.points.push(Point3::new(xyz[0] as f32, xyz[1] as f32, xyz[2] as f32));
        if let Some(v) = self.cloud.intensity.as_mut() {
            v.push(intensity as f32);
        }
        if let Some(v) = self.cloud.ring.as_mut() {
            v.push(ring.clamp(0.0, u16::MAX as f64) as u16);
        }
        if let Some(v) = self.cloud.time.as_mut() {
            v.push(time);
        }
        if let Some(v) = self.cloud.tag.as_mut() {
            v.push(tag);
        }
    }

    pub fn finish(self) -> (PointCloud, DropCounts) {
        (self.cloud, self.drops)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extending_keeps_the_channels_both_clouds_carry() {
        let cloud = |n: usize, first: f32, tagged: bool| PointCloud {
            points: (0..n).map(|i| Point3::new(first + i as f32, 0.0, 1.0)).collect(),
            intensity: Some(vec![first; n]),
            ring: None,
            time: Some((0..n).map(|i| f64::from(first) + i as f64).collect()),
            tag: tagged.then(|| vec![1; n]),
        };
        let mut joined = cloud(2, 0.0, true);
        joined.extend_from(&cloud(3, 10.0, false));
        assert_eq!(joined.points.len(), 5);
        assert_eq!(joined.points[2].x, 10.0);
        assert_eq!(joined.intensity, Some(vec![0.0, 0.0, 10.0, 10.0, 10.0]));
        assert_eq!(joined.time, Some(vec![0.0, 1.0, 10.0, 11.0, 12.0]));
        assert_eq!((joined.ring, joined.tag), (None, None));
    }

    #[test]
    fn select_keeps_every_channel_in_the_given_order() {
        let cloud = PointCloud {
            points: (0..4).map(|i| Point3::new(i as f32, 0.0, 1.0)).collect(),
            intensity: Some(vec![10.0, 11.0, 12.0, 13.0]),
            ring: None,
            time: Some(vec![0.0, 0.1, 0.2, 0.3]),
            tag: Some(vec![0, 1, 2, 3]),
        };
        let picked = cloud.select(&[3, 1]);
        assert_eq!(picked.points, vec![Point3::new(3.0, 0.0, 1.0), Point3::new(1.0, 0.0, 1.0)]);
        assert_eq!(picked.intensity, Some(vec![13.0, 11.0]));
        assert_eq!(picked.ring, None);
        assert_eq!(picked.time, Some(vec![0.3, 0.1]));
        assert_eq!(picked.tag, Some(vec![3, 1]));
        // The time span is the channel's least and greatest, not its ends.
        assert_eq!(picked.time_span(), Some((0.1, 0.3)));
        assert_eq!(PointCloud { time: None, ..cloud.clone() }.time_span(), None);
        assert_eq!(cloud.select(&[]).time_span(), None);
    }

    #[test]
    fn builder_drops_and_counts_invalid_points() {
        let mut b = CloudBuilder::new(4, true, false, false);
        b.push([1.0, 2.0, 3.0], 7.0, 0.0, 0.0);
        b.push([f64::NAN, 0.0, 1.0], 1.0, 0.0, 0.0);
        b.push([0.0, f64::INFINITY, 1.0], 1.0, 0.0, 0.0);
        b.push([0.0, 0.0, 0.0], 1.0, 0.0, 0.0);
        let (cloud, drops) = b.finish();
        assert_eq!(cloud.len(), 1);
        assert_eq!(cloud.intensity, Some(vec![7.0]));
        assert_eq!(cloud.ring, None);
        assert_eq!(drops, DropCounts { non_finite: 2, zero: 1 });
    }
}
