//! Rows of one robot pose ([`group_poses`]): the `pose` label of tracker and pose data, checked
//! against the joints or made from runs of consecutive rows with the same joint vector, and the
//! repeated shots of one target in one pose told; the `image` label of camera data checked
//! against the joints ([`check_image_joints`]).

use std::collections::HashMap;

use kincal_plugin_sdk::{Origins, Series};

use crate::csv::{DataError, IMAGE, JointData, POSE, POSE_JOINT_TOLERANCE, TARGET};

/// Give every row of `data` its pose ([`kincal_plugin_sdk::Table::labels`] key [`POSE`]) and
/// tell the repeated shots.
///
/// - With a `pose` label column, the rows of one label must have the same joint vector (every
///   joint within [`POSE_JOINT_TOLERANCE`] of the label's first row, SI): else a
///   [`DataError::PoseJoints`] naming the file, both lines and the joint.
/// - Without one, each run of consecutive rows whose joints lie within the tolerance of the
///   run's first row is one pose, labelled by that row's line (`12`; with rows of several files,
///   or rows without a line, by its whole provenance, `data.csv:12`).
///
/// Returns the warning about repeated shots, if any: a target (the `target` label, or the one
/// target of data without it) measured more than once at one pose, e.g. `3 poses have repeated
/// shots of one target (e.g. data.csv:2-11): averaged into one measurement each`. Data whose
/// every pose has one row per target give none.
pub fn group_poses(
    data: &mut JointData,
    joint_names: &[String],
) -> Result<Option<String>, DataError> {
    let table = &mut data.table;
    match table.label(POSE) {
        Some(pose) => check_pose_joints(&data.q, pose, &table.origin, joint_names)?,
        None => {
            let payload = table.columns.get("payload").map(Vec::as_slice);
            let labels = pose_runs(&data.q, payload, &table.origin);
            table.labels.insert(POSE.to_string(), labels);
        }
    }
    let pose = table.label(POSE).cloned().unwrap_or_default();
    Ok(repeated_shots(&pose, table.label(TARGET), &table.origin))
}

/// The largest difference of two joint vectors and the joint where it is.
fn max_dq(a: &[f64], b: &[f64]) -> (f64, usize) {
    (a.iter().zip(b).map(|(x, y)| (x - y).abs()).enumerate())
        .fold((0.0, 0), |m, (j, d)| if d > m.0 { (d, j) } else { m })
}

/// The first row of `labels` whose joints differ from its label's first row by more than
/// [`POSE_JOINT_TOLERANCE`]: `(row, first row, label, joint, difference)` (the readers refuse
/// NaN joints).
fn differing_row(q: &crate::JointRows, labels: &Series) -> Option<(usize, usize, u32, usize, f64)> {
    let mut first: Vec<Option<usize>> = vec![None; labels.labels().len()];
    for (r, &g) in labels.label_indices().iter().enumerate() {
        let Some(f) = first[g as usize] else {
            first[g as usize] = Some(r);
            continue;
        };
        let (dq, j) = max_dq(&q[r], &q[f]);
        if dq > POSE_JOINT_TOLERANCE || dq.is_nan() {
            return Some((r, f, g, j, dq));
        }
    }
    None
}

/// `(file, line)` of row `row` (`("?", 0)` without a provenance, line 0 without a line).
fn file_line(origin: &Origins, row: usize) -> (String, u64) {
    origin.get(row).map_or(("?".to_string(), 0), |o| {
        (o.source.to_string(), u64::from(o.line.unwrap_or(0)))
    })
}

fn check_pose_joints(
    q: &crate::JointRows,
    pose: &Series,
    origin: &Origins,
    joint_names: &[String],
) -> Result<(), DataError> {
    let Some((r, f, g, j, dq)) = differing_row(q, pose) else {
        return Ok(());
    };
    let (file, line) = file_line(origin, r);
    Err(DataError::PoseJoints {
        file,
        line,
        first_line: file_line(origin, f).1,
        pose: pose.labels()[g as usize].clone(),
        joint: joint_names.get(j).cloned().unwrap_or_else(|| j.to_string()),
        dq,
    })
}

/// The corner rows of each camera image (the [`IMAGE`] label) have the same joint vector:
/// every joint within [`POSE_JOINT_TOLERANCE`] (SI: rad, or m for a prismatic joint; encoder
/// noise) of the image's first row, else a [`DataError::ImageJoints`] naming the file, both
/// lines, the image and the joint. Data without an `image` label pass.
pub fn check_image_joints(data: &JointData, joint_names: &[String]) -> Result<(), DataError> {
    let table = &data.table;
    let Some(image) = table.label(IMAGE) else {
        return Ok(());
    };
    let Some((r, f, g, j, dq)) = differing_row(&data.q, image) else {
        return Ok(());
    };
    let (file, line) = file_line(&table.origin, r);
    Err(DataError::ImageJoints {
        file,
        line,
        first_line: file_line(&table.origin, f).1,
        image: image.labels()[g as usize].clone(),
        joint: joint_names.get(j).cloned().unwrap_or_else(|| j.to_string()),
        dq,
    })
}

/// One label per run of consecutive rows with the same joints (see [`group_poses`]) and the
/// same `payload` (a load changes the pose the robot takes: not a repeated shot).
fn pose_runs(q: &crate::JointRows, payload: Option<&[f64]>, origin: &Origins) -> Series {
    let one_file = (origin.iter())
        .all(|o| o.line.is_some() && origin.first().is_some_and(|f| f.source == o.source));
    let name = |r: usize| match origin.get(r) {
        Some(o) if one_file => o.line.map_or_else(|| o.to_string(), |l| l.to_string()),
        Some(o) => o.to_string(),
        None => format!("row {}", r + 1),
    };
    let mut out = Series::new();
    let mut start = 0;
    let mut label = String::new();
    for r in 0..q.len() {
        let other_load = payload.is_some_and(|p| p.get(r) != p.get(start));
        if r == 0 || other_load || max_dq(&q[r], &q[start]).0 > POSE_JOINT_TOLERANCE {
            start = r;
            label = name(r);
        }
        out.push(&label);
    }
    out
}

/// The warning of [`group_poses`] about repeated shots.
fn repeated_shots(pose: &Series, target: Option<&Series>, origin: &Origins) -> Option<String> {
    // (pose, target) -> (count, first row, last row)
    let mut seen: HashMap<(u32, u32), (u32, usize, usize)> = HashMap::new();
    let targets = target.map(Series::label_indices);
    for (r, &p) in pose.label_indices().iter().enumerate() {
        let t = targets.and_then(|t| t.get(r)).copied().unwrap_or(0);
        let e = seen.entry((p, t)).or_insert((0, r, r));
        e.0 += 1;
        e.2 = r;
    }
    let mut poses: Vec<u32> = (seen.iter())
        .filter(|(_, v)| v.0 > 1)
        .map(|(k, _)| k.0)
        .collect();
    poses.sort_unstable();
    poses.dedup();
    let ((p, t), &(_, a, b)) = (seen.iter())
        .filter(|(_, v)| v.0 > 1)
        .min_by_key(|(_, v)| v.1)?;
    // the lines of the example's rows (the first and the last of them)
    let lines: Vec<usize> = (a..=b)
        .filter(|&r| {
            pose.label_indices()[r] == *p
                && targets.is_none_or(|ts| ts.get(r).copied().unwrap_or(0) == *t)
        })
        .collect();
    let (first, last) = (origin.get(lines[0])?, origin.get(lines[lines.len() - 1])?);
    let example = match (first.line, last.line) {
        (Some(x), Some(y)) if first.source == last.source => format!("{}:{x}-{y}", first.source),
        _ => format!("{first} .. {last}"),
    };
    let n = poses.len();
    let (s, have) = if n == 1 { ("", "has") } else { ("s", "have") };
    Some(format!(
        "{n} pose{s} {have} repeated shots of one target (e.g. {example}): averaged into one measurement each"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(q: &[[f64; 2]], pose: Option<&[&str]>, target: Option<&[&str]>) -> JointData {
        let mut d = JointData::default();
        for (r, row) in q.iter().enumerate() {
            d.q.push(row);
            d.table.origin.push_line("d.csv", r as u64 + 2);
        }
        d.table.rows = q.len();
        for (key, l) in [(POSE, pose), (TARGET, target)] {
            if let Some(l) = l {
                d.table
                    .labels
                    .insert(key.to_string(), l.iter().collect::<Series>());
            }
        }
        d
    }

    fn names() -> Vec<String> {
        vec!["a".into(), "b".into()]
    }

    #[test]
    fn runs_of_equal_joints_are_one_pose_each() {
        let q = [[0.1, 0.2], [0.1, 0.2 + 5e-7], [0.3, 0.2], [0.1, 0.2]];
        let mut d = data(&q, None, None);
        let w = group_poses(&mut d, &names()).unwrap();
        assert_eq!(d.table.label(POSE).unwrap(), &vec!["2", "2", "4", "5"]);
        assert_eq!(
            w.as_deref(),
            Some(
                "1 pose has repeated shots of one target (e.g. d.csv:2-3): averaged into one measurement each"
            )
        );
        // every row its own pose: labels, nothing said
        let mut d = data(&[[0.1, 0.2], [0.2, 0.2]], None, None);
        assert_eq!(group_poses(&mut d, &names()).unwrap(), None);
        assert_eq!(d.table.label(POSE).unwrap(), &vec!["2", "3"]);
    }

    #[test]
    fn several_targets_of_one_pose_are_not_repeats_but_a_target_twice_is() {
        let q = [[0.1, 0.2]; 6];
        let t = ["A", "B", "C", "A", "B", "C"];
        let p = ["1", "1", "1", "2", "2", "2"];
        let mut d = data(&q, Some(&p), Some(&t));
        assert_eq!(group_poses(&mut d, &names()).unwrap(), None);
        let t = ["A", "B", "A", "A", "B", "B"];
        let mut d = data(&q, Some(&p), Some(&t));
        let w = group_poses(&mut d, &names()).unwrap().unwrap();
        assert!(
            w.starts_with("2 poses have repeated shots of one target (e.g. d.csv:2-4)"),
            "{w}"
        );
        // without a pose column, one run of equal joints with three targets
        let mut d = data(&q[..3], None, Some(&["A", "B", "C"]));
        assert_eq!(group_poses(&mut d, &names()).unwrap(), None);
        assert_eq!(d.table.label(POSE).unwrap(), &vec!["2", "2", "2"]);
    }

    #[test]
    fn a_pose_with_other_joints_names_both_lines_and_the_joint() {
        let q = [[0.1, 0.2], [0.5, 0.5], [0.1, 0.2 + 2e-6]];
        let mut d = data(&q, Some(&["p", "x", "p"]), None);
        let e = group_poses(&mut d, &names()).unwrap_err().to_string();
        assert!(
            e.starts_with("d.csv:4: pose `p`: joint `b` differs by 2")
                && e.contains("first row at d.csv:2"),
            "{e}"
        );
        let q = [[0.1, 0.2], [0.5, 0.5], [0.1, 0.2 + 9e-7]];
        let mut d = data(&q, Some(&["p", "x", "p"]), None);
        assert!(group_poses(&mut d, &names()).unwrap().is_some());
    }

    #[test]
    fn an_image_whose_corner_rows_have_other_joints_names_the_image_lines_and_joint() {
        let q = [[0.1, 0.2], [0.1, 0.2], [0.5, 0.5], [0.1 + 3e-6, 0.2]];
        let mut d = data(&q, None, None);
        let img: Series = ["i0", "i0", "i1", "i0"].iter().collect();
        d.table.labels.insert(IMAGE.to_string(), img);
        let e = check_image_joints(&d, &names()).unwrap_err().to_string();
        assert!(
            e.starts_with("d.csv:5: image `i0`: joint `a` differs by 3.00e-6")
                && e.contains("first row at d.csv:2")
                && e.contains("within 1e-6 rad or m"),
            "{e}"
        );
        // encoder noise below the tolerance passes; so do data without an image label
        d.table.labels.clear();
        assert!(check_image_joints(&d, &names()).is_ok());
        let q = [[0.1, 0.2], [0.1 + 9e-7, 0.2 - 9e-7], [0.5, 0.5]];
        let mut d = data(&q, None, None);
        let img: Series = ["i0", "i0", "i1"].iter().collect();
        d.table.labels.insert(IMAGE.to_string(), img);
        assert!(check_image_joints(&d, &names()).is_ok());
    }
}
