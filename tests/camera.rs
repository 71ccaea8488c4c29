//! The `camera` measurement end to end through `kincal::Run::from_config` on
//! robots/ur10e.dh.yaml, eye-in-hand and eye-to-hand: a 9 x 6 checkerboard seen in 40 images
//! (CSV written here) of a perturbed UR10e with a hidden camera, target and intrinsics, 0.3 px
//! noise. The calibrated model predicts the corners of held-out images within 2x of what the
//! noise allows, the intrinsics and the camera frame lie within 3 reported standard deviations
//! of the truth, and the robot held rigid gives the closed-form (Park-Martin) hand-eye frame.

use kincal::kinematics::KinematicModel;
use kincal::model::DhModel;
use kincal::params::Unit;
use kincal::rng::Rng;
use kincal_camera::model::{Intrinsics, Mount, TargetModel, project};
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::path::Path;

const SIGMA: f64 = 0.3;

const K: Intrinsics = Intrinsics {
    fx: 910.0,
    fy: 905.0,
    cx: 642.0,
    cy: 481.0,
    dist: [-0.11, 0.07, 0.0006, -0.0004, -0.01],
    width: 1280,
    height: 960,
};

const GRID: TargetModel = TargetModel::Grid {
    cols: 9,
    rows: 6,
    square: 0.03,
};

/// A rigid transform `x -> r x + t`.
#[derive(Debug, Clone, Copy)]
struct Rigid {
    r: Matrix3<f64>,
    t: Vector3<f64>,
}

impl Rigid {
    fn of(v: &[f64]) -> Rigid {
        Rigid {
            r: Rotation3::from_euler_angles(v[3], v[4], v[5]).into_inner(),
            t: Vector3::new(v[0], v[1], v[2]),
        }
    }
    fn inverse(&self) -> Rigid {
        Rigid {
            r: self.r.transpose(),
            t: -(self.r.transpose() * self.t),
        }
    }
    fn then(&self, o: &Rigid) -> Rigid {
        Rigid {
            r: self.r * o.r,
            t: self.r * o.t + self.t,
        }
    }
    fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }
}

/// The hidden camera frame and target frame (x y z roll pitch yaw each) of a mount.
fn frames(mount: Mount) -> ([f64; 6], [f64; 6]) {
    match mount {
        // camera 70 mm off the flange looking along its z; board on the table, face up
        Mount::EyeInHand => (
            [0.03, -0.06, 0.05, 0.05, -0.08, 1.6],
            [0.75, -0.15, 0.05, 3.1, 0.02, 0.4],
        ),
        // camera in the cell looking at the workspace; board 50 mm off the flange
        Mount::EyeToHand => {
            let eye = Vector3::new(1.3, 0.6, 0.7);
            let z = (Vector3::new(0.6, 0.0, 0.3) - eye).normalize();
            let x = z.cross(&Vector3::z()).normalize();
            let r = Matrix3::from_columns(&[x, z.cross(&x), z]);
            let (a, b, c) = Rotation3::from_matrix_unchecked(r).euler_angles();
            (
                [eye.x, eye.y, eye.z, a, b, c],
                [-0.1, -0.07, 0.05, 0.02, 0.04, 0.3],
            )
        }
    }
}

fn model() -> KinematicModel {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur10e.dh.yaml");
    KinematicModel::from_dh(&DhModel::load(&path).unwrap())
}

/// The tip frame (DH frame n) of the kinematic parameters `p` at `q`.
fn tip(model: &KinematicModel, p: &[f64], q: &[f64]) -> Rigid {
    let mut p = p.to_vec();
    for &t in &model.tool_params {
        p[t] = 0.0;
    }
    let f = model.prepare(&p).pose(q);
    Rigid {
        r: f.rotation,
        t: f.position,
    }
}

/// The target's corners in the camera frame at the tip frame `f`.
fn in_camera(mount: Mount, f: &Rigid, cam: &Rigid, tgt: &Rigid) -> Vec<Vector3<f64>> {
    let t_ct = match mount {
        Mount::EyeInHand => cam.inverse().then(&f.inverse()).then(tgt),
        Mount::EyeToHand => cam.inverse().then(f).then(tgt),
    };
    (GRID.ids().iter())
        .map(|&i| t_ct.apply(&GRID.point(i).unwrap()))
        .collect()
}

/// Joint vectors of `n` views (the board's centre 0.45-0.75 m in front of the camera, tilted
/// and turned, every corner inside the image) of the robot `p`, by inverse kinematics.
fn views(
    model: &KinematicModel,
    p: &[f64],
    mount: Mount,
    n: usize,
    rng: &mut Rng,
) -> Vec<Vec<f64>> {
    let (c, t) = frames(mount);
    let (cam, tgt) = (Rigid::of(&c), Rigid::of(&t));
    let centre = Vector3::new(0.12, 0.075, 0.0);
    let mut pt = p.to_vec();
    for &i in &model.tool_params {
        pt[i] = 0.0;
    }
    let prep = model.prepare(&pt);
    let home = [0.0, -1.4, 1.6, -1.8, -1.57, 0.0];
    let mut out: Vec<Vec<f64>> = Vec::new();
    while out.len() < n {
        let tilt = Vector3::new(rng.normal(), rng.normal(), 0.0) * 0.3;
        let spin = Vector3::z() * rng.range(-1.2, 1.2);
        let r = Rotation3::new(tilt).into_inner() * Rotation3::new(spin).into_inner();
        let shift = Vector3::new(
            rng.normal() * 0.03,
            rng.normal() * 0.03,
            rng.range(0.45, 0.75),
        );
        let t_ct = Rigid {
            r,
            t: shift - r * centre,
        };
        let f = match mount {
            Mount::EyeInHand => tgt.then(&t_ct.inverse()).then(&cam.inverse()),
            Mount::EyeToHand => cam.then(&t_ct).then(&tgt.inverse()),
        };
        let target = kincal::ik::Target {
            position: f.t,
            rotation: f.r,
            axis_only: false,
        };
        let seed = out.last().map_or(home.to_vec(), |q| q.clone());
        let Ok(q) = kincal::ik::solve(&prep, &model.limits, &target, &seed) else {
            continue;
        };
        let (dp, da) = kincal::ik::miss(&prep, &q, &target);
        let inside = in_camera(mount, &tip(model, p, &q), &cam, &tgt)
            .iter()
            .all(|x| {
                project(&K, x)
                    .is_some_and(|uv| (2.0..1277.0).contains(&uv.x) && (2.0..957.0).contains(&uv.y))
            });
        if dp < 1e-9 && da < 1e-9 && inside {
            out.push(q);
        }
    }
    out
}

/// The noise-free pixels of every corner of every view.
fn pixels(
    model: &KinematicModel,
    p: &[f64],
    own: &[f64],
    mount: Mount,
    qs: &[Vec<f64>],
) -> Vec<Vec<[f64; 2]>> {
    let k = Intrinsics::from_array(own[..9].try_into().unwrap(), 1280, 960);
    let (cam, tgt) = (Rigid::of(&own[9..15]), Rigid::of(&own[15..21]));
    qs.iter()
        .map(|q| {
            (in_camera(mount, &tip(model, p, q), &cam, &tgt).iter())
                .map(|x| {
                    let uv = project(&k, x).unwrap();
                    [uv.x, uv.y]
                })
                .collect()
        })
        .collect()
}

fn truth_own(mount: Mount) -> Vec<f64> {
    let (c, t) = frames(mount);
    let mut x = K.to_array().to_vec();
    x.extend(c);
    x.extend(t);
    x
}

/// Write the corner CSV (0.3 px noise) and a run config with the camera block `extra` (YAML
/// flow entries); returns the config's path.
fn write_run(
    dir: &Path,
    model: &KinematicModel,
    mount: Mount,
    qs: &[Vec<f64>],
    px: &[Vec<[f64; 2]>],
    extra: &str,
    rules: &str,
    rng: &mut Rng,
) -> std::path::PathBuf {
    let mut csv = format!("image,{},corner,u,v\n", model.joint_names.join(","));
    for (i, (q, img)) in qs.iter().zip(px).enumerate() {
        let joints: Vec<String> = q.iter().map(|v| format!("{v:?}")).collect();
        for (id, uv) in img.iter().enumerate() {
            let (u, v) = (uv[0] + SIGMA * rng.normal(), uv[1] + SIGMA * rng.normal());
            csv.push_str(&format!("view{i},{},{id},{u:?},{v:?}\n", joints.join(",")));
        }
    }
    std::fs::write(dir.join("corners.csv"), csv).unwrap();
    let robot = Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur10e.dh.yaml");
    let cfg = format!(
        "robot: {{dh: {}}}\nidentifiability: {{weak: estimate}}\n{rules}measurements:\n  - {{name: cam, type: camera, file: corners.csv, mount: {}, target: {{grid: [9, 6], square: 0.03}}, intrinsics: {{width: 1280, height: 960}}, pixel_sigma: {SIGMA}{extra}}}\noutput: {{dir: out}}\n",
        robot.display(),
        mount.name()
    );
    let path = dir.join("run.yaml");
    std::fs::write(&path, cfg).unwrap();
    path
}

fn own_of(run: &kincal::Run, x: &[f64]) -> Vec<f64> {
    let s = run.problem.params.index("cam.fx").unwrap();
    x[s..s + 21].to_vec()
}

fn end_to_end(mount: Mount, seed: u64) {
    let model = model();
    let nominal = model.params.nominals();
    let own = truth_own(mount);
    let mut rng = Rng::new(seed);
    let dir = tempfile::tempdir().unwrap();
    // which kinematic parameters the images determine: on the nominal robot
    let qs = views(&model, &nominal, mount, 40, &mut rng);
    let px = pixels(&model, &nominal, &own, mount, &qs);
    let (qs0, px0) = (qs.clone(), px.clone());
    let nominal_dir = dir.path().join("nominal");
    std::fs::create_dir_all(&nominal_dir).unwrap();
    let path0 = write_run(&nominal_dir, &model, mount, &qs, &px, "", "", &mut rng);
    let solved0 = kincal::Run::from_config(&path0).unwrap().solve().unwrap();
    let free0: Vec<usize> = solved0.run.ident.free.clone();
    // the hidden truth: 1 mm / 0.1 deg on the kinematic parameters the images determine (the
    // runs say `weak: estimate`: 40 views from one side of a board leave some parameter weak
    // in one draw of the noise and not in another, and a weak one would be held at its start)
    let estimated =
        |v: &kincal::identify::Verdict| matches!(v, kincal::identify::Verdict::Estimated);
    let mut truth = nominal.clone();
    for &i in free0
        .iter()
        .filter(|&&i| i < model.n_params() && estimated(&solved0.outcome.verdicts[i]))
    {
        truth[i] += match model.params.params[i].unit {
            Unit::Metre => 1e-3,
            _ => 0.1f64.to_radians(),
        } * rng.normal();
    }
    // 50 views, every fifth held out (drawn alike: the same inverse-kinematics chain)
    let all = views(&model, &truth, mount, 50, &mut rng);
    let (qs, test_q): (Vec<_>, Vec<_>) = all.into_iter().enumerate().partition(|(i, _)| i % 5 != 4);
    let qs: Vec<Vec<f64>> = qs.into_iter().map(|(_, q)| q).collect();
    let test_q: Vec<Vec<f64>> = test_q.into_iter().map(|(_, q)| q).collect();
    let px = pixels(&model, &truth, &own, mount, &qs);
    let truth_dir = dir.path().join("truth");
    std::fs::create_dir_all(&truth_dir).unwrap();
    let path = write_run(&truth_dir, &model, mount, &qs, &px, "", "", &mut rng);
    let solved = kincal::Run::from_config(&path)
        .unwrap()
        .check()
        .unwrap()
        .solve()
        .unwrap();
    let (run, out) = (&solved.run, &solved.outcome);
    assert_eq!(
        run.ident.free, free0,
        "{mount:?}: the free set is structural"
    );
    assert!(
        out.solution.status.is_converged(),
        "{:?}",
        out.solution.status
    );
    let names = |v: &[usize]| -> Vec<String> {
        v.iter()
            .map(|&i| run.problem.params.params[i].name.clone())
            .collect()
    };
    eprintln!(
        "{mount:?}: status {:?}, cost {:.3} -> {:.3}, {} iterations, residual RMS {:.4} px",
        out.solution.status,
        out.solution.initial_cost,
        out.solution.final_cost,
        out.solution.iterations,
        (out.solution.final_cost / run.problem.n_residuals as f64).sqrt()
    );
    let held: Vec<usize> = (0..run.problem.params.len())
        .filter(|i| !run.ident.free.contains(i))
        .collect();
    eprintln!(
        "{mount:?}: {} free, held {:?}",
        run.ident.free.len(),
        names(&held)
    );
    for i in 0..model.n_params() {
        assert_eq!(
            run.problem.params.params[i].name,
            model.params.params[i].name
        );
    }
    let weak: Vec<String> = (out.verdicts.iter().enumerate())
        .filter(|(_, v)| matches!(v, kincal::identify::Verdict::Weak(_)))
        .map(|(i, _)| run.problem.params.params[i].name.clone())
        .collect();
    eprintln!("{mount:?}: weak {weak:?}");
    // the gauges and redundancies, each held with its reason: the base pose goes to the frame
    // fixed in the cell (the target eye-in-hand, the camera eye-to-hand), the last link's
    // offsets to the camera frame (eye-in-hand) or the target frame (eye-to-hand)
    let (cell, tip_frame) = match mount {
        Mount::EyeInHand => ("`cam.target`", "cam."),
        Mount::EyeToHand => ("`cam`", "cam.target."),
    };
    let reason = |name: &str| match &run.ident.verdicts[run.problem.params.index(name).unwrap()] {
        kincal::identify::Verdict::Unidentifiable(r) => r.clone(),
        v => panic!("{mount:?}: {name} is {v:?}"),
    };
    for p in ["shoulder_pan_joint.theta", "shoulder_pan_joint.d"] {
        let r = reason(p);
        assert!(
            r.contains("base pose is absorbed by the camera frame") && r.contains(cell),
            "{mount:?} {p}: {r}"
        );
    }
    for p in [
        "wrist_3_joint.theta",
        "wrist_3_joint.d",
        "wrist_3_joint.a",
        "wrist_3_joint.alpha",
    ] {
        let r = reason(p);
        assert!(
            r.contains("cannot separate it from") && r.contains(tip_frame),
            "{mount:?} {p}: {r}"
        );
    }
    // `kincal check` says the same before any solve
    let cli = std::process::Command::new(env!("CARGO_BIN_EXE_kincal"))
        .args(["check", path.to_str().unwrap()])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&cli.stdout);
    assert!(
        cli.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&cli.stderr)
    );
    for line in text
        .lines()
        .filter(|l| l.contains("wrist_3_joint.d") || l.contains("shoulder_pan_joint.d "))
    {
        eprintln!("{mount:?}: kincal check: {}", line.trim());
    }
    assert!(
        text.lines()
            .any(|l| l.contains("wrist_3_joint.d") && l.contains("cannot separate it from")),
        "{text}"
    );
    // held-out images: the calibrated model against the noise-free truth
    let est = own_of(run, &out.x);
    let (pt, pe) = (
        pixels(&model, &truth, &own, mount, &test_q),
        pixels(&model, &out.x[..model.n_params()], &est, mount, &test_q),
    );
    let (mut ss, mut m) = (0.0, 0);
    for (a, b) in pt.iter().flatten().zip(pe.iter().flatten()) {
        ss += (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
        m += 2;
    }
    let rms = (ss / m as f64).sqrt();
    // What the noise allows: p parameters fitted to N residuals of noise sigma predict with a
    // mean squared error per coordinate of sigma^2 p / N (the trace of the hat matrix), about
    // the same on held-out images drawn like the fitted ones. Bound 2x that RMS.
    let n = run.problem.n_residuals as f64;
    let allowed = SIGMA * (run.ident.free.len() as f64 / n).sqrt();
    eprintln!(
        "{mount:?}: held-out RMS {rms:.4} px (allowed {allowed:.4} px), {} images x 54 corners",
        test_q.len()
    );
    assert!(rms < 2.0 * allowed, "{mount:?}: {rms} vs {allowed}");
    // the start was not the answer
    let p0 = pixels(
        &model,
        &nominal,
        &own_of(run, &run.problem.params.values()),
        mount,
        &test_q,
    );
    let s0: f64 = pt
        .iter()
        .flatten()
        .zip(p0.iter().flatten())
        .map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2))
        .sum();
    assert!((s0 / m as f64).sqrt() > 10.0 * allowed);
    // intrinsics and the camera frame within 3 reported standard deviations
    let s = run.problem.params.index("cam.fx").unwrap();
    let mut worst: f64 = 0.0;
    for k in 0..15 {
        let i = s + k;
        if !run.ident.free.contains(&i) {
            continue;
        }
        let z = (out.x[i] - own[k]) / out.std[i];
        worst = worst.max(z.abs());
        assert!(
            z.abs() < 3.0,
            "{mount:?} {}: {} vs {} (std {})",
            run.problem.params.params[i].name,
            out.x[i],
            own[k],
            out.std[i]
        );
    }
    eprintln!("{mount:?}: intrinsics and camera frame within {worst:.2} std of the truth");
    // the robot held rigid: the least-squares hand-eye frame against the closed form
    // (Park-Martin) on the same data. On the images of the nominal robot (the rigid model is
    // exact) within 3 standard deviations of their difference; on those of the perturbed robot (1 mm /
    // 0.1 deg off the rigid model on 16 parameters) the two estimators absorb the robot's error
    // differently: within 3 mm / 6 mrad (measured below)
    let (dt, dr, st, sr) = rigid_hand_eye(&model, mount, &path0, &qs0, &px0);
    assert!(
        dt < 3.0 * st && dr < 3.0 * sr,
        "{mount:?}: {dt} m, {dr} rad"
    );
    let (dt, dr, _, _) = rigid_hand_eye(&model, mount, &path, &qs, &px);
    assert!(dt < 3e-3 && dr < 6e-3, "{mount:?}: {dt} m, {dr} rad");
}

/// The run at `path` (its CSV of the views `qs`, noise-free pixels `px`) with the robot held
/// rigid: the distance of its least-squares hand-eye frame from the closed form on the same
/// pixels (m, rad) and the standard deviation of that difference (translation, rotation): the
/// least-squares frame's reported one and the closed form's scatter over 30 draws of the
/// pixel noise, added in quadrature.
fn rigid_hand_eye(
    model: &KinematicModel,
    mount: Mount,
    path: &Path,
    qs: &[Vec<f64>],
    px: &[Vec<[f64; 2]>],
) -> (f64, f64, f64, f64) {
    let nominal = model.params.nominals();
    let src = path.parent().unwrap();
    let rules = "parameters:\n  - {match: \"*\", status: fixed}\n  - {match: \"cam.*\", status: identify}\n";
    let rp = src.join("rigid");
    std::fs::create_dir_all(&rp).unwrap();
    std::fs::copy(src.join("corners.csv"), rp.join("corners.csv")).unwrap();
    let cfg = std::fs::read_to_string(path).unwrap();
    std::fs::write(rp.join("run.yaml"), format!("{rules}{cfg}")).unwrap();
    let rigid = kincal::Run::from_config(rp.join("run.yaml"))
        .unwrap()
        .solve()
        .unwrap();
    let s = rigid.run.problem.params.index("cam.fx").unwrap();
    // Park-Martin with the nominal robot on the per-image poses of the same pixels, undistorted
    // with the intrinsics of the rigid fit (the run's own start: Zhang's, refined with k1, k2 on the pixels)
    let xr = &rigid.outcome.x;
    let k = Intrinsics::from_array(xr[s..s + 9].try_into().unwrap(), 1280, 960);
    let text = std::fs::read_to_string(rp.join("corners.csv")).unwrap();
    let uv: Vec<nalgebra::Vector2<f64>> = (text.lines().skip(1))
        .map(|l| {
            let f: Vec<f64> = l.rsplit(',').take(2).map(|v| v.parse().unwrap()).collect();
            nalgebra::Vector2::new(f[1], f[0])
        })
        .collect();
    let pts: Vec<Vector3<f64>> = GRID.ids().iter().map(|&i| GRID.point(i).unwrap()).collect();
    let f: Vec<kincal_camera::so3::Rigid> = (qs.iter())
        .map(|q| {
            let f = tip(model, &nominal, q);
            kincal_camera::so3::Rigid { r: f.r, t: f.t }
        })
        .collect();
    let closed = |uv: &[nalgebra::Vector2<f64>]| {
        let view = kincal_camera::start::View {
            points: vec![&pts[..]; qs.len()],
            uv: uv.chunks(54).collect(),
            names: vec!["view"; qs.len()],
        };
        let (_, t_ct) =
            kincal_camera::start::camera_poses(&view, true, Some(&k), 1280, 960).unwrap();
        kincal_camera::start::hand_eye(&f, &t_ct, mount).unwrap()
    };
    let he = closed(&uv);
    let mut rng = Rng::new(99);
    let draws: Vec<kincal_camera::so3::Rigid> = (0..30)
        .map(|_| {
            let noisy: Vec<nalgebra::Vector2<f64>> = (px.iter().flatten())
                .map(|p| {
                    nalgebra::Vector2::new(p[0] + SIGMA * rng.normal(), p[1] + SIGMA * rng.normal())
                })
                .collect();
            closed(&noisy)
        })
        .collect();
    let mt = draws.iter().map(|d| d.t).sum::<Vector3<f64>>() / 30.0;
    let cf_t = (draws.iter().map(|d| (d.t - mt).norm_squared()).sum::<f64>() / 29.0).sqrt();
    let cf_r = (draws.iter())
        .map(|d| Rotation3::from_matrix_unchecked(draws[0].r.transpose() * d.r).scaled_axis())
        .collect::<Vec<_>>();
    let mr = cf_r.iter().sum::<Vector3<f64>>() / 30.0;
    let cf_r = (cf_r.iter().map(|v| (v - mr).norm_squared()).sum::<f64>() / 29.0).sqrt();
    let (a, b) = (Rigid { r: he.r, t: he.t }, Rigid::of(&xr[s + 9..s + 15]));
    let (dt, dr) = (
        (a.t - b.t).norm(),
        Rotation3::from_matrix_unchecked(a.r.transpose() * b.r).angle(),
    );
    let std_t = (9..12)
        .map(|k| rigid.outcome.std[s + k].powi(2))
        .sum::<f64>()
        .sqrt();
    let std_r = (12..15)
        .map(|k| rigid.outcome.std[s + k].powi(2))
        .sum::<f64>()
        .sqrt();
    eprintln!(
        "{mount:?}: rigid robot: LS hand-eye {:.3} mm / {:.3} mrad from the closed form (LS std {:.3} mm / {:.3} mrad, closed-form scatter {:.3} mm / {:.3} mrad)",
        dt * 1e3,
        dr * 1e3,
        std_t * 1e3,
        std_r * 1e3,
        cf_t * 1e3,
        cf_r * 1e3
    );
    (dt, dr, std_t.hypot(cf_t), std_r.hypot(cf_r))
}

#[test]
fn eye_in_hand_calibration_predicts_held_out_corners_at_the_noise_level() {
    end_to_end(Mount::EyeInHand, 26);
}

#[test]
fn eye_to_hand_calibration_predicts_held_out_corners_at_the_noise_level() {
    end_to_end(Mount::EyeToHand, 27);
}
