//! Cross-validation (`kincal cross-validate`): folds, sweeps, and the real-data check that the
//! selected prior beats no prior on left-out placements (MUKCa panda_2, ignored when absent).

use kincal::calibrate::{self, evaluate_set};
use kincal::crossval::{self, Split, Sweep};
use std::path::{Path, PathBuf};

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/mukca")
}

/// All placements of panda_2, each a probe-point measurement with its 50 mm distance.
fn panda2_config(dir: &Path, skip: Option<&str>) -> PathBuf {
    let d = shared();
    let mut pls: Vec<String> = std::fs::read_dir(d.join("panda_2"))
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    pls.sort();
    let d = d.display();
    let mut s = format!(
        "robot: {{urdf: {d}/urdf/panda.urdf, base: panda_link0, tip: ball_link}}\ntool: {{xyz: [0, 0, 0]}}\nmeasurements:\n"
    );
    for p in pls.iter().filter(|p| Some(p.as_str()) != skip) {
        s.push_str(&format!(
            "  - name: {p}\n    type: probe-point\n    series:\n      - {{name: hole_0, file: {d}/panda_2/{p}/hole_0.csv}}\n      - {{name: hole_1, file: {d}/panda_2/{p}/hole_1.csv}}\n  - {{name: {p}_bar, type: distance, between: [{p}/hole_0, {p}/hole_1], length: 0.050}}\n"
        ));
    }
    if let Some(p) = skip {
        s.push_str(&format!(
            "evaluate:\n  - name: {p}\n    series:\n      - {{name: hole_0, file: {d}/panda_2/{p}/hole_0.csv}}\n      - {{name: hole_1, file: {d}/panda_2/{p}/hole_1.csv}}\n    length: 0.050\n"
        ));
    }
    let path = dir.join(format!("panda2-{}.yaml", skip.unwrap_or("all")));
    std::fs::write(&path, s).unwrap();
    path
}

#[test]
fn split_and_sweep_arguments_parse_or_say_why() {
    assert_eq!("measurement".parse::<Split>(), Ok(Split::Measurement));
    assert_eq!("folds=3".parse::<Split>(), Ok(Split::Folds(3)));
    assert!("folds=1".parse::<Split>().is_err());
    let s: Sweep = "prior.sigma=0,0.5,2".parse().unwrap();
    assert_eq!(s.key, "prior.scale");
    assert_eq!(s.values, vec![0.0, 0.5, 2.0]);
    let e = "priors=1".parse::<Sweep>().unwrap_err().to_string();
    assert!(e.contains("unknown key `priors`"), "{e}");
    assert!("prior.scale=a".parse::<Sweep>().is_err());
}

#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn leave_one_placement_out_selects_a_prior_that_beats_no_prior() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = panda2_config(dir.path(), None);
    let sweep: Sweep = "prior.scale=0,0.5,1,2".parse().unwrap();
    let cv = crossval::run(&cfg, Split::Measurement, Some(&sweep)).unwrap();
    assert_eq!(cv.settings.len(), 4);
    for s in &cv.settings {
        assert_eq!(s.folds.len(), 9, "{}", s.setting);
        for f in &s.folds {
            assert!(
                f.status.starts_with("converged"),
                "{} {}",
                s.setting,
                f.left_out
            );
            assert!(f.calibrated.consistency < f.nominal.consistency);
        }
        eprintln!(
            "{}: geometric mean {:.4} mm, worst distance error {:.4} mm",
            s.setting,
            s.consistency_gmean * 1e3,
            s.distance_error_max.unwrap() * 1e3
        );
    }
    let none = cv.settings[0].consistency_gmean;
    let best = &cv.settings[cv.best];
    assert!(best.value > 0.0, "a prior is selected: {}", best.setting);
    assert!(
        best.consistency_gmean < none,
        "{} vs no prior {none}",
        best.consistency_gmean
    );
    // Independent check of one fold: the same training set run directly.
    let left = &best.folds[3];
    let direct = panda2_config(dir.path(), Some(&left.left_out));
    let text = std::fs::read_to_string(&direct).unwrap()
        + &format!(
            "identifiability: {{priors: tolerance, prior_scale: {}}}\n",
            best.value
        );
    std::fs::write(&direct, text).unwrap();
    let run = calibrate::prepare(&direct, None).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let nk = run.problem.n_kin();
    let m = evaluate_set(&run.problem.model, &out.x[..nk], &run.evaluate[0]);
    assert!(
        (m.consistency - left.calibrated.consistency).abs() < 1e-12,
        "{m:?} vs {:?}",
        left.calibrated
    );
    // The table names the best setting.
    assert!(crossval::table(&cv).contains(&format!("best: {}", best.setting)));
}

/// A directory with the shipped UR10e probe data split into headerless per-series files
/// `p0.csv`, `p1.csv`, `p2.csv` (joint order of the model), and the DH table.
fn ur10e_series_dir() -> tempfile::TempDir {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root.join("configs/data/ur10e-probe.csv")).unwrap();
    let mut files: Vec<(String, String)> = Vec::new();
    for l in text.lines().skip(1).filter(|l| !l.trim().is_empty()) {
        let (s, rest) = l.split_once(',').unwrap();
        match files.iter_mut().find(|(n, _)| n == s) {
            Some((_, t)) => t.push_str(&format!("{rest}\n")),
            None => files.push((s.to_string(), format!("{rest}\n"))),
        }
    }
    for (n, t) in files {
        std::fs::write(dir.path().join(format!("{n}.csv")), t).unwrap();
    }
    std::fs::copy(
        root.join("robots/ur10e.dh.yaml"),
        dir.path().join("robot.dh.yaml"),
    )
    .unwrap();
    dir
}

/// `kincal cross-validate CFG --by BY --out DIR/cv` with the config text `measurements`:
/// exit code, stdout, stderr.
fn cross_validate(dir: &Path, measurements: &str, by: &str) -> (Option<i32>, String, String) {
    let cfg = dir.join("cv.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: robot.dh.yaml}}\nunits: {{length: mm, angle: deg}}\ntool: {{init: pivot}}\nmeasurements:\n{measurements}"
        ),
    )
    .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
        .arg("cross-validate")
        .arg(&cfg)
        .args(["--by", by, "--out"])
        .arg(dir.join("cv"))
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Regression (issue 23): a cross-validation with nothing to leave out printed a geometric
/// mean of 1000.0000 mm (the mean over no folds), exit 0; one series reported "at least one
/// measurement is needed"; the fold errors never said `--by`. Each is refused, non-zero, with
/// the reason and the `--by` choices, and nothing is written.
#[test]
fn cross_validation_with_nothing_to_leave_out_is_refused_naming_by() {
    let dir = ur10e_series_dir();
    std::fs::write(
        dir.path().join("tracker.csv"),
        "shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint,x,y,z\n0,0,0,0,0,0,1,2,3\n",
    )
    .unwrap();
    let one_series = "  - {name: a, type: probe-point, series: [{name: p0, file: p0.csv}]}\n";
    let two_series = "  - {name: a, type: probe-point, series: [{name: p0, file: p0.csv}, {name: p1, file: p1.csv}]}\n";
    let cases = [
        (
            "  - {name: t, type: tracker, file: tracker.csv}\n",
            "series",
            "nothing to leave out (the config has 0 probe-point measurements, none with series)",
        ),
        (
            one_series,
            "series",
            "`a/p0` is the only probe series: leaving it out leaves nothing to fit; needs at least 2 series",
        ),
        (
            two_series,
            "measurement",
            "cross-validate --by measurement: needs at least 2 probe-point measurements (the config has 1)",
        ),
        (
            two_series,
            "folds=3",
            "cross-validate --by folds=3: needs at least 3 probe-point measurements (the config has 1)",
        ),
    ];
    for (m, by, expect) in cases {
        let (code, out, err) = cross_validate(dir.path(), m, by);
        assert_eq!(code, Some(1), "--by {by}: {out}\n{err}");
        assert!(!out.contains("geometric mean"), "{out}");
        assert!(
            err.contains(expect)
                && err.contains("cv.yaml")
                && err.contains("--by measurement")
                && err.contains("--by series")
                && err.contains("--by folds=K"),
            "--by {by}: {err}"
        );
        assert!(!dir.path().join("cv").exists(), "nothing written");
    }
    // a fold whose refit fails names the fold and the split
    std::fs::write(dir.path().join("bad.csv"), "0,0,0,0,0,0\nnan,0,0,0,0,0\n").unwrap();
    let m = "  - {name: a, type: probe-point, series: [{name: p0, file: p0.csv}, {name: p1, file: p1.csv}]}\n  - {name: b, type: probe-point, series: [{name: p2, file: p2.csv}, {name: x, file: bad.csv}]}\n";
    let (code, _, err) = cross_validate(dir.path(), m, "measurement");
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("cross-validate --by measurement: the fold leaving out `")
            && err.contains("bad.csv"),
        "{err}"
    );
    // and the split that works: --by series on two series, exit 0, two folds
    let (code, out, err) = cross_validate(dir.path(), two_series, "series");
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("a/p0") && out.contains("a/p1"), "{out}");
}
