//! Headerless float32 point files: KITTI velodyne `.bin` (x, y, z, reflectance)
//! and nuScenes `.pcd.bin` (x, y, z, intensity, ring) — despite its name the
//! latter is not PCD.

use super::error::{read_bytes, write_bytes, ParseError, Result};
use crate::cloud::{CloudBuilder, DropCounts, PointCloud};
use std::path::Path;

/// Record layouts of headerless float32 clouds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RawCloudLayout {
    /// KITTI velodyne: f32 × 4 (x, y, z, reflectance 0–1).
    KittiXyzi,
    /// nuScenes LIDAR_TOP: f32 × 5 (x, y, z, intensity 0–255, ring).
    NuScenesXyzir,
}

impl RawCloudLayout {
    fn floats(self) -> usize {
        match self {
            RawCloudLayout::KittiXyzi => 4,
            RawCloudLayout::NuScenesXyzir => 5,
        }
    }
}

/// Decodes a headerless float32 cloud.
pub fn parse_raw_cloud(bytes: &[u8], layout: RawCloudLayout) -> Result<(PointCloud, DropCounts), ParseError> {
    let record = 4 * layout.floats();
    if bytes.len() % record != 0 {
        return Err(ParseError::at_byte(
            bytes.len() - bytes.len() % record,
            format!("file length {} B is not a whole number of {record}-byte records (truncated?)", bytes.len()),
        ));
    }
    let ring = layout == RawCloudLayout::NuScenesXyzir;
    let mut builder = CloudBuilder::new(bytes.len() / record, true, ring, false);
    for chunk in bytes.chunks_exact(record) {
        let f =
            |i: usize| f32::from_le_bytes([chunk[4 * i], chunk[4 * i + 1], chunk[4 * i + 2], chunk[4 * i + 3]]) as f64;
        builder.push([f(0), f(1), f(2)], f(3), if ring { f(4) } else { 0.0 }, 0.0);
    }
    Ok(builder.finish())
}

/// Reads a KITTI `.bin` or nuScenes `.pcd.bin` file.
pub fn read_raw_cloud(path: &Path, layout: RawCloudLayout) -> Result<(PointCloud, DropCounts)> {
    parse_raw_cloud(&read_bytes(path)?, layout).map_err(|e| e.in_path(path))
}

/// Writes a cloud in KITTI `.bin` layout (intensity 0 where the cloud has none).
pub fn write_kitti_bin(path: &Path, cloud: &PointCloud) -> Result<()> {
    let bytes: Vec<u8> = (0..cloud.len())
        .flat_map(|i| {
            let p = cloud.points[i];
            [p.x, p.y, p.z, cloud.intensity_at(i)].into_iter().flat_map(f32::to_le_bytes)
        })
        .collect();
    write_bytes(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn kitti_bin_round_trips() {
        let cloud = PointCloud {
            points: vec![Point3::new(1.0, 2.0, 3.0), Point3::new(-1.5, 0.25, 8.0)],
            intensity: Some(vec![0.5, 0.99]),
            ..Default::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cloud.bin");
        write_kitti_bin(&path, &cloud).unwrap();
        let (read, drops) = read_raw_cloud(&path, RawCloudLayout::KittiXyzi).unwrap();
        assert_eq!(read, cloud);
        assert_eq!(drops.total(), 0);
    }

    #[test]
    fn nuscenes_layout_reads_ring() {
        let bytes: Vec<u8> = [4.0f32, 5.0, 6.0, 100.0, 31.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let (cloud, _) = parse_raw_cloud(&bytes, RawCloudLayout::NuScenesXyzir).unwrap();
        assert_eq!(cloud.points, vec![Point3::new(4.0, 5.0, 6.0)]);
        assert_eq!(cloud.intensity, Some(vec![100.0]));
        assert_eq!(cloud.ring, Some(vec![31]));
    }

    #[test]
    fn rejects_partial_record_with_offset() {
        let e = parse_raw_cloud(&[0u8; 37], RawCloudLayout::KittiXyzi).unwrap_err();
        assert_eq!(
            e.to_string(),
            "byte offset 32: file length 37 B is not a whole number of 16-byte records (truncated?)"
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.pcd.bin");
        std::fs::write(&path, [1u8; 21]).unwrap();
        let message = read_raw_cloud(&path, RawCloudLayout::NuScenesXyzir).unwrap_err().to_string();
        assert!(message.contains("x.pcd.bin") && message.contains("20-byte records"), "{message}");
    }
}
