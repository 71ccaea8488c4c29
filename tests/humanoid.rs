//! The humanoid case of issue 27 (docs/model-selection.md, "The humanoid case"), simulated:
//! robots/humanoid9.urdf (a 9-joint torso + arm with consecutive fixed joints and a mocap marker
//! at the tip), a hidden truth with every URDF origin (the fixed ones too) perturbed, 61 random
//! configurations within the limits seen by a `tracker` (the marker, mocap noise), and 200
//! fresh configurations held out. The calibrated robot predicts the noise-free marker of the
//! fresh configurations; the candidates of `model: auto` are compared with each other and with
//! the noise bound.

use kincal::calibrate::{prepare_config, solve};
use kincal::config::Config;
use kincal::kinematics::KinematicModel;
use kincal::model::urdf::parse_urdf;
use kincal::run::{Outcome, Run};
use kincal::simulate::Rng;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::Path;

const URDF: &str = include_str!("../robots/humanoid9.urdf");
/// Mocap noise per axis (m).
const NOISE: f64 = 0.15e-3;
/// Training configurations (the 61 poses).
const TRAIN: usize = 61;
/// Fresh configurations held out.
const FRESH: usize = 200;
/// Perturbation of every URDF origin: translation per axis (m), rotation per rpy angle (rad).
const ORIGIN_LENGTH: f64 = 1.0e-3;
const ORIGIN_ANGLE: f64 = 0.15 * std::f64::consts::PI / 180.0;

/// The truth: the URDF text with every `<origin xyz rpy>` (movable and fixed joints) perturbed
/// by `scale` x [`ORIGIN_LENGTH`] / [`ORIGIN_ANGLE`] per component (normal), plus `extra`
/// (joint, component 0..6 of xyz rpy, value) on top.
fn truth_urdf(rng: &mut Rng, extra: &[(&str, usize, f64)], scale: f64) -> String {
    let mut out = String::new();
    let mut joint = String::new();
    for line in URDF.lines() {
        if let Some(rest) = line.trim().strip_prefix("<joint name=\"") {
            joint = rest.split('"').next().unwrap().to_string();
        }
        let Some(start) = line.find("<origin xyz=\"") else {
            let _ = writeln!(out, "{line}");
            continue;
        };
        let attr = |name: &str| -> Vec<f64> {
            let at = line.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
            let end = at + line[at..].find('"').unwrap();
            line[at..end]
                .split_whitespace()
                .map(|v| v.parse().unwrap())
                .collect()
        };
        let mut v: Vec<f64> = attr("xyz").into_iter().chain(attr("rpy")).collect();
        for (c, x) in v.iter_mut().enumerate() {
            *x += scale * if c < 3 { ORIGIN_LENGTH } else { ORIGIN_ANGLE } * rng.normal();
            for &(j, k, d) in extra {
                if j == joint && k == c {
                    *x += d;
                }
            }
        }
        let _ = writeln!(
            out,
            "{}<origin xyz=\"{:e} {:e} {:e}\" rpy=\"{:e} {:e} {:e}\"/>",
            &line[..start],
            v[0],
            v[1],
            v[2],
            v[3],
            v[4],
            v[5]
        );
    }
    out
}

/// The marker position (base frame) of a chain at `q`.
struct Fk(kincal::kinematics::Prepared);

impl Fk {
    fn of_urdf(text: &str) -> Fk {
        let chain = parse_urdf(text, "truth.urdf", None, None).unwrap().chain;
        let model = KinematicModel::full(&chain);
        Fk(model.prepare(&model.params.nominals()))
    }
    fn marker(&self, q: &[f64]) -> Vector3<f64> {
        self.0.pose(q).position
    }
}

/// Random configurations within the limits.
fn configurations(n: usize, seed: u64) -> Vec<Vec<f64>> {
    let chain = parse_urdf(URDF, "humanoid9.urdf", None, None)
        .unwrap()
        .chain;
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            (chain.joints.iter())
                .map(|j| rng.range(j.lower.unwrap(), j.upper.unwrap()))
                .collect()
        })
        .collect()
}

/// The mocap frame (base in the mocap frame).
fn mocap_frame() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1.9, -0.7, 0.95),
        UnitQuaternion::from_euler_angles(0.01, -0.02, 2.6),
    )
}

/// A simulated experiment in `dir`: the nominal URDF, the training CSV (mm) and the held-out
/// noise-free marker points of the fresh configurations (m, mocap frame).
struct Experiment {
    dir: tempfile::TempDir,
    fresh: Vec<(Vec<f64>, Vector3<f64>)>,
}

fn experiment(extra: &[(&str, usize, f64)], scale: f64, seed: u64) -> Experiment {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("humanoid9.urdf"), URDF).unwrap();
    let truth = truth_urdf(&mut Rng::new(seed), extra, scale);
    std::fs::write(dir.path().join("truth.urdf"), &truth).unwrap();
    let fk = Fk::of_urdf(&truth);
    let frame = mocap_frame();
    let chain = parse_urdf(URDF, "humanoid9.urdf", None, None)
        .unwrap()
        .chain;
    let mut rng = Rng::new(seed + 1);
    let mut csv = format!("{},x,y,z\n", chain.joint_names().join(","));
    for q in configurations(TRAIN, seed + 2) {
        let m = frame * Point3::from(fk.marker(&q));
        let v: Vec<String> = q.iter().map(|v| format!("{v:e}")).collect();
        let _ = writeln!(
            csv,
            "{},{:e},{:e},{:e}",
            v.join(","),
            (m.x + NOISE * rng.normal()) * 1e3,
            (m.y + NOISE * rng.normal()) * 1e3,
            (m.z + NOISE * rng.normal()) * 1e3
        );
    }
    std::fs::write(dir.path().join("train.csv"), csv).unwrap();
    let fresh = configurations(FRESH, seed + 3)
        .into_iter()
        .map(|q| {
            let m = (frame * Point3::from(fk.marker(&q))).coords;
            (q, m)
        })
        .collect();
    Experiment { dir, fresh }
}

/// The run config; `model` and `identifiability` lines as given (empty: the default `auto`).
fn config(dir: &Path, lines: &str) -> Config {
    let path = dir.join(format!("run-{}.yaml", lines.len()));
    std::fs::write(
        &path,
        format!(
            "robot: {{urdf: humanoid9.urdf}}\nunits: {{length: mm, angle: deg}}\ntool: {{xyz: [0, 0, 0]}}\n\
             parameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: mocap, type: tracker, file: train.csv, length_unit: mm}}\n\
             solver: {{method: lm, max_iterations: 100}}\n{lines}"
        ),
    )
    .unwrap();
    let mut c = Config::load(&path).unwrap();
    c.quiet = true;
    c
}

/// Held-out RMS and mean 3D error (m) of a solved run on the fresh configurations.
fn held_out(run: &Run, out: &Outcome, fresh: &[(Vec<f64>, Vector3<f64>)]) -> (f64, f64) {
    let params = &run.problem.params.params;
    let at = |n: &str| out.x[params.iter().position(|p| p.name == n).unwrap()];
    let frame = Isometry3::from_parts(
        Translation3::new(at("mocap.x"), at("mocap.y"), at("mocap.z")),
        UnitQuaternion::from_euler_angles(at("mocap.roll"), at("mocap.pitch"), at("mocap.yaw")),
    );
    let prep = run.problem.model.prepare(&out.x[..run.problem.n_kin()]);
    let (mut s2, mut s1) = (0.0, 0.0);
    for (q, m) in fresh {
        let e = ((frame * Point3::from(prep.pose(q).position)).coords - m).norm();
        s2 += e * e;
        s1 += e;
    }
    let n = fresh.len() as f64;
    ((s2 / n).sqrt(), s1 / n)
}

/// A candidate's fit: its held-out RMS and mean error (m), the estimated parameter count and
/// the largest origin translation correction (m).
struct Scored {
    label: String,
    rms: f64,
    mean: f64,
    free: usize,
    weak: usize,
    largest: f64,
}

fn score(e: &Experiment, cfg: Config, label: &str) -> Scored {
    let run = prepare_config(cfg, None).unwrap();
    let out = solve(&run, |_| {}).unwrap();
    let (rms, mean) = held_out(&run, &out, &e.fresh);
    let params = &run.problem.params.params;
    let tool = run.problem.model.tool_params;
    let largest = (0..run.problem.n_kin())
        .filter(|i| !tool.contains(i) && params[*i].unit == kincal::params::Unit::Metre)
        .map(|i| (out.x[i] - params[i].nominal).abs())
        .fold(0.0, f64::max);
    Scored {
        label: label.into(),
        rms,
        mean,
        free: out.free.len(),
        weak: out.weak.iter().filter(|w| !w.kept).count(),
        largest,
    }
}

/// The candidates of `model: auto` for this run (`model: full`: the DH candidates are scored by
/// `auto` itself), and the complete model without priors.
const CANDIDATES: [(&str, &str); 7] = [
    ("full weak=hold prior=1x", "model: full\n"),
    (
        "full weak=prior prior=1x",
        "model: full\nidentifiability: {weak: prior}\n",
    ),
    (
        "full weak=estimate prior=1x",
        "model: full\nidentifiability: {weak: estimate}\n",
    ),
    (
        "full weak=hold prior=0.3x",
        "model: full\nidentifiability: {prior_scale: 0.3}\n",
    ),
    (
        "full weak=hold prior=3x",
        "model: full\nidentifiability: {prior_scale: 3}\n",
    ),
    (
        "full weak=hold priors=none",
        "model: full\nidentifiability: {priors: none}\n",
    ),
    (
        "full weak=estimate priors=none",
        "model: full\nidentifiability: {weak: estimate, priors: none}\n",
    ),
];

/// Every candidate, then `auto` (the default: no `model:`) with the label of its choice.
fn table(e: &Experiment) -> Vec<Scored> {
    let mut rows: Vec<Scored> = (CANDIDATES.iter())
        .map(|(label, lines)| score(e, config(e.dir.path(), lines), label))
        .collect();
    let s = kincal::select::select(&config(e.dir.path(), "")).unwrap();
    eprint!("{}", kincal::choice::table(&s.selection));
    rows.push(score(
        e,
        s.config,
        &format!("auto ({})", s.selection.chosen),
    ));
    for r in &rows {
        eprintln!(
            "{:44} held out rms {:.4} mm mean {:.4} mm; {} free, {} weak, largest translation {:.2} mm",
            r.label,
            r.rms * 1e3,
            r.mean * 1e3,
            r.free,
            r.weak,
            r.largest * 1e3
        );
    }
    rows
}

/// What the noise allows (RMS of a fresh 3D marker point): a least-squares fit of `p` free
/// parameters to `m` residuals of per-axis noise `sigma` predicts a fresh point with RMS
/// `sigma sqrt(3 p / m)` (the mean leverage of a training row is `p / m`); here `p` = 39 (see
/// the test), `m` = 3 x 61: 0.1199 mm.
fn noise_bound(free: usize) -> f64 {
    NOISE * (3.0 * free as f64 / (3 * TRAIN) as f64).sqrt()
}

/// The complete model of the chain seen at one point: 4 per revolute joint (its axis line
/// relative to the previous one), 3 for the marker and none for the base (the mocap frame's
/// 6 take the base and the first axis's 4 - 4 = 0 more): 4 x 9 + 3 = 39 identifiable.
const IDENTIFIABLE: usize = 4 * 9 + 3;

/// A truth 1 mm / 0.15 deg off the drawing at every URDF origin (fixed joints too), with larger
/// errors at the torso, whose joints move over narrow ranges only (a 0.4 deg tilt of the torso
/// roll joint's origin, a 0.3 deg chest roll, the shoulder mount 2 mm off sideways).
///
/// Before the rank selection's swaps (`identify::SWAP_COEFFICIENT`) the complete model held the
/// shoulder's z translation and kept the torso roll axis translation with the shoulder's x,
/// parallel but for the chest's 2.9 deg tilt: the default (`model: full`, hold, priors 1x)
/// predicted the fresh poses with 0.534 mm RMS (4.5x the bound), 0.3x priors 0.577, 3x 0.561,
/// without priors hold 0.561 (the torso translation weak and held) and estimate 0.116 (with
/// corrections of +-48 mm), and `auto` chose `dh` (0.116). Now every candidate with priors at
/// 1x or wider is at the bound.
#[test]
fn the_humanoid_arm_reaches_the_noise_bound_with_every_weak_policy() {
    let extra = [
        ("torso_roll", 4usize, 0.4f64.to_radians()),
        ("chest_fixed", 3, 0.3f64.to_radians()),
        ("shoulder_mount_fixed", 1, 2e-3),
    ];
    let e = experiment(&extra, 1.0, 7);
    let rows = table(&e);
    let bound = noise_bound(IDENTIFIABLE);
    // the parameterisation of the folded fixed joints: every identifiable direction of the
    // complete model estimated, none twice (the rank is the complete model's count)
    for r in &rows {
        assert_eq!(r.free + r.weak, IDENTIFIABLE, "{}", r.label);
    }
    let get = |l: &str| rows.iter().find(|r| r.label == l).unwrap();
    let auto = rows.last().unwrap();
    let best = rows[..rows.len() - 1]
        .iter()
        .map(|r| r.rms)
        .fold(f64::INFINITY, f64::min);
    // measured: auto 0.1159 mm (dh, 0.967 of the bound), best 0.1159; the default of
    // `model: full` 0.1186 (0.989); guards 1.1x the bound, 5 % of the best
    assert!(auto.rms < 1.1 * bound, "auto {} vs bound {bound}", auto.rms);
    assert!(auto.rms < 1.05 * best, "auto {} vs best {best}", auto.rms);
    let hold = get("full weak=hold prior=1x");
    assert!(auto.rms <= hold.rms.max(1.05 * best));
    for l in [
        "full weak=hold prior=1x",
        "full weak=prior prior=1x",
        "full weak=estimate prior=1x",
        "full weak=hold prior=3x",
        "full weak=hold priors=none",
        "full weak=estimate priors=none",
    ] {
        let r = get(l);
        assert!(r.rms < 1.1 * bound, "{l}: {} vs bound {bound}", r.rms);
        // the corrections stay physical: no pair of nearly parallel translations
        // (measured at most 2.32 mm; before the swaps 48-69 mm without priors on such truths)
        assert!(r.largest < 5e-3, "{l}: {} m", r.largest);
    }
}

/// A poor start: the drawing 5x further off (5 mm / 0.75 deg per origin). The start does not
/// trap the solver: the complete model without priors and the DH model (another
/// parameterisation, from its own start) reach the same optimum (measured 0.1774 mm both, 1.48x
/// the bound of this draw of poses). The tolerance priors then pull toward a drawing they no
/// longer describe (1x: 0.3467 mm, 0.3x: 1.596 mm, 3x: 0.1919 mm); `auto` scores them and
/// picks the best in hindsight (measured: dh, 0.1774 mm; guard 5 %).
#[test]
fn a_poor_start_is_left_to_the_prior_strength() {
    let e = experiment(&[], 5.0, 9);
    let rows = table(&e);
    let dh = score(&e, config(e.dir.path(), "model: dh\n"), "dh weak=hold");
    eprintln!("dh held out rms {:.4} mm", dh.rms * 1e3);
    let get = |l: &str| rows.iter().find(|r| r.label == l).unwrap();
    for l in [
        "full weak=hold priors=none",
        "full weak=estimate priors=none",
    ] {
        let r = get(l);
        assert!(
            (r.rms / dh.rms - 1.0).abs() < 0.01,
            "{l} {} vs dh {}",
            r.rms,
            dh.rms
        );
    }
    let auto = rows.last().unwrap();
    let best = rows[..rows.len() - 1]
        .iter()
        .map(|r| r.rms)
        .fold(dh.rms, f64::min);
    assert!(auto.rms < 1.05 * best, "auto {} vs best {best}", auto.rms);
    // the priors at 1x cost something here, and 0.3x much more (not a limit: a measurement)
    assert!(get("full weak=hold prior=0.3x").rms > 2.0 * best);
}
