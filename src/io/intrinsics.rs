//! Camera intrinsics files: ROS `camera_info` YAML and OpenCV FileStorage YAML.
//!
//! Both carry `image_width`, `image_height`, `camera_matrix` (3×3, row-major,
//! under `data`), `distortion_coefficients` (under `data`) and a
//! `distortion_model` (`plumb_bob`/`radtan`, or `equidistant`/`fisheye`;
//! OpenCV files may omit it, which means `plumb_bob`). OpenCV's non-standard
//! `%YAML:1.0` directive and `!!opencv-matrix` tags are accepted.

use super::error::{read_text, write_bytes, ParseError, Result};
use crate::geometry::{CameraModel, Distortion};
use std::path::Path;
use yaml_rust2::{Yaml, YamlLoader};

/// Reads a ROS `camera_info` or OpenCV FileStorage YAML file.
pub fn read_camera_yaml(path: &Path) -> Result<CameraModel> {
    parse_camera_yaml(&read_text(path)?).map_err(|e| e.in_path(path))
}

/// Parses ROS `camera_info` or OpenCV FileStorage YAML text.
pub fn parse_camera_yaml(text: &str) -> Result<CameraModel, ParseError> {
    // OpenCV writes `%YAML:1.0`, which no YAML parser accepts; drop that line
    // (keeping the line count so error lines stay right).
    let text = match text.strip_prefix("%YAML:") {
        Some(rest) => format!("\n{}", rest.split_once('\n').map_or("", |(_, tail)| tail)),
        None => text.to_string(),
    };
    let docs = YamlLoader::load_from_str(&text)
        .map_err(|e| ParseError::at_line(e.marker().line(), format!("invalid YAML: {}", e.info())))?;
    let doc = docs.into_iter().next().ok_or_else(|| ParseError::in_file("empty YAML document"))?;
    if doc.as_hash().is_none() {
        return Err(ParseError::in_file("expected a mapping of camera_info keys at the top level"));
    }
    let width = positive_integer(&doc, "image_width")?;
    let height = positive_integer(&doc, "image_height")?;
    let k = number_list(&doc["camera_matrix"], "camera_matrix.data")?;
    if k.len() != 9 {
        return Err(ParseError::at_key("camera_matrix.data", format!("{} numbers, expected 9", k.len())));
    }
    let (fx, skew, cx, fy, cy) = (k[0], k[1], k[2], k[4], k[5]);
    if !(fx > 0.0 && fy > 0.0) {
        return Err(ParseError::at_key(
            "camera_matrix.data",
            format!("focal lengths must be positive, got fx={fx} fy={fy}"),
        ));
    }
    if skew.abs() > 1e-9 * fx || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || (k[8] - 1.0).abs() > 1e-12 {
        return Err(ParseError::at_key(
            "camera_matrix.data",
            "expected [fx 0 cx; 0 fy cy; 0 0 1] (skewed camera matrices are not supported)",
        ));
    }
    let model = match &doc["distortion_model"] {
        Yaml::BadValue | Yaml::Null => "plumb_bob".to_string(),
        Yaml::String(s) => s.to_ascii_lowercase(),
        _ => return Err(ParseError::at_key("distortion_model", "expected a string")),
    };
    let coefficients = match &doc["distortion_coefficients"] {
        Yaml::BadValue | Yaml::Null => Vec::new(),
        node => number_list(node, "distortion_coefficients.data")?,
    };
    let distortion = distortion_from(&model, &coefficients)?;
    Ok(CameraModel { width, height, fx, fy, cx, cy, distortion })
}

fn distortion_from(model: &str, c: &[f64]) -> Result<Distortion, ParseError> {
    let key = "distortion_coefficients.data";
    match model {
        "plumb_bob" | "radtan" | "radial-tangential" => {
            // ROS and OpenCV write 4, 5, or 8+ (rational) coefficients; past the
            // fifth they must be zero, since the rational model is not supported.
            if c.iter().skip(5).any(|&v| v != 0.0) {
                return Err(ParseError::at_key(
                    key,
                    "non-zero coefficients beyond k3: the rational/thin-prism models are not supported",
                ));
            }
            match c.len() {
                0 => Ok(Distortion::None),
                4.. => Ok(Distortion::PlumbBob {
                    k1: c[0],
                    k2: c[1],
                    p1: c[2],
                    p2: c[3],
                    k3: c.get(4).copied().unwrap_or(0.0),
                }),
                n => Err(ParseError::at_key(
                    key,
                    format!("plumb_bob needs 4 or 5 coefficients (k1 k2 p1 p2 [k3]), got {n}"),
                )),
            }
        }
        "equidistant" | "fisheye" | "kannala_brandt" => match c {
            [k1, k2, k3, k4] => Ok(Distortion::Equidistant { k1: *k1, k2: *k2, k3: *k3, k4: *k4 }),
            _ => Err(ParseError::at_key(key, format!("equidistant needs 4 coefficients (k1..k4), got {}", c.len()))),
        },
        "none" | "pinhole" => match c.iter().all(|&v| v == 0.0) {
            true => Ok(Distortion::None),
            false => Err(ParseError::at_key(key, "distortion_model `none` with non-zero coefficients")),
        },
        other => Err(ParseError::at_key(
            "distortion_model",
            format!("`{other}` is not supported (use plumb_bob or equidistant)"),
        )),
    }
}

fn positive_integer(doc: &Yaml, key: &str) -> Result<u32, ParseError> {
    match &doc[key] {
        Yaml::Integer(v) if *v > 0 && *v <= u32::MAX as i64 => Ok(*v as u32),
        Yaml::BadValue => Err(ParseError::at_key(key, "missing")),
        other => Err(ParseError::at_key(key, format!("expected a positive integer, got {}", describe(other)))),
    }
}

/// The `data` list of a matrix node (ROS `{rows, cols, data}` or an OpenCV matrix).
fn number_list(node: &Yaml, key: &str) -> Result<Vec<f64>, ParseError> {
    let data = match node {
        Yaml::BadValue => return Err(ParseError::at_key(key, "missing")),
        Yaml::Hash(_) => &node["data"],
        other => other,
    };
    let items = data
        .as_vec()
        .ok_or_else(|| ParseError::at_key(key, format!("expected a list of numbers, got {}", describe(data))))?;
    items
        .iter()
        .enumerate()
        .map(|(i, v)| match v {
            Yaml::Real(_) => v.as_f64().ok_or_else(|| ParseError::at_key(format!("{key}[{i}]"), "not a number")),
            Yaml::Integer(n) => Ok(*n as f64),
            other => {
                Err(ParseError::at_key(format!("{key}[{i}]"), format!("expected a number, got {}", describe(other))))
            }
        })
        .collect()
}

fn describe(node: &Yaml) -> String {
    match node {
        Yaml::Real(s) | Yaml::String(s) => format!("`{s}`"),
        Yaml::Integer(i) => format!("`{i}`"),
        Yaml::Boolean(b) => format!("`{b}`"),
        Yaml::Array(_) => "a list".into(),
        Yaml::Hash(_) => "a mapping".into(),
        Yaml::Null => "null".into(),
        Yaml::Alias(_) | Yaml::BadValue => "nothing".into(),
    }
}

/// Formats a camera as ROS `camera_info` YAML (what `lcec sim` writes).
pub fn format_camera_yaml(camera: &CameraModel) -> String {
    let (model, coefficients) = match camera.distortion {
        Distortion::None => ("plumb_bob", vec![0.0; 5]),
        Distortion::PlumbBob { k1, k2, p1, p2, k3 } => ("plumb_bob", vec![k1, k2, p1, p2, k3]),
        Distortion::Equidistant { k1, k2, k3, k4 } => ("equidistant", vec![k1, k2, k3, k4]),
    };
    let list = |v: &[f64]| v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", ");
    let (fx, fy, cx, cy) = (camera.fx, camera.fy, camera.cx, camera.cy);
    format!(
        "image_width: {}\nimage_height: {}\ncamera_name: camera\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{}]\n\
distortion_model: {model}\ndistortion_coefficients:\n  rows: 1\n  cols: {}\n  data: [{}]\n\
rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n\
projection_matrix:\n  rows: 3\n  cols: 4\n  data: [{}]\n",
        camera.width,
        camera.height,
        list(&[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]),
        coefficients.len(),
        list(&coefficients),
        list(&[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
    )
}

/// Writes a camera as ROS `camera_info` YAML.
pub fn write_camera_yaml(path: &Path, camera: &CameraModel) -> Result<()> {
    write_bytes(path, format_camera_yaml(camera).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::error::Location;

    const ROS: &str = "image_width: 1920\nimage_height: 1200\ncamera_name: front\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [2152.8, 0, 971.3, 0, 2155.5, 605.9, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 4\n  data: [-0.1192, 0.162, 0.00073985, 0.0014]\n";

    const OPENCV: &str = "%YAML:1.0\n---\nimage_width: 1280\nimage_height: 720\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 600., 0., 640., 0., 601., 360., 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0.1, -0.2, 0.001, 0.002, 0.05 ]\n";

    #[test]
    fn reads_ros_camera_info() {
        let camera = parse_camera_yaml(ROS).unwrap();
        assert_eq!((camera.width, camera.height), (1920, 1200));
        assert_eq!((camera.fx, camera.fy, camera.cx, camera.cy), (2152.8, 2155.5, 971.3, 605.9));
        assert_eq!(
            camera.distortion,
            Distortion::PlumbBob { k1: -0.1192, k2: 0.162, p1: 0.00073985, p2: 0.0014, k3: 0.0 }
        );
    }

    #[test]
    fn reads_opencv_filestorage() {
        let camera = parse_camera_yaml(OPENCV).unwrap();
        assert_eq!((camera.width, camera.height, camera.fx, camera.cy), (1280, 720, 600.0, 360.0));
        assert_eq!(camera.distortion, Distortion::PlumbBob { k1: 0.1, k2: -0.2, p1: 0.001, p2: 0.002, k3: 0.05 });
    }

    #[test]
    fn round_trips_every_model() {
        for distortion in [
            Distortion::None,
            Distortion::PlumbBob { k1: -0.3, k2: 0.1, p1: 1e-4, p2: -2e-4, k3: 0.01 },
            Distortion::Equidistant { k1: 0.1, k2: -0.01, k3: 0.001, k4: -1e-4 },
        ] {
            let camera = CameraModel { distortion, ..CameraModel::pinhole(1200, 800, 1000.5, 999.25, 600.0, 400.5) };
            let read = parse_camera_yaml(&format_camera_yaml(&camera)).unwrap();
            let expected = if distortion == Distortion::None {
                // Zero plumb_bob coefficients read back as an identity plumb_bob model.
                assert!(read.distortion.is_identity());
                CameraModel { distortion: read.distortion, ..camera }
            } else {
                camera
            };
            assert_eq!(read, expected);
        }
    }

    fn error_of(text: &str) -> ParseError {
        parse_camera_yaml(text).expect_err("malformed input must be rejected")
    }

    #[test]
    fn rejects_bad_files_naming_the_key() {
        assert_eq!(error_of("").message, "empty YAML document");
        assert_eq!(error_of("image_width: [1, 2\n").location, Location::Line(2));
        assert_eq!(error_of(&ROS.replace("image_width: 1920\n", "")).location, Location::Key("image_width".into()));
        assert!(error_of(&ROS.replace("1920", "-3")).message.contains("positive integer"));
        assert!(error_of(&ROS.replace("0, 0, 1]", "0, 1]")).message.contains("8 numbers, expected 9"));
        assert_eq!(error_of(&ROS.replace("2152.8", "abc")).location, Location::Key("camera_matrix.data[0]".into()));
        assert!(error_of(&ROS.replace("plumb_bob", "rational_polynomial")).message.contains("not supported"));
        assert!(error_of(&ROS.replace("plumb_bob", "equidistant").replace(", 0.0014]", "]"))
            .message
            .contains("4 coefficients"));
        assert!(error_of(&ROS.replace("2152.8, 0,", "2152.8, 3,")).message.contains("skewed"));
        assert!(error_of("just text").message.contains("mapping"));
    }

    #[test]
    fn file_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("camera.yaml");
        std::fs::write(&path, ROS.replace("image_height: 1200\n", "")).unwrap();
        let message = read_camera_yaml(&path).unwrap_err().to_string();
        assert!(message.contains("camera.yaml") && message.contains("image_height"), "{message}");
    }
}
