//! Issue 23, items 4 and 5: a fit that does not fit is not a success (exit code 3, nothing
//! published, the likely cause named; `--accept-poor-fit` publishes it marked), and every
//! input trap named, each through the binary with its exit code and the words the user sees.

use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Exit code, stdout, stderr.
fn kincal(args: &[&str]) -> (i32, String, String) {
    crate::common::kincal_run(args, None, &[]).coded()
}

const GOOD: &str = "robot: {dh: ur10e.dh.yaml}
model: dh
tool: {init: pivot}
parameters:
  - {match: \"*\", status: identify}
measurements:
  - {name: points, type: probe-point, file: probe.csv}
output: {dir: out}
";

/// The example data (UR10e, 3 fixed points x 21 poses, 0.08 mm noise) as rows of text.
fn example_rows() -> (String, Vec<Vec<String>>) {
    let text =
        std::fs::read_to_string(Path::new(ROOT).join("configs/data/ur10e-probe.csv")).unwrap();
    let mut lines = text.lines();
    let head = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (head, rows)
}

fn csv_of(head: &str, rows: &[Vec<String>]) -> String {
    let mut s = format!("{head}\n");
    for r in rows {
        s.push_str(&r.join(","));
        s.push('\n');
    }
    s
}

/// A temp dir with the UR10e DH table, `probe.csv` and `run.yaml`.
fn fixture(config: &str, data: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        Path::new(ROOT).join("robots/ur10e.dh.yaml"),
        dir.path().join("ur10e.dh.yaml"),
    )
    .unwrap();
    std::fs::write(dir.path().join("probe.csv"), data).unwrap();
    let path = dir.path().join("run.yaml");
    std::fs::write(&path, config).unwrap();
    (dir, path)
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

/// Runs `data` after a good run into the same output directory: exit 3, the words, the good
/// set untouched, the poor one in `out.failed` with `poor_fit` in its report.
fn assert_poor_fit(data: &str, needles: &[&str]) {
    let (head, rows) = example_rows();
    let (dir, cfg) = fixture(GOOD, &csv_of(&head, &rows));
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let good = std::fs::read(dir.path().join("out/report.json")).unwrap();
    std::fs::write(dir.path().join("probe.csv"), data).unwrap();
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    assert_eq!(code, 3, "a poor fit exits with 3:\n{err}");
    assert!(err.contains("poor fit"), "{err}");
    for n in needles {
        assert!(err.contains(n), "stderr should say `{n}`:\n{err}");
    }
    assert!(err.contains("--accept-poor-fit"), "{err}");
    assert_eq!(
        std::fs::read(dir.path().join("out/report.json")).unwrap(),
        good,
        "the last good set stays"
    );
    let failed = report(&dir.path().join("out.failed"));
    let p = &failed["poor_fit"];
    assert_eq!(p["accepted"], false, "{p}");
    // The residuals are hundreds of times the 0.5 mm default noise (measured: 628x to 1657x).
    assert!(p["noise_ratio"].as_f64().unwrap() > 100.0, "{p}");
}

#[test]
fn angles_in_degrees_without_angle_unit_are_a_poor_fit_naming_degrees() {
    let (head, rows) = example_rows();
    let deg: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            std::iter::once(r[0].clone())
                .chain(r[1..].iter().map(|v| {
                    let v: f64 = v.parse().unwrap();
                    v.to_degrees().to_string()
                }))
                .collect()
        })
        .collect();
    assert_poor_fit(
        &csv_of(&head, &deg),
        &[
            "angles that look like degrees",
            "`angle_unit: deg`",
            "read as degrees, the probe points of the nominal model come together",
        ],
    );
}

#[test]
fn two_series_sharing_a_label_are_a_poor_fit_naming_the_series() {
    let (head, mut rows) = example_rows();
    for r in &mut rows {
        if r[0] == "p1" {
            r[0] = "p0".into();
        }
    }
    assert_poor_fit(
        &csv_of(&head, &rows),
        &[
            "series labels shared by two fixed points: `points/p0` (21 + 21 poses",
            "give each fixed point its own label",
        ],
    );
}

#[test]
fn swapped_joint_columns_are_a_poor_fit_naming_the_columns() {
    let (head, mut rows) = example_rows();
    for r in &mut rows {
        r.swap(3, 4);
    }
    assert_poor_fit(
        &csv_of(&head, &rows),
        &["swapped joint columns: with `elbow_joint` and `wrist_1_joint` exchanged"],
    );
}

/// Runs the example data on the UR10e table changed by `edit` (line by line).
fn run_on_table(edit: impl Fn(&str) -> String) -> (i32, String, tempfile::TempDir) {
    let (head, rows) = example_rows();
    let (dir, cfg) = fixture(GOOD, &csv_of(&head, &rows));
    let table = std::fs::read_to_string(dir.path().join("ur10e.dh.yaml")).unwrap();
    let changed: Vec<String> = table.lines().map(&edit).collect();
    assert_ne!(
        changed.join("\n"),
        table.trim_end(),
        "the edit changes the table"
    );
    std::fs::write(dir.path().join("ur10e.dh.yaml"), changed.join("\n")).unwrap();
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    (code, err, dir)
}

#[test]
fn a_wrong_robot_is_a_poor_fit_naming_the_robot_model() {
    // wrist_1's alpha +90 deg -> -90 deg: another arm, a poor fit (measured 364x the noise)
    // that no data check explains.
    let (code, err, dir) = run_on_table(|l| {
        if l.contains("wrist_1_joint") {
            l.replace("alpha: 90,", "alpha: -90,")
        } else {
            l.to_string()
        }
    });
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("poor fit"), "{err}");
    assert!(
        err.contains("none of the data checks") && err.contains("the robot model is wrong"),
        "{err}"
    );
    assert!(!dir.path().join("out").exists(), "nothing published");
}

#[test]
fn joint_zeros_half_a_radian_off_are_refused_naming_the_joints_and_the_zero_conventions() {
    // elbow and wrist 2 zeros 0.5 rad (28.65 deg) off in the table
    let (code, err, dir) = run_on_table(|l| {
        if l.contains("elbow_joint") || l.contains("wrist_2_joint") {
            l.replace("theta: 0,", "theta: 28.6479,")
        } else {
            l.to_string()
        }
    });
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("Not a calibration to use"), "{err}");
    assert!(
        err.contains("The joint zeros of `elbow_joint` (-28.6")
            && err.contains("`wrist_2_joint` (-28.6"),
        "{err}"
    );
    assert!(err.contains("check the joint zero conventions"), "{err}");
    assert!(!dir.path().join("out").exists(), "nothing published");
}

#[test]
fn a_table_with_the_wrong_sign_everywhere_is_refused_pointing_at_the_table_signs() {
    // every `a` with the opposite sign
    let (code, err, dir) = run_on_table(|l| l.replace("a: -", "a: "));
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("Not a calibration to use"), "{err}");
    assert!(
        err.contains("check the robot table")
            && err.contains("the signs of the DH `a`, `d`, `alpha`"),
        "{err}"
    );
    assert!(!dir.path().join("out").exists(), "nothing published");
}

#[test]
fn accept_poor_fit_publishes_it_marked_in_report_json_and_md() {
    let (head, mut rows) = example_rows();
    for r in &mut rows {
        r.swap(3, 4);
    }
    let (dir, cfg) = fixture(GOOD, &csv_of(&head, &rows));
    let (code, _, err) = kincal(&[
        "calibrate",
        "--quiet",
        "--accept-poor-fit",
        cfg.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("poor fit") && err.contains("published: --accept-poor-fit"),
        "{err}"
    );
    let out = dir.path().join("out");
    assert!(out.join("calibrated.dh.yaml").exists());
    let r = report(&out);
    assert_eq!(r["poor_fit"]["accepted"], true, "{}", r["poor_fit"]);
    assert!(r["poor_fit"]["chi2"].as_f64().unwrap() > r["poor_fit"]["limit"].as_f64().unwrap());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("**Poor fit (published with `--accept-poor-fit`):**"),
        "{md}"
    );
    assert!(!dir.path().join("out.failed").exists());
}

#[test]
fn a_good_fit_has_no_poor_fit_mark() {
    let (head, rows) = example_rows();
    let (dir, cfg) = fixture(GOOD, &csv_of(&head, &rows));
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(!err.contains("poor fit"), "{err}");
    assert!(report(&dir.path().join("out"))["poor_fit"].is_null());
}

#[test]
fn near_duplicate_series_labels_are_warned_about_by_name() {
    // half of p0 written `P0` (case only): two series of one fixed point
    let (head, mut rows) = example_rows();
    let mut n = 0;
    for r in &mut rows {
        if r[0] == "p0" {
            n += 1;
            if n % 2 == 0 {
                r[0] = "P0".into();
            }
        }
    }
    let (_dir, cfg) = fixture(GOOD, &csv_of(&head, &rows));
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("series labels `p0` and `P0` differ only by case or surrounding spaces"),
        "{err}"
    );
}

#[test]
fn data_wholly_outside_the_joint_limits_is_said_loudly_with_counts() {
    // every row's wrist_3 moved by 2 turns: beyond the UR10e's +-360 deg limits, the same
    // kinematics (exit 0: limits are planning limits)
    let (head, mut rows) = example_rows();
    for r in &mut rows {
        let v: f64 = r[6].parse().unwrap();
        r[6] = (v + if v > 0.0 { 4.0 } else { -4.0 } * std::f64::consts::PI).to_string();
    }
    let (_dir, cfg) = fixture(GOOD, &csv_of(&head, &rows));
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("ALL 63 rows lie outside the model's joint limits"),
        "{err}"
    );
    assert!(
        err.contains("63 of 63 readings of joint `wrist_3_joint`"),
        "{err}"
    );
}

/// `calibrate` of `config` on the example data: exit code and stderr; nothing may be written.
fn refused(config: &str) -> (i32, String) {
    let (head, rows) = example_rows();
    let (dir, cfg) = fixture(config, &csv_of(&head, &rows));
    let t = std::time::Instant::now();
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    assert!(
        t.elapsed() < std::time::Duration::from_secs(5),
        "refused at once: {:?}",
        t.elapsed()
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(!dir.path().join("out").exists(), "nothing written: {err}");
    assert!(
        !dir.path().join("out.failed").exists(),
        "nothing written: {err}"
    );
    (code, err)
}

#[test]
fn yaml_type_errors_name_the_key_and_line() {
    let (code, err) = refused(&GOOD.replace("model: dh", "model: 3"));
    assert_eq!(code, 1);
    assert!(
        err.contains("model (line 2): invalid type: integer `3`, expected a string"),
        "{err}"
    );
    let (code, err) = refused(&format!("units: {{length: 1}}\n{GOOD}"));
    assert_eq!(code, 1);
    assert!(
        err.contains("units.length (line 1): invalid type: integer `1`, expected a string"),
        "{err}"
    );
}

#[test]
fn zero_max_iterations_is_refused_by_key_not_reported_as_not_converged() {
    let (code, err) = refused(&format!("{GOOD}solver: {{max_iterations: 0}}\n"));
    assert_eq!(code, 1);
    assert!(
        err.contains("solver.max_iterations: must be at least 1"),
        "{err}"
    );
    assert!(!err.contains("converge"), "{err}");
}

#[test]
fn numbers_that_cannot_be_meant_are_refused_by_key_before_any_loop() {
    // ran past 10 s before (issue 23)
    let rule = |r: &str| GOOD.replace("status: identify}", &format!("status: identify}}\n  - {r}"));
    let (code, err) = refused(&rule("{match: elbow_joint.a, status: fixed, value: 1e300}"));
    assert_eq!(code, 1);
    assert!(
        err.contains(
            "parameters[1]: value: cannot be meant for `elbow_joint.a`: 1e300 m is beyond 1000 m"
        ),
        "{err}"
    );
    let (code, err) = refused(&rule("{match: elbow_joint.alpha, bounds: [-1e9, 1e9]}"));
    assert_eq!(code, 1);
    assert!(
        err.contains("parameters[1]: bounds: cannot be meant for `elbow_joint.alpha`: -1e9 rad is beyond 1000 rad"),
        "{err}"
    );
    let (code, err) = refused(&rule("{match: tool.z, prior: {sigma: 1e200}}"));
    assert_eq!(code, 1);
    assert!(
        err.contains("parameters[1]: prior.sigma: cannot be meant for `tool.z`"),
        "{err}"
    );
}

#[test]
fn bounds_that_exclude_the_start_value_are_refused_by_key() {
    // was "the data cannot determine the TCP" (the start clamped into the bounds)
    let cfg = GOOD.replace(
        "status: identify}",
        "status: identify}\n  - {match: elbow_joint.a, bounds: [1, 2]}",
    );
    let (code, err) = refused(&cfg);
    assert_eq!(code, 1);
    assert!(
        err.contains(
            "parameters[1]: bounds: [1, 2] excludes the start value -0.5715 of `elbow_joint.a`"
        ),
        "{err}"
    );
    assert!(!err.contains("cannot determine the TCP"), "{err}");
}

#[test]
fn a_scale_length_with_nominal_zero_is_refused_by_key() {
    let (code, err) = refused(&format!(
        "{GOOD}identifiability: {{scale_length: shoulder_pan_joint.a}}\n"
    ));
    assert_eq!(code, 1);
    assert!(
        err.contains("identifiability.scale_length: `shoulder_pan_joint.a` has no component along a uniform scaling")
            && err.contains("nominal length 0 m"),
        "{err}"
    );
}

#[test]
fn an_output_dir_holding_a_directory_named_report_json_is_refused_before_the_solve() {
    let (head, rows) = example_rows();
    let (dir, cfg) = fixture(GOOD, &csv_of(&head, &rows));
    let out = dir.path().join("out");
    std::fs::create_dir_all(out.join("report.json")).unwrap();
    std::fs::write(out.join("report.json/mine.txt"), b"keep me").unwrap();
    let (code, stdout, err) = kincal(&["calibrate", cfg.to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("holds 1 entry kincal did not write (report.json/ (not a file))"),
        "{err}"
    );
    // before the solve: no identifiability table, no cost line, no `.failed` set
    assert!(
        !stdout.contains("identifiability:") && !stdout.contains("J:"),
        "{stdout}"
    );
    assert!(!dir.path().join("out.failed").exists());
    assert_eq!(
        std::fs::read(out.join("report.json/mine.txt")).unwrap(),
        b"keep me"
    );
}

#[cfg(unix)]
fn mkfifo(path: &Path) {
    let ok = Command::new("mkfifo").arg(path).status().unwrap().success();
    assert!(ok, "mkfifo {}", path.display());
}

#[cfg(unix)]
#[test]
fn non_regular_data_files_are_refused_at_once_naming_the_file() {
    let (head, rows) = example_rows();
    let (dir, _) = fixture(GOOD, &csv_of(&head, &rows));
    let d = dir.path();
    mkfifo(&d.join("pipe.csv"));
    mkfifo(&d.join("pipe.mcap"));
    mkfifo(&d.join("pipe_series.csv"));
    let cases = [
        ("file: pipe.csv", "pipe.csv", "a FIFO"),
        ("file: pipe.mcap", "pipe.mcap", "a FIFO"),
        (
            "series: [{name: p0, file: pipe_series.csv}]",
            "pipe_series.csv",
            "a FIFO",
        ),
        ("file: /dev/zero", "/dev/zero", "a device file"),
    ];
    for (source, file, kind) in cases {
        let cfg = GOOD.replace("file: probe.csv", source);
        let path = d.join("fifo.yaml");
        std::fs::write(&path, cfg).unwrap();
        let t = std::time::Instant::now();
        let (code, _, err) = kincal(&["calibrate", "--quiet", path.to_str().unwrap()]);
        assert!(
            t.elapsed() < std::time::Duration::from_secs(5),
            "{source}: blocked"
        );
        assert_eq!(code, 1, "{source}: {err}");
        assert!(
            err.contains(file)
                && err.contains(&format!("is {kind}"))
                && err.contains("not a regular file"),
            "{source}: {err}"
        );
        assert!(!d.join("out").exists());
    }
    // a run config that is a FIFO, too
    mkfifo(&d.join("cfg.yaml"));
    let (code, _, err) = kincal(&["calibrate", d.join("cfg.yaml").to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("cfg.yaml") && err.contains("a FIFO"), "{err}");
}

#[test]
fn a_urdf_joint_with_lower_above_upper_is_refused_naming_joint_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let urdf = std::fs::read_to_string(Path::new(ROOT).join("robots/ur10e.urdf")).unwrap();
    // the elbow's limits swapped
    let bad: Vec<String> = urdf
        .lines()
        .map(|l| {
            l.replace(
                "lower=\"-3.141592653589793\" upper=\"3.141592653589793\"",
                "lower=\"1\" upper=\"-1\"",
            )
        })
        .collect();
    let line = bad.iter().position(|l| l.contains("lower=\"1\"")).unwrap() + 1;
    std::fs::write(dir.path().join("robot.urdf"), bad.join("\n")).unwrap();
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        GOOD.replace(
            "robot: {dh: ur10e.dh.yaml}\nmodel: dh",
            "robot: {urdf: robot.urdf}",
        ),
    )
    .unwrap();
    let (code, _, err) = kincal(&["calibrate", cfg.to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("robot.urdf")
            && err.contains("elbow_joint")
            && err.contains("lower (1) is greater than upper (-1)"),
        "{err}"
    );
    // the line of the <joint> element (its <limit> is 5 lines below)
    assert!(
        err.contains(&format!("joint 'elbow_joint' (line {})", line - 5)),
        "line {line}: {err}"
    );
    assert!(!dir.path().join("out").exists());
}

#[test]
fn dh_limits_with_lower_above_upper_are_refused_naming_joint_file_and_line() {
    let (code, err, dir) = run_on_table(|l| {
        if l.contains("wrist_1_joint") {
            l.replace("lower: -360, upper: 360", "lower: 360, upper: -360")
        } else {
            l.to_string()
        }
    });
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains(
            "ur10e.dh.yaml: joints[3].lower (joint `wrist_1_joint`, line 11): lower (360) is greater than upper (-360)"
        ),
        "{err}"
    );
    assert!(!dir.path().join("out").exists());
}

#[test]
fn a_zero_length_chain_is_refused() {
    let (code, err, dir) = run_on_table(|l| {
        let mut l = l.to_string();
        for v in ["180.7", "-612.7", "-571.5", "174.1", "119.8", "116.5"] {
            l = l.replace(&format!(": {v},"), ": 0,");
        }
        l
    });
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains(
            "every link length is zero (a zero-length chain: all 6 joints turn about one point"
        ),
        "{err}"
    );
    assert!(!dir.path().join("out").exists());
}

#[test]
fn skip_invalid_with_every_row_invalid_is_named_as_such() {
    let (head, rows) = example_rows();
    let bad: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            let mut r = r.clone();
            r[3] = "nan".into();
            r
        })
        .collect();
    let cfg = GOOD.replace("file: probe.csv}", "file: probe.csv, skip_invalid: true}");
    let (dir, path) = fixture(&cfg, &csv_of(&head, &bad));
    let (code, _, err) = kincal(&["calibrate", "--quiet", path.to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("all 63 data row(s) are invalid and were skipped"),
        "{err}"
    );
    assert!(!err.contains("cannot determine the TCP"), "{err}");
    assert!(!dir.path().join("out").exists());
}

#[test]
#[cfg_attr(
    not(kincal_shared_ros2),
    ignore = "needs ../shared/data/ros2 beside the project"
)]
fn a_cluster_distance_that_merges_every_dwell_is_named_as_such() {
    let mcap = Path::new(ROOT).join("../shared/data/ros2/ur10e-probe-session.mcap");
    assert!(mcap.exists(), "{} is absent", mcap.display());
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        Path::new(ROOT).join("robots/ur10e.dh.yaml"),
        dir.path().join("ur10e.dh.yaml"),
    )
    .unwrap();
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: ur10e.dh.yaml}}\nmodel: dh\nunits: {{length: mm, angle: deg}}\ntool: {{xyz: [0, 0, 150], init: pivot}}\nmeasurements:\n  - {{name: session, file: {}, cluster_distance: 5}}\noutput: {{dir: out}}\n",
            mcap.display()
        ),
    )
    .unwrap();
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("measurements[0].cluster_distance: 5 m puts all 36 dwells into one series"),
        "{err}"
    );
    assert!(!err.contains("cannot determine the TCP"), "{err}");
    assert!(!dir.path().join("out").exists());
}

#[test]
fn check_says_a_trial_fit_is_a_poor_fit_with_its_cause() {
    let (head, mut rows) = example_rows();
    for r in &mut rows {
        r.swap(3, 4);
    }
    let (dir, cfg) = fixture(GOOD, &csv_of(&head, &rows));
    let (code, stdout, err) = kincal(&["check", cfg.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        stdout.contains("warning: poor fit:")
            && stdout.contains("with `elbow_joint` and `wrist_1_joint` exchanged"),
        "{stdout}"
    );
    assert!(!dir.path().join("out").exists());
}

/// The example config with the measured points' noise and two `distance` bars between p0 and
/// p1 (`noise:` 0.01 mm), the second `extra` m longer than the true distance.
fn two_bars(extra: f64) -> String {
    let truth: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(ROOT).join("configs/data/ur10e-probe.truth.json"))
            .unwrap(),
    )
    .unwrap();
    let p = |i: usize| -> Vec<f64> {
        (0..3)
            .map(|c| truth["points"][i][c].as_f64().unwrap())
            .collect()
    };
    let (a, b) = (p(0), p(1));
    let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    GOOD.replace("file: probe.csv}", "file: probe.csv, noise: 0.0001}")
        .replace("tool: {init: pivot}", "tool: {init: pivot}\nidentifiability: {weak: estimate}")
        .replace(
            "output:",
            &format!(
                "  - {{name: bar1, type: distance, between: [points/p0, points/p1], length: {d}, noise: 0.00001}}\n  - {{name: bar2, type: distance, between: [points/p0, points/p1], length: {}, noise: 0.00001}}\noutput:",
                d + extra
            ),
        )
}

#[test]
fn the_chi_square_takes_every_measurement_with_a_known_noise() {
    // two bars 5 mm apart at 0.01 mm noise cannot both fit: poor fit over points and bars
    let (head, rows) = example_rows();
    let (dir, cfg) = fixture(&two_bars(0.005), &csv_of(&head, &rows));
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("the noise of the measurements (`points`, `bar1`, `bar2`;"),
        "{err}"
    );
    assert!(!dir.path().join("out").exists());
    // consistent bars (0.01 mm apart): a calibration
    let (dir, cfg) = fixture(&two_bars(0.00001), &csv_of(&head, &rows));
    let (code, _, err) = kincal(&["calibrate", "--quiet", cfg.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        report(&dir.path().join("out"))["poor_fit"].is_null(),
        "{err}"
    );
}
