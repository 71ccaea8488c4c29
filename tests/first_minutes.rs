//! What a new user sees first (issue 16): printed paths normalised, `--quiet` prints only
//! warnings and errors, a noise-free run says "to numerical zero", every number of the parameter
//! table carries its unit, the start value is named as such (not "nominal"), and the held-out
//! "nominal" figures come from the nominal model (with the run's TCP start where its file has none).

use kincal::calibrate::{self, evaluate_set};
use kincal::report;
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Run the binary in `cwd`; (success, stdout, stderr).
fn kincal(cwd: &Path, args: &[&str]) -> (bool, String, String) {
    crate::common::kincal_run(args, Some(cwd), &[]).split()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

/// A temporary copy of `configs/` and `robots/` to run the shipped example in.
fn project_copy() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for d in ["configs", "robots"] {
        copy_dir(&Path::new(ROOT).join(d), &dir.path().join(d));
    }
    dir
}

#[test]
fn printed_output_paths_are_normalised() {
    let dir = project_copy();
    let (ok, stdout, stderr) = kincal(dir.path(), &["calibrate", "configs/ur10e-fixed-point.yaml"]);
    assert!(ok, "{stderr}");
    // output.dir is `../out/ur10e-fixed-point`, relative to configs/
    assert!(
        stdout.contains("wrote out/ur10e-fixed-point/report.json"),
        "{stdout}"
    );
    assert!(!stdout.contains("/../"), "{stdout}");
    assert!(dir.path().join("out/ur10e-fixed-point/report.md").is_file());
    let (ok, stdout, _) = kincal(
        dir.path(),
        &[
            "--json",
            "calibrate",
            "configs/ur10e-fixed-point.yaml",
            "--out",
            "./configs/../out/j",
        ],
    );
    assert!(ok);
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["out_dir"], "out/j", "{v}");
}

#[test]
fn quiet_prints_only_warnings_and_errors() {
    let dir = project_copy();
    let p = dir.path();
    let (ok, stdout, stderr) = kincal(
        p,
        &["--quiet", "calibrate", "configs/ur10e-fixed-point.yaml"],
    );
    assert!(ok, "{stderr}");
    assert_eq!(stdout, "", "nothing but warnings and errors");
    // The shipped example has weak parameters: that warning is all that is printed.
    assert!(
        stderr.lines().all(|l| l.starts_with("warning: ")) && stderr.contains("weak parameter"),
        "{stderr}"
    );
    // URDF -> DH notes (parallel axes) are notes, not warnings
    let (ok, _, loud) = kincal(
        p,
        &[
            "convert",
            "robots/ur10e.urdf",
            "--to",
            "dh",
            "-o",
            "a.dh.yaml",
        ],
    );
    assert!(ok && loud.contains("parallel axes"), "{loud}");
    let (ok, stdout, stderr) = kincal(
        p,
        &[
            "--quiet",
            "convert",
            "robots/ur10e.urdf",
            "--to",
            "dh",
            "-o",
            "b.dh.yaml",
        ],
    );
    assert!(ok);
    assert_eq!((stdout.as_str(), stderr.as_str()), ("", ""));
    // a warning still shows: a data column that is not used
    let csv = std::fs::read_to_string(p.join("configs/data/ur10e-probe.csv")).unwrap();
    let extra: String = csv
        .lines()
        .enumerate()
        .map(|(i, l)| format!("{l},{}\n", if i == 0 { "operator" } else { "ab" }))
        .collect();
    std::fs::write(p.join("configs/data/ur10e-probe.csv"), extra).unwrap();
    let (ok, stdout, stderr) = kincal(
        p,
        &["--quiet", "calibrate", "configs/ur10e-fixed-point.yaml"],
    );
    assert!(ok, "{stderr}");
    assert_eq!(stdout, "");
    assert!(
        stderr.starts_with("warning: ") && stderr.contains("operator"),
        "{stderr}"
    );
}

#[test]
fn a_noise_free_run_goes_to_numerical_zero() {
    let dir = project_copy();
    let p = dir.path();
    let spec = std::fs::read_to_string(p.join("configs/sim/ur10e-paper.yaml"))
        .unwrap()
        .replace("pointing_noise: 0.08", "pointing_noise: 0");
    assert!(spec.contains("pointing_noise: 0\n"));
    std::fs::write(p.join("configs/sim/exact.yaml"), spec).unwrap();
    let (ok, _, stderr) = kincal(p, &["simulate", "configs/sim/exact.yaml", "--out", "sim"]);
    assert!(ok, "{stderr}");
    let (ok, stdout, stderr) = kincal(p, &["calibrate", "sim/config.yaml"]);
    assert!(ok, "{stderr}");
    let j = stdout.lines().find(|l| l.starts_with("J: ")).unwrap();
    assert!(j.contains("(to numerical zero)"), "{j}");
    assert!(!j.contains("x lower"), "{j}");
    let md = std::fs::read_to_string(p.join("sim/out/report.md")).unwrap();
    assert!(md.contains("(to numerical zero)"), "{md}");
}

#[test]
fn cost_summary_says_how_much_lower_sensibly() {
    assert_eq!(
        report::cost_summary(4.0e-4, 2.0e-5),
        "400.000000 mm^2 -> 20.000000 mm^2 (20.0x lower)"
    );
    assert!(report::cost_summary(4.0e-4, 1.4e-18).ends_with("(to numerical zero)"));
    assert!(report::cost_summary(1.0e-30, 1.0e-31).ends_with("(to numerical zero)"));
    assert!(report::cost_summary(1.0e-6, 2.0e-6).ends_with("(2.0x higher)"));
    // tiny values are not printed as 0.000000
    assert!(report::cost_summary(4.0e-4, 1.0e-15).contains("-> 1.000e-9 mm^2"));
}

/// The shipped example with a held-out set (the training series again, as MUKCa's protocol
/// does for the training placement) in a temp dir.
fn example_with_heldout() -> (tempfile::TempDir, PathBuf) {
    let dir = project_copy();
    let cfg = std::fs::read_to_string(dir.path().join("configs/ur10e-fixed-point.yaml")).unwrap()
        + "evaluate:\n  - {name: again, file: data/ur10e-probe.csv}\n";
    let path = dir.path().join("configs/heldout.yaml");
    std::fs::write(&path, cfg).unwrap();
    (dir, path)
}

#[test]
fn the_report_names_nominal_and_start_and_gives_units() {
    let (dir, cfg) = example_with_heldout();
    let run = calibrate::prepare(&cfg, Some(&dir.path().join("out"))).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let rep = report::build(&run, &out);
    // robots/ur10e.dh.yaml has no TCP: the nominal is 0, the pivot start is ~150 mm
    let z = rep.parameters.iter().find(|p| p.name == "tool.z").unwrap();
    assert_eq!(z.nominal, 0.0);
    assert!((z.start - 0.150).abs() < 0.005, "{z:?}");
    assert_eq!(z.start, out.x0[run.problem.params.index("tool.z").unwrap()]);
    let a = rep
        .parameters
        .iter()
        .find(|p| p.name == "elbow_joint.a")
        .unwrap();
    assert_eq!((a.nominal, a.start), (-0.5715, -0.5715));
    let (head, rows) = report::parameter_table(&rep);
    assert_eq!(
        head,
        [
            "parameter",
            "nominal",
            "start",
            "estimate",
            "change",
            "std",
            "status"
        ]
    );
    for (row, p) in rows.iter().zip(&rep.parameters) {
        let unit = if p.unit == "m" { " mm" } else { " deg" };
        for (c, cell) in row.iter().enumerate().take(6).skip(1) {
            let blank = (c == 2 && p.start == p.nominal) || (c == 5 && p.std.is_none());
            assert!(
                if blank {
                    cell.is_empty() || cell == "-"
                } else {
                    cell.ends_with(unit)
                },
                "{}: column {} is `{cell}`",
                p.name,
                head[c]
            );
        }
    }
    let zrow = &rows[rep
        .parameters
        .iter()
        .position(|p| p.name == "tool.z")
        .unwrap()];
    let change: f64 = zrow[4].trim_end_matches(" mm").parse().unwrap();
    assert!(
        (change - (z.estimate - z.start) * 1e3).abs() < 1e-4,
        "{zrow:?}"
    );
    let md = report::markdown(&rep);
    assert!(md.contains("| parameter | nominal | start | estimate | change | std |"));
    assert!(md.contains("| tool.z | 0.0000 mm | 149."), "{md}");
    // held-out "nominal" is the nominal model; the file has no TCP, so it gets the run's TCP
    // start (issue 23: the flange is no baseline), and the start is reported beside it
    let e = &rep.evaluation[0];
    let set = &run.evaluate[0];
    let nk = run.problem.n_kin();
    let mut plain = run.problem.model.params.nominals();
    for &i in &run.problem.model.tool_params {
        plain[i] = out.x0[i];
    }
    assert_eq!(e.nominal, evaluate_set(&run.problem.model, &plain, set));
    assert_eq!(
        e.start,
        evaluate_set(&run.problem.model, &out.x0[..nk], set)
    );
    // the flange point of the nominal model circles each fixed point; the pivot TCP does not
    let flange = evaluate_set(
        &run.problem.model,
        &run.problem.model.params.nominals(),
        set,
    );
    assert!(
        flange.consistency > 0.05 && e.nominal.consistency < 0.002 && e.start.consistency < 0.002,
        "{e:?} {flange:?}"
    );
    assert!(e.calibrated.consistency < e.start.consistency, "{e:?}");
    let json = serde_json::to_value(&rep).unwrap();
    assert!(json["evaluation"][0]["start"]["consistency"].is_number());
    assert!(json["parameters"][0]["start"].is_number());
}

#[test]
fn an_error_names_its_cause_once() {
    let dir = project_copy();
    let (ok, stdout, stderr) = kincal(dir.path(), &["check", "configs/missing.yaml"]);
    assert!(!ok);
    assert_eq!(stdout, "");
    assert!(
        stderr.starts_with("error: configs/missing.yaml: cannot read"),
        "{stderr}"
    );
    assert_eq!(
        stderr.matches("(os error").count(),
        1,
        "cause repeated: {stderr}"
    );
}
