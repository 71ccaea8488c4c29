//! `kincal score`: robot files scored side by side on a config's fixed-point data; the numbers
//! equal an independent computation (hand-written standard DH forward kinematics).

use kincal::model::DhModel;
use kincal::score;
use kincal::validate::ModelSpec;
use nalgebra::{Matrix4, Vector4};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Standard DH (seed eq. 2) by 4x4 matrices, independent of kincal's kinematics.
fn tool_point(dh: &DhModel, q: &[f64], tcp: [f64; 3]) -> [f64; 3] {
    let mut t = Matrix4::<f64>::identity();
    for (row, &qi) in dh.rows.iter().zip(q) {
        let th = row.theta + qi;
        let (ct, st) = (th.cos(), th.sin());
        let (ca, sa) = (row.alpha.cos(), row.alpha.sin());
        let a = Matrix4::new(
            ct,
            -st * ca,
            st * sa,
            row.a * ct, //
            st,
            ct * ca,
            -ct * sa,
            row.a * st, //
            0.0,
            sa,
            ca,
            row.d, //
            0.0,
            0.0,
            0.0,
            1.0,
        );
        t *= a;
    }
    let p = t * Vector4::new(tcp[0], tcp[1], tcp[2], 1.0);
    [p.x, p.y, p.z]
}

fn consistency(points: &[Vec<[f64; 3]>]) -> f64 {
    let mut sum = 0.0;
    let mut n = 0;
    for s in points {
        let m = s.len() as f64;
        let mean: Vec<f64> = (0..3)
            .map(|c| s.iter().map(|p| p[c]).sum::<f64>() / m)
            .collect();
        for p in s {
            sum += ((p[0] - mean[0]).powi(2) + (p[1] - mean[1]).powi(2) + (p[2] - mean[2]).powi(2))
                .sqrt();
            n += 1;
        }
    }
    sum / n as f64
}

#[test]
fn score_equals_an_independent_dh_computation() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("score.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {r}/robots/ur10e.dh.yaml}}\nunits: {{length: mm, angle: deg}}\ntool: {{xyz: [2, -3, 150]}}\nmeasurements:\n  - {{name: points, type: probe-point, file: {r}/configs/data/ur10e-probe.csv}}\n",
            r = root().display()
        ),
    )
    .unwrap();
    let files = [
        ("nominal", root().join("robots/ur10e.dh.yaml")),
        (
            "truth",
            root().join("configs/sim/ur10e-paper-identified.dh.yaml"),
        ),
    ];
    let specs: Vec<ModelSpec> = files
        .iter()
        .map(|(n, p)| format!("{n}={}", p.display()).parse().unwrap())
        .collect();
    let s = score::run(&cfg, &specs).unwrap();
    assert_eq!(s.models, vec!["nominal", "truth"]);
    assert_eq!(s.sets, vec!["points"]);
    // Independent: read the CSV by hand, group by series, hand-written DH.
    let text = std::fs::read_to_string(root().join("configs/data/ur10e-probe.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let mut series: Vec<(String, Vec<Vec<f64>>)> = Vec::new();
    for l in lines.filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = l.split(',').collect();
        let label = f[header.iter().position(|h| *h == "series").unwrap()].to_string();
        let q: Vec<f64> = [
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint",
        ]
        .iter()
        .map(|j| {
            f[header.iter().position(|h| h == j).unwrap()]
                .parse()
                .unwrap()
        })
        .collect();
        match series.iter_mut().find(|(n, _)| *n == label) {
            Some((_, v)) => v.push(q),
            None => series.push((label, vec![q])),
        }
    }
    for (name, path) in &files {
        let dh = DhModel::load(Path::new(path)).unwrap();
        let pts: Vec<Vec<[f64; 3]>> = series
            .iter()
            .map(|(_, qs)| {
                qs.iter()
                    .map(|q| tool_point(&dh, q, [0.002, -0.003, 0.15]))
                    .collect()
            })
            .collect();
        let expect = consistency(&pts);
        let row = s.rows.iter().find(|r| r.model == *name).unwrap();
        assert!(
            (row.metrics.consistency - expect).abs() < 1e-9,
            "{name}: {} vs {expect}",
            row.metrics.consistency
        );
        assert_eq!(row.poses, 63);
    }
    // The truth scores far better than the datasheet model on data simulated from it.
    let c = |m: &str| {
        s.rows
            .iter()
            .find(|r| r.model == m)
            .unwrap()
            .metrics
            .consistency
    };
    assert!(
        c("truth") * 3.0 < c("nominal"),
        "{} vs {}",
        c("truth"),
        c("nominal")
    );
    assert!(score::table(&s).contains("truth"));
}

#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn nominal_kincal_and_a_third_model_side_by_side_on_panda_data() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = root().join("configs/mukca-panda1-front.yaml");
    let run = kincal::calibrate::prepare(&cfg, Some(dir.path())).unwrap();
    let out = kincal::calibrate::solve(&run, |_| {}).unwrap();
    kincal::report::write_outputs(&run, &out, dir.path()).unwrap();
    // A third model: the same data fitted without the default prior.
    let dir2 = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("../../shared", &format!("{}/../shared", root().display()))
        + "identifiability: {priors: none}\n";
    let cfg2 = dir2.path().join("noprior.yaml");
    std::fs::write(&cfg2, text).unwrap();
    let run2 = kincal::calibrate::prepare(&cfg2, Some(&dir2.path().join("out"))).unwrap();
    let out2 = kincal::calibrate::solve(&run2, |_| {}).unwrap();
    kincal::report::write_outputs(&run2, &out2, &dir2.path().join("out")).unwrap();
    let specs: Vec<ModelSpec> = [
        format!(
            "nominal={}/../shared/data/mukca/urdf/panda.urdf",
            root().display()
        ),
        format!("kincal={}/calibrated.urdf", dir.path().display()),
        format!("no-prior={}/out/calibrated.urdf", dir2.path().display()),
    ]
    .iter()
    .map(|s| s.parse().unwrap())
    .collect();
    let s = score::run(&cfg, &specs).unwrap();
    eprintln!("{}", score::table(&s));
    let nk = run.problem.n_kin();
    for set in &run.evaluate {
        let get = |m: &str| {
            s.rows
                .iter()
                .find(|r| r.model == m && r.set == set.name)
                .unwrap()
                .metrics
        };
        // The exported URDF scores what the run evaluated internally.
        let internal = kincal::calibrate::evaluate_set(&run.problem.model, &out.x[..nk], set);
        assert!(
            (get("kincal").consistency - internal.consistency).abs() < 1e-9,
            "{}: {:?} vs {internal:?}",
            set.name,
            get("kincal")
        );
        assert!(get("kincal").consistency < get("nominal").consistency);
        assert!(get("no-prior").consistency < get("nominal").consistency);
    }
}

/// A config on the shipped UR10e probe data with the TCP from the data alone (`tool.init:
/// pivot`, no `tool.xyz`), the DH table without a TCP, and `extra` appended.
fn pivot_only_config(dir: &Path, extra: &str) -> PathBuf {
    let cfg = dir.join("pivot.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: {r}/robots/ur10e.dh.yaml}}\nunits: {{length: mm, angle: deg}}\ntool: {{init: pivot}}\nmeasurements:\n  - {{name: points, type: probe-point, file: {r}/configs/data/ur10e-probe.csv}}\n{extra}",
            r = root().display()
        ),
    )
    .unwrap();
    cfg
}

/// Regression (issue 23): `score` of a model without a TCP on a config whose TCP comes from the
/// data scored the flange (64 mm in the report) where cross-validate starts from the pivot TCP
/// (0.5 mm). It now uses the TCP a calibration of the config starts from, says so, and equals
/// an independent computation at that TCP.
#[test]
fn score_gives_a_model_without_a_tcp_the_pivot_tcp_of_the_data() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = pivot_only_config(dir.path(), "");
    let nominal = root().join("robots/ur10e.dh.yaml");
    let spec: ModelSpec = format!("nominal={}", nominal.display()).parse().unwrap();
    let s = score::run(&cfg, &[spec]).unwrap();
    let run = kincal::calibrate::prepare(&cfg, None).unwrap();
    let kincal::calibrate::ToolStart::Pivot { tcp, .. } = run.tool_start else {
        panic!("a pivot start")
    };
    assert_eq!(s.tcp, [tcp.x, tcp.y, tcp.z]);
    assert_eq!(s.tcp_models, ["nominal"]);
    let table = score::table(&s);
    assert!(
        table.contains("TCP of nominal (no TCP in the file)") && table.contains("pivot"),
        "{table}"
    );
    // independently: hand-written DH at that TCP, and at the flange
    let dh = DhModel::load(&nominal).unwrap();
    let text = std::fs::read_to_string(root().join("configs/data/ur10e-probe.csv")).unwrap();
    let mut series: Vec<(String, Vec<Vec<f64>>)> = Vec::new();
    for l in text.lines().skip(1).filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = l.split(',').collect();
        let q: Vec<f64> = f[1..].iter().map(|v| v.parse().unwrap()).collect();
        match series.iter_mut().find(|(n, _)| n == f[0]) {
            Some((_, v)) => v.push(q),
            None => series.push((f[0].to_string(), vec![q])),
        }
    }
    let at = |t: [f64; 3]| {
        let pts: Vec<Vec<[f64; 3]>> = (series.iter())
            .map(|(_, qs)| qs.iter().map(|q| tool_point(&dh, q, t)).collect())
            .collect();
        consistency(&pts)
    };
    let (pivot, flange) = (at(s.tcp), at([0.0; 3]));
    let got = s.rows[0].metrics.consistency;
    eprintln!(
        "score at the pivot TCP {:.4} mm (independent {:.4} mm), at the flange {:.4} mm",
        got * 1e3,
        pivot * 1e3,
        flange * 1e3
    );
    assert!((got - pivot).abs() < 1e-9, "{got} vs {pivot}");
    assert!(got * 5.0 < flange, "{got} vs flange {flange}");
}

/// Regression (issue 23): the held-out "nominal" baseline of a robot without a TCP was scored
/// at the flange (56 mm in the report) where the run's start (pivot TCP) is the meaningful
/// one; and an `evaluate:` entry without usable rows printed "0 poses, 0.0000 mm -> 0.0000 mm".
#[test]
fn held_out_baselines_use_the_tcp_start_and_empty_sets_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = root().join("configs/data/ur10e-probe.csv");
    let cfg = pivot_only_config(
        dir.path(),
        &format!(
            "evaluate:\n  - {{name: again, file: {}}}\noutput: {{dir: out}}\n",
            data.display()
        ),
    );
    crate::common::kincal_ok(&["calibrate", cfg.to_str().unwrap()]);
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("out/report.json")).unwrap())
            .unwrap();
    let e = &rep["evaluation"][0];
    let c = |k: &str| e[k]["consistency"].as_f64().unwrap();
    eprintln!(
        "held-out: nominal {:.4} mm, start {:.4} mm, calibrated {:.4} mm",
        c("nominal") * 1e3,
        c("start") * 1e3,
        c("calibrated") * 1e3
    );
    // the nominal table with the pivot TCP is the start of the solve
    assert!((c("nominal") - c("start")).abs() < 1e-12, "{e}");
    assert!(c("nominal") < 5e-3 && c("calibrated") < c("nominal"), "{e}");
    // an entry without usable rows: refused before the solve, nothing written
    let header = std::fs::read_to_string(&data).unwrap();
    let header = header.lines().next().unwrap();
    std::fs::write(
        dir.path().join("single.csv"),
        format!(
            "{header}\n{}\n",
            std::fs::read_to_string(&data)
                .unwrap()
                .lines()
                .nth(1)
                .unwrap()
        ),
    )
    .unwrap();
    // A series of one pose scored 0.0000 mm (its own mean). An empty set cannot be written
    // as data (the CSV readers refuse empty files and files of invalid rows), so its guard is
    // checked on the library: refused, and its figures are NaN, never 0.
    let empty = kincal::calibrate::EvalSet {
        name: "e".into(),
        series: vec![("s".into(), Vec::new())],
        length: None,
        payload: None,
    };
    assert!(empty.unusable().unwrap().contains("no usable rows"));
    let model = kincal::kinematics::KinematicModel::from_dh(
        &DhModel::load(&root().join("robots/ur10e.dh.yaml")).unwrap(),
    );
    let m = kincal::calibrate::evaluate_set(&model, &model.params.nominals(), &empty);
    assert!(m.consistency.is_nan() && m.rms.is_nan(), "{m:?}");
    for (n, (data, expect)) in [(
        "file: single.csv",
        "evaluate[0] (`bad`): series `p0` (1 pose) of fewer than 2 poses",
    )]
    .into_iter()
    .enumerate()
    {
        let cfg = pivot_only_config(
            dir.path(),
            &format!("evaluate:\n  - {{name: bad, {data}}}\noutput: {{dir: out-{n}}}\n"),
        );
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
            .arg("calibrate")
            .arg(&cfg)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(out.status.code(), Some(1), "{data}: {stdout}\n{err}");
        assert!(err.contains(expect) && err.contains("pivot.yaml"), "{err}");
        assert!(!stdout.contains("0.0000 mm -> 0.0000 mm"), "{stdout}");
        assert!(!dir.path().join(format!("out-{n}")).exists());
    }
}
