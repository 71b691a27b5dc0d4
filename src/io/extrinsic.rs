//! Extrinsic files: the project's JSON (read and write) and exports to KITTI,
//! ROS `static_transform_publisher` and URDF.
//!
//! The project's format is `{"T_camera_lidar": [[4 numbers] × 4]}`, row-major,
//! metres; other top-level keys (diagnostics) are allowed and ignored on read.

use super::error::{read_text, write_bytes, ParseError, Result};
use crate::geometry::{extrinsic_from_rt, Extrinsic};
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::path::Path;

/// The key holding the 4×4 matrix.
pub const EXTRINSIC_KEY: &str = "T_camera_lidar";

/// Largest ‖RᵀR − I‖ accepted before re-orthonormalising: files carry 6–9
/// significant digits, anything worse is not a rotation.
const ORTHONORMALITY_TOLERANCE: f64 = 1e-4;

/// Parses the project's extrinsic JSON.
pub fn parse_extrinsic_json(text: &str) -> Result<Extrinsic, ParseError> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| ParseError::at_line(e.line(), format!("invalid JSON: {e}")))?;
    let rows = value
        .get(EXTRINSIC_KEY)
        .ok_or_else(|| ParseError::at_key(EXTRINSIC_KEY, "missing"))?
        .as_array()
        .filter(|rows| rows.len() == 4)
        .ok_or_else(|| ParseError::at_key(EXTRINSIC_KEY, "expected 4 rows of 4 numbers"))?;
    let mut m = Matrix4::zeros();
    for (r, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|row| row.len() == 4)
            .ok_or_else(|| ParseError::at_key(format!("{EXTRINSIC_KEY}[{r}]"), "expected a row of 4 numbers"))?;
        for (c, v) in row.iter().enumerate() {
            m[(r, c)] = v.as_f64().filter(|v| v.is_finite()).ok_or_else(|| {
                ParseError::at_key(format!("{EXTRINSIC_KEY}[{r}][{c}]"), format!("expected a finite number, got {v}"))
            })?;
        }
    }
    extrinsic_from_matrix(&m).map_err(|message| ParseError::at_key(EXTRINSIC_KEY, message))
}

/// Checks a homogeneous 4×4 matrix is a rigid transform and converts it.
pub fn extrinsic_from_matrix(m: &Matrix4<f64>) -> std::result::Result<Extrinsic, String> {
    let last = m.row(3);
    if (last[0], last[1], last[2]) != (0.0, 0.0, 0.0) || (last[3] - 1.0).abs() > 1e-12 {
        return Err(format!("last row must be [0, 0, 0, 1], got [{}, {}, {}, {}]", last[0], last[1], last[2], last[3]));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let deviation = (r.transpose() * r - Matrix3::identity()).norm();
    if deviation > ORTHONORMALITY_TOLERANCE || r.determinant() < 0.0 {
        return Err(format!(
            "the 3×3 part is not a rotation (‖RᵀR − I‖ = {deviation:.2e}, det = {:.4})",
            r.determinant()
        ));
    }
    let t: Vector3<f64> = m.fixed_view::<3, 1>(0, 3).into_owned();
    Ok(extrinsic_from_rt(&r, &t))
}

/// Reads the project's extrinsic JSON file.
pub fn read_extrinsic_json(path: &Path) -> Result<Extrinsic> {
    parse_extrinsic_json(&read_text(path)?).map_err(|e| e.in_path(path))
}

/// The 4×4 matrix as JSON rows.
pub fn matrix_rows(t: &Extrinsic) -> Vec<[f64; 4]> {
    let m = t.to_homogeneous();
    (0..4).map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)], m[(r, 3)]]).collect()
}

/// Formats the project's JSON; `extra` top-level fields (diagnostics) are
/// merged in after the matrix when it is a JSON object.
pub fn format_extrinsic_json(t: &Extrinsic, extra: Option<&serde_json::Value>) -> String {
    let mut object = serde_json::Map::new();
    object.insert(EXTRINSIC_KEY.into(), serde_json::json!(matrix_rows(t)));
    if let Some(serde_json::Value::Object(fields)) = extra {
        for (k, v) in fields {
            if k != EXTRINSIC_KEY {
                object.insert(k.clone(), v.clone());
            }
        }
    }
    let mut text =
        serde_json::to_string_pretty(&serde_json::Value::Object(object)).expect("a JSON map always serialises");
    text.push('\n');
    text
}

/// Writes the project's JSON file.
pub fn write_extrinsic_json(path: &Path, t: &Extrinsic, extra: Option<&serde_json::Value>) -> Result<()> {
    write_bytes(path, format_extrinsic_json(t, extra).as_bytes())
}

/// KITTI's `Tr_velo_to_cam: ` line (3×4, row-major): LiDAR → camera, the same
/// direction as `T_camera_lidar`.
pub fn format_kitti(t: &Extrinsic) -> String {
    let m = t.to_homogeneous();
    let values: Vec<String> =
        (0..3).flat_map(|r| (0..4).map(move |c| (r, c))).map(|(r, c)| format!("{:.12e}", m[(r, c)])).collect();
    format!("Tr_velo_to_cam: {}\n", values.join(" "))
}

/// Arguments for `ros2 run tf2_ros static_transform_publisher` (or ROS 1's
/// positional form): `x y z qx qy qz qw parent child`.
///
/// TF publishes the pose of the *child* frame in the *parent* frame. With the
/// LiDAR as parent (the usual tree: sensors hang off the vehicle), that pose is
/// `T_lidar_camera = T_camera_lidar⁻¹`, which is what this writes. The child is
/// the camera's *optical* frame (x right, y down, z forward).
pub fn format_ros_static_transform(t: &Extrinsic, lidar_frame: &str, camera_optical_frame: &str) -> String {
    let pose = t.inverse();
    let (p, q) = (pose.translation.vector, pose.rotation);
    format!(
        "{:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {lidar_frame} {camera_optical_frame}\n",
        p.x, p.y, p.z, q.i, q.j, q.k, q.w
    )
}

/// A URDF fixed joint placing the camera optical frame on the LiDAR link.
/// `origin` is the child's pose in the parent (`T_lidar_camera`), with `rpy`
/// the fixed-axis roll-pitch-yaw of URDF (R = Rz(y)·Ry(p)·Rx(r)).
pub fn format_urdf_joint(t: &Extrinsic, lidar_link: &str, camera_optical_link: &str) -> String {
    let pose = t.inverse();
    let p = pose.translation.vector;
    let (roll, pitch, yaw) = pose.rotation.euler_angles();
    format!(
        "<joint name=\"{lidar_link}_to_{camera_optical_link}\" type=\"fixed\">\n  <parent link=\"{lidar_link}\"/>\n  <child link=\"{camera_optical_link}\"/>\n  <origin xyz=\"{:.9} {:.9} {:.9}\" rpy=\"{:.9} {:.9} {:.9}\"/>\n</joint>\n",
        p.x, p.y, p.z, roll, pitch, yaw
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{canonical_extrinsic, rotation_from_rpy};
    use crate::io::error::Location;
    use crate::metrics::perturb_in_lidar_frame;
    use approx::assert_relative_eq;
    use nalgebra::{Point3, UnitQuaternion};

    fn sample() -> Extrinsic {
        perturb_in_lidar_frame(&canonical_extrinsic(), [2.0, -1.0, 0.5], [0.1, -0.05, 0.2])
    }

    #[test]
    fn json_round_trips_with_diagnostics() {
        let extra = serde_json::json!({"inliers": 42, "T_camera_lidar": "ignored"});
        let text = format_extrinsic_json(&sample(), Some(&extra));
        assert!(text.contains("\"inliers\": 42"));
        assert_relative_eq!(parse_extrinsic_json(&text).unwrap(), sample(), epsilon = 1e-12);
    }

    #[test]
    fn json_reads_hand_written_matrix() {
        let text = r#"{"T_camera_lidar": [[0,-1,0,0.1],[0,0,-1,0.2],[1,0,0,0.3],[0,0,0,1]], "note": "x"}"#;
        let t = parse_extrinsic_json(text).unwrap();
        assert_relative_eq!(t * Point3::new(1.0, 2.0, 3.0), Point3::new(-1.9, -2.8, 1.3), epsilon = 1e-12);
    }

    #[test]
    fn json_rejects_malformed_files() {
        let cases = [
            ("{", "invalid JSON"),
            ("{}", "missing"),
            (r#"{"T_camera_lidar": [[1,0,0,0]]}"#, "4 rows"),
            (r#"{"T_camera_lidar": [[1,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#, "row of 4"),
            (r#"{"T_camera_lidar": [[1,0,0,"a"],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#, "finite number"),
            (r#"{"T_camera_lidar": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]}"#, "last row"),
            (r#"{"T_camera_lidar": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#, "not a rotation"),
            (r#"{"T_camera_lidar": [[-1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#, "not a rotation"),
        ];
        for (text, expected) in cases {
            let e = parse_extrinsic_json(text).unwrap_err();
            assert!(e.to_string().contains(expected), "{text}: got `{e}`");
        }
        assert_eq!(parse_extrinsic_json("{\n\n  x").unwrap_err().location, Location::Line(3));
    }

    #[test]
    fn kitti_export_holds_the_matrix() {
        let line = format_kitti(&sample());
        let numbers: Vec<f64> =
            line.trim().strip_prefix("Tr_velo_to_cam: ").unwrap().split(' ').map(|v| v.parse().unwrap()).collect();
        let m = sample().to_homogeneous();
        assert_eq!(numbers.len(), 12);
        assert_relative_eq!(numbers[3], m[(0, 3)], epsilon = 1e-12);
        assert_relative_eq!(numbers[9], m[(2, 1)], epsilon = 1e-12);
    }

    #[test]
    fn ros_and_urdf_exports_give_the_camera_pose_in_the_lidar_frame() {
        let t = sample();
        let ros: Vec<String> =
            format_ros_static_transform(&t, "lidar", "camera_optical").split_whitespace().map(String::from).collect();
        assert_eq!(&ros[7..], ["lidar", "camera_optical"]);
        let v: Vec<f64> = ros[..7].iter().map(|s| s.parse().unwrap()).collect();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[6], v[3], v[4], v[5]));
        let pose = nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(v[0], v[1], v[2]), q);
        assert_relative_eq!(pose.inverse(), t, epsilon = 1e-7);

        let urdf = format_urdf_joint(&t, "lidar", "camera_optical");
        let attr = |name: &str| -> Vec<f64> {
            let start = urdf.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
            urdf[start..].split('"').next().unwrap().split(' ').map(|s| s.parse().unwrap()).collect()
        };
        let (xyz, rpy) = (attr("xyz"), attr("rpy"));
        let rotation = rotation_from_rpy(rpy[0], rpy[1], rpy[2]);
        let pose = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(xyz[0], xyz[1], xyz[2]),
            UnitQuaternion::from_rotation_matrix(&rotation),
        );
        assert_relative_eq!(pose.inverse(), t, epsilon = 1e-7);
    }
}
