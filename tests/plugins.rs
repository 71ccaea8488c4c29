//! Dynamic plugins through the C ABI: the example `plane-contact` cdylib loaded and used in a
//! simulated calibration end to end (truth recovered), and faulty libraries (no entry symbol,
//! another ABI major, a panic inside a call) giving clear errors while the host lives.
//! The cdylibs are dev-dependencies, built by the same `cargo test` (tests/common/build_plugins.rs).

use crate::common::build_plugins::{lib_file, test_plugins_dir};
use crate::common::{UR10E_DH, dh};
use kincal::calibrate;
use kincal::identify::Verdict;
use kincal::kinematics::KinematicModel;
use kincal::params::Unit;
use kincal::plugin_host::{self, HostError};
use kincal::simulate::{Rng, Spec, generate_poses};
use kincal_plugin_sdk::{MeasurementFactory, Output, Poses, Table};
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn plugin(name: &str) -> PathBuf {
    lib_file(test_plugins_dir(), name)
}

fn kincal(args: &[&str], env: &[(&str, &Path)]) -> (bool, String, String) {
    crate::common::kincal_run(args, None, env).split()
}

#[test]
fn the_example_plugin_describes_itself_through_the_abi() {
    let f = plugin_host::load(&plugin("kincal-plane-contact")).unwrap();
    assert_eq!(f.type_name(), "plane-contact");
    assert_eq!(f.version(), env!("CARGO_PKG_VERSION"));
    assert_eq!(f.config_keys(), &["normal"]);
    assert_eq!(f.parameters(), &["tilt_x", "tilt_y", "offset"]);
    // Same numbers as the crate used as a library, through the ABI.
    let table = Table {
        rows: 5,
        ..Default::default()
    };
    let cfg = serde_json::json!({"normal": [0.1, 0.0, 1.0]});
    let dynamic = f.create(&cfg, &table).unwrap();
    let builtin = kincal_plane_contact::PlaneContactFactory
        .create(&cfg, &table)
        .unwrap();
    assert_eq!(dynamic.own_params(), builtin.own_params());
    assert_eq!(dynamic.groups(), builtin.groups());
    assert_eq!(dynamic.gauge(), builtin.gauge());
    let pos: Vec<[f64; 3]> = (0..5).map(|i| [0.1 * i as f64, 0.3, -0.2]).collect();
    let rot = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; 5];
    let dpos: Vec<f64> = (0..5 * 3 * 2).map(|i| i as f64 * 0.01).collect();
    let poses = Poses {
        rows: 5,
        n_kin: 2,
        position: &pos,
        rotation: &rot,
        dpos: &dpos,
        drot: &dpos,
    };
    let mut outs = Vec::new();
    for m in [&dynamic, &builtin] {
        let (mut r, mut jk, mut jo) = (vec![0.0; 5], vec![0.0; 10], vec![0.0; 15]);
        m.evaluate(
            &poses,
            &[0.1, -0.2, 0.05],
            Output {
                residuals: &mut r,
                jac_kin: Some(&mut jk),
                jac_own: Some(&mut jo),
            },
        )
        .unwrap();
        let init = m.initial_own(&poses, &[0.0; 3]);
        outs.push((
            r,
            jk,
            jo,
            m.criterion(&[3.0, 4.0]),
            init.map_err(|e| e.to_string()),
        ));
    }
    assert_eq!(outs[0], outs[1]);
    assert_eq!(outs[0].3, 25.0);
    // the points above are collinear: the closed-form start says so, through the ABI too
    assert!(outs[0].4.as_ref().unwrap_err().contains("collinear"));
}

/// Points on a plane (normal `n`, through `c`) on a grid of +-`half` metres.
fn plane_points(n: &Vector3<f64>, c: Vector3<f64>, half: f64) -> Vec<[f64; 3]> {
    let u = n.cross(&Vector3::new(0.3, 1.0, 0.1)).normalize();
    let v = n.cross(&u);
    let mut out = Vec::new();
    for (a, b) in [
        (-1.0, -1.0),
        (1.0, -1.0),
        (-1.0, 1.0),
        (1.0, 1.0),
        (0.0, 0.0),
        (0.5, -0.3),
    ] {
        let p = c + (u * a + v * b) * half;
        out.push([p.x, p.y, p.z]);
    }
    out
}

fn spec(points: &[[f64; 3]], seed: u64) -> Spec {
    let mut s: Spec = serde_yaml::from_str(&format!(
        "robot: {{}}\nunits: {{length: m, angle: deg}}\ntool: [0.002, -0.003, 0.15]\nposes_per_point: 7\norientation_spread: 35\nseed: {seed}\n"
    ))
    .unwrap();
    s.point_list = Some(points.to_vec());
    s
}

fn csv_of(model: &KinematicModel, series: &[Vec<Vec<f64>>]) -> String {
    let mut s = model.joint_names.join(",");
    s.push('\n');
    for q in series.iter().flatten() {
        let row: Vec<String> = q.iter().map(|v| format!("{v:e}")).collect();
        let _ = writeln!(s, "{}", row.join(","));
    }
    s
}

/// Truth of the two planes: (hint, tilt_x, tilt_y, a point on the plane).
const PLANES: [([f64; 3], f64, f64, [f64; 3]); 2] = [
    ([0.0, 0.0, 1.0], 0.04, -0.07, [0.55, 0.35, 0.05]),
    ([1.0, 0.0, 0.0], -0.05, 0.03, [0.75, -0.1, 0.45]),
];

/// Write the data of both planes for the true parameters `truth`; returns the planes'
/// true `(tilt_x, tilt_y, offset)`.
fn write_plane_data(dir: &Path, model: &KinematicModel, truth: &[f64], seed: u64) -> Vec<[f64; 3]> {
    let mut rng = Rng::new(seed);
    let mut own = Vec::new();
    for (k, (hint, a, b, c)) in PLANES.iter().enumerate() {
        let n = kincal_plane_contact::PlaneContact::new(4, *hint)
            .unwrap()
            .normal(*a, *b);
        let n = Vector3::from(n);
        let c = Vector3::from(*c);
        let pts = plane_points(&n, c, 0.15);
        let (series, _) = generate_poses(&spec(&pts, seed + k as u64), model, truth, &mut rng)
            .expect("the plane points are reachable");
        std::fs::write(dir.join(format!("plane{k}.csv")), csv_of(model, &series)).unwrap();
        own.push([*a, *b, n.dot(&c)]);
    }
    own
}

fn plane_config(dir: &Path, lib: &Path) -> PathBuf {
    std::fs::write(dir.join("robot.dh.yaml"), UR10E_DH).unwrap();
    let cfg = format!(
        "robot: {{dh: robot.dh.yaml}}\nplugins: [{}]\ntool: {{xyz: [0.002, -0.003, 0.15], init: given}}\nparameters:\n  - {{match: \"*\", status: identify}}\nmeasurements:\n  - {{name: table, type: plane-contact, file: plane0.csv}}\n  - {{name: wall, type: plane-contact, file: plane1.csv, normal: [1, 0, 0]}}\nsolver: {{method: lm, max_iterations: 200, delta: 0.0, x_tol: 1.0e-15}}\noutput: {{dir: out}}\n",
        lib.display()
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

#[test]
fn simulated_plane_contact_calibration_through_the_dynamic_plugin_recovers_the_truth() {
    let lib = plugin("kincal-plane-contact");
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let dir = tempfile::tempdir().unwrap();
    let cfg = plane_config(dir.path(), &lib);
    let mut nominal = model.params.nominals();
    for (c, v) in [0.002, -0.003, 0.15].into_iter().enumerate() {
        nominal[model.tool_params[c]] = v;
    }
    // The verdict depends on the poses: find the free set on the nominal robot's data.
    write_plane_data(dir.path(), &model, &nominal, 21);
    let run0 = calibrate::prepare(&cfg, None).unwrap();
    let nk = model.n_params();
    let free_kin: Vec<usize> = run0
        .ident
        .free
        .iter()
        .copied()
        .filter(|&i| i < nk)
        .collect();
    // Truth: the identifiable kinematic parameters perturbed (1 mm, 0.1 deg), the rest nominal.
    let mut rng = Rng::new(5);
    let mut truth = nominal.clone();
    for &i in &free_kin {
        truth[i] += match model.params.params[i].unit {
            Unit::Metre => 1e-3,
            _ => 0.1f64.to_radians(),
        } * rng.normal();
    }
    let planes = write_plane_data(dir.path(), &model, &truth, 22);
    let run = calibrate::prepare(&cfg, None).unwrap();
    assert_eq!(
        run.ident.free, run0.ident.free,
        "same verdicts on new poses"
    );
    let p = &run.problem.params.params;
    let names: Vec<&str> = run.ident.free.iter().map(|&i| p[i].name.as_str()).collect();
    for own in [
        "table.tilt_x",
        "table.tilt_y",
        "table.offset",
        "wall.tilt_x",
        "wall.tilt_y",
        "wall.offset",
    ] {
        assert!(names.contains(&own), "{own} is estimated: {names:?}");
    }
    let unid: Vec<&str> = (0..p.len())
        .filter(|&i| matches!(run.ident.verdicts[i], Verdict::Unidentifiable(_)))
        .map(|i| p[i].name.as_str())
        .collect();
    eprintln!(
        "plane contact: {} of {} estimated; unidentifiable: {unid:?}",
        run.ident.free.len(),
        p.len()
    );
    let out = calibrate::solve(&run, |_| {}).unwrap();
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    eprintln!(
        "J {:.3e} -> {:.3e} m^2 in {} iterations",
        out.solution.initial_cost, out.solution.final_cost, out.solution.iterations
    );
    assert!(out.solution.initial_cost > 1e-7 && out.solution.final_cost < 1e-20);
    let mut worst: f64 = 0.0;
    for &i in &free_kin {
        let e = (out.x[i] - truth[i]).abs();
        worst = worst.max(e);
        assert!(
            e < 1e-8,
            "{}: {} vs truth {}",
            p[i].name,
            out.x[i],
            truth[i]
        );
    }
    for (k, plane) in ["table", "wall"].iter().enumerate() {
        for (j, what) in ["tilt_x", "tilt_y", "offset"].iter().enumerate() {
            let i = run
                .problem
                .params
                .index(&format!("{plane}.{what}"))
                .unwrap();
            let e = (out.x[i] - planes[k][j]).abs();
            worst = worst.max(e);
            assert!(
                e < 1e-8,
                "{plane}.{what}: {} vs truth {}",
                out.x[i],
                planes[k][j]
            );
        }
    }
    eprintln!("worst parameter error {worst:.2e}");
    // The same run through the CLI, with the report written.
    let outdir = dir.path().join("cli-out");
    let (ok, stdout, stderr) = kincal(
        &[
            "calibrate",
            cfg.to_str().unwrap(),
            "--out",
            outdir.to_str().unwrap(),
        ],
        &[],
    );
    assert!(ok, "{stdout}\n{stderr}");
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(outdir.join("report.json")).unwrap())
            .unwrap();
    assert!(
        rep["final_cost"].as_f64().unwrap() < 1e-20,
        "{}",
        rep["final_cost"]
    );
    // `kincal plugins --config` lists the plugin with its path.
    let (ok, stdout, _) = kincal(&["plugins", "--config", cfg.to_str().unwrap()], &[]);
    assert!(ok);
    let line = stdout
        .lines()
        .find(|l| l.starts_with("plane-contact"))
        .expect("listed");
    assert!(
        line.contains(lib.to_str().unwrap()) && line.contains("<name>.tilt_x"),
        "{line}"
    );
}

#[test]
fn a_library_without_the_entry_symbol_is_refused_by_name() {
    let lib = plugin("kincal-test-no-entry");
    let e = plugin_host::load(&lib).unwrap_err();
    assert!(matches!(e, HostError::NoEntry { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains(lib.to_str().unwrap()) && msg.contains("kincal_plugin_entry_v1"),
        "{msg}"
    );
    // In a config: a config error naming the key and the library.
    let dir = tempfile::tempdir().unwrap();
    let cfg = plane_config(dir.path(), &lib);
    let err = calibrate::prepare(&cfg, None).err().unwrap().to_string();
    assert!(
        err.contains("plugins:")
            && err.contains(lib.to_str().unwrap())
            && err.contains("not a kincal plugin"),
        "{err}"
    );
}

#[test]
fn a_plugin_of_another_abi_major_is_refused_with_both_majors() {
    let lib = plugin("kincal-test-wrong-abi");
    let e = plugin_host::load(&lib).unwrap_err();
    assert!(matches!(e, HostError::WrongMajor { found: 2, .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains(lib.to_str().unwrap()) && msg.contains("major 2") && msg.contains("major 1"),
        "{msg}"
    );
    // The CLI: an error and a non-zero exit, not a crash.
    let (ok, _, stderr) = kincal(&["plugins", lib.to_str().unwrap()], &[]);
    assert!(
        !ok && stderr.contains("built for plugin ABI major 2"),
        "{stderr}"
    );
}

#[test]
fn a_panic_inside_a_plugin_call_is_an_error_and_the_host_lives() {
    let lib = plugin("kincal-test-panics");
    let f = plugin_host::load(&lib).unwrap();
    assert_eq!(f.type_name(), "panicky");
    let table = Table {
        rows: 3,
        ..Default::default()
    };
    let e = f
        .create(&serde_json::json!({"panic_in": "create"}), &table)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains(lib.to_str().unwrap())
            && e.contains("panicked in `create`")
            && e.contains("deliberate panic in create"),
        "{e}"
    );
    let m = f
        .create(&serde_json::json!({"panic_in": "evaluate"}), &table)
        .unwrap();
    let pos = vec![[0.0, 0.0, 1.0]; 3];
    let rot = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; 3];
    let poses = Poses {
        rows: 3,
        n_kin: 0,
        position: &pos,
        rotation: &rot,
        dpos: &[],
        drot: &[],
    };
    let mut r = vec![0.0; 3];
    for _ in 0..3 {
        let e = m
            .evaluate(
                &poses,
                &[],
                Output {
                    residuals: &mut r,
                    jac_kin: None,
                    jac_own: None,
                },
            )
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("panicked in `evaluate`") && e.contains("index out of bounds"),
            "{e}"
        );
    }
    // The library is still usable.
    let ok = f
        .create(&serde_json::json!({"panic_in": "nowhere"}), &table)
        .unwrap();
    ok.evaluate(
        &poses,
        &[],
        Output {
            residuals: &mut r,
            jac_kin: None,
            jac_own: None,
        },
    )
    .unwrap();
    assert_eq!(r, vec![1.0; 3]);
    // In a run: prepare fails with the library named, the process goes on.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("robot.dh.yaml"), UR10E_DH).unwrap();
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let q: Vec<Vec<Vec<f64>>> = vec![(0..4).map(|i| vec![0.1 * i as f64; 6]).collect()];
    std::fs::write(dir.path().join("d.csv"), csv_of(&model, &q)).unwrap();
    let cfg = dir.path().join("run.yaml");
    std::fs::write(
        &cfg,
        format!(
            "robot: {{dh: robot.dh.yaml}}\nplugins: [{}]\nmeasurements:\n  - {{name: p, type: panicky, file: d.csv, panic_in: initial_own}}\n",
            lib.display()
        ),
    )
    .unwrap();
    let err = calibrate::prepare(&cfg, None).err().unwrap().to_string();
    assert!(
        err.contains(lib.to_str().unwrap()) && err.contains("panicked in `initial_own`"),
        "{err}"
    );
}

#[test]
fn the_plugin_directory_is_searched_and_broken_files_there_are_warnings() {
    let dir = test_plugins_dir();
    let (ok, stdout, stderr) = kincal(&["plugins"], &[(plugin_host::PLUGIN_PATH_ENV, dir)]);
    assert!(ok, "{stderr}");
    for t in [
        "probe-point",
        "distance",
        "tracker",
        "elastostatic",
        "plane-contact",
        "panicky",
    ] {
        assert!(stdout.lines().any(|l| l.starts_with(t)), "{t} in\n{stdout}");
    }
    let builtin = stdout.lines().find(|l| l.starts_with("tracker")).unwrap();
    assert!(
        builtin.contains("built-in") && builtin.contains("<name>.yaw"),
        "{builtin}"
    );
    assert!(
        stderr.contains("not a kincal plugin") && stderr.contains("built for plugin ABI major 2"),
        "{stderr}"
    );
    let (ok, stdout, _) = kincal(
        &["--json", "plugins"],
        &[(plugin_host::PLUGIN_PATH_ENV, dir)],
    );
    assert!(ok);
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["errors"].as_array().unwrap().len(), 2, "{v}");
    let pc = v["plugins"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "plane-contact")
        .unwrap();
    assert!(
        pc["from"].as_str().unwrap().ends_with(
            lib_file(Path::new(""), "kincal-plane-contact")
                .to_str()
                .unwrap()
        )
    );
}

/// ABI 1.2: a plugin's blocks and block evaluation cross the C ABI with the same numbers as
/// the crate used as a library; a plugin of ABI 1.0 (no block functions in its table) still
/// loads and is evaluated whole; a panic in the new calls is contained like any other.
#[test]
fn block_functions_cross_the_abi_and_old_tables_still_load() {
    use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};
    let f = plugin_host::load(&plugin("kincal-plane-contact")).unwrap();
    let rows = 2 * kincal_plane_contact::BLOCK_ROWS + 37;
    let table = Table {
        rows,
        ..Default::default()
    };
    let cfg = serde_json::json!({"normal": [0.1, 0.0, 1.0]});
    let dynamic = f.create(&cfg, &table).unwrap();
    let builtin = kincal_plane_contact::PlaneContactFactory
        .create(&cfg, &table)
        .unwrap();
    let blocks = dynamic.blocks();
    assert_eq!(blocks.len(), 3);
    assert_eq!(blocks, builtin.blocks());
    let poses = OwnedPoses::random(rows, 4, 11);
    let own = [0.05, -0.1, 0.3];
    // blocks through the ABI == whole through the ABI
    let d = block_difference(&*dynamic, &poses, &own).unwrap();
    assert!(d <= 1e-15, "{d}");
    // one block through the ABI == the same block in the library, bit for bit
    let b = &blocks[1];
    let (s, e) = (b.rows[0], b.rows[b.rows.len() - 1] + 1);
    let nk = poses.n_kin;
    let view = Poses {
        rows: e - s,
        n_kin: nk,
        position: &poses.position[s..e],
        rotation: &poses.rotation[s..e],
        dpos: &poses.dpos[3 * nk * s..3 * nk * e],
        drot: &poses.drot[3 * nk * s..3 * nk * e],
    };
    let n = b.residuals.len();
    let mut outs = Vec::new();
    for m in [&dynamic, &builtin] {
        let (mut r, mut jk, mut jo) = (vec![0.0; n], vec![0.0; n * nk], vec![0.0; 3 * n]);
        m.evaluate_block(
            1,
            &view,
            &own,
            Output {
                residuals: &mut r,
                jac_kin: Some(&mut jk),
                jac_own: Some(&mut jo),
            },
        )
        .unwrap();
        outs.push((r, jk, jo));
    }
    assert_eq!(outs[0], outs[1]);
    assert!(outs[0].0.iter().any(|v| *v != 0.0));
    // a block that does not exist is an error, not a call into the plugin
    let mut r = vec![0.0; n];
    let e = dynamic
        .evaluate_block(
            3,
            &view,
            &own,
            Output {
                residuals: &mut r,
                jac_kin: None,
                jac_own: None,
            },
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("declares 3 blocks"), "{e}");

    // ABI 1.0: its measurement declares blocks, but its table has no block functions
    let old = plugin_host::load(&plugin("kincal-test-old-minor")).unwrap();
    let m = old.create(&serde_json::json!({}), &table).unwrap();
    assert!(m.blocks().is_empty());
    let mut r = vec![0.0; rows];
    m.evaluate(
        &poses.view(false),
        &[0.25],
        Output {
            residuals: &mut r,
            jac_kin: None,
            jac_own: None,
        },
    )
    .unwrap();
    for (v, p) in r.iter().zip(&poses.position) {
        assert_eq!(*v, p[2] - 0.25);
    }

    // panics in the new calls are errors naming the call; the library stays usable
    let p = plugin_host::load(&plugin("kincal-test-panics")).unwrap();
    let small = Table {
        rows: 3,
        ..Default::default()
    };
    let e = p
        .create(&serde_json::json!({"panic_in": "blocks"}), &small)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("panicked in `blocks`") && e.contains("deliberate panic in blocks"),
        "{e}"
    );
    let m = p
        .create(&serde_json::json!({"panic_in": "evaluate_block"}), &small)
        .unwrap();
    assert_eq!(m.blocks().len(), 3);
    let one = OwnedPoses::random(1, 0, 3);
    let mut r = vec![0.0; 1];
    let e = m
        .evaluate_block(
            2,
            &one.view(false),
            &[],
            Output {
                residuals: &mut r,
                jac_kin: None,
                jac_own: None,
            },
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("panicked in `evaluate_block`") && e.contains("deliberate panic"),
        "{e}"
    );
    assert!(
        p.create(&serde_json::json!({"panic_in": "nowhere"}), &small)
            .is_ok()
    );
}
