//! Calibrating from a ROS 2 MCAP recording gives the same parameters as calibrating from its
//! dwell poses written as CSV (shared recording; reported ignored when absent).

use kincal::calibrate;
use kincal::data::mcap::{DwellOptions, cluster_series, read_dwells};
use std::path::Path;

#[test]
#[cfg_attr(
    not(kincal_shared_ros2),
    ignore = "needs ../shared/data/ros2 beside the project"
)]
fn mcap_and_csv_of_the_same_dwells_calibrate_identically() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mcap = root.join("../shared/data/ros2/ur10e-probe-session.mcap");
    // ignored without the recording (build.rs); run anyway, its absence fails: never a silent pass
    assert!(
        mcap.is_file(),
        "{} is absent: this test cannot run",
        mcap.display()
    );
    let cfg = root.join("configs/ur10e-mcap.yaml");
    let run_m = calibrate::prepare(&cfg, None).unwrap();
    let out_m = calibrate::solve(&run_m, |_| {}).unwrap();
    assert!(out_m.solution.status.is_converged());
    assert_eq!(run_m.problem.instances[0].q.len(), 36);

    // The same dwells, written as CSV with the series found by clustering.
    let names = run_m.problem.model.joint_names.clone();
    let imp = read_dwells(
        &mcap,
        "/joint_states",
        &names,
        &DwellOptions::default(),
        None,
        false,
    )
    .unwrap();
    let prep = run_m.problem.model.prepare(&{
        let mut p = run_m.problem.model.params.nominals();
        p[run_m.problem.model.tool_params[2]] = 0.15;
        p
    });
    let pts: Vec<[f64; 3]> = imp
        .dwells
        .iter()
        .map(|d| prep.pose(&d.q).position.into())
        .collect();
    let series = cluster_series(&pts, 0.05);
    let dir = tempfile::tempdir().unwrap();
    let mut csv = format!("series,{}\n", names.join(","));
    for (d, s) in imp.dwells.iter().zip(&series) {
        let vals: Vec<String> = d.q.iter().map(|v| format!("{v:?}")).collect();
        csv.push_str(&format!("{s},{}\n", vals.join(",")));
    }
    std::fs::write(dir.path().join("dwells.csv"), csv).unwrap();
    std::fs::copy(
        root.join("robots/ur10e.dh.yaml"),
        dir.path().join("ur10e.dh.yaml"),
    )
    .unwrap();
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("../robots/ur10e.dh.yaml", "ur10e.dh.yaml")
        .replace(
            "file: ../../shared/data/ros2/ur10e-probe-session.mcap",
            "file: dwells.csv",
        )
        .lines()
        .filter(|l| {
            !l.contains("topic:") && !l.contains("dwell:") && !l.contains("cluster_distance")
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(dir.path().join("run.yaml"), text).unwrap();
    let run_c = calibrate::prepare(&dir.path().join("run.yaml"), None).unwrap();
    let out_c = calibrate::solve(&run_c, |_| {}).unwrap();
    assert_eq!(out_c.x.len(), out_m.x.len());
    for (i, (a, b)) in out_m.x.iter().zip(&out_c.x).enumerate() {
        assert!(
            (a - b).abs() <= 1e-12 * (1.0 + a.abs()),
            "{}: {a} vs {b}",
            run_m.problem.params.params[i].name
        );
    }
    assert!(
        (out_m.solution.final_cost - out_c.solution.final_cost).abs()
            <= 1e-12 * out_m.solution.final_cost
    );
}
