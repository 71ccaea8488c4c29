//! Real data: the MUKCa Panda recordings in `../shared/data/mukca` (skipped when absent).
//! Calibrate on one placement, evaluate socket consistency and distance error on the others.

use kincal::calibrate::{self, evaluate_set};
use std::path::Path;

#[test]
fn panda_1_front_calibration_generalises_to_held_out_placements() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if !root
        .join("../shared/data/mukca/panda_1/front/hole_0.csv")
        .exists()
    {
        eprintln!("SKIP: ../shared/data/mukca is absent");
        return;
    }
    let run = calibrate::prepare(
        &root.join("configs/mukca-panda1-front.yaml"),
        Some(Path::new("/nonexistent-not-written")),
    )
    .unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let nk = run.problem.n_kin();
    assert_eq!(run.evaluate.len(), 3);
    for set in &run.evaluate {
        let before = evaluate_set(&run.problem.model, &out.x0[..nk], set);
        let after = evaluate_set(&run.problem.model, &out.x[..nk], set);
        eprintln!(
            "{}: consistency {:.4} -> {:.4} mm, distance error {:.4} -> {:.4} mm",
            set.name,
            before.consistency * 1e3,
            after.consistency * 1e3,
            before.distance_error.unwrap() * 1e3,
            after.distance_error.unwrap() * 1e3
        );
        assert!(before.consistency > 5e-3, "the nominal URDF is 5-11 mm off");
        assert!(
            after.consistency < 1.0e-3 && after.consistency * 5.0 < before.consistency,
            "{}: {after:?}",
            set.name
        );
        assert!(
            after.distance_error.unwrap() < before.distance_error.unwrap(),
            "{}",
            set.name
        );
    }
}
