//! The poses and pose Jacobians of rows corrected by model extensions (`Applied::fill`: the
//! joint frames, `dq`, the pose Jacobian at `q + dq` and the extension columns
//! `(d pose / d q)(d dq / d p_ext)`) pinned to the numbers of the implementation before the
//! per-row cost work (kincal `main` at cbb1281, `tests/fixtures/extension_pin.json`), to 1e-12
//! of each array's largest value: a URDF robot (full error model, link masses from the URDF
//! inertials) with `elastostatic` and `joint-harmonics` together, and a DH robot with each
//! alone. Also: a block of more than `PARALLEL_ROWS` rows gives every row the bits of the same
//! row filled alone.
//!
//! Regenerate the fixture (only on purpose, from an implementation known to be right):
//! `KINCAL_WRITE_PIN=1 cargo test --release --test kincal extension_pin::`.

use kincal::problem::PoseBuffers;
use kincal::simulate::Rng;
use std::fmt::Write as _;
use std::path::Path;

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/extension_pin.json"
);

/// (case name, robot file, robot key, extension blocks, rows)
const CASES: [(&str, &str, &str, &str, usize); 3] = [
    (
        "urdf_full_both",
        "ur10e.urdf",
        "urdf",
        "  - {name: e, type: elastostatic, payload_com: [0.01, 0, 0.05]}\n  - {name: h, type: joint-harmonics, joints: [shoulder_lift_joint, elbow_joint, wrist_2_joint], orders: [1, 3]}\n",
        10,
    ),
    (
        "dh_elastostatic",
        "ur10e.dh.yaml",
        "dh",
        "  - {name: e, type: elastostatic}\n",
        8,
    ),
    (
        "dh_harmonics",
        "ur10e.dh.yaml",
        "dh",
        "  - {name: h, type: joint-harmonics, orders: [1, 2]}\n",
        8,
    ),
];

/// A run of `case` with `rows` tracker rows (payloads 0..10 kg) and a parameter vector away
/// from the nominal one (geometry, compliances, harmonic amplitudes all non-zero).
fn setup(
    dir: &Path,
    case: &(&str, &str, &str, &str, usize),
    rows: usize,
) -> (kincal::calibrate::Run, Vec<f64>) {
    let (name, robot, key, blocks, _) = *case;
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("robots")
            .join(robot),
        dir.join(robot),
    )
    .unwrap();
    let names = [
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ];
    let mut s = format!("{},x,y,z,payload\n", names.join(","));
    let mut rng = Rng::new(17);
    for r in 0..rows {
        for _ in 0..6 {
            let _ = write!(s, "{},", rng.range(-2.5, 2.5));
        }
        let _ = writeln!(
            s,
            "{},{},{},{}",
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            0.5,
            (r % 3) * 5
        );
    }
    std::fs::write(dir.join(format!("{name}.csv")), s).unwrap();
    let cfg = dir.join(format!("{name}.yaml"));
    std::fs::write(
        &cfg,
        format!("robot: {{{key}: {robot}}}\ntool: {{xyz: [0.01, -0.02, 0.15], init: given}}\nmeasurements:\n  - {{name: t, type: tracker, file: {name}.csv}}\n{blocks}"),
    )
    .unwrap();
    let run = kincal::calibrate::prepare(&cfg, None).unwrap();
    let mut x = run.problem.params.values();
    let nk = run.problem.n_kin();
    for (i, v) in x.iter_mut().enumerate() {
        let p = &run.problem.params.params[i];
        let t = (i as f64 * 0.7).sin();
        if i < nk {
            *v += 1e-3 * t;
        } else if p.name.ends_with(".compliance") {
            *v = 1e-4 * (1.5 + t);
        } else if p.name.contains(".sin") || p.name.contains(".cos") {
            *v = 2e-3 * t;
        }
    }
    (run, x)
}

/// Poses, orientations and both pose Jacobians of the tracker rows (angular Jacobian asked).
fn filled(run: &kincal::calibrate::Run, x: &[f64]) -> (usize, PoseBuffers) {
    let pr = &run.problem;
    let prep = pr.model.prepare(&x[..pr.n_kin()]);
    let mut buf = PoseBuffers {
        skip_rotation_jacobian: false,
        ..Default::default()
    };
    let ext = pr.extensions.as_ref().unwrap();
    let w = ext
        .fill(
            0,
            &pr.model,
            &prep,
            &pr.instances[0].q,
            None,
            x,
            true,
            &mut buf,
        )
        .unwrap();
    (w, buf)
}

fn arrays(buf: &PoseBuffers) -> [(&'static str, Vec<f64>); 4] {
    [
        ("position", buf.position.iter().flatten().copied().collect()),
        ("rotation", buf.rotation.iter().flatten().copied().collect()),
        ("dpos", buf.dpos.clone()),
        ("drot", buf.drot.clone()),
    ]
}

#[test]
fn extension_poses_and_jacobians_match_the_pinned_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let mut out = serde_json::Map::new();
    let pinned: Option<serde_json::Value> = if std::env::var_os("KINCAL_WRITE_PIN").is_some() {
        None
    } else {
        Some(serde_json::from_str(&std::fs::read_to_string(FIXTURE).unwrap()).unwrap())
    };
    for case in &CASES {
        let (run, x) = setup(dir.path(), case, case.4);
        let (w, buf) = filled(&run, &x);
        assert_eq!(buf.dpos.len(), case.4 * 3 * w);
        assert!(w > run.problem.n_kin(), "{}: no extension columns", case.0);
        let mut entry = serde_json::Map::new();
        entry.insert("width".into(), w.into());
        for (name, v) in arrays(&buf) {
            match &pinned {
                None => {
                    entry.insert(name.into(), v.into());
                }
                Some(p) => {
                    let want: Vec<f64> = serde_json::from_value(p[case.0][name].clone()).unwrap();
                    assert_eq!(p[case.0]["width"].as_u64(), Some(w as u64), "{}", case.0);
                    assert_eq!(want.len(), v.len(), "{} {name}", case.0);
                    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
                    let worst = want
                        .iter()
                        .zip(&v)
                        .map(|(a, b)| (a - b).abs() / scale)
                        .fold(0.0f64, f64::max);
                    eprintln!("{} {name}: worst relative difference {worst:.2e}", case.0);
                    assert!(worst < 1e-12, "{} {name}: {worst:e}", case.0);
                }
            }
        }
        out.insert(case.0.into(), entry.into());
    }
    if pinned.is_none() {
        std::fs::write(FIXTURE, serde_json::to_string(&out).unwrap()).unwrap();
        eprintln!("wrote {FIXTURE}");
    }
}

#[test]
fn rows_filled_in_parallel_blocks_have_the_bits_of_rows_filled_alone() {
    let dir = tempfile::tempdir().unwrap();
    let rows = kincal::problem::PARALLEL_ROWS + 300;
    let (run, x) = setup(dir.path(), &CASES[0], rows);
    let (w, all) = filled(&run, &x);
    let pr = &run.problem;
    let prep = pr.model.prepare(&x[..pr.n_kin()]);
    let ext = pr.extensions.as_ref().unwrap();
    for r in [0, 255, 256, 1023, rows - 1] {
        let mut one = PoseBuffers::default();
        let q = &pr.instances[0].q.select(&[r]);
        // the loads of row r: a problem of that row alone
        let mut applied = kincal::extension::Applied::default();
        for a in &ext.list {
            applied.list.push(kincal::extension::Active {
                index: a.index,
                name: a.name.clone(),
                type_name: a.type_name.clone(),
                extension: a.extension.clone(),
                own_start: a.own_start,
                own_len: a.own_len,
                load: vec![a.load[0].as_ref().map(|l| vec![l[r]])],
            });
        }
        assert_eq!(
            applied
                .fill(0, &pr.model, &prep, q, None, &x, true, &mut one)
                .unwrap(),
            w
        );
        assert_eq!(one.position[0], all.position[r], "row {r}");
        assert_eq!(one.rotation[0], all.rotation[r], "row {r}");
        assert_eq!(
            one.dpos[..],
            all.dpos[r * 3 * w..(r + 1) * 3 * w],
            "row {r}"
        );
        assert_eq!(
            one.drot[..],
            all.drot[r * 3 * w..(r + 1) * 3 * w],
            "row {r}"
        );
    }
}
