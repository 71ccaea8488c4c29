//! The config block of a camera measurement ([`CameraConfig::parse`]): `mount`, `target`,
//! `intrinsics`, `extrinsics`, `target_pose`, `pixel_sigma`, `weight`. Lengths (the grid's
//! `square`, a point list's `x, y, z`, the `xyz` of the frames) are metres unless the block's
//! `length_unit` is `mm`; angles (`rpy`) are radians. Relative paths (a point list,
//! `camera_info`) are relative to the run config ([`kincal_plugin_sdk::BASE_DIR`]).

use crate::model::{Intrinsics, Mount, TargetModel};
use kincal_plugin_sdk::{BASE_DIR, PluginError, config_f64, config_str};
use nalgebra::Vector3;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The most corners of a `target.grid` (`cols * rows`), here as in `kincal simulate` and
/// `kincal plan` (`sensor.target`): a checkerboard has tens to hundreds.
pub const MAX_GRID_CORNERS: u64 = 10_000;

/// Default `pixel_sigma` (px): the noise of one pixel coordinate.
pub const PIXEL_SIGMA: f64 = 0.5;

/// A frame start from the config: `xyz` (m) and `rpy` (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameStart {
    /// Origin (m).
    pub xyz: [f64; 3],
    /// URDF roll, pitch, yaw (rad).
    pub rpy: [f64; 3],
}

/// What the config says of the intrinsics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntrinsicsStart {
    /// The image size (px; 0: not given).
    pub width: u32,
    /// The image size (px; 0: not given).
    pub height: u32,
    /// The start values, when given (`fx, fy, cx, cy` and the distortion), else estimated
    /// from the data (Zhang's method, then `fx, fy, cx, cy, k1, k2` refined on the pixels:
    /// [`crate::start::refine`]).
    pub given: Option<Intrinsics>,
}

/// The parsed config block.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraConfig {
    /// The measurement's name (for the exported link `<name>_optical_frame`).
    pub name: String,
    /// Where the camera is.
    pub mount: Mount,
    /// The target's corners.
    pub target: TargetModel,
    /// The intrinsics' start.
    pub intrinsics: IntrinsicsStart,
    /// The camera frame's start (else the hand-eye closed form).
    pub extrinsics: Option<FrameStart>,
    /// The target frame's start (else from the camera frame and the per-image poses).
    pub target_pose: Option<FrameStart>,
    /// Noise of one pixel coordinate (px).
    pub pixel_sigma: f64,
    /// Weight of the residuals.
    pub weight: f64,
}

fn cfg(msg: String) -> PluginError {
    PluginError::Config(msg)
}

/// A positive finite number at `key` of `block`, or `default`.
pub fn positive(block: &Value, key: &str, default: f64) -> Result<f64, PluginError> {
    let v = config_f64(block, key)?.unwrap_or(default);
    if v > 0.0 {
        Ok(v)
    } else {
        Err(cfg(format!(
            "`{key}` must be a positive finite number, got {v}"
        )))
    }
}

/// A list of `N` finite numbers at `key` (`what` names it in messages).
fn numbers<const N: usize>(v: &Value, what: &str) -> Result<[f64; N], PluginError> {
    let bad = || {
        cfg(format!(
            "`{what}` must be a list of {N} finite numbers, got {v}"
        ))
    };
    let a = v.as_array().ok_or_else(bad)?;
    if a.len() != N {
        return Err(bad());
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = x.as_f64().filter(|x| x.is_finite()).ok_or_else(bad)?;
    }
    Ok(out)
}

/// Only the keys `known` in the mapping `v` at `what`.
fn known_keys(v: &Value, what: &str, known: &[&str]) -> Result<(), PluginError> {
    let obj = v
        .as_object()
        .ok_or_else(|| cfg(format!("`{what}` must be a mapping, got {v}")))?;
    for k in obj.keys() {
        if !known.contains(&k.as_str()) {
            return Err(cfg(format!(
                "`{what}.{k}`: unknown key (known: {})",
                known.join(", ")
            )));
        }
    }
    Ok(())
}

/// A positive integer (pixels, corners) at `v`.
fn count(v: &Value, what: &str) -> Result<u32, PluginError> {
    v.as_u64()
        .filter(|n| *n > 0 && *n <= u64::from(u32::MAX))
        .map(|n| n as u32)
        .ok_or_else(|| cfg(format!("`{what}` must be a positive integer, got {v}")))
}

impl CameraConfig {
    /// Parse the block (with the host key [`BASE_DIR`]).
    pub fn parse(block: &Value) -> Result<CameraConfig, PluginError> {
        let name = config_str(block, "name")?.unwrap_or("camera").to_string();
        let mount = match config_str(block, "mount")? {
            Some("eye-in-hand") => Mount::EyeInHand,
            Some("eye-to-hand") => Mount::EyeToHand,
            Some(other) => {
                return Err(cfg(format!(
                    "`mount` must be `eye-in-hand` or `eye-to-hand`, got `{other}`"
                )));
            }
            None => {
                return Err(cfg(
                    "`mount` is missing: `eye-in-hand` (camera on the tip link) or `eye-to-hand` (camera fixed, target on the tip link)".into(),
                ));
            }
        };
        let length = match config_str(block, "length_unit")? {
            None | Some("m") => 1.0,
            Some("mm") => 1e-3,
            Some(u) => return Err(cfg(format!("`length_unit` must be m or mm, got `{u}`"))),
        };
        let base = PathBuf::from(config_str(block, BASE_DIR)?.unwrap_or("."));
        let target = match block.get("target") {
            Some(t) => parse_target(t, &base, length)?,
            None => {
                return Err(cfg(
                    "`target` is missing: {grid: [cols, rows], square: <m>} or {points: <file.csv with id, x, y, z>}".into(),
                ));
            }
        };
        let intrinsics = parse_intrinsics(block.get("intrinsics"), &base)?;
        let frame = |key: &str| -> Result<Option<FrameStart>, PluginError> {
            match block.get(key) {
                None | Some(Value::Null) => Ok(None),
                Some(v) => {
                    known_keys(v, key, &["xyz", "rpy"])?;
                    let xyz = match v.get("xyz") {
                        Some(x) => numbers::<3>(x, &format!("{key}.xyz"))?.map(|c| c * length),
                        None => [0.0; 3],
                    };
                    let rpy = match v.get("rpy") {
                        Some(x) => numbers::<3>(x, &format!("{key}.rpy"))?,
                        None => [0.0; 3],
                    };
                    Ok(Some(FrameStart { xyz, rpy }))
                }
            }
        };
        Ok(CameraConfig {
            name,
            mount,
            target,
            intrinsics,
            extrinsics: frame("extrinsics")?,
            target_pose: frame("target_pose")?,
            pixel_sigma: positive(block, "pixel_sigma", PIXEL_SIGMA)?,
            weight: positive(block, "weight", 1.0)?,
        })
    }
}

fn parse_target(t: &Value, base: &Path, length: f64) -> Result<TargetModel, PluginError> {
    known_keys(t, "target", &["grid", "square", "points"])?;
    match (t.get("grid"), t.get("points")) {
        (Some(g), None) => {
            let a = g
                .as_array()
                .filter(|a| a.len() == 2)
                .ok_or_else(|| cfg(format!("`target.grid` must be [cols, rows], got {g}")))?;
            let (cols, rows) = (
                count(&a[0], "target.grid[0]")?,
                count(&a[1], "target.grid[1]")?,
            );
            if cols < 2 || rows < 2 || u64::from(cols) * u64::from(rows) > MAX_GRID_CORNERS {
                return Err(cfg(format!(
                    "`target.grid`: [{cols}, {rows}] inner corners: a grid needs at least 2 x 2 and at most {MAX_GRID_CORNERS} corners"
                )));
            }
            let square = config_f64(t, "square")?.ok_or_else(|| {
                cfg("`target.square` is missing: the side of a square (m)".into())
            })? * length;
            if square <= 0.0 {
                return Err(cfg(format!(
                    "`target.square` must be positive, got {square}"
                )));
            }
            Ok(TargetModel::Grid { cols, rows, square })
        }
        (None, Some(p)) => {
            if t.get("square").is_some() {
                return Err(cfg(
                    "`target.square` is for a grid; a point list gives the points".into(),
                ));
            }
            let file = p
                .as_str()
                .ok_or_else(|| cfg(format!("`target.points` must be a file name, got {p}")))?;
            read_points(&base.join(file), length).map(TargetModel::Points)
        }
        _ => Err(cfg(
            "`target` needs either `grid: [cols, rows]` with `square`, or `points: <file>`".into(),
        )),
    }
}

/// The point list of a target: a CSV with the header `id, x, y, z` (any order, other columns
/// refused), `#` comments and blank lines skipped; each error names the file and line.
pub fn read_points(path: &Path, length: f64) -> Result<BTreeMap<u32, Vector3<f64>>, PluginError> {
    let shown = path.display();
    let text = std::fs::read_to_string(path)
        .map_err(|e| cfg(format!("`target.points`: cannot read {shown}: {e}")))?;
    let data = |line: usize, m: String| PluginError::Data(format!("{shown}:{line}: {m}"));
    let mut lines = (text.lines().enumerate())
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (hl, header) = lines
        .next()
        .ok_or_else(|| data(1, "no header `id, x, y, z`".into()))?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |n: &str| names.iter().position(|c| *c == n);
    let (Some(ci), Some(cx), Some(cy), Some(cz)) = (col("id"), col("x"), col("y"), col("z")) else {
        return Err(data(
            hl,
            format!("the header must name the columns id, x, y, z, got `{header}`"),
        ));
    };
    let mut out = BTreeMap::new();
    for (line, l) in lines {
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        if f.len() != names.len() {
            return Err(data(
                line,
                format!("{} columns, the header has {}", f.len(), names.len()),
            ));
        }
        let id: u32 = f[ci].parse().map_err(|_| {
            data(
                line,
                format!("id `{}` is not a non-negative integer", f[ci]),
            )
        })?;
        let mut p = [0.0; 3];
        for (k, c) in [cx, cy, cz].into_iter().enumerate() {
            p[k] = f[c]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| data(line, format!("`{}` is not a finite number", f[c])))?
                * length;
        }
        if out.insert(id, Vector3::from(p)).is_some() {
            return Err(data(line, format!("corner id {id} appears twice")));
        }
    }
    if out.len() < 4 {
        return Err(data(
            hl,
            format!("{} points: a target needs at least 4", out.len()),
        ));
    }
    Ok(out)
}

fn parse_intrinsics(v: Option<&Value>, base: &Path) -> Result<IntrinsicsStart, PluginError> {
    let missing = || {
        cfg("`intrinsics` is missing: give at least the image size {width, height} (px), or the start values {fx, fy, cx, cy, distortion, width, height}, or {camera_info: <file>}".into())
    };
    let v = match v {
        None | Some(Value::Null) => return Err(missing()),
        Some(v) => v,
    };
    const KEYS: [&str; 8] = [
        "fx",
        "fy",
        "cx",
        "cy",
        "distortion",
        "width",
        "height",
        "camera_info",
    ];
    known_keys(v, "intrinsics", &KEYS)?;
    if let Some(f) = v.get("camera_info") {
        if let Some(k) = KEYS[..7].iter().find(|k| v.get(**k).is_some()) {
            return Err(cfg(format!(
                "`intrinsics`: `camera_info` gives every value; remove `{k}`"
            )));
        }
        let file = f.as_str().ok_or_else(|| {
            cfg(format!(
                "`intrinsics.camera_info` must be a file name, got {f}"
            ))
        })?;
        let k = crate::info::read(&base.join(file))
            .map_err(|e| cfg(format!("`intrinsics.camera_info`: {e}")))?;
        return Ok(IntrinsicsStart {
            width: k.width,
            height: k.height,
            given: Some(k),
        });
    }
    let size = |k: &str| -> Result<u32, PluginError> {
        v.get(k)
            .map_or(Ok(0), |x| count(x, &format!("intrinsics.{k}")))
    };
    let (width, height) = (size("width")?, size("height")?);
    let f = |k: &str| config_f64(v, k);
    let given = match (f("fx")?, f("fy")?, f("cx")?, f("cy")?) {
        (Some(fx), Some(fy), Some(cx), Some(cy)) => {
            if !(fx > 0.0 && fy > 0.0) {
                return Err(cfg(format!(
                    "`intrinsics`: the focal lengths fx = {fx}, fy = {fy} must be positive"
                )));
            }
            let dist = match v.get("distortion") {
                Some(d) => numbers::<5>(d, "intrinsics.distortion")?,
                None => [0.0; 5],
            };
            Some(Intrinsics {
                fx,
                fy,
                cx,
                cy,
                dist,
                width,
                height,
            })
        }
        (None, None, None, None) => {
            if v.get("distortion").is_some() {
                return Err(cfg(
                    "`intrinsics.distortion` needs fx, fy, cx, cy too (or none of them: estimated from the images)".into(),
                ));
            }
            None
        }
        _ => {
            return Err(cfg(
                "`intrinsics`: give all of fx, fy, cx, cy or none (estimated from the data)".into(),
            ));
        }
    };
    if given.is_none() && (width == 0 || height == 0) {
        return Err(cfg(
            "`intrinsics.width` and `intrinsics.height` (px) are needed to estimate the intrinsics (no fx, fy, cx, cy given)".into(),
        ));
    }
    Ok(IntrinsicsStart {
        width,
        height,
        given,
    })
}
