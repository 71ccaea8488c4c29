//! ROS `camera_info` YAML files (the `camera_calibration_parsers` format, distortion model
//! `plumb_bob`): read into [`Intrinsics`] ([`read`], [`parse`]) and written from them
//! ([`to_yaml`]).
//!
//! The file's `camera_matrix` is `[fx, 0, cx, 0, fy, cy, 0, 0, 1]` (row-major),
//! `distortion_coefficients` is `[k1, k2, p1, p2, k3]`; the rectification matrix is the
//! identity and the projection matrix `[fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]` for a
//! monocular camera.

use crate::model::Intrinsics;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Why a `camera_info` file cannot be used (each names the file).
#[derive(Debug, thiserror::Error)]
pub enum InfoError {
    /// The file cannot be read.
    #[error("{path}: cannot read the camera_info file: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a camera_info YAML (a key missing, a wrong type).
    #[error("{path}: not a ROS camera_info YAML: {message}")]
    Yaml {
        /// The file.
        path: PathBuf,
        /// What the parser says.
        message: String,
    },
    /// A value of the file cannot be a camera of this model.
    #[error("{path}: {key}: {message}")]
    Value {
        /// The file.
        path: PathBuf,
        /// The key.
        key: &'static str,
        /// What is wrong.
        message: String,
    },
}

#[derive(Deserialize)]
struct MatrixYaml {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

#[derive(Deserialize)]
struct InfoYaml {
    image_width: u32,
    image_height: u32,
    #[serde(default)]
    distortion_model: Option<String>,
    camera_matrix: MatrixYaml,
    #[serde(default)]
    distortion_coefficients: Option<MatrixYaml>,
}

/// Read the intrinsics of a ROS camera_info YAML file.
pub fn read(path: &Path) -> Result<Intrinsics, InfoError> {
    let text = std::fs::read_to_string(path).map_err(|source| InfoError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
}

/// The intrinsics of the camera_info YAML `text` (`path` for messages).
pub fn parse(text: &str, path: &Path) -> Result<Intrinsics, InfoError> {
    let y: InfoYaml = serde_yaml::from_str(text).map_err(|e| InfoError::Yaml {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let bad = |key: &'static str, message: String| InfoError::Value {
        path: path.to_path_buf(),
        key,
        message,
    };
    if y.image_width == 0 || y.image_height == 0 {
        return Err(bad(
            "image_width",
            format!(
                "the image size must be positive, got {} x {} px",
                y.image_width, y.image_height
            ),
        ));
    }
    let m = &y.camera_matrix;
    if m.rows != 3 || m.cols != 3 || m.data.len() != 9 {
        return Err(bad(
            "camera_matrix",
            format!(
                "must be 3 x 3 with 9 numbers, got {} x {} with {}",
                m.rows,
                m.cols,
                m.data.len()
            ),
        ));
    }
    let d = &m.data;
    if d.iter().any(|v| !v.is_finite()) {
        return Err(bad(
            "camera_matrix",
            "has a value that is not finite".into(),
        ));
    }
    if !(d[0] > 0.0 && d[4] > 0.0) {
        return Err(bad(
            "camera_matrix",
            format!(
                "the focal lengths fx = {}, fy = {} must be positive",
                d[0], d[4]
            ),
        ));
    }
    if d[1] != 0.0 || d[3] != 0.0 || d[6] != 0.0 || d[7] != 0.0 || d[8] != 1.0 {
        return Err(bad(
            "camera_matrix",
            format!(
                "must be [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew), got {:?}",
                m.data
            ),
        ));
    }
    let model = y.distortion_model.as_deref().unwrap_or("plumb_bob");
    if model != "plumb_bob" {
        return Err(bad(
            "distortion_model",
            format!("`{model}` is not supported: only `plumb_bob` (k1, k2, p1, p2, k3)"),
        ));
    }
    let mut dist = [0.0; 5];
    if let Some(c) = &y.distortion_coefficients {
        if c.data.len() != 5 || c.rows * c.cols != 5 {
            return Err(bad(
                "distortion_coefficients",
                format!(
                    "plumb_bob has 5 coefficients (k1, k2, p1, p2, k3), got {} x {} with {}",
                    c.rows,
                    c.cols,
                    c.data.len()
                ),
            ));
        }
        if c.data.iter().any(|v| !v.is_finite()) {
            return Err(bad(
                "distortion_coefficients",
                "has a value that is not finite".into(),
            ));
        }
        dist.copy_from_slice(&c.data);
    }
    Ok(Intrinsics {
        fx: d[0],
        fy: d[4],
        cx: d[2],
        cy: d[5],
        dist,
        width: y.image_width,
        height: y.image_height,
    })
}

/// A number as YAML: the shortest text that reads back to the same `f64`.
fn num(v: f64) -> String {
    if v == 0.0 {
        // no `-0.0`
        "0.0".into()
    } else {
        format!("{v:?}")
    }
}

fn list(v: &[f64]) -> String {
    let s: Vec<String> = v.iter().map(|x| num(*x)).collect();
    format!("[{}]", s.join(", "))
}

/// The camera_info YAML of `k` for the camera `camera_name` (monocular: identity
/// rectification, projection `[K | 0]`). [`parse`] reads it back to the same numbers.
pub fn to_yaml(k: &Intrinsics, camera_name: &str) -> String {
    let cm = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
    let pm = [
        k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
    ];
    let name = serde_json::Value::String(camera_name.to_string());
    format!(
        "image_width: {}\nimage_height: {}\ncamera_name: {name}\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: {}\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: {}\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: {}\nprojection_matrix:\n  rows: 3\n  cols: 4\n  data: {}\n",
        k.width,
        k.height,
        list(&cm),
        list(&k.dist),
        list(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
        list(&pm),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file as `camera_calibration_parsers` writes it (ROS 2).
    const ROS: &str = "image_width: 1280
image_height: 960
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [912.5, 0, 641.25, 0, 910.75, 479.5, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.125, 0.0625, 0.001, -0.002, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [912.5, 0, 641.25, 0, 0, 910.75, 479.5, 0, 0, 0, 1, 0]
";

    #[test]
    fn reads_a_ros_file_and_round_trips() {
        let k = parse(ROS, Path::new("cam.yaml")).unwrap();
        assert_eq!(
            k,
            Intrinsics {
                fx: 912.5,
                fy: 910.75,
                cx: 641.25,
                cy: 479.5,
                dist: [-0.125, 0.0625, 0.001, -0.002, 0.0],
                width: 1280,
                height: 960,
            }
        );
        // awkward numbers come back bit for bit
        let k2 = Intrinsics {
            fx: 1.0 / 3.0 * 2700.0,
            cy: 480.000_000_000_1,
            dist: [-0.1234567890123, 1e-17, -3.3e-5, 0.1 + 0.2, -0.0],
            ..k
        };
        let text = to_yaml(&k2, "cam: \"one\"");
        let back = parse(&text, Path::new("x")).unwrap();
        assert_eq!(
            back.to_array().map(f64::to_bits)[..8],
            k2.to_array().map(f64::to_bits)[..8]
        );
        assert_eq!(back.dist[4], 0.0);
        assert_eq!((back.width, back.height), (1280, 960));
        // the name is quoted YAML
        let v: serde_yaml::Value = serde_yaml::from_str(&text).unwrap();
        assert_eq!(v["camera_name"].as_str(), Some("cam: \"one\""));
        assert_eq!(v["projection_matrix"]["data"][6].as_f64(), Some(k2.cy));
    }

    #[test]
    fn bad_files_name_the_file_and_the_key() {
        let err = |t: &str| parse(t, Path::new("c.yaml")).err().unwrap().to_string();
        let e = err(&ROS.replace("plumb_bob", "equidistant"));
        assert!(
            e.contains("c.yaml") && e.contains("distortion_model"),
            "{e}"
        );
        let e = err(&ROS.replace(
            "[912.5, 0, 641.25, 0, 910.75",
            "[912.5, 1, 641.25, 0, 910.75",
        ));
        assert!(e.contains("camera_matrix") && e.contains("skew"), "{e}");
        let e = err(&ROS.replace("[-0.125, 0.0625, 0.001, -0.002, 0]", "[-0.125, 0.0625]"));
        assert!(e.contains("distortion_coefficients"), "{e}");
        let e = err(&ROS.replace("image_width: 1280\n", ""));
        assert!(e.contains("c.yaml") && e.contains("image_width"), "{e}");
        let e = err(&ROS.replace("image_width: 1280", "image_width: 0"));
        assert!(e.contains("image_width") && e.contains("positive"), "{e}");
        let e = err(&ROS.replace("[912.5, 0, 641.25", "[-912.5, 0, 641.25"));
        assert!(e.contains("positive"), "{e}");
        let e = read(Path::new("/nonexistent/c.yaml"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("/nonexistent/c.yaml"), "{e}");
    }
}
