//! The Foxglove MCAP writer of calibrated points (`result.mcap`, see [`crate::mcap`]).

use std::io::{BufWriter, Write};
use std::path::Path;

use crate::error::McapError;

/// Largest diameter of the spheres written by [`write_result_mcap`], m.
pub const SPHERE_DIAMETER: f64 = 0.004;

/// Smallest diameter of the spheres written by [`write_result_mcap`], m.
pub const SPHERE_DIAMETER_MIN: f64 = 0.0001;

/// Sphere diameter for a series: half the RMS distance of its points (calibrated, else
/// nominal) from their centroid, within [`SPHERE_DIAMETER_MIN`]..[`SPHERE_DIAMETER`], so a
/// cluster of 1 mm is not hidden under 4 mm spheres.
pub fn sphere_diameter(s: &SeriesPoints) -> f64 {
    let pts = if s.calibrated.is_empty() {
        &s.nominal
    } else {
        &s.calibrated
    };
    if pts.len() < 2 {
        return SPHERE_DIAMETER;
    }
    let k = pts.len() as f64;
    let c: Vec<f64> = (0..3)
        .map(|i| pts.iter().map(|p| p[i]).sum::<f64>() / k)
        .collect();
    let ms = pts
        .iter()
        .map(|p| (0..3).map(|i| (p[i] - c[i]).powi(2)).sum::<f64>())
        .sum::<f64>()
        / k;
    (0.5 * ms.sqrt()).clamp(SPHERE_DIAMETER_MIN, SPHERE_DIAMETER)
}

/// What the colours of `result.mcap` mean (metadata and legend text).
pub const LEGEND: &str = "blue spheres: tool points of the nominal model; orange spheres: tool points of the calibrated model";

/// The points of one series, for [`write_result_mcap`].
#[derive(Debug, Clone, PartialEq)]
pub struct SeriesPoints {
    /// Series name (entity id in Foxglove).
    pub name: String,
    /// Tool points from the nominal model, base frame, m.
    pub nominal: Vec<[f64; 3]>,
    /// Tool points from the calibrated model, base frame, m.
    pub calibrated: Vec<[f64; 3]>,
}

/// JSON schema of the parts of `foxglove.SceneUpdate` that [`write_result_mcap`] writes.
fn scene_update_schema() -> serde_json::Value {
    use serde_json::json;
    let num = json!({"type": "number"});
    let vec3 = json!({"type": "object", "title": "foxglove.Vector3",
        "properties": {"x": num, "y": num, "z": num}, "required": ["x", "y", "z"]});
    let quat = json!({"type": "object", "title": "foxglove.Quaternion",
        "properties": {"x": num, "y": num, "z": num, "w": num}, "required": ["x", "y", "z", "w"]});
    let pose = json!({"type": "object", "title": "foxglove.Pose",
        "properties": {"position": vec3, "orientation": quat}, "required": ["position", "orientation"]});
    let color = json!({"type": "object", "title": "foxglove.Color",
        "properties": {"r": num, "g": num, "b": num, "a": num}, "required": ["r", "g", "b", "a"]});
    let time = json!({"type": "object", "title": "time",
        "properties": {"sec": {"type": "integer", "minimum": 0},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}});
    let duration = json!({"type": "object", "title": "duration",
        "properties": {"sec": {"type": "integer"},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}});
    let sphere = json!({"type": "object", "title": "foxglove.SpherePrimitive",
        "properties": {"pose": pose, "size": vec3, "color": color}, "required": ["pose", "size", "color"]});
    let text = json!({"type": "object", "title": "foxglove.TextPrimitive",
        "properties": {"pose": pose, "billboard": {"type": "boolean"}, "font_size": num,
                       "scale_invariant": {"type": "boolean"}, "color": color, "text": {"type": "string"}},
        "required": ["pose", "billboard", "font_size", "scale_invariant", "color", "text"]});
    let kv = json!({"type": "object", "title": "foxglove.KeyValuePair",
        "properties": {"key": {"type": "string"}, "value": {"type": "string"}}, "required": ["key", "value"]});
    let any_array = json!({"type": "array", "items": {"type": "object"}});
    let entity = json!({"type": "object", "title": "foxglove.SceneEntity",
    "properties": {
        "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": duration, "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": kv},
        "arrows": any_array, "cubes": any_array,
        "spheres": {"type": "array", "items": sphere},
        "cylinders": any_array, "lines": any_array, "triangles": any_array,
        "texts": {"type": "array", "items": text},
        "models": any_array
    }});
    json!({
        "title": "foxglove.SceneUpdate",
        "description": "An update to the entities displayed in a 3D scene (subset written by kincal)",
        "type": "object",
        "properties": {
            "deletions": any_array,
            "entities": {"type": "array", "items": entity}
        }
    })
}

/// JSON schema of `foxglove.PointCloud`.
fn point_cloud_schema() -> serde_json::Value {
    use serde_json::json;
    let num = json!({"type": "number"});
    let vec3 = json!({"type": "object", "properties": {"x": num, "y": num, "z": num}, "required": ["x", "y", "z"]});
    let quat = json!({"type": "object",
        "properties": {"x": num, "y": num, "z": num, "w": num}, "required": ["x", "y", "z", "w"]});
    json!({
        "title": "foxglove.PointCloud",
        "description": "A collection of N-dimensional points",
        "type": "object",
        "properties": {
            "timestamp": {"type": "object", "title": "time",
                "properties": {"sec": {"type": "integer", "minimum": 0},
                               "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}},
            "frame_id": {"type": "string"},
            "pose": {"type": "object", "properties": {"position": vec3, "orientation": quat},
                     "required": ["position", "orientation"]},
            "point_stride": {"type": "integer", "minimum": 0},
            "fields": {"type": "array", "items": {"type": "object",
                "properties": {"name": {"type": "string"}, "offset": {"type": "integer", "minimum": 0},
                               "type": {"type": "integer", "minimum": 0, "maximum": 8}},
                "required": ["name", "offset", "type"]}},
            "data": {"type": "string", "contentEncoding": "base64"}
        },
        "required": ["timestamp", "frame_id", "pose", "point_stride", "fields", "data"]
    })
}

/// Standard base64 with padding.
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let v = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= c.len() {
                out.push(A[((v >> (18 - 6 * k)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Frame of every exported point.
const FRAME: &str = "base_link";
const NOMINAL_COLOR: [f64; 4] = [0.2, 0.45, 1.0, 1.0];
const CALIBRATED_COLOR: [f64; 4] = [1.0, 0.55, 0.1, 1.0];

fn scene_update(series: &[SeriesPoints], log_time_ns: u64) -> serde_json::Value {
    use serde_json::json;
    let zero = json!({"sec": 0, "nsec": 0});
    let stamp = json!({"sec": log_time_ns / 1_000_000_000, "nsec": log_time_ns % 1_000_000_000});
    let identity = json!({"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0});
    let color = |c: [f64; 4]| json!({"r": c[0], "g": c[1], "b": c[2], "a": c[3]});
    let sphere = |p: &[f64; 3], c: [f64; 4], d: f64| {
        json!({
            "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]}, "orientation": identity},
            "size": {"x": d, "y": d, "z": d},
            "color": color(c)
        })
    };
    let entities: Vec<_> = series
        .iter()
        .map(|s| {
            let d = sphere_diameter(s);
            let mut spheres: Vec<_> = s
                .nominal
                .iter()
                .map(|p| sphere(p, NOMINAL_COLOR, d))
                .collect();
            spheres.extend(s.calibrated.iter().map(|p| sphere(p, CALIBRATED_COLOR, d)));
            let pts = if s.calibrated.is_empty() {
                &s.nominal
            } else {
                &s.calibrated
            };
            let mut texts = Vec::new();
            if !pts.is_empty() {
                let k = pts.len() as f64;
                let c: Vec<f64> = (0..3)
                    .map(|i| pts.iter().map(|p| p[i]).sum::<f64>() / k)
                    .collect();
                texts.push(json!({
                    "pose": {"position": {"x": c[0], "y": c[1], "z": c[2] + 2.0 * d},
                             "orientation": identity},
                    "billboard": true, "font_size": 14.0, "scale_invariant": true,
                    "color": color([1.0, 1.0, 1.0, 1.0]), "text": s.name
                }));
            }
            json!({
                "timestamp": stamp, "frame_id": FRAME, "id": s.name, "lifetime": zero,
                "frame_locked": false,
                "metadata": [
                    {"key": "nominal_points", "value": s.nominal.len().to_string()},
                    {"key": "calibrated_points", "value": s.calibrated.len().to_string()}
                ],
                "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [], "lines": [],
                "triangles": [], "texts": texts, "models": []
            })
        })
        .collect();
    let mut entities = entities;
    // The legend, above the highest point.
    let top = series
        .iter()
        .flat_map(|s| s.nominal.iter().chain(&s.calibrated))
        .fold(None::<[f64; 3]>, |m, p| match m {
            Some(m) if m[2] >= p[2] => Some(m),
            _ => Some(*p),
        })
        .unwrap_or([0.0; 3]);
    entities.push(json!({
        "timestamp": stamp, "frame_id": FRAME, "id": "legend", "lifetime": zero,
        "frame_locked": false,
        "metadata": [
            {"key": "nominal_color", "value": "blue"},
            {"key": "calibrated_color", "value": "orange"}
        ],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [],
        "texts": [{
            "pose": {"position": {"x": top[0], "y": top[1], "z": top[2] + 0.05}, "orientation": identity},
            "billboard": true, "font_size": 14.0, "scale_invariant": true,
            "color": color([1.0, 1.0, 1.0, 1.0]), "text": LEGEND
        }],
        "models": []
    }));
    json!({"deletions": [], "entities": entities})
}

fn point_cloud(series: &[SeriesPoints], log_time_ns: u64) -> serde_json::Value {
    use serde_json::json;
    let mut data = Vec::new();
    for (i, s) in series.iter().enumerate() {
        for (kind, pts) in [(0u32, &s.nominal), (1u32, &s.calibrated)] {
            for p in pts {
                for v in p {
                    data.extend_from_slice(&v.to_le_bytes());
                }
                data.extend_from_slice(&(i as u32).to_le_bytes());
                data.extend_from_slice(&kind.to_le_bytes());
            }
        }
    }
    json!({
        "timestamp": {"sec": log_time_ns / 1_000_000_000, "nsec": log_time_ns % 1_000_000_000},
        "frame_id": FRAME,
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "point_stride": 32,
        "fields": [
            {"name": "x", "offset": 0, "type": 8},
            {"name": "y", "offset": 8, "type": 8},
            {"name": "z", "offset": 16, "type": 8},
            {"name": "series", "offset": 24, "type": 5},
            {"name": "calibrated", "offset": 28, "type": 5}
        ],
        "data": base64(&data)
    })
}

/// Write the nominal and calibrated tool points of each series to a Foxglove-ready MCAP at
/// `path` (channels and layout in the module documentation), atomically: through a temporary
/// file in the same directory renamed over `path` when complete.
pub fn write_result_mcap(path: &Path, series: &[SeriesPoints]) -> Result<(), McapError> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(1);
    write_result_mcap_at(path, series, now.max(1))
}

/// [`write_result_mcap`] with every message (and entity timestamp) at `log_time_ns` (ns since
/// the Unix epoch).
pub fn write_result_mcap_at(
    path: &Path,
    series: &[SeriesPoints],
    log_time_ns: u64,
) -> Result<(), McapError> {
    let file = path.display().to_string();
    for s in series {
        for (kind, pts) in [("nominal", &s.nominal), ("calibrated", &s.calibrated)] {
            if let Some((index, p)) = pts
                .iter()
                .enumerate()
                .find(|(_, p)| p.iter().any(|v| !v.is_finite()))
            {
                return Err(McapError::InvalidPoint {
                    file,
                    series: s.name.clone(),
                    kind: kind.to_string(),
                    index,
                    point: *p,
                });
            }
        }
    }
    let io_err = |source| McapError::WriteIo {
        file: file.clone(),
        source,
    };
    let mcap_err = |source| McapError::Write {
        file: file.clone(),
        source,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let prefix = format!(".{name}.");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    // mode 0666 minus the umask, like any file a user's program creates
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let tmp = builder.tempfile_in(dir).map_err(io_err)?;
    {
        let out = BufWriter::new(tmp.as_file());
        let mut w = mcap::WriteOptions::new()
            .library(format!("kincal {}", env!("CARGO_PKG_VERSION")))
            .create(out)
            .map_err(mcap_err)?;
        let scene_schema =
            serde_json::to_vec(&scene_update_schema()).expect("JSON value serialises");
        let cloud_schema =
            serde_json::to_vec(&point_cloud_schema()).expect("JSON value serialises");
        let s1 = w
            .add_schema("foxglove.SceneUpdate", "jsonschema", &scene_schema)
            .map_err(mcap_err)?;
        let s2 = w
            .add_schema("foxglove.PointCloud", "jsonschema", &cloud_schema)
            .map_err(mcap_err)?;
        let meta = std::collections::BTreeMap::new();
        let c1 = w
            .add_channel(s1, "/kincal/points", "json", &meta)
            .map_err(mcap_err)?;
        let c2 = w
            .add_channel(s2, "/kincal/cloud", "json", &meta)
            .map_err(mcap_err)?;
        let mut legend = std::collections::BTreeMap::new();
        legend.insert("legend".to_string(), LEGEND.to_string());
        legend.insert("nominal_color".to_string(), "blue".to_string());
        legend.insert("calibrated_color".to_string(), "orange".to_string());
        w.write_metadata(&mcap::records::Metadata {
            name: "kincal".into(),
            metadata: legend,
        })
        .map_err(mcap_err)?;
        for (channel_id, msg) in [
            (c1, scene_update(series, log_time_ns)),
            (c2, point_cloud(series, log_time_ns)),
        ] {
            let data = serde_json::to_vec(&msg).expect("JSON value serialises");
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: 0,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            };
            w.write_to_known_channel(&header, &data).map_err(mcap_err)?;
        }
        w.finish().map_err(mcap_err)?;
        let mut out = w.into_inner();
        out.flush().map_err(io_err)?;
    }
    tmp.as_file().sync_all().map_err(io_err)?;
    tmp.persist(path).map_err(|e| io_err(e.error))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (a, b) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(a.as_bytes()), b);
        }
        assert_eq!(base64(&[0xff, 0xfe, 0x00]), "//4A");
    }
}
