//! Stage *data*: joint/measurement data of each block from CSV or MCAP ([`load_measurement_data`]).

use super::load::{unit_scale, yaml_to_json};
use crate::config::{Config, ConfigError};
use crate::data::csv::{CsvOptions, JointData, load_csv, load_csv_bytes, load_series_files};
use crate::data::mcap::MeasuredKind;
use crate::evaluate::EvalSet;
use crate::kinematics::KinematicModel;
use crate::run::RunError;
use kincal_plugin_sdk::Table;
use nalgebra::Vector3;
use std::path::Path;

pub(super) struct LoadedMeasurement {
    pub(super) name: String,
    pub(super) type_name: String,
    pub(super) block: serde_json::Value,
    pub(super) data: JointData,
}

pub(super) fn load_measurement_data(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    model: &KinematicModel,
    previous: &[LoadedMeasurement],
) -> Result<LoadedMeasurement, RunError> {
    let key = |k: &str| format!("measurements[{idx}].{k}");
    let get_str = |k: &str| -> Result<Option<String>, RunError> {
        match block.get(k) {
            None => Ok(None),
            Some(serde_yaml::Value::String(s)) => Ok(Some(s.clone())),
            Some(v) => Err(cfg
                .invalid(format!(
                    "{}: must be a string, got {}",
                    key(k),
                    crate::input::shorten(&format!("{v:?}"))
                ))
                .into()),
        }
    };
    let name =
        get_str("name")?.ok_or_else(|| cfg.invalid(format!("{}: is required", key("name"))))?;
    let sources: Vec<&str> = ["file", "series", "between"]
        .into_iter()
        .filter(|k| block.contains_key(*k))
        .collect();
    if sources.len() > 1 {
        return Err(cfg
            .invalid(format!(
                "{}: give one of `file`, `series` or `between`, not {}",
                key(sources[1]),
                sources.join(" and ")
            ))
            .into());
    }
    if previous.iter().any(|m| m.name == name) {
        return Err(cfg
            .invalid(format!(
                "{}: duplicate measurement name `{name}`",
                key("name")
            ))
            .into());
    }
    let type_name = get_str("type")?.unwrap_or_else(|| "probe-point".into());
    let angle = unit_scale(
        cfg,
        get_str("angle_unit")?.as_deref(),
        &key("angle_unit"),
        true,
    )?;
    let length = unit_scale(
        cfg,
        get_str("length_unit")?.as_deref(),
        &key("length_unit"),
        false,
    )?;
    let skip_invalid = match block.get("skip_invalid") {
        None => false,
        Some(serde_yaml::Value::Bool(b)) => *b,
        Some(v) => {
            return Err(cfg
                .invalid(format!(
                    "{}: must be true or false, got {v:?}",
                    key("skip_invalid")
                ))
                .into());
        }
    };
    let prismatic = model
        .joint_kinds
        .iter()
        .map(|k| *k == crate::model::JointKind::Prismatic)
        .collect();
    let opts = CsvOptions {
        angle_unit: angle,
        length_unit: length,
        skip_invalid,
        prismatic,
    };
    let names = &model.joint_names;
    // Joint limits are planning limits: readings beyond them are facts, warned about (below),
    // unless the config says `joint_limits: error`.
    let limits_error = cfg.raw.joint_limits.as_deref() == Some("error");
    let no_limits = vec![(None, None); model.limits.len()];
    let limits: &[(Option<f64>, Option<f64>)] = if limits_error {
        &model.limits
    } else {
        &no_limits
    };
    let file = get_str("file")?;
    let table = (file.as_ref()).and_then(|f| Some((f, cfg.tables.0.get(f)?)));
    let mut data = if let Some((name, bytes)) = table {
        // a table in memory (the Python package's arrays): the CSV reader, its name as the file
        load_csv_bytes(name, bytes.to_vec(), names, limits, &opts)?
    } else if let Some(file) = file {
        let path = cfg.resolve(Path::new(&file));
        if crate::data::bag::is_recording(&path) {
            load_mcap(cfg, idx, block, model, &path, &type_name, length)?
        } else {
            if let Some(k) = ["pose_topic", "point_topic"]
                .into_iter()
                .find(|k| block.contains_key(*k))
            {
                return Err(cfg
                    .invalid(format!(
                        "{}: `{}` is not a recording (MCAP, .db3 or a rosbag2 directory): a CSV has its measurements in columns; remove `{k}`",
                        key(k),
                        path.display()
                    ))
                    .into());
            }
            load_csv(&path, names, limits, &opts)?
        }
    } else if let Some(series) = block.get("series") {
        let files = series_files(cfg, &key("series"), series)?;
        load_series_files(&files, names, limits, &opts)?
    } else if let Some(between) = block.get("between") {
        between_table(cfg, idx, between, previous)?
    } else {
        return Err(cfg
            .invalid(format!(
                "{}: needs `file`, `series` or `between`",
                key("file")
            ))
            .into());
    };
    let beyond = limit_warnings(model, &data.q, &data.table.origin, &name);
    if limits_error && !beyond.is_empty() {
        // MCAP dwells (the CSV readers refuse such rows themselves).
        return Err(cfg
            .invalid(format!(
                "{}: {} (joint_limits: error)",
                key("file"),
                beyond.join("; ")
            ))
            .into());
    }
    data.warnings.extend(beyond);
    data.warnings.extend(near_duplicate_warning(&name, &data));
    robot_pose_rows(cfg, idx, block, &name, &type_name, names, &mut data)?;
    Ok(LoadedMeasurement {
        name,
        type_name,
        block: yaml_to_json(&serde_yaml::Value::Mapping(block.clone())),
        data,
    })
}

/// The rows of one robot pose of block `idx` (measurement `name` of type `kind`): a tracker or
/// pose block's grouped ([`pose_rows`]), the corner rows of one camera image checked to share
/// their joints ([`crate::data::poses::check_image_joints`]).
fn robot_pose_rows(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    name: &str,
    kind: &str,
    joint_names: &[String],
    data: &mut JointData,
) -> Result<(), RunError> {
    if POSE_TYPES.contains(&kind) {
        pose_rows(cfg, idx, block, name, joint_names, data)?;
    }
    if kind == "camera" {
        crate::data::poses::check_image_joints(data, joint_names)?;
    }
    Ok(())
}

/// The measurement types whose rows are grouped into robot poses
/// ([`crate::data::poses::group_poses`]: several targets and repeated shots of one pose) and
/// whose positions are checked for millimetres read as metres.
pub const POSE_TYPES: [&str; 2] = ["tracker", "pose"];

/// Positions `x, y, z` (m) whose median distance from the origin is above this look like
/// millimetres read as metres ([`check_not_millimetres`]).
pub const MM_MEDIAN_DISTANCE: f64 = 20.0;

/// The rows of a tracker or pose block `idx` (measurement `name`): positions checked for
/// millimetres read as metres (without `length_unit`), rows grouped into robot poses with the
/// repeated-shots warning ([`crate::data::poses::group_poses`]).
fn pose_rows(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    name: &str,
    joint_names: &[String],
    data: &mut JointData,
) -> Result<(), RunError> {
    if !block.contains_key("length_unit") {
        let file = (block.get("file").and_then(|v| v.as_str()))
            .map(|f| cfg.resolve(Path::new(f)).display().to_string());
        let key = format!("measurements[{idx}].length_unit");
        check_not_millimetres(cfg, &key, file.as_deref(), data)?;
    }
    if let Some(w) = crate::data::poses::group_poses(data, joint_names)? {
        data.warnings.push(format!("measurement `{name}`: {w}"));
    }
    Ok(())
}

/// Refuses positions `x, y, z` of a tracker or pose block read without `length_unit` whose
/// median distance from the measuring frame's origin is above [`MM_MEDIAN_DISTANCE`]: a
/// robot cell measured in millimetres, read as metres.
fn check_not_millimetres(
    cfg: &Config,
    key: &str,
    file: Option<&str>,
    data: &JointData,
) -> Result<(), RunError> {
    let c = &data.table.columns;
    let (Some(x), Some(y), Some(z)) = (c.get("x"), c.get("y"), c.get("z")) else {
        return Ok(());
    };
    let mut d: Vec<f64> = (x.iter().zip(y).zip(z))
        .map(|((x, y), z)| (x * x + y * y + z * z).sqrt())
        .collect();
    if d.is_empty() {
        return Ok(());
    }
    let mid = d.len() / 2;
    let median = *d.select_nth_unstable_by(mid, f64::total_cmp).1;
    if median > MM_MEDIAN_DISTANCE {
        let file = file.map(str::to_string).unwrap_or_else(|| {
            (data.table.origin.first()).map_or_else(|| "the data".to_string(), |o| o.to_string())
        });
        return Err(cfg
            .invalid(format!(
                "{key}: `{file}`: the positions x, y, z lie a median {median:.1} m from the origin of the measuring frame (more than {MM_MEDIAN_DISTANCE} m): millimetres read as metres? add `length_unit: mm` to the block (or `length_unit: m` if they are metres)"
            ))
            .into());
    }
    Ok(())
}

/// The `series:` list of a measurement block (`key`): `(name, file)` pairs, the files
/// relative to the config.
fn series_files(
    cfg: &Config,
    key: &str,
    series: &serde_yaml::Value,
) -> Result<Vec<(String, std::path::PathBuf)>, RunError> {
    let list = series
        .as_sequence()
        .ok_or_else(|| cfg.invalid(format!("{key}: must be a list of {{name, file}}")))?;
    let mut files = Vec::new();
    for (k, s) in list.iter().enumerate() {
        let n = s.get("name").and_then(|v| v.as_str());
        let f = s.get("file").and_then(|v| v.as_str());
        match (n, f) {
            (Some(n), Some(f)) => files.push((n.to_string(), cfg.resolve(Path::new(f)))),
            _ => {
                return Err(cfg
                    .invalid(format!("{key}[{k}]: needs `name` and `file`"))
                    .into());
            }
        }
    }
    Ok(files)
}

/// The warning about series labels of a measurement that differ only by case or surrounding
/// spaces, if any.
fn near_duplicate_warning(name: &str, data: &JointData) -> Option<String> {
    let near = crate::data::csv::near_duplicate_labels(data.table.series.labels());
    if near.is_empty() {
        return None;
    }
    let list: Vec<String> = (near.iter())
        .map(|set| {
            (set.iter())
                .map(|l| format!("`{}`", crate::input::shorten(l)))
                .collect::<Vec<_>>()
                .join(" and ")
        })
        .collect();
    Some(format!(
        "measurement `{name}`: series labels {} differ only by case or surrounding spaces and are taken as different fixed points; if they are one, write them alike",
        crate::input::short_list(&list, 8)
    ))
}

/// One warning per joint whose readings in `q` lie beyond the model's limits: the count, the
/// worst excess and where it is.
pub fn limit_warnings(
    model: &KinematicModel,
    q: &crate::data::JointRows,
    origin: &kincal_plugin_sdk::Origins,
    measurement: &str,
) -> Vec<String> {
    let mut out = Vec::new();
    // rows with some joint beyond its limits
    let outside = (q.iter())
        .filter(|row| {
            (model.limits.iter().zip(row.iter())).any(|(&(lo, hi), &v)| {
                lo.map_or(0.0, |l| l - v).max(hi.map_or(0.0, |h| v - h)) > 1e-9
            })
        })
        .count();
    if outside > 0 && outside == q.len() {
        out.push(format!(
            "measurement `{measurement}`: ALL {outside} rows lie outside the model's joint limits: the data and the robot model do not belong together (another robot, angles in degrees without `angle_unit: deg`, other joint zero conventions, or swapped joint columns?)"
        ));
    } else if outside > 0 {
        out.push(format!(
            "measurement `{measurement}`: {outside} of {} rows have joints beyond the model's limits",
            q.len()
        ));
    }
    for (j, &(lo, hi)) in model.limits.iter().enumerate() {
        let mut count = 0;
        let mut worst = (0.0f64, 0usize);
        for (r, row) in q.iter().enumerate() {
            let Some(&v) = row.get(j) else { continue };
            let excess = lo.map_or(0.0, |l| l - v).max(hi.map_or(0.0, |h| v - h));
            if excess > 1e-9 {
                count += 1;
                if excess > worst.0 {
                    worst = (excess, r);
                }
            }
        }
        if count > 0 {
            let prismatic = model.joint_kinds.get(j) == Some(&crate::model::JointKind::Prismatic);
            let (v, u) = if prismatic {
                (worst.0 * 1e3, "mm")
            } else {
                (worst.0.to_degrees(), "deg")
            };
            let at = origin
                .get(worst.1)
                .map_or_else(|| "?".to_string(), |o| o.to_string());
            out.push(format!(
                "measurement `{measurement}`: {count} of {} readings of joint `{}` lie beyond its model limits (worst by {v:.3} {u}, at {at}); they are used as recorded (`joint_limits: error` refuses them)",
                q.len(),
                model.joint_names.get(j).map(String::as_str).unwrap_or("?")
            ));
        }
    }
    out
}

/// Tool points of one fixed point (with a start TCP a few cm off) lie within this distance of
/// their mean (m); dwells reaching farther in one cluster are several fixed points.
const ONE_POINT_REACH: f64 = 0.1;

/// Dwells from which one series of far-apart points is taken as a merging threshold (fewer
/// are too few to tell a series from a test of the reader).
const MIN_MERGED_DWELLS: usize = 6;

pub(super) fn load_mcap(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    model: &KinematicModel,
    path: &Path,
    type_name: &str,
    length_unit: f64,
) -> Result<JointData, RunError> {
    use crate::data::mcap::{cluster_series, read_dwells};
    let key = |k: &str| format!("measurements[{idx}].{k}");
    let topic = block
        .get("topic")
        .and_then(|v| v.as_str())
        .unwrap_or("/joint_states")
        .to_string();
    let label_topic = block
        .get("label_topic")
        .and_then(|v| v.as_str())
        .map(str::to_string);
    let opts = dwell_options(cfg, &key("dwell"), block)?;
    let cluster = match block.get("cluster_distance") {
        None => 0.05,
        Some(v) => v.as_f64().filter(|v| *v > 0.0).ok_or_else(|| {
            cfg.invalid(format!(
                "{}: must be a positive number of metres",
                key("cluster_distance")
            ))
        })?,
    };
    let imp = if path.is_dir() {
        // A rosbag2 directory: its files in order, one recording.
        let files =
            crate::data::bag::bag_files(path).map_err(|e| RunError::Other(e.to_string()))?;
        crate::data::mcap::read_dwells_files(
            &path.display().to_string(),
            &files,
            &topic,
            &model.joint_names,
            &opts,
            label_topic.as_deref(),
            crate::progress_enabled(cfg.quiet),
        )?
    } else {
        read_dwells(
            path,
            &topic,
            &model.joint_names,
            &opts,
            label_topic.as_deref(),
            crate::progress_enabled(cfg.quiet),
        )?
    };
    if let Some(measured) = measured_topic(cfg, idx, block, type_name)? {
        return measured_mcap(path, &imp, &measured, &opts, length_unit, model.dof());
    }
    // Clustering needs tool points: the configured TCP (or the model file's), else say so.
    let mut p = model.params.nominals();
    let given = cfg
        .raw
        .tool
        .as_ref()
        .and_then(|t| t.xyz)
        .map(|x| Vector3::from(x) * cfg.units.length);
    let has_tool = given.is_some() || model.nominal_chain.tool.is_some();
    if let Some(t) = given {
        for c in 0..3 {
            p[model.tool_params[c]] = t[c];
        }
    }
    if label_topic.is_none() && !has_tool {
        return Err(cfg
            .invalid(format!(
                "{}: grouping the dwells of an MCAP into series clusters the tool points, which needs an approximate \
                 TCP: give `tool: {{xyz: [x, y, z], init: pivot}}` (the pivot still refines it), or a `label_topic`",
                key("file")
            ))
            .into());
    }
    let prep = model.prepare(&p);
    let series: Vec<String> = if label_topic.is_some() {
        imp.dwells
            .iter()
            .map(|d| d.label.clone().unwrap_or_default())
            .collect()
    } else {
        let pts: Vec<[f64; 3]> = imp
            .dwells
            .iter()
            .map(|d| prep.pose(&d.q).position.into())
            .collect();
        let labels = cluster_series(&pts, cluster);
        check_not_merged(cfg, &key("cluster_distance"), block, cluster, &pts, &labels)?;
        labels.iter().map(|s| s.to_string()).collect()
    };
    let rows = imp.dwells.len();
    let table = Table {
        rows,
        origin: imp
            .dwells
            .iter()
            .map(|d| {
                format!(
                    "{}: dwell {:.3}-{:.3} s ({} samples)",
                    path.display(),
                    d.start,
                    d.end,
                    d.samples
                )
            })
            .collect(),
        series: series.iter().collect(),
        // The end of each dwell in the source recording (s since the epoch), for `result.mcap`.
        columns: [(
            LOG_TIME_COLUMN.to_string(),
            imp.dwells.iter().map(|d| d.end).collect(),
        )]
        .into_iter()
        .collect(),
        labels: Default::default(),
    };
    Ok(JointData {
        q: crate::data::JointRows::from_rows(
            model.dof(),
            imp.dwells.iter().map(|d| d.q.as_slice()),
        )
        .ok_or_else(|| {
            RunError::Other(format!(
                "{}: a dwell without a value for every joint",
                path.display()
            ))
        })?,
        table,
        warnings: Vec::new(),
    })
}

/// The measurement topic of an MCAP block: `pose_topic` (type `pose`) or `point_topic` (type
/// `tracker`), with what it carries; `None` without one. Either key on another type is an
/// error naming it.
fn measured_topic(
    cfg: &Config,
    idx: usize,
    block: &serde_yaml::Mapping,
    type_name: &str,
) -> Result<Option<(String, MeasuredKind)>, RunError> {
    let mut out = None;
    for (k, kind, for_type) in [
        ("pose_topic", MeasuredKind::Pose, "pose"),
        ("point_topic", MeasuredKind::Point, "tracker"),
    ] {
        let Some(v) = block.get(k) else { continue };
        let key = format!("measurements[{idx}].{k}");
        if type_name != for_type {
            return Err(cfg
                .invalid(format!(
                    "{key}: is for `type: {for_type}` blocks, not `{}`",
                    crate::input::shorten(type_name)
                ))
                .into());
        }
        let topic = v
            .as_str()
            .filter(|s| !s.is_empty())
            .ok_or_else(|| cfg.invalid(format!("{key}: must be a topic name")))?;
        out = Some((topic.to_string(), kind));
    }
    Ok(out)
}

/// The rows of an MCAP block with a measurement topic: per dwell of `imp`, its joints and the
/// mean of the measured poses (points) whose time lies in the dwell's averaged samples
/// (`[start + trim, end - trim]`) as the columns `x, y, z` (times `length_unit`) and, for
/// poses, `qx, qy, qz, qw`; a dwell without a sample is skipped with a warning.
fn measured_mcap(
    path: &Path,
    imp: &crate::data::mcap::McapImport,
    (topic, kind): &(String, MeasuredKind),
    opts: &crate::data::mcap::DwellOptions,
    length_unit: f64,
    dof: usize,
) -> Result<JointData, RunError> {
    let files = if path.is_dir() {
        crate::data::bag::bag_files(path).map_err(|e| RunError::Other(e.to_string()))?
    } else {
        vec![path.to_path_buf()]
    };
    let windows: Vec<(f64, f64)> = (imp.dwells.iter())
        .map(|d| (d.start + opts.trim, d.end - opts.trim))
        .collect();
    let name = path.display().to_string();
    let means = crate::data::mcap::read_window_means(&name, &files, topic, *kind, &windows, false)?;
    let mut data = JointData::default();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); 8];
    for (d, m) in imp.dwells.iter().zip(&means) {
        let Some(m) = m else {
            data.warnings.push(format!(
                "{name}: topic `{topic}`: no sample in the dwell {:.3}-{:.3} s (its averaged part {:.3}-{:.3} s): dwell skipped",
                d.start,
                d.end,
                d.start + opts.trim,
                d.end - opts.trim
            ));
            continue;
        };
        data.q.push(&d.q);
        data.table.origin.push(&format!(
            "{name}: dwell {:.3}-{:.3} s ({} samples, {} of `{topic}`)",
            d.start, d.end, d.samples, m.samples
        ));
        for k in 0..3 {
            cols[k].push(m.position[k] * length_unit);
        }
        for (k, v) in m.orientation.iter().flatten().enumerate() {
            cols[3 + k].push(*v);
        }
        cols[7].push(d.end);
    }
    if data.q.is_empty() {
        return Err(RunError::Other(format!(
            "{name}: topic `{topic}`: none of the {} dwells has a sample (are the stamps or log times of `{topic}` in the recording's time?)",
            imp.dwells.len()
        )));
    }
    if data.q.dof() != dof {
        return Err(RunError::Other(format!(
            "{name}: a dwell without a value for every joint"
        )));
    }
    data.table.rows = data.q.len();
    let mut names: Vec<&str> = vec!["x", "y", "z"];
    if *kind == MeasuredKind::Pose {
        names.extend(crate::data::csv::QUATERNION);
    }
    for (n, c) in names.into_iter().zip(cols.iter_mut()) {
        data.table.columns.insert(n.to_string(), std::mem::take(c));
    }
    data.table
        .columns
        .insert(LOG_TIME_COLUMN.to_string(), std::mem::take(&mut cols[7]));
    Ok(data)
}

/// The `dwell:` settings of an MCAP measurement block (`key`).
fn dwell_options(
    cfg: &Config,
    key: &str,
    block: &serde_yaml::Mapping,
) -> Result<crate::data::mcap::DwellOptions, RunError> {
    let mut opts = crate::data::mcap::DwellOptions::default();
    let Some(d) = block.get("dwell") else {
        return Ok(opts);
    };
    let m = d
        .as_mapping()
        .ok_or_else(|| cfg.invalid(format!("{}: must be a mapping", key)))?;
    for (k, v) in m {
        let k = k.as_str().unwrap_or_default();
        let v = v
            .as_f64()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| cfg.invalid(format!("{}.{k}: must be a non-negative number", key)))?;
        match k {
            "speed_threshold" => opts.speed_threshold = v,
            "min_duration" => opts.min_duration = v,
            "trim" => opts.trim = v,
            other => {
                return Err(cfg
                    .invalid(format!(
                        "{}.{}: unknown key{} (use speed_threshold, min_duration, trim)",
                        key,
                        crate::input::shorten(other),
                        crate::input::did_you_mean(
                            other,
                            &["speed_threshold", "min_duration", "trim"]
                        )
                    ))
                    .into());
            }
        }
    }
    Ok(opts)
}

/// Refuses a `cluster_distance` (`key`) that put every dwell into one series although the
/// tool points `pts` lie far apart: the threshold swallowed the fixed points (the fit would
/// blame the TCP).
fn check_not_merged(
    cfg: &Config,
    key: &str,
    block: &serde_yaml::Mapping,
    cluster: f64,
    pts: &[[f64; 3]],
    labels: &[usize],
) -> Result<(), RunError> {
    if labels.len() >= MIN_MERGED_DWELLS && labels.iter().all(|&l| l == 0) {
        let n = pts.len() as f64;
        let mean = pts.iter().fold([0.0; 3], |m, p| {
            [m[0] + p[0] / n, m[1] + p[1] / n, m[2] + p[2] / n]
        });
        let reach = pts
            .iter()
            .map(|p| {
                ((p[0] - mean[0]).powi(2) + (p[1] - mean[1]).powi(2) + (p[2] - mean[2]).powi(2))
                    .sqrt()
            })
            .fold(0.0, f64::max);
        if block.contains_key("cluster_distance") && reach > ONE_POINT_REACH {
            return Err(cfg
                    .invalid(format!(
                        "{}: {cluster} m puts all {} dwells into one series although their tool points (start TCP) lie up to {:.0} mm from their mean: several fixed points taken as one; use a distance below the spacing of the fixed points (default 0.05 m) or a `label_topic`",
                        key,
                        pts.len(),
                        reach * 1e3
                    ))
                    .into());
        }
    }
    Ok(())
}

/// Table column of MCAP data: the end of each dwell in the recording (s since the epoch).
pub const LOG_TIME_COLUMN: &str = "log_time";

/// The end of the last dwell of the MCAP data of a run (ns since the epoch), if any.
pub(super) fn source_time_ns(loaded: &[LoadedMeasurement]) -> Option<u64> {
    loaded
        .iter()
        .filter_map(|m| m.data.table.columns.get(LOG_TIME_COLUMN))
        .flatten()
        .copied()
        .filter(|t| t.is_finite() && *t > 0.0)
        .fold(None, |m: Option<f64>, t| Some(m.map_or(t, |m| m.max(t))))
        .map(|t| (t * 1e9).round().min(u64::MAX as f64) as u64)
}

/// Rows of two series of earlier measurements, for `between: [points/0, points/1]`.
pub(super) fn between_table(
    cfg: &Config,
    idx: usize,
    between: &serde_yaml::Value,
    previous: &[LoadedMeasurement],
) -> Result<JointData, RunError> {
    let key = format!("measurements[{idx}].between");
    let refs: Vec<&str> = between
        .as_sequence()
        .map(|s| s.iter().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    if refs.len() != 2 {
        return Err(cfg
            .invalid(format!(
                "{key}: must name two series as `measurement/series`"
            ))
            .into());
    }
    let mut out = JointData {
        q: crate::data::JointRows::default(),
        table: Table::default(),
        warnings: Vec::new(),
    };
    for r in refs {
        let (m, s) = r
            .split_once('/')
            .ok_or_else(|| cfg.invalid(format!("{key}: `{r}` is not `measurement/series`")))?;
        let src = previous
            .iter()
            .find(|p| p.name == m)
            .ok_or_else(|| cfg.invalid(format!("{key}: no earlier measurement named `{m}`")))?;
        let groups = src.data.table.groups();
        let rows = groups
            .iter()
            .find(|g| g.0 == s)
            .or_else(|| s.parse::<usize>().ok().and_then(|i| groups.get(i)))
            .map(|g| g.1.clone())
            .ok_or_else(|| {
                let names: Vec<&str> = groups.iter().map(|g| g.0.as_str()).collect();
                cfg.invalid(format!(
                    "{key}: measurement `{m}` has no series `{s}` (series: {})",
                    names.join(", ")
                ))
            })?;
        for row in rows {
            out.q.push(&src.data.q[row]);
            out.table.origin.push_from(&src.data.table.origin, row);
            out.table.series.push(r);
        }
    }
    out.table.rows = out.q.len();
    Ok(out)
}

/// The held-out sets of `evaluate:` (read like measurement data, not fitted).
/// The probe-point `evaluate:` sets of a run; `held(i, m)` keeps the rows of entry `i` that a
/// cross-validation fold holds out (`super::folds::fold_held_out`).
pub(super) fn evaluate_sets(
    cfg: &Config,
    model: &KinematicModel,
    held: impl Fn(usize, &mut LoadedMeasurement) -> Result<(), RunError>,
) -> Result<Vec<EvalSet>, RunError> {
    let mut evaluate = Vec::new();
    for (i, block) in cfg.raw.evaluate.iter().enumerate() {
        if block
            .get("type")
            .and_then(|v| v.as_str())
            .unwrap_or("probe-point")
            != "probe-point"
        {
            continue; // a held-out measurement of another type (`held_out::held_out_sets`)
        }
        let length = match block.get("length") {
            None => None,
            Some(v) => Some(
                v.as_f64()
                    .filter(|l| l.is_finite() && *l > 0.0)
                    .ok_or_else(|| {
                        cfg.invalid(format!(
                            "evaluate[{i}].length: must be a positive number of metres"
                        ))
                    })?,
            ),
        };
        let known = [
            "name",
            "type",
            "file",
            "series",
            "angle_unit",
            "length_unit",
            "skip_invalid",
            "length",
        ];
        for k in block.keys() {
            let k = k.as_str().unwrap_or_default();
            if !known.contains(&k) {
                return Err(cfg
                    .invalid(format!(
                        "evaluate[{i}].{}: unknown key{} (known: {})",
                        crate::input::shorten(k),
                        crate::input::did_you_mean(k, &known),
                        known.join(", ")
                    ))
                    .into());
            }
        }
        let mut b = block.clone();
        b.remove("length");
        b.remove("type");
        let mut m = load_measurement_data(cfg, i, &b, model, &[]).map_err(|e| match e {
            RunError::Config(ConfigError::Invalid { file, message }) => {
                RunError::Config(ConfigError::Invalid {
                    file,
                    message: message.replace("measurements[", "evaluate["),
                })
            }
            other => other,
        })?;
        // a cross-validation fold over the rows of a probe-point block: its held-out rows
        held(i, &mut m)?;
        let groups = m.data.table.groups();
        let series = (groups.iter())
            .map(|(name, rows)| {
                let q = rows.iter().map(|&r| m.data.q[r].to_vec()).collect();
                (name.clone(), q)
            })
            .collect();
        // each row's payload (a `payload` column), for the extensions that load the arm by it:
        // a mass, refused here naming the row as a training row's is
        let column = m.data.table.columns.get("payload");
        if let Some(col) = column
            && let Some(r) = (groups.iter().flat_map(|g| g.1.iter()))
                .copied()
                .find(|&r| !(col[r].is_finite() && col[r] >= 0.0))
        {
            return Err(cfg
                .invalid(format!(
                    "evaluate[{i}] (`{}`): {}: column `payload`: {} kg is not a mass (>= 0)",
                    m.name,
                    (m.data.table.origin.get(r))
                        .map_or(format!("row {}", r + 1), |o| o.to_string()),
                    col[r]
                ))
                .into());
        }
        let payload = column.map(|col| {
            (groups.iter())
                .map(|(_, rows)| rows.iter().map(|&r| col[r]).collect())
                .collect()
        });
        let set = EvalSet {
            name: m.name,
            series,
            length,
            payload,
        };
        if let Some(why) = set.unusable() {
            return Err(cfg
                .invalid(format!("evaluate[{i}] (`{}`): {why}", set.name))
                .into());
        }
        evaluate.push(set);
    }
    Ok(evaluate)
}
