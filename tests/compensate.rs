//! `kincal compensate --nominal`: joint targets of the nominal model become joint commands
//! that put the calibrated robot's tool where the nominal model meant.

use kincal::compensate::{Compensator, Nominal};
use kincal::simulate::Rng;
use std::path::Path;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Calibrate the shipped example and write its outputs into a temporary directory.
fn calibrated() -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let run =
        kincal::calibrate::prepare(&root().join("configs/ur10e-fixed-point.yaml"), None).unwrap();
    let out = kincal::calibrate::solve(&run, |_| {}).unwrap();
    assert!(out.solution.status.is_converged());
    let outdir = dir.path().join("out");
    std::fs::create_dir_all(&outdir).unwrap();
    for (name, bytes) in kincal::report::render(&run, &out, "test").unwrap().files {
        std::fs::write(outdir.join(name), bytes).unwrap();
    }
    (dir, outdir)
}

#[test]
fn nominal_joint_targets_are_reached_on_the_calibrated_model() {
    let (dir, outdir) = calibrated();
    let comp = Compensator::load(&outdir, None, None).unwrap();
    let nominal_file = root().join("robots/ur10e.dh.yaml");
    // the tool the programs were taught with: the calibrated TCP (so that what is compensated
    // is the arm's geometry)
    let tp = comp.model.tool_params;
    let tool = [comp.x[tp[0]], comp.x[tp[1]], comp.x[tp[2]]];
    let nominal = Nominal::load(
        &nominal_file,
        Some(tool),
        None,
        None,
        &comp.model.joint_names,
    )
    .unwrap();
    // the nominal model's tool pose, independently: the file loaded for validation with the TCP
    let check = kincal::validate::load_model(
        &nominal_file,
        &kincal::validate::Options {
            tool: Some(tool.into()),
            ..Default::default()
        },
    )
    .unwrap();
    let check_prep = check.model.prepare(&check.params);
    let nk = comp.model.n_params();
    let cal = comp.model.prepare(&comp.x[..nk]);
    let mut rng = Rng::new(41);
    let mut rows = String::from(&comp.model.joint_names.join(","));
    rows.push('\n');
    let mut qs = Vec::new();
    for _ in 0..10 {
        let q: Vec<f64> = (0..6).map(|_| rng.range(-2.0, 2.0)).collect();
        let cells: Vec<String> = q.iter().map(|v| format!("{v:.15}")).collect();
        rows.push_str(&cells.join(","));
        rows.push('\n');
        qs.push(q);
    }
    let targets = dir.path().join("targets.csv");
    std::fs::write(&targets, rows).unwrap();
    let csv = kincal::compensate::run(
        &outdir,
        &targets,
        None,
        None,
        None,
        Some((&nominal_file, Some(tool))),
    )
    .unwrap();
    let mut worst: f64 = 0.0;
    let mut moved: f64 = 0.0;
    let mut uncompensated: f64 = 0.0;
    for (q, line) in qs.iter().zip(csv.lines().skip(1)) {
        let cmd: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        let goal = check_prep.pose(q);
        let got = cal.pose(&cmd);
        worst = worst.max((got.position - goal.position).norm());
        worst = worst.max((got.rotation - goal.rotation).norm() * 1.0);
        uncompensated = uncompensated.max((cal.pose(q).position - goal.position).norm());
        let same = nominal.target(q, false);
        assert!((same.position - goal.position).norm() < 1e-12);
        moved = moved.max(
            q.iter()
                .zip(&cmd)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max),
        );
    }
    eprintln!(
        "nominal targets: worst miss {worst:.2e} (m / rotation norm), uncompensated {:.3} mm, \
         largest joint change {moved:.2e} rad",
        uncompensated * 1e3
    );
    assert!(worst < 1e-8, "{worst}");
    assert!(
        uncompensated > 1e-4,
        "the calibrated robot differs: {uncompensated}"
    );
    assert!(moved > 1e-5, "{moved}");
}

#[test]
fn a_nominal_model_without_a_tcp_or_with_other_joints_is_refused() {
    let (_dir, outdir) = calibrated();
    let comp = Compensator::load(&outdir, None, None).unwrap();
    let ur = root().join("robots/ur10e.dh.yaml");
    let e = Nominal::load(&ur, None, None, None, &comp.model.joint_names)
        .err()
        .unwrap();
    assert!(e.contains("defines no TCP") && e.contains("--tool"), "{e}");
    let iiwa = root().join("robots/iiwa14.urdf");
    let e = Nominal::load(&iiwa, Some([0.0; 3]), None, None, &comp.model.joint_names)
        .err()
        .unwrap();
    assert!(e.contains("not the calibrated model's"), "{e}");
    let e = Nominal::load(&ur, Some([f64::NAN, 0.0, 0.0]), None, None, &[])
        .err()
        .unwrap();
    assert!(e.contains("--tool"), "{e}");
}
