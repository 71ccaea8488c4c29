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
    let e = "priors=1".parse::<Sweep>().unwrap_err();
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
