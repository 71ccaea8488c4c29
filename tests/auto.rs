//! `model: auto` (issue 27): the candidates scored by grouped cross-validation, the most
//! accurate held-out one chosen, ties to the simplest. Simulated truths with and without joint
//! compliance (the choice and the recovered compliances), the fallback without groups, and the
//! real MUKCa data (reported ignored without ../shared/data).

use crate::common::UR10E_DH;
use crate::common::elastic::{COMPLIANCE, TCP, model, nominal_with_tcp, payload_load, torques};
use kincal::calibrate::{self, Run};
use kincal::config::Config;
use kincal::kinematics::KinematicModel;
use kincal::params::Unit;
use kincal::select::{self, Candidate, Extension, Grouping};
use kincal::simulate::{Rng, Spec, generate_poses};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Encoder readings of a robot whose links are at `q_act` under `mass` kg: the solution of
/// `q + C tau(q) = q_act` (fixed-point iteration on the truth's geometry).
fn encoder_reading(model: &KinematicModel, truth: &[f64], q_act: &[f64], mass: f64) -> Vec<f64> {
    let load = payload_load();
    let mut q = q_act.to_vec();
    for _ in 0..6 {
        let tau = torques(model, truth, &q, mass, &load);
        for (j, c) in COMPLIANCE.iter() {
            let k = model.joint_names.iter().position(|n| n == j).unwrap();
            q[k] = q_act[k] - c * tau[k];
        }
    }
    q
}

/// Pointing noise of the simulated probe (mm).
const NOISE_MM: f64 = 0.003;

/// A probe-point run of the UR10e: 3 fixed points probed with 0, 5 and 10 kg each (a series per
/// point and payload, the payloads given to the candidates by `selection.series_payload`), 15
/// poses per point and payload, the geometry perturbed by about 1 mm /
/// 0.1 deg; `compliant`: the joints of [`COMPLIANCE`] deflect under the gravity torques.
fn write_run(dir: &Path, compliant: bool) -> PathBuf {
    let m = model();
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    let cfg = dir.join("run.yaml");
    std::fs::write(
        &cfg,
        "robot: {dh: robot.dh.yaml}\nunits: {length: mm}\ntool: {xyz: [2, -3, 150], init: given}\nparameters:\n  - {match: \"*\", status: identify}\nmeasurements:\n  - {name: points, type: probe-point, file: probe.csv}\nsolver: {method: lm, max_iterations: 100}\nselection: {series_payload: {p0_5: 5, p1_5: 5, p2_5: 5, p0_10: 10, p1_10: 10, p2_10: 10}}\n",
    )
    .unwrap();
    let mut truth = nominal_with_tcp(&m);
    let mut rng = Rng::new(27);
    for (i, p) in m.params.params.iter().enumerate() {
        if m.tool_params.contains(&i) || p.name.starts_with("shoulder_pan_joint") {
            continue;
        }
        truth[i] += match p.unit {
            Unit::Metre => 1e-3,
            _ => 0.1f64.to_radians(),
        } * rng.normal();
    }
    let spec: Spec = serde_yaml::from_str(&format!(
        "robot: {{}}\nunits: {{length: mm, angle: deg}}\ntool: [{}, {}, {}]\npoints: 3\nposes_per_point: 15\norientation_spread: 60\npointing_noise: {NOISE_MM}\nseed: 5\n",
        TCP[0] * 1e3,
        TCP[1] * 1e3,
        TCP[2] * 1e3
    ))
    .unwrap();
    let mut s = format!("series,{}\n", m.joint_names.join(","));
    for (k, mass) in [0.0, 5.0, 10.0].iter().enumerate() {
        let (series, _) = generate_poses(&spec, &m, &truth, &mut Rng::new(40 + k as u64)).unwrap();
        for (i, rows) in series.iter().enumerate() {
            for q_act in rows {
                let q = if compliant {
                    encoder_reading(&m, &truth, q_act, *mass)
                } else {
                    q_act.clone()
                };
                let v: Vec<String> = q.iter().map(|v| format!("{v:e}")).collect();
                // one series per fixed point and payload (each payload's poses have their own
                // fixed points)
                let _ = writeln!(s, "p{i}_{mass},{}", v.join(","));
            }
        }
    }
    std::fs::write(dir.join("probe.csv"), s).unwrap();
    cfg
}

fn load(path: &Path) -> Config {
    let mut c = Config::load(path).unwrap();
    c.quiet = true;
    c
}

fn print(s: &kincal::choice::Selection) {
    eprint!("{}", kincal::choice::table(s));
}

#[test]
fn a_rigid_truth_chooses_a_rigid_model() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = load(&write_run(dir.path(), false));
    assert!(matches!(
        select::grouping_for(&cfg, select::MAX_FOLDS).unwrap(),
        Some(Grouping::ProbePoses { k: 5, .. })
    ));
    let s = select::select(&cfg).unwrap();
    print(&s.selection);
    // the extension was a candidate (the payloads make the compliances identifiable) ...
    assert!(
        (s.candidates.iter()).any(|c| c.extensions.contains(&Extension::Elastostatic)),
        "elastostatic was tried"
    );
    // ... and lost to the rigid model: no extension fitted to noise
    let chosen = (s.candidates.iter().zip(&s.selection.candidates))
        .find(|(_, r)| r.chosen)
        .map(|(c, _)| c)
        .unwrap();
    assert!(chosen.extensions.is_empty(), "{}", s.selection.chosen);
    // a rigid choice needs no warning about other placements
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    // the held-out error of the winner is near the noise bound: the mean distance of a point
    // with NOISE_MM per coordinate from its true fixed point is 1.596 x NOISE_MM (measured
    // 0.0051 mm = 1.07x that bound with folds by regions of the configurations, 0.0053 mm with
    // interleaved folds; guard 1.25x)
    let best = (s.selection.candidates.iter())
        .find(|r| r.chosen)
        .unwrap()
        .held_out;
    assert!(best < 1.25 * 1.596 * NOISE_MM * 1e-3, "{best}");
}

/// The compliances of a run's estimate against the truth: the largest relative error.
fn compliance_error(run: &Run, x: &[f64]) -> f64 {
    let mut worst: f64 = 0.0;
    for (j, c) in COMPLIANCE {
        let i = (run.problem.params)
            .index(&format!("elastic.{j}.compliance"))
            .unwrap();
        eprintln!("  {j}: truth {c:.3e}, estimate {:.3e}", x[i]);
        worst = worst.max(((x[i] - c) / c).abs());
    }
    worst
}

#[test]
fn a_compliant_truth_chooses_the_elastostatic_extension_and_recovers_it() {
    let dir = tempfile::tempdir().unwrap();
    if let Ok(keep) = std::env::var("KINCAL_AUTO_KEEP") {
        write_run(Path::new(&keep), true);
    }
    let path = write_run(dir.path(), true);
    let run = select::prepare(load(&path), None).unwrap();
    let s = run.selection.clone().unwrap();
    print(&s);
    assert!(s.chosen.contains("+elastostatic"), "{}", s.chosen);
    // chosen on the folds of one placement: the run warns that other placements are not
    // measured and says what to do
    let w = (run.warnings.iter())
        .find(|w| w.contains("pose folds of one probe-point measurement"))
        .expect("the one-placement warning");
    assert!(
        w.contains(&s.chosen) && w.contains("two or more placements"),
        "{w}"
    );
    // the extension's held-out error beats the best rigid candidate clearly
    let rigid = (s.candidates.iter())
        .filter(|r| !r.candidate.contains('+'))
        .map(|r| r.held_out)
        .fold(f64::INFINITY, f64::min);
    let chosen = s.candidates.iter().find(|r| r.chosen).unwrap().held_out;
    // measured 0.0051 mm against 0.0107 mm
    assert!(chosen * 1.5 < rigid, "{chosen} vs rigid {rigid}");
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(out.solution.status.is_converged());
    let e = compliance_error(&run, &out.x);
    // measured: worst 13 % (shoulder_lift_joint, the least loaded of the three)
    assert!(e < 0.15, "compliances within 15 %: worst {e}");
}

/// `column.csv`: the `probe.csv` of [`write_run`] with each row's payload (the kg its series
/// name ends with) as a `payload` column.
fn with_payload_column(dir: &Path) {
    let text = std::fs::read_to_string(dir.join("probe.csv")).unwrap();
    let mut lines = text.lines();
    let mut column = format!("{},payload\n", lines.next().unwrap());
    for l in lines {
        let series = l.split(',').next().unwrap();
        let kg = series.rsplit('_').next().unwrap();
        column.push_str(&format!("{l},{kg}\n"));
    }
    std::fs::write(dir.join("column.csv"), column).unwrap();
}

/// `kincal score` applies a scored model's extensions to the config's own probe-point rows with
/// their `payload` column, as the calibration did: a model calibrated with the payloads as a
/// column scores as the same model calibrated with them as `series_payload` (before, the
/// column's rows were scored unloaded).
#[test]
fn score_loads_the_configs_own_rows_by_their_payload_column() {
    let dir = tempfile::tempdir().unwrap();
    write_run(dir.path(), true);
    with_payload_column(dir.path());
    let mut scores = Vec::new();
    for (file, extra) in [
        (
            "probe.csv",
            ", series_payload: {p0_5: 5, p1_5: 5, p2_5: 5, p0_10: 10, p1_10: 10, p2_10: 10}",
        ),
        ("column.csv", ""),
    ] {
        let cfg = dir.path().join(format!("{file}.yaml"));
        std::fs::write(
            &cfg,
            format!(
                "robot: {{dh: robot.dh.yaml}}\nunits: {{length: mm}}\ntool: {{xyz: [2, -3, 150], init: given}}\nmodel: dh\nparameters:\n  - {{match: \"*\", status: identify}}\nsolver: {{method: lm, max_iterations: 100}}\nmeasurements:\n  - {{name: points, type: probe-point, file: {file}}}\n  - {{name: elastic, type: elastostatic{extra}}}\n"
            ),
        )
        .unwrap();
        let out_dir = dir.path().join(format!("out-{file}"));
        let run = calibrate::prepare(&cfg, Some(&out_dir)).unwrap();
        let out = calibrate::solve(&run, |_| {}).unwrap();
        kincal::report::write_outputs(&run, &out, &out_dir).unwrap();
        let spec: kincal::validate::ModelSpec =
            format!("cal={}", out_dir.join("calibrated.dh.yaml").display())
                .parse()
                .unwrap();
        let s = kincal::score::run(&cfg, &[spec]).unwrap();
        eprintln!("{}", kincal::score::table(&s));
        let row = s
            .rows
            .iter()
            .find(|r| r.model == "cal" && r.set == "points")
            .unwrap();
        scores.push(row.metrics.consistency);
    }
    // measured: 0.0045 mm both ways; with the column's rows unloaded (before) 0.0118 mm
    let d = (scores[0] - scores[1]).abs() / scores[0];
    assert!(d < 1e-9, "{scores:?}");
}

/// A `payload` column loads the left-out rows of a fold as it loads the training rows: the
/// candidates score exactly as with the same payloads given by `selection.series_payload` (before,
/// the left-out rows of an elastostatic candidate were scored unloaded, a silent error in the
/// extension's held-out score).
#[test]
fn a_payload_column_loads_the_left_out_rows_as_series_payloads_do() {
    let dir = tempfile::tempdir().unwrap();
    let by_series = write_run(dir.path(), true);
    with_payload_column(dir.path());
    let yaml = std::fs::read_to_string(&by_series).unwrap();
    let (head, _) = yaml.split_once("selection:").unwrap();
    let by_column = dir.path().join("column.yaml");
    std::fs::write(
        &by_column,
        head.replace("file: probe.csv", "file: column.csv"),
    )
    .unwrap();
    let a = select::select(&load(&by_series)).unwrap().selection;
    let b = select::select(&load(&by_column)).unwrap().selection;
    print(&b);
    assert_eq!(a.chosen, b.chosen);
    assert!(b.chosen.contains("+elastostatic"), "{}", b.chosen);
    assert_eq!(a.candidates.len(), b.candidates.len());
    for (x, y) in a.candidates.iter().zip(&b.candidates) {
        assert_eq!(x.candidate, y.candidate);
        // the same fits and scores (to rounding: the loads come by another path)
        let d = (x.held_out - y.held_out).abs() / x.held_out;
        assert!(
            d < 1e-9,
            "{}: {} vs {}",
            x.candidate,
            x.held_out,
            y.held_out
        );
    }
}

#[test]
fn one_group_falls_back_to_the_stated_default_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_run(dir.path(), false);
    // 9 poses of one series: fewer than 2 x 5 poses to fold
    let text = std::fs::read_to_string(dir.path().join("probe.csv")).unwrap();
    let few: Vec<&str> = text.lines().take(10).collect();
    std::fs::write(dir.path().join("probe.csv"), few.join("\n") + "\n").unwrap();
    // (the payloads of the selection name series the 9 rows no longer have: refused, below)
    let cfg = std::fs::read_to_string(&path).unwrap();
    let without: String = (cfg.lines().filter(|l| !l.starts_with("selection:")))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&path, without).unwrap();
    let run = select::prepare(load(&path), None).unwrap();
    let s = run.selection.clone().unwrap();
    assert_eq!(s.by, "none");
    assert!(s.candidates.is_empty());
    assert!(s.chosen.starts_with("dh"), "{}", s.chosen);
    assert!(
        run.warnings
            .iter()
            .any(|w| w.contains("has 9 poses, fewer than 2 for each of 5 folds")),
        "{:?}",
        run.warnings
    );
    // the run is the one of the config as written
    let plain = calibrate::prepare(&path, None).unwrap();
    assert_eq!(
        run.problem.params.params.len(),
        plain.problem.params.params.len()
    );
    assert_eq!(run.ident.free, plain.ident.free);
    // folds the config asks for itself: refused naming the key
    std::fs::write(
        &path,
        format!(
            "{}selection: {{folds: 5}}\n",
            std::fs::read_to_string(&path).unwrap()
        ),
    )
    .unwrap();
    let e = select::prepare(load(&path), None)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("selection.folds: 5 folds of at least 2 poses need 10 poses; the probe-point measurement has 9: give at most 4"), "{e}");
}

#[test]
fn selection_keys_are_checked_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_run(dir.path(), false);
    let text: String = (std::fs::read_to_string(&path).unwrap().lines())
        .filter(|l| !l.starts_with("selection:"))
        .map(|l| format!("{l}\n"))
        .collect();
    for (extra, want) in [
        ("selection: {tie: -1}\n", "selection.tie"),
        ("selection: {folds: 1}\n", "selection.folds"),
        (
            "selection: {extensions: [springs]}\n",
            "selection.extensions",
        ),
        ("selection: {bogus: 1}\n", "bogus"),
        (
            "selection: {compliance_max: 0}\n",
            "selection.compliance_max",
        ),
        (
            "selection: {lost_motion_max: .nan}\n",
            "selection.lost_motion_max",
        ),
        (
            "selection: {harmonics_max: -1e-3}\n",
            "selection.harmonics_max",
        ),
        // the elastostatic candidate's inputs: refused naming the key, not a candidate left out
        (
            "selection: {payload: -1}\n",
            "selection.payload: must be a mass",
        ),
        (
            "selection: {link_masses: missing.yaml}\n",
            "selection.link_masses: ",
        ),
        (
            "selection: {series_payload: {nope: 5}}\n",
            "selection.series_payload.nope: no series `nope`",
        ),
        (
            "selection: {series_payload: {p0_5: -5}}\n",
            "selection.series_payload.p0_5: must be a mass",
        ),
        // 135 poses: at most 67 folds of 2
        (
            "selection: {folds: 100}\n",
            "selection.folds: 100 folds of at least 2 poses need 200 poses; the probe-point measurement has 135: give at most 67",
        ),
    ] {
        std::fs::write(&path, format!("{text}{extra}")).unwrap();
        let e = match Config::load(&path) {
            Err(e) => e.to_string(),
            Ok(c) => select::select(&c).err().unwrap().to_string(),
        };
        assert!(e.contains(want) && e.contains("run.yaml"), "{e}");
    }
}

/// The extension candidates carry their range as bounds and as a prior of sigma range / 3
/// centred on the rigid arm: the Panda's by default, `selection.compliance_max` for another arm.
#[test]
fn the_extension_candidates_range_is_a_bound_and_a_prior() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_run(dir.path(), true);
    let rules = |extra: &str| {
        let text = std::fs::read_to_string(&path)
            .unwrap()
            .replace("selection: {", &format!("selection: {{{extra}"));
        let p = dir.path().join("range.yaml");
        std::fs::write(&p, text).unwrap();
        let cfg = load(&p);
        let sel = cfg.raw.selection.clone().unwrap();
        let c = Candidate {
            model: select::Model::Dh,
            weak: None,
            prior: None,
            extensions: vec![Extension::LostMotion],
        };
        c.apply(&cfg, &sel).raw.parameters
    };
    for (extra, max) in [
        ("", select::COMPLIANCE_MAX),
        ("compliance_max: 3e-4, ", 3e-4),
    ] {
        let r = rules(extra);
        let c = r
            .iter()
            .find(|r| r.pattern.ends_with(".compliance"))
            .unwrap();
        assert_eq!(c.bounds, Some([0.0, max]));
        let prior = c.prior.unwrap();
        assert_eq!(
            (prior.mean, prior.sigma),
            (Some(0.0), max / select::BOUND_SIGMAS)
        );
        let l = r
            .iter()
            .find(|r| r.pattern.ends_with(".lost_motion"))
            .unwrap();
        assert_eq!(l.bounds, Some([0.0, select::LOST_MOTION_MAX]));
    }
}

pub fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/mukca")
}

/// A config training on the placements `train` of `robot` (each its own probe-point
/// measurement with its 50 mm distance), evaluating on the placements `held`, `extra` lines
/// added.
pub fn mukca_config(
    dir: &Path,
    robot: &str,
    train: &[&str],
    held: &[&str],
    extra: &str,
) -> PathBuf {
    let d = shared();
    let d = d.display();
    let series = |p: &str, indent: &str| {
        format!(
            "{indent}series:\n{indent}  - {{name: hole_0, file: {d}/{robot}/{p}/hole_0.csv}}\n{indent}  - {{name: hole_1, file: {d}/{robot}/{p}/hole_1.csv}}\n"
        )
    };
    let mut s = format!(
        "robot: {{urdf: {d}/urdf/panda.urdf, base: panda_link0, tip: ball_link}}\ntool: {{xyz: [0, 0, 0]}}\n{extra}\nmeasurements:\n"
    );
    for (i, p) in train.iter().enumerate() {
        let _ = write!(
            s,
            "  - name: t{i}\n    type: probe-point\n{}  - {{name: bar{i}, type: distance, between: [t{i}/hole_0, t{i}/hole_1], length: 0.050}}\n",
            series(p, "    ")
        );
    }
    s += "evaluate:\n";
    for p in held {
        let _ = write!(s, "  - name: {p}\n{}    length: 0.050\n", series(p, "    "));
    }
    let path = dir.join(format!("{robot}-{}.yaml", train.join("+")));
    std::fs::write(&path, s).unwrap();
    path
}

/// Geometric mean of the held-out consistency of the final fit of `cfg` on its `evaluate:`
/// placements (extensions applied).
pub fn held_out(cfg: Config) -> f64 {
    let run = calibrate::prepare_config(cfg, None).unwrap();
    let out = calibrate::solve(&run, |_| {}).unwrap();
    let ext = run.problem.extensions.as_ref();
    let logs: Vec<f64> = (run.evaluate.iter())
        .map(|s| {
            (kincal::extension::evaluate_set(&run.problem.model, &out.x, s, ext).unwrap())
                .consistency
                .ln()
        })
        .collect();
    (logs.iter().sum::<f64>() / logs.len() as f64).exp()
}

/// `auto` on the MUKCa cases against every candidate it tried, in hindsight, and the plain
/// rigid fit (`model: full`).
#[derive(Debug, Default)]
struct Tally {
    cases: usize,
    /// Cases where `auto`'s choice beats the rigid fit held out.
    wins: usize,
    /// Cases where it is within 5 % of the best candidate in hindsight.
    near: usize,
    /// Sum of the logs of its held-out error over the rigid fit's.
    log_ratio: f64,
    /// Largest ratio of its held-out error to the best candidate's.
    worst: f64,
}

impl Tally {
    fn gmean(&self) -> f64 {
        (self.log_ratio / self.cases as f64).exp()
    }
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// Each case of `split` (for a robot's sorted placements: `(training, held out)` placements)
/// on panda_1 and panda_2, `selection.link_masses` the shipped masses file.
fn mukca_tally(split: impl Fn(&[String]) -> Vec<(Vec<String>, Vec<String>)>) -> Tally {
    let dir = tempfile::tempdir().unwrap();
    let masses = shared().join("panda-link-masses.yaml");
    let extra = format!("selection: {{link_masses: {}}}", masses.display());
    let mut t = Tally {
        worst: 1.0,
        ..Tally::default()
    };
    for robot in ["panda_1", "panda_2"] {
        let mut all: Vec<String> = std::fs::read_dir(shared().join(robot))
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.path().join("hole_0.csv").exists())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        all.sort();
        for (train, held) in split(&all) {
            let path = mukca_config(dir.path(), robot, &strs(&train), &strs(&held), &extra);
            let base = load(&path);
            let s = select::select(&base).unwrap();
            let sel = base.raw.selection.clone().unwrap_or_default();
            let scores: Vec<f64> = (s.candidates.iter())
                .map(|c| held_out(c.apply(&base, &sel)))
                .collect();
            let best = scores.iter().copied().fold(f64::INFINITY, f64::min);
            let w = (s.selection.candidates.iter())
                .position(|r| r.chosen)
                .unwrap();
            let mut rigid_cfg = load(&path);
            rigid_cfg.raw.model = Some("full".into());
            let rigid = held_out(rigid_cfg);
            print(&s.selection);
            // several placements in training: no warning about other placements
            let several = train.len() > 1;
            assert!(!several || s.warnings.is_empty(), "{:?}", s.warnings);
            for (r, h) in s.selection.candidates.iter().zip(&scores) {
                eprintln!("    {:<50} hindsight {:.4} mm", r.candidate, h * 1e3);
            }
            eprintln!(
                "{robot}: trained on {}, held out {}: chose {} {:.4} mm, best in hindsight {:.4} mm, rigid full {:.4} mm",
                train.join(" "),
                held.join(" "),
                s.selection.chosen,
                scores[w] * 1e3,
                best * 1e3,
                rigid * 1e3
            );
            t.worst = t.worst.max(scores[w] / best);
            t.near += (scores[w] <= 1.05 * best) as usize;
            t.cases += 1;
            t.wins += (scores[w] < rigid) as usize;
            t.log_ratio += (scores[w] / rigid).ln();
        }
    }
    eprintln!(
        "auto beats the rigid fit on {} of {}; geometric mean ratio {:.3}; within 5 % of the \
         best in hindsight on {}; worst {:.3}x the best",
        t.wins,
        t.cases,
        t.gmean(),
        t.near,
        t.worst
    );
    t
}

/// Each placement (alone) with the other placements of its arm.
fn each_with_the_others(all: &[String]) -> Vec<(Vec<String>, Vec<String>)> {
    (all.iter())
        .map(|p| {
            let others = all.iter().filter(|o| *o != p).cloned().collect();
            (vec![p.clone()], others)
        })
        .collect()
}

/// Issue 27's cases: each placement trained alone, scored on the other placements of its arm.
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn mukca_auto_against_the_best_candidate_in_hindsight_and_the_rigid_fit() {
    let t = mukca_tally(each_with_the_others);
    assert_eq!(t.cases, 12);
    // Measured 2026-12-24, fifth session (folds by regions of the configurations, tolerance
    // priors on every candidate, the extensions' physical range as a prior, the prior strength
    // searched again on an extension winner): 9 of 12 wins, ratio 0.854, 8 of 12 within 5 % of
    // the best in hindsight, worst 1.25x (panda_2/front_right). Before the extension prior and
    // stage 5: 8, 0.875, 8 and 1.41x; with interleaved folds and unregularised `dh`: 7, 0.960,
    // 5 and 1.47x. Below issue 27's targets (every case within 5 %, 10 of 14 wins): see
    // docs/model-selection.md. Guards: one case of margin on the counts, the ratios 3 % (gmean)
    // and 10 % (worst) above the measured.
    assert!(t.gmean() < 0.88, "{}", t.gmean());
    assert!(t.wins >= 8, "{t:?}");
    assert!(t.near >= 7, "{t:?}");
    assert!(t.worst < 1.38, "{t:?}");
}

/// The same arms with the extrapolation in the training data: each placement held out, `auto`
/// trained on all the other placements of its arm (its folds leave one placement out, so they
/// measure what the held-out placement asks of the model).
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn mukca_auto_trained_on_the_other_placements_is_near_the_best_in_hindsight() {
    let t = mukca_tally(|all| {
        (each_with_the_others(all).into_iter())
            .map(|(one, others)| (others, one))
            .collect()
    });
    assert_eq!(t.cases, 12);
    // Measured 2026-12-24, seventh session: 11 of 12 wins (front_center: 0.2635 vs 0.2570 mm),
    // ratio 0.872, 10 of 12 within 5 % of the best in hindsight (all nine of panda_2; panda_1,
    // two placements in training, two folds: front 1.089x, right 1.074x), worst 1.089x.
    // Guards: one case of margin on the counts, gmean 3 % and worst 5 % above the measured.
    assert!(t.gmean() < 0.90, "{}", t.gmean());
    assert!(t.wins >= 10, "{t:?}");
    assert!(t.near >= 9, "{t:?}");
    assert!(t.worst < 1.14, "{t:?}");
}

/// Points along a line, shuffled, with a small spread across it: the blocks are the runs of
/// consecutive positions along the line, of equal size.
#[test]
fn principal_blocks_cut_the_main_direction_into_contiguous_equal_blocks() {
    use nalgebra::DVector;
    let dir = DVector::from_vec(vec![0.3, -0.8, 0.5, 0.1]).normalize();
    let across = DVector::from_vec(vec![0.8, 0.3, 0.0, 0.0]);
    let order = [7, 2, 9, 0, 4, 11, 5, 1, 10, 3, 8, 6];
    let pts: Vec<DVector<f64>> = (order.iter())
        .map(|&t| &dir * (t as f64) + &across * (0.01 * ((t * 7 % 5) as f64 - 2.0)))
        .collect();
    for k in [2, 3, 4, 5] {
        let b = select::principal_blocks(&pts, k);
        for (i, &t) in order.iter().enumerate() {
            // the direction's sign is arbitrary: block t*k/12 or its mirror
            let (up, down) = (t * k / 12, (11 - t) * k / 12);
            assert!(b[i] == up || b[i] == down, "k {k} t {t}: {b:?}");
        }
        let sizes: Vec<usize> = (0..k)
            .map(|f| b.iter().filter(|&&x| x == f).count())
            .collect();
        assert!(
            sizes.iter().all(|&n| n == 12 / k || n == 12 / k + 1),
            "{sizes:?}"
        );
    }
    // all blocks ascending or all descending along the line
    let b = select::principal_blocks(&pts, 3);
    let by_t: Vec<usize> = (0..12)
        .map(|t| b[order.iter().position(|&o| o == t).unwrap()])
        .collect();
    assert!(
        by_t == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2]
            || by_t == [2, 2, 2, 2, 1, 1, 1, 1, 0, 0, 0, 0],
        "{by_t:?}"
    );
}

#[test]
fn the_reports_show_the_candidates_and_a_named_model_has_none() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_run(dir.path(), false);
    let run = |cfg: &Path, out: &str| {
        let out_dir = dir.path().join(out);
        let (stdout, _) = crate::common::kincal_ok(&[
            "calibrate",
            cfg.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        let json = std::fs::read_to_string(dir.path().join(out).join("report.json")).unwrap();
        let md = std::fs::read_to_string(dir.path().join(out).join("report.md")).unwrap();
        (stdout, json, md)
    };
    let (stdout, json, md) = run(&path, "auto");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let sel = &v["model_selection"];
    let rows = sel["candidates"].as_array().unwrap();
    assert!(rows.len() >= 4, "{sel}");
    assert_eq!(rows.iter().filter(|r| r["chosen"] == true).count(), 1);
    let chosen = rows.iter().find(|r| r["chosen"] == true).unwrap();
    assert_eq!(sel["chosen"], chosen["candidate"]);
    // the published fit is the winner's: its error model
    let model = if sel["chosen"].as_str().unwrap().starts_with("dh") {
        "dh"
    } else {
        "full"
    };
    assert_eq!(v["model"], model);
    for text in [&stdout, &md] {
        assert!(text.contains("model selection (model: auto)"), "{text}");
        assert!(text.contains(&format!("* {}", chosen["candidate"].as_str().unwrap())));
    }
    assert_eq!(sel["unit"], "m");
    let html = std::fs::read_to_string(dir.path().join("auto/report.html")).unwrap();
    selection_rows_match(&html, sel, 1e3);
    // a config that names its model: no selection, no key
    let named = dir.path().join("named.yaml");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&named, format!("model: full\n{text}")).unwrap();
    let (stdout, json, _) = run(&named, "named");
    assert!(!json.contains("model_selection") && !stdout.contains("model selection"));
}

/// report.html's model-selection section shows every candidate of `sel` (report.json's
/// `model_selection`) with its held-out error (`data-v` the JSON value, the text it times
/// `factor` to 4 decimals), the winner marked.
fn selection_rows_match(html: &str, sel: &serde_json::Value, factor: f64) {
    let at = html
        .find("<section id=\"selection\">")
        .expect("no selection section");
    let section = &html[at..at + html[at..].find("</section>").unwrap()];
    assert!(section.contains(&format!(
        "<code id=\"chosen\">{}</code>",
        sel["chosen"].as_str().unwrap()
    )));
    for r in sel["candidates"].as_array().unwrap() {
        let name = r["candidate"].as_str().unwrap();
        let row = format!("<tr data-name=\"{name}\"");
        let i = section
            .find(&row)
            .unwrap_or_else(|| panic!("no row {name}: {section}"));
        let row = &section[i..i + section[i..].find("</tr>").unwrap()];
        let v = r["held_out"].as_f64().unwrap();
        let cell = format!("<td data-v=\"{v:e}\">{:.4}</td>", v * factor);
        assert!(row.contains(&cell), "{row} lacks {cell}");
        assert_eq!(row.contains("class=\"best\""), r["chosen"] == true, "{row}");
    }
}

/// Camera data: the candidates' held-out errors are image points' left-out RMS in px, and
/// every output says px (the table, report.json's `unit`, report.html, and `cross-validate`'s
/// crossval.html and crossval.svg), not the pixels times 1000 as mm.
#[test]
fn camera_candidates_and_folds_are_scored_in_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text: String = (std::fs::read_to_string(root.join("configs/ur10e-camera.yaml")).unwrap())
        .lines()
        .filter(|l| !l.starts_with("model:") && !l.starts_with("output:"))
        .map(|l| {
            l.replace(
                "file: data/",
                &format!("file: {}/configs/data/", root.display()),
            )
        })
        .map(|l| l.replace("../robots/", &format!("{}/robots/", root.display())))
        .map(|l| format!("{l}\n"))
        .collect();
    let path = dir.path().join("camera.yaml");
    std::fs::write(&path, text).unwrap();
    let kincal = |args: &[&str]| crate::common::kincal_ok(args).0;
    let out = dir.path().join("auto");
    let stdout = kincal(&[
        "calibrate",
        path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout.contains("held-out (px)"), "{stdout}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let sel = &v["model_selection"];
    assert_eq!(sel["unit"], "px");
    // measured 0.445 to 0.457 px (the image noise is 0.3 px per coordinate: 0.42 px per point)
    for r in sel["candidates"].as_array().unwrap() {
        let e = r["held_out"].as_f64().unwrap();
        assert!((0.40..0.50).contains(&e), "{r}");
    }
    selection_rows_match(
        &std::fs::read_to_string(out.join("report.html")).unwrap(),
        sel,
        1.0,
    );
    let cv = dir.path().join("cv");
    kincal(&[
        "cross-validate",
        path.to_str().unwrap(),
        "--by",
        "image",
        "--out",
        cv.to_str().unwrap(),
    ]);
    let html = std::fs::read_to_string(cv.join("crossval.html")).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cv.join("crossval.json")).unwrap()).unwrap();
    let g = json["settings"][0]["consistency_gmean"].as_f64().unwrap();
    let shown = format!("<span id=\"gmean\" data-v=\"{g:e}\">{g:.4}</span> px");
    assert!(html.contains(&shown), "crossval.html lacks {shown}");
    let svg = std::fs::read_to_string(cv.join("crossval.svg")).unwrap();
    assert!(
        svg.contains("left-out RMS of a residual point, px"),
        "crossval.svg axis"
    );
    assert!(
        svg.contains(&format!("geometric mean {g:.4} px")),
        "crossval.svg legend"
    );
}

#[test]
fn cross_validate_by_series_leaves_out_each_series_of_a_probe_point_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = load(&write_run(dir.path(), false));
    cfg.raw.model = Some("dh".into());
    let cv = kincal::crossval::run_config(cfg, kincal::crossval::Split::Series, None).unwrap();
    let folds = &cv.settings[0].folds;
    // 3 fixed points x 3 payloads, each series of the one `file:` left out in turn
    assert_eq!(folds.len(), 9);
    assert_eq!(folds[0].left_out, "points/series 1");
    for f in folds {
        // a left-out series of a rigid truth: its consistency about its own mean is the noise
        // (1.596 x NOISE_MM mean distance; measured within 1.2x), far below the nominal's
        assert!(
            f.calibrated.consistency < 1.5 * 1.596 * NOISE_MM * 1e-3,
            "{f:?}"
        );
        assert!(
            f.nominal.consistency > 20.0 * f.calibrated.consistency,
            "{f:?}"
        );
    }
}

/// Above `LARGE_ROWS` rows the candidates see a subsample: every s-th row of each series and,
/// of a file with more than `LARGE_SERIES` series, every t-th series; not where a `distance`
/// block names series (it would lose the series it names).
#[test]
fn a_large_run_is_subsampled_by_rows_and_by_series() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("robot.dh.yaml"), UR10E_DH).unwrap();
    let mut s = format!("series,{}\n", model().joint_names.join(","));
    for k in 0..300 {
        for r in 0..100 {
            let q: Vec<String> = (0..6)
                .map(|j| format!("{}", 0.01 * (k + r + j) as f64))
                .collect();
            let _ = writeln!(s, "s{k},{}", q.join(","));
        }
    }
    std::fs::write(dir.path().join("probe.csv"), s).unwrap();
    let text = "robot: {dh: robot.dh.yaml}\ntool: {xyz: [0, 0, 100]}\nmeasurements:\n  - {name: points, type: probe-point, file: probe.csv}\n";
    let count = |extra: &str| {
        let p = dir.path().join("run.yaml");
        std::fs::write(&p, format!("{text}{extra}")).unwrap();
        let out = tempfile::tempdir().unwrap();
        let (small, stride, every) = select::subsample(&load(&p), out.path()).unwrap().unwrap();
        let f = small.raw.measurements[0]["file"]
            .as_str()
            .unwrap()
            .to_string();
        let body = std::fs::read_to_string(f).unwrap();
        let series: std::collections::BTreeSet<&str> = body
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap())
            .collect();
        (
            stride,
            every,
            series.len(),
            body.lines().count() - 1,
            series.contains("s0"),
        )
    };
    // 300 series: every 3rd kept (100), 10000 rows of them: every row of each
    assert_eq!(count(""), (1, 3, 100, 10_000, true));
    // a distance naming series: all 300 kept, every 3rd row (34 of each 100)
    let named = "  - {name: d, type: distance, between: [points/s0, points/s1], length: 0.05}\n";
    assert_eq!(count(named), (3, 1, 300, 300 * 34, true));
}

/// Tracker / pose / camera CSV files are thinned by whole poses: every s-th `pose` label with
/// all its rows (else `image` label, else every s-th row), and not at all where a `target`
/// column without `pose` may put several rows into one pose.
#[test]
fn a_large_pose_file_is_subsampled_by_whole_poses() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("robot.dh.yaml"), UR10E_DH).unwrap();
    let joints = model().joint_names.join(",");
    // 7500 poses of 2 rows (two targets): 15,000 rows
    let mut labelled = format!("{joints},pose,target,x,y,z\n");
    let mut unlabelled = format!("{joints},target,x,y,z\n");
    for k in 0..7500 {
        let q: Vec<String> = (0..6)
            .map(|j| format!("{}", 1e-4 * (k + j) as f64))
            .collect();
        for t in ["a", "b"] {
            let _ = writeln!(labelled, "{},c{k},{t},1,2,3", q.join(","));
            let _ = writeln!(unlabelled, "{},{t},1,2,3", q.join(","));
        }
    }
    std::fs::write(dir.path().join("poses.csv"), labelled).unwrap();
    std::fs::write(dir.path().join("plain.csv"), unlabelled).unwrap();
    let run = |file: &str| {
        let p = dir.path().join("run.yaml");
        std::fs::write(
            &p,
            format!("robot: {{dh: robot.dh.yaml}}\nmeasurements:\n  - {{name: trk, type: tracker, file: {file}}}\n"),
        )
        .unwrap();
        let out = tempfile::tempdir().unwrap();
        let (small, stride, _) = select::subsample(&load(&p), out.path()).unwrap().unwrap();
        let f = small.raw.measurements[0]["file"]
            .as_str()
            .unwrap()
            .to_string();
        (stride, std::fs::read_to_string(dir.path().join(f)).unwrap())
    };
    let (stride, body) = run("poses.csv");
    assert_eq!(stride, 2);
    let mut per_pose: std::collections::BTreeMap<String, usize> = Default::default();
    for l in body.lines().skip(1) {
        *per_pose
            .entry(l.split(',').nth(6).unwrap().to_string())
            .or_default() += 1;
    }
    // every other pose, each with both of its rows
    assert_eq!(per_pose.len(), 3750);
    assert!(per_pose.values().all(|&n| n == 2));
    assert!(per_pose.contains_key("c0") && !per_pose.contains_key("c1"));
    // targets without a pose label: the file as it is
    let (_, body) = run("plain.csv");
    assert_eq!(body.lines().count(), 15_001);
}

/// The `joint-harmonics` candidate carries its physical range as a prior ([`select::HARMONICS_MAX`]
/// over [`select::BOUND_SIGMAS`], centred on zero): on the nine panda_2 placements the ball sits
/// close to joint 7's axis, and without the prior that joint's amplitudes go where the noise
/// takes them (3.4 deg), with it they stay at the rigid arm and the placements held out do not
/// get worse.
#[test]
#[cfg_attr(
    not(kincal_shared_data),
    ignore = "needs ../shared/data/mukca beside the project"
)]
fn the_harmonics_candidate_keeps_the_amplitudes_the_data_cannot_see_at_zero() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/mukca-panda2-all.yaml");
    let base = load(&path);
    let sel = base.raw.selection.clone().unwrap_or_default();
    let c = Candidate {
        model: select::Model::Dh,
        weak: None,
        prior: Some(0.3),
        extensions: vec![Extension::Harmonics],
    };
    let with = c.apply(&base, &sel);
    let mut without = with.clone();
    without
        .raw
        .parameters
        .retain(|r| !r.pattern.contains("harmonics"));
    assert_eq!(without.raw.parameters.len() + 1, with.raw.parameters.len());
    let mut out = Vec::new();
    for cfg in [with, without] {
        let run = calibrate::prepare_config(cfg.clone(), None).unwrap();
        let fit = calibrate::solve(&run, |_| {}).unwrap();
        let largest = (run.problem.params.params.iter().zip(&fit.x))
            .filter(|(p, _)| p.name.starts_with("elastic_harmonics."))
            .map(|(_, v)| v.abs())
            .fold(0.0, f64::max);
        let cv =
            kincal::crossval::run_config(cfg, kincal::crossval::Split::Folds(5), None).unwrap();
        out.push((largest, cv.settings[0].consistency_gmean));
    }
    eprintln!(
        "largest amplitude, held-out consistency: with the prior {:?}, without {:?}",
        out[0], out[1]
    );
    // Measured 2026-12-24: with the prior the largest amplitude 0.79 mrad (0.045 deg, within
    // the 1 mrad range), without it 60 mrad (panda_joint7.sin1); held out by placement
    // 0.32065 mm against 0.32169 (0.9968x). Guards: the range; half the unregularised
    // amplitude; the held-out ratio 0.2 % above the measured.
    assert!(out[0].0 < select::HARMONICS_MAX, "{out:?}");
    assert!(out[1].0 > 0.03, "{out:?}");
    assert!(out[0].1 < 0.999 * out[1].1, "{out:?}");
}

/// `check` and `cross-validate` do not select: on a config without a model they say which
/// model they fit instead (the stated default), and say nothing when the config names it.
#[test]
fn check_and_cross_validate_name_the_model_they_fit_for_an_auto_config() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_run(dir.path(), false);
    // what the command prints (check: its warnings on stdout, cross-validate: on stderr)
    let stderr = |args: &[&str]| {
        let (out, err) = crate::common::kincal_ok(args);
        err + &out
    };
    let p = path.to_str().unwrap();
    let out = dir.path().join("cv");
    let cv = [
        "cross-validate",
        p,
        "--by",
        "series",
        "--out",
        out.to_str().unwrap(),
    ];
    for (args, command) in [(&["check", p][..], "check"), (&cv[..], "cross-validate")] {
        let e = stderr(args);
        assert!(
            e.contains(&format!(
                "`{command}` fits the stated default `dh` throughout"
            )),
            "{e}"
        );
    }
    // in the documents too: check --json's warnings, crossval.json's
    let json: serde_json::Value = serde_json::from_str(&stderr(&["--json", "check", p])).unwrap();
    assert!(
        json["warnings"]
            .to_string()
            .contains("`check` fits the stated default")
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("crossval.json")).unwrap()).unwrap();
    assert!(
        json["warnings"]
            .to_string()
            .contains("`cross-validate` fits the stated default")
    );
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, format!("model: dh\n{text}")).unwrap();
    for args in [&["check", p][..], &cv[..]] {
        assert!(!stderr(args).contains("stated default"));
    }
}

/// A `payload` column of an `evaluate:` file holds masses: a negative one is refused naming the
/// entry, the file and line, as a training row's is (before, the held-out numbers silently
/// fell back to the kinematic model alone, said only in report.md).
#[test]
fn a_held_out_payload_that_is_not_a_mass_is_refused_naming_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_run(dir.path(), true);
    with_payload_column(dir.path());
    let text = std::fs::read_to_string(dir.path().join("column.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[3] = format!("{},-5", lines[3].rsplit_once(',').unwrap().0);
    std::fs::write(dir.path().join("bad.csv"), lines.join("\n") + "\n").unwrap();
    let yaml = std::fs::read_to_string(&path).unwrap();
    let (head, _) = yaml.split_once("selection:").unwrap();
    std::fs::write(
        &path,
        format!(
            "model: dh\n{}  - {{name: elastic, type: elastostatic, series_payload: {{p0_5: 5, p1_5: 5, p2_5: 5, p0_10: 10, p1_10: 10, p2_10: 10}}}}\nevaluate:\n  - {{name: ho, file: bad.csv}}\n",
            head.replace("solver:", "_solver:").split("_solver:").next().unwrap()
        ),
    )
    .unwrap();
    let e = calibrate::prepare_config(load(&path), None)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("evaluate[0] (`ho`): ")
            && e.contains("bad.csv:4: column `payload`: -5 kg is not a mass"),
        "{e}"
    );
}
