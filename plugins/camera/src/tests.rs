//! Tests of the camera measurement: Jacobians against central differences, blocks, the
//! closed-form start on exact and noisy data, Levenberg-Marquardt from poor starts, bad input.

use crate::config::CameraConfig;
use crate::model::{Intrinsics, Mount};
use crate::model::{TargetModel, project};
use crate::so3::{self, Rigid};
use crate::{CAMERA, Camera, CameraFactory, Own, PARAMS, TARGET, data, seen};
use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};
use kincal_plugin_sdk::{BASE_DIR, Origins, Series};
use kincal_plugin_sdk::{FrameRole, Gauge, Measurement, MeasurementFactory, Output, Table, Unit};
use nalgebra::{DMatrix, DVector, Vector2};
use nalgebra::{Matrix3, Vector3};
use serde_json::json;
use std::collections::BTreeMap;

/// Deterministic standard normal numbers (xorshift64* and Box-Muller).
pub(crate) struct Normal(pub u64);
impl Normal {
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn next(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

pub(crate) const TRUE_K: Intrinsics = Intrinsics {
    fx: 900.0,
    fy: 905.0,
    cx: 645.0,
    cy: 478.0,
    dist: [-0.12, 0.08, 0.0008, -0.0005, -0.01],
    width: 1280,
    height: 960,
};

/// The truth of the own parameters of `mount`: intrinsics, camera frame, target frame.
pub(crate) fn truth(mount: Mount) -> Vec<f64> {
    let mut x = TRUE_K.to_array().to_vec();
    match mount {
        // camera 60 mm off the flange, looking along the tool z; target 1 m in front of the base
        Mount::EyeInHand => {
            x.extend([0.03, -0.06, 0.05, 0.05, -0.08, 1.6]);
            x.extend([0.9, -0.2, 0.1, 0.1, -0.05, 0.7]);
        }
        // camera at 1.5 m looking back at the robot; board 50 mm off the flange
        Mount::EyeToHand => {
            x.extend([1.6, 0.3, 0.8, -1.7, 0.1, -1.5]);
            x.extend([-0.1, -0.07, 0.05, 0.02, 0.04, 0.3]);
        }
    }
    x
}

fn grid() -> TargetModel {
    TargetModel::Grid {
        cols: 9,
        rows: 6,
        square: 0.03,
    }
}

/// Tip frames of `n` views of the target (its centre 0.45-0.75 m in front of the camera,
/// tilted up to 35 deg, the camera turned about its axis), every corner inside the image.
pub(crate) fn views(
    mount: Mount,
    own: &[f64],
    target: &TargetModel,
    n: usize,
    seed: u64,
) -> Vec<Rigid> {
    let o = Own::of(own, 1280, 960);
    let pts: Vec<Vector3<f64>> = target
        .ids()
        .iter()
        .filter_map(|i| target.point(*i))
        .collect();
    let centre = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
    let mut g = Normal(seed);
    let mut out = Vec::new();
    while out.len() < n {
        // the target in the camera frame: centre at distance d on the axis (plus a shift),
        // the target's normal tilted from the view axis
        let d = 0.45 + 0.3 * g.uniform();
        let tilt = Vector3::new(g.next(), g.next(), 0.0) * 0.3;
        let spin: Vector3<f64> = Vector3::z() * ((g.uniform() * 2.0 - 1.0) * 1.2);
        let r_ct: Matrix3<f64> = so3::exp(&tilt) * so3::exp(&spin);
        let shift = Vector3::new(g.next() * 0.03, g.next() * 0.03, d);
        let t_ct = Rigid {
            r: r_ct,
            t: shift - r_ct * centre,
        };
        // X_c = C^-1 F^-1 T P (eye-in-hand) or C^-1 F T P (eye-to-hand) = T_ct P
        let f = match mount {
            Mount::EyeInHand => o.tgt.then(&t_ct.inverse()).then(&o.cam.inverse()),
            Mount::EyeToHand => o.cam.then(&t_ct).then(&o.tgt.inverse()),
        };
        let inside = pts.iter().all(|p| {
            project(&o.k, &t_ct.apply(p))
                .is_some_and(|uv| (0.0..1279.0).contains(&uv.x) && (0.0..959.0).contains(&uv.y))
        });
        if inside {
            out.push(f);
        }
    }
    out
}

/// The poses of the rows of the images (every corner of `target` per image, `n_kin` random
/// kinematic Jacobian columns) and the images' pixels (with noise `sigma` px).
pub(crate) fn observe(
    mount: Mount,
    own: &[f64],
    target: &TargetModel,
    frames: &[Rigid],
    n_kin: usize,
    sigma: f64,
    seed: u64,
) -> (OwnedPoses, Table) {
    let ids = target.ids();
    let rows = frames.len() * ids.len();
    let mut poses = OwnedPoses::random(rows, n_kin, seed);
    let o = Own::of(own, 1280, 960);
    let mut g = Normal(seed ^ 0x5555);
    let mut t = Table {
        rows,
        ..Table::default()
    };
    let (mut image, mut origin) = (Series::new(), Origins::new());
    let mut cols: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (i, f) in frames.iter().enumerate() {
        for (j, id) in ids.iter().enumerate() {
            let r = i * ids.len() + j;
            poses.position[r] = [f.t.x, f.t.y, f.t.z];
            poses.rotation[r].copy_from_slice(f.r.as_slice());
            let s = seen(mount, &o, &f.t, &f.r, &target.point(*id).unwrap());
            let uv = project(&o.k, &s.xc).unwrap() + Vector2::new(g.next(), g.next()) * sigma;
            image.push(&format!("img{i:03}"));
            origin.push_line("c.csv", r as u64 + 2);
            cols.entry("corner".into())
                .or_default()
                .push(f64::from(*id));
            cols.entry("u".into()).or_default().push(uv.x);
            cols.entry("v".into()).or_default().push(uv.y);
        }
    }
    t.origin = origin;
    t.columns = cols;
    t.labels.insert("image".into(), image);
    (poses, t)
}

fn block(mount: Mount, extra: serde_json::Value) -> serde_json::Value {
    let mut b = json!({
        "name": "cam",
        "mount": mount.name(),
        "target": {"grid": [9, 6], "square": 0.03},
        "intrinsics": {"width": 1280, "height": 960},
    });
    for (k, v) in extra.as_object().unwrap() {
        b[k] = v.clone();
    }
    b
}

pub(crate) fn camera(cfg: &serde_json::Value, t: &Table) -> Camera {
    let c = CameraConfig::parse(cfg).unwrap();
    let images = data::read(t, &c.target, c.intrinsics.width, c.intrinsics.height).unwrap();
    let at = images.iter().map(|i| data::at(t, i.rows.start)).collect();
    Camera::new(c, images, at).unwrap()
}

fn evaluate(m: &Camera, poses: &OwnedPoses, own: &[f64], jac: bool) -> [Vec<f64>; 3] {
    let n = m.residual_count();
    let (mut r, mut jk, mut jo) = (vec![0.0; n], vec![0.0; n * poses.n_kin], vec![0.0; n * 21]);
    let out = Output {
        residuals: &mut r,
        jac_kin: jac.then_some(&mut jk[..]),
        jac_own: jac.then_some(&mut jo[..]),
    };
    m.evaluate(&poses.view(jac), own, out).unwrap();
    [r, jk, jo]
}

/// The poses moved along the kinematic direction `h e_k`: positions by `dpos`, rotations by
/// `exp([drot h e_k]x)` on the left (world-frame angular Jacobian).
fn moved(poses: &OwnedPoses, k: usize, h: f64) -> OwnedPoses {
    let nk = poses.n_kin;
    let mut q = poses.clone();
    for r in 0..q.position.len() {
        let d = |src: &[f64], c: usize| src[(r * 3 + c) * nk + k] * h;
        for c in 0..3 {
            q.position[r][c] += d(&poses.dpos, c);
        }
        let w = Vector3::new(d(&poses.drot, 0), d(&poses.drot, 1), d(&poses.drot, 2));
        let f = so3::exp(&w) * Matrix3::from_column_slice(&poses.rotation[r]);
        q.rotation[r].copy_from_slice(f.as_slice());
    }
    q
}

/// A point off the truth: every own parameter moved (intrinsics by 2 %, distortion by 0.02,
/// frames by 10 mm / 3 deg).
fn off(x: &[f64]) -> Vec<f64> {
    x.iter()
        .enumerate()
        .map(|(i, v)| match i {
            0..4 => v * 1.02,
            4..9 => v + 0.02,
            _ if (i - CAMERA) % 6 < 3 => v + 0.01,
            _ => v - 0.05,
        })
        .collect()
}

#[test]
fn jacobians_match_central_differences_for_both_mounts() {
    for mount in [Mount::EyeInHand, Mount::EyeToHand] {
        let x = truth(mount);
        let frames = views(mount, &x, &grid(), 4, 3);
        let (poses, t) = observe(mount, &x, &grid(), &frames, 5, 0.3, 9);
        let m = camera(&block(mount, json!({})), &t);
        let own = off(&x);
        let [r0, jk, jo] = evaluate(&m, &poses, &own, true);
        assert!(r0.iter().any(|v| v.abs() > 1.0));
        let h = 1e-6;
        let n = m.residual_count();
        // pixels ~1e3 with second derivatives ~1e4 per unit: truncation h^2 * 1e4 / 6 ~ 1e-9,
        // roundoff 1e-13 / h = 1e-7 relative to 1e3 px; measured worst 3e-7 (own and
        // kinematic columns alike, entries up to 1e4 px per unit): bound 2e-6
        let tol = 2e-6;
        let mut worst: f64 = 0.0;
        for k in 0..21 {
            let (mut a, mut b) = (own.clone(), own.clone());
            a[k] += h;
            b[k] -= h;
            let (ra, rb) = (
                evaluate(&m, &poses, &a, false)[0].clone(),
                evaluate(&m, &poses, &b, false)[0].clone(),
            );
            for i in 0..n {
                let fd = (ra[i] - rb[i]) / (2.0 * h);
                let e = (fd - jo[i * 21 + k]).abs();
                worst = worst.max(e);
                assert!(
                    e < tol,
                    "{mount:?} own {k}, residual {i}: {fd} vs {}",
                    jo[i * 21 + k]
                );
            }
        }
        for k in 0..5 {
            let ra = evaluate(&m, &moved(&poses, k, h), &own, false)[0].clone();
            let rb = evaluate(&m, &moved(&poses, k, -h), &own, false)[0].clone();
            for i in 0..n {
                let fd = (ra[i] - rb[i]) / (2.0 * h);
                let e = (fd - jk[i * 5 + k]).abs();
                worst = worst.max(e);
                assert!(
                    e < tol,
                    "{mount:?} kin {k}, residual {i}: {fd} vs {}",
                    jk[i * 5 + k]
                );
            }
        }
        eprintln!("{mount:?}: worst |FD - analytic| {worst:e}");
        // and one block per image gives the whole evaluation
        assert_eq!(m.blocks().len(), 4);
        let d = block_difference(&m, &poses, &own).unwrap();
        assert!(d <= 1e-12, "{d}");
        assert_eq!(m.groups()[2].residuals, 2 * 108..2 * 162);
    }
}

fn frame_error(a: &[f64], b: &[f64], at: usize) -> (f64, f64) {
    let (ra, rb) = (
        Rigid::of(&a[at..at + 3], &a[at + 3..at + 6]),
        Rigid::of(&b[at..at + 3], &b[at + 3..at + 6]),
    );
    (
        (ra.t - rb.t).norm(),
        so3::log(&(ra.r.transpose() * rb.r)).norm(),
    )
}

#[test]
fn closed_form_start_is_exact_on_exact_data() {
    for mount in [Mount::EyeInHand, Mount::EyeToHand] {
        let mut x = truth(mount);
        // Zhang's start has no distortion: exact data without it
        for d in &mut x[4..9] {
            *d = 0.0;
        }
        let frames = views(mount, &x, &grid(), 12, 5);
        let (poses, t) = observe(mount, &x, &grid(), &frames, 0, 0.0, 1);
        let m = camera(&block(mount, json!({})), &t);
        let x0 = m.initial_own(&poses.view(false), &[0.0; 21]).unwrap();
        for k in 0..4 {
            assert!(
                (x0[k] - x[k]).abs() < 1e-6,
                "{mount:?} intrinsic {k}: {x0:?}"
            );
        }
        for at in [CAMERA, TARGET] {
            let (dt, dr) = frame_error(&x0, &x, at);
            assert!(
                dt < 1e-9 && dr < 1e-9,
                "{mount:?} frame {at}: {dt} m, {dr} rad"
            );
        }
        // with the distortion given, undistorted pixels give the exact frames too
        let x = truth(mount);
        let (poses, t) = observe(mount, &x, &grid(), &frames, 0, 0.0, 1);
        let k = json!({"fx": 900.0, "fy": 905.0, "cx": 645.0, "cy": 478.0,
            "distortion": [-0.12, 0.08, 0.0008, -0.0005, -0.01], "width": 1280, "height": 960});
        let m = camera(&block(mount, json!({"intrinsics": k})), &t);
        let x0 = m.initial_own(&poses.view(false), &[0.0; 21]).unwrap();
        for at in [CAMERA, TARGET] {
            let (dt, dr) = frame_error(&x0, &x, at);
            assert!(
                dt < 1e-9 && dr < 1e-9,
                "{mount:?} frame {at}: {dt} m, {dr} rad"
            );
        }
        let r = evaluate(&m, &poses, &x0, false)[0].clone();
        assert!(r.iter().all(|v| v.abs() < 1e-6), "{:?}", &r[..4]);
    }
}

#[test]
fn dlt_pose_of_a_3d_point_list_is_exact() {
    let x = truth(Mount::EyeInHand);
    let mut pts = BTreeMap::new();
    let mut g = Normal(17);
    for id in 0..20u32 {
        pts.insert(
            id * 3,
            Vector3::new(g.uniform() * 0.25, g.uniform() * 0.2, g.uniform() * 0.08),
        );
    }
    let target = TargetModel::Points(pts.clone());
    let frames = views(Mount::EyeInHand, &x, &target, 8, 2);
    let (poses, t) = observe(Mount::EyeInHand, &x, &target, &frames, 0, 0.0, 4);
    let dir = std::env::temp_dir().join(format!("kincal-camera-dlt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut csv = String::from("# the target\nid,x,y,z\n");
    for (id, p) in &pts {
        csv.push_str(&format!("{id},{:?},{:?},{:?}\n", p.x, p.y, p.z));
    }
    std::fs::write(dir.join("pts.csv"), csv).unwrap();
    let k = json!({"fx": 900.0, "fy": 905.0, "cx": 645.0, "cy": 478.0,
        "distortion": [-0.12, 0.08, 0.0008, -0.0005, -0.01], "width": 1280, "height": 960});
    let cfg = block(
        Mount::EyeInHand,
        json!({"intrinsics": k, "target": {"points": "pts.csv"}, BASE_DIR: dir.display().to_string()}),
    );
    let m = camera(&cfg, &t);
    let x0 = m.initial_own(&poses.view(false), &[0.0; 21]).unwrap();
    for at in [CAMERA, TARGET] {
        let (dt, dr) = frame_error(&x0, &x, at);
        assert!(dt < 1e-9 && dr < 1e-9, "frame {at}: {dt} m, {dr} rad");
    }
    // without intrinsics a 3D list has no closed form: said so
    let cfg = block(
        Mount::EyeInHand,
        json!({"target": {"points": "pts.csv"}, BASE_DIR: dir.display().to_string()}),
    );
    let e = camera(&cfg, &t)
        .initial_own(&poses.view(false), &[0.0; 21])
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("give `intrinsics` start values"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Levenberg-Marquardt on the own parameters alone (the poses fixed): the test's own solver,
/// with the covariance `sigma^2 (J^T J)^-1` of the result.
pub(crate) fn lm(
    m: &Camera,
    poses: &OwnedPoses,
    mut x: Vec<f64>,
    free: &[usize],
) -> (Vec<f64>, Vec<f64>) {
    let n = m.residual_count();
    let cost = |x: &[f64]| -> f64 {
        let mut r = vec![0.0; n];
        let out = Output {
            residuals: &mut r,
            jac_kin: None,
            jac_own: None,
        };
        match m.evaluate(&poses.view(false), x, out) {
            Ok(()) => r.iter().map(|v| v * v).sum(),
            Err(_) => f64::INFINITY,
        }
    };
    let nf = free.len();
    let jac = |x: &[f64]| {
        let [r, _, jo] = evaluate(m, poses, x, true);
        let j = DMatrix::from_fn(n, nf, |i, c| jo[i * 21 + free[c]]);
        (r, j)
    };
    let mut mu = 1e-3;
    for _ in 0..100 {
        let (r, j) = jac(&x);
        let g = j.transpose() * DVector::from_vec(r.clone());
        let a = j.transpose() * &j;
        let c0: f64 = r.iter().map(|v| v * v).sum();
        let done;
        loop {
            let d = (&a + DMatrix::from_diagonal(&a.diagonal()) * mu)
                .lu()
                .solve(&-&g)
                .unwrap();
            let mut y = x.clone();
            for (c, &i) in free.iter().enumerate() {
                y[i] += d[c];
            }
            let cy = cost(&y);
            if cy < c0 {
                x = y;
                mu = (mu / 3.0).max(1e-12);
                done = (c0 - cy) < 1e-14 * c0;
                break;
            }
            mu *= 4.0;
            if mu > 1e12 {
                done = true;
                break;
            }
        }
        if done {
            break;
        }
    }
    let (r, j) = jac(&x);
    let s2 = r.iter().map(|v| v * v).sum::<f64>() / (n - nf) as f64;
    let cov = (j.transpose() * &j).try_inverse().unwrap() * s2;
    let mut std = vec![0.0; 21];
    for (c, &i) in free.iter().enumerate() {
        std[i] = cov[(c, c)].sqrt();
    }
    (x, std)
}

#[test]
fn noisy_start_converges_and_poor_starts_reach_the_same_answer() {
    for mount in [Mount::EyeInHand, Mount::EyeToHand] {
        let x = truth(mount);
        let seed = if mount == Mount::EyeInHand { 11 } else { 12 };
        let frames = views(mount, &x, &grid(), 30, seed);
        let (poses, t) = observe(mount, &x, &grid(), &frames, 0, 0.3, seed + 2);
        let all: Vec<usize> = (0..21).collect();
        // the closed form, intrinsics from the image size alone (Zhang, distortion 0)
        let m = camera(&block(mount, json!({})), &t);
        let x0 = m.initial_own(&poses.view(false), &[0.0; 21]).unwrap();
        // the start is near (Zhang without distortion on distorted pixels)
        let (dt, dr) = frame_error(&x0, &x, CAMERA);
        eprintln!(
            "{mount:?}: start fx {:.1}, camera frame {dt:.4} m, {dr:.4} rad off",
            x0[0]
        );
        assert!(
            (x0[0] / x[0] - 1.0).abs() < 0.03,
            "{mount:?} fx start {}",
            x0[0]
        );
        let (x1, std) = lm(&m, &poses, x0, &all);
        // the config's start 20 mm / 10 deg off for both frames (intrinsics from the size)
        let mut poor = x.clone();
        for at in [CAMERA, TARGET] {
            for c in 0..3 {
                poor[at + c] += 0.02 / 3f64.sqrt();
                poor[at + 3 + c] += 0.1745 / 3f64.sqrt();
            }
        }
        let fr = |a: &[f64]| json!({"xyz": [a[0], a[1], a[2]], "rpy": [a[3], a[4], a[5]]});
        let cfg = block(
            mount,
            json!({"extrinsics": fr(&poor[CAMERA..]), "target_pose": fr(&poor[TARGET..])}),
        );
        let mp = camera(&cfg, &t);
        let xp = mp.initial_own(&poses.view(false), &[0.0; 21]).unwrap();
        assert!((xp[CAMERA] - poor[CAMERA]).abs() < 1e-12);
        let (x2, _) = lm(&mp, &poses, xp, &all);
        for k in 0..21 {
            assert!(
                (x1[k] - x2[k]).abs() < 1e-6 * (1.0 + std[k] * 1e3),
                "{mount:?} two starts, parameter {k}: {} vs {}",
                x1[k],
                x2[k]
            );
        }
        // the estimate is within 3.5 of its standard deviations of the truth, every parameter
        let z: Vec<f64> = (0..21).map(|k| (x1[k] - x[k]) / std[k]).collect();
        let worst = z.iter().map(|v| v.abs()).fold(0.0, f64::max);
        eprintln!("{mount:?}: worst |error| / std {worst:.2}");
        assert!(worst < 3.5, "{mount:?}: {z:?}");
    }
}

/// The table of `observe` with one change at row `r` of column `col`.
fn with(t: &Table, col: &str, r: usize, v: f64) -> Table {
    let mut t = t.clone();
    t.columns.get_mut(col).unwrap()[r] = v;
    t
}

fn create_err(cfg: &serde_json::Value, t: &Table) -> String {
    CameraFactory.create(cfg, t).err().unwrap().to_string()
}

#[test]
fn bad_input_is_an_error_naming_the_file_and_line() {
    let mount = Mount::EyeInHand;
    let x = truth(mount);
    let frames = views(mount, &x, &grid(), 4, 3);
    let (poses, t) = observe(mount, &x, &grid(), &frames, 0, 0.0, 9);
    let cfg = block(mount, json!({}));
    assert!(CameraFactory.create(&cfg, &t).is_ok());
    // a corner id outside the 9 x 6 grid: row 5 is line 7
    let e = create_err(&cfg, &with(&t, "corner", 5, 54.0));
    assert!(
        e.contains("c.csv:7") && e.contains("outside the 9 x 6 grid"),
        "{e}"
    );
    let e = create_err(&cfg, &with(&t, "corner", 5, 2.5));
    assert!(
        e.contains("c.csv:7") && e.contains("not a corner id"),
        "{e}"
    );
    // duplicate corners in one image
    let e = create_err(&cfg, &with(&t, "corner", 5, 4.0));
    assert!(
        e.contains("c.csv:7") && e.contains("corner 4 appears twice in image `img000`"),
        "{e}"
    );
    // pixels beyond the image size
    let e = create_err(&cfg, &with(&t, "u", 60, 1279.6));
    assert!(
        e.contains("c.csv:62") && e.contains("u = 1279.6 px is outside the image"),
        "{e}"
    );
    // with the count of the image's corners outside (one here)
    assert!(
        e.contains("1 of the ") && e.contains("corners of image"),
        "{e}"
    );
    let e = create_err(&cfg, &with(&t, "v", 60, -0.51));
    assert!(e.contains("c.csv:62") && e.contains("v = -0.51"), "{e}");
    // a grid of more than MAX_GRID_CORNERS corners (as simulate and plan); the cap itself passes
    let big = |g: [u32; 2]| block(mount, json!({"target": {"grid": g, "square": 0.03}}));
    let e = CameraConfig::parse(&big([100, 101]))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`target.grid`: [100, 101]") && e.contains("at most 10000 corners"),
        "{e}"
    );
    assert!(CameraConfig::parse(&big([100, 100])).is_ok());
    assert!(
        CameraFactory
            .create(&cfg, &with(&t, "u", 60, 1279.5))
            .is_ok()
    );
    // an image with fewer than 4 corners: the last image cut to 3 rows
    let mut short = t.clone();
    let keep = 3 * 54 + 3;
    short.rows = keep;
    for c in short.columns.values_mut() {
        c.truncate(keep);
    }
    let labels: Vec<String> = t.labels["image"]
        .iter()
        .take(keep)
        .map(String::from)
        .collect();
    short.labels.insert("image".into(), labels.iter().collect());
    let origins: Vec<String> = (0..keep).map(|r| format!("c.csv:{}", r + 2)).collect();
    short.origin = origins.iter().collect();
    let e = create_err(&cfg, &short);
    assert!(
        e.contains("c.csv:164") && e.contains("image `img003` has 3 corner(s)"),
        "{e}"
    );
    // an image whose rows are not together
    let mut split = t.clone();
    let mut l: Vec<String> = t.labels["image"].iter().map(String::from).collect();
    l[60] = "img000".into();
    split.labels.insert("image".into(), l.iter().collect());
    let e = create_err(&cfg, &split);
    assert!(
        e.contains("c.csv:62") && e.contains("image `img000` again"),
        "{e}"
    );
    // the image size is needed to estimate the intrinsics
    let e = create_err(&block(mount, json!({"intrinsics": {"width": 1280}})), &t);
    assert!(e.contains("intrinsics.height"), "{e}");
    let e = create_err(
        &block(
            mount,
            json!({"intrinsics": {"fx": 900, "width": 1280, "height": 960}}),
        ),
        &t,
    );
    assert!(e.contains("all of fx, fy, cx, cy or none"), "{e}");
    let e = create_err(&block(mount, json!({"mount": "eye-on-hand"})), &t);
    assert!(e.contains("`mount` must be"), "{e}");
    let e = create_err(&block(mount, json!({"target": {"grid": [9, 6]}})), &t);
    assert!(e.contains("target.square"), "{e}");
    let e = create_err(&block(mount, json!({"pixel_sigma": 0})), &t);
    assert!(e.contains("pixel_sigma"), "{e}");
    // the wrong mount: the start does not fit
    let many = views(mount, &x, &grid(), 20, 8);
    let (pm, tm) = observe(mount, &x, &grid(), &many, 0, 0.0, 9);
    let e =
        camera(&block(Mount::EyeToHand, json!({})), &tm).initial_own(&pm.view(false), &[0.0; 21]);
    let e = e.err().unwrap().to_string();
    assert!(e.contains("do not fit `mount: eye-to-hand`"), "{e}");
    // extrinsics that turn the camera away: corners behind the camera at the start
    let bad = json!({"xyz": [0.03, -0.06, 0.05], "rpy": [3.0, 0.0, 1.6]});
    let tp = json!({"xyz": [x[15], x[16], x[17]], "rpy": [x[18], x[19], x[20]]});
    let e = camera(
        &block(mount, json!({"extrinsics": bad, "target_pose": tp})),
        &t,
    )
    .initial_own(&poses.view(false), &[0.0; 21])
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains("image `img000` (c.csv:2)")
            && e.contains("behind the camera at the start")
            && e.contains("check `mount`"),
        "{e}"
    );
}

#[test]
fn parameters_units_frames_and_noise() {
    let mount = Mount::EyeToHand;
    let x = truth(mount);
    let frames = views(mount, &x, &grid(), 3, 3);
    let (_, t) = observe(mount, &x, &grid(), &frames, 0, 0.0, 9);
    let m = CameraFactory
        .create(
            &block(mount, json!({"weight": 2.0, "pixel_sigma": 0.3})),
            &t,
        )
        .unwrap();
    let p = m.own_params();
    let names: Vec<&str> = p.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, PARAMS);
    assert_eq!(p[0].unit, Unit::Pixel);
    assert_eq!(p[3].unit, Unit::Pixel);
    assert_eq!(p[4].unit, Unit::One);
    assert_eq!(p[9].unit, Unit::Metre);
    assert_eq!(p[14].unit, Unit::Radian);
    assert_eq!(p[20].unit, Unit::Radian);
    assert_eq!(m.group_unit(1), (2.0, Unit::Pixel));
    assert_eq!(m.noise_hint(), Some(0.6));
    assert!(!m.uses_tool());
    assert_eq!(m.gauge(), Gauge::NONE);
    let f = m.frames();
    assert_eq!((f[0].prefix.as_str(), f[0].role), ("", FrameRole::InBase));
    assert_eq!(f[0].link.as_deref(), Some("cam_optical_frame"));
    assert_eq!(
        (f[1].prefix.as_str(), f[1].role),
        ("target.", FrameRole::InTip)
    );
    assert_eq!(m.groups().len(), 3);
    assert_eq!(m.groups()[1].name, "img001");
    assert_eq!(m.residual_count(), 2 * 3 * 54);
}

/// The images of `m` as the closed-form start sees them.
fn start_view(m: &Camera) -> crate::start::View<'_> {
    crate::start::View {
        points: m.images().iter().map(|i| i.points.as_slice()).collect(),
        uv: m.images().iter().map(|i| i.uv.as_slice()).collect(),
        names: m.images().iter().map(|i| i.name.as_str()).collect(),
    }
}

/// The target-in-camera poses of Zhang's closed form alone (distortion 0, no refinement): the
/// start before [`crate::start::refine`].
fn zhang_poses(view: &crate::start::View<'_>) -> Vec<Rigid> {
    use crate::start::{camera_poses, homography, zhang};
    let hs: Vec<Matrix3<f64>> = (view.points.iter().zip(&view.uv))
        .map(|(p, uv)| {
            let src: Vec<Vector2<f64>> = p.iter().map(|q| q.xy()).collect();
            homography(&src, uv).unwrap()
        })
        .collect();
    let [fx, fy, cx, cy] = zhang(&hs, 1280, 960).unwrap();
    let k = Intrinsics {
        fx,
        fy,
        cx,
        cy,
        dist: [0.0; 5],
        width: 1280,
        height: 960,
    };
    camera_poses(view, true, Some(&k), 1280, 960).unwrap().1
}

#[test]
fn distorted_lens_from_the_image_size_alone_reaches_the_answer_of_the_true_intrinsics() {
    for mount in [Mount::EyeInHand, Mount::EyeToHand] {
        let mut x = truth(mount);
        x[4..9].copy_from_slice(&[-0.12, 0.05, 0.0, 0.0, 0.0]);
        let seed = if mount == Mount::EyeInHand { 21 } else { 22 };
        let wide = TargetModel::Grid {
            cols: 11,
            rows: 8,
            square: 0.04,
        };
        let target = json!({"target": {"grid": [11, 8], "square": 0.04}});
        let frames = views(mount, &x, &wide, 30, seed);
        let (poses, t) = observe(mount, &x, &wide, &frames, 0, 0.3, seed + 2);
        let m = camera(&block(mount, target.clone()), &t);
        let view = start_view(&m);
        let given = json!({"fx": x[0], "fy": x[1], "cx": x[2], "cy": x[3],
            "distortion": &x[4..9], "width": 1280, "height": 960});
        // the true camera rotation, and the hand-eye disagreement of the per-image poses for it
        let rx = Rigid::of(&x[CAMERA..CAMERA + 3], &x[CAMERA + 3..CAMERA + 6]).r;
        let rms_zhang = crate::start::hand_eye_rms(&frames, &zhang_poses(&view), mount, &rx);
        let (k, refined) = crate::start::camera_poses(&view, true, None, 1280, 960).unwrap();
        let rms_refined = crate::start::hand_eye_rms(&frames, &refined, mount, &rx);
        // the noise floor: the per-image poses of the pixels undistorted by the true intrinsics
        let kt = Intrinsics::from_array(x[..9].try_into().unwrap(), 1280, 960);
        let true_k = crate::start::camera_poses(&view, true, Some(&kt), 1280, 960)
            .unwrap()
            .1;
        let rms_true = crate::start::hand_eye_rms(&frames, &true_k, mount, &rx);
        let cam = crate::start::hand_eye(&frames, &refined, mount).unwrap();
        let rms_fit = crate::start::hand_eye_rms(&frames, &refined, mount, &cam.r);
        eprintln!(
            "{mount:?}: hand-eye disagreement {:.3} deg (Zhang alone), {:.4} deg refined ({:.4} deg at the fitted rotation), {:.4} deg with the true intrinsics; k1 {:.4}, k2 {:.4}",
            rms_zhang.to_degrees(),
            rms_refined.to_degrees(),
            rms_fit.to_degrees(),
            rms_true.to_degrees(),
            k.dist[0],
            k.dist[1],
        );
        // measured: Zhang alone 1.23 / 1.41 deg, refined 0.084 / 0.083 deg, true intrinsics
        // 0.097 / 0.102 deg (eye-in-hand / eye-to-hand): the refined start is at the noise floor
        // of the true intrinsics (ratio 0.86 / 0.81, guard 1.1) and 15-17x below Zhang's bias
        assert!(
            rms_refined < 1.1 * rms_true,
            "{mount:?}: {rms_refined} vs {rms_true}"
        );
        assert!(rms_fit <= rms_refined + 1e-12, "{mount:?}: {rms_fit}");
        assert!(
            rms_zhang > 10.0 * rms_refined,
            "{mount:?}: the data show no distortion bias ({rms_zhang} rad)"
        );
        let x0 = m.initial_own(&poses.view(false), &[0.0; 21]).unwrap();
        let all: Vec<usize> = (0..21).collect();
        let (x1, std) = lm(&m, &poses, x0, &all);
        let mt = camera(
            &block(
                mount,
                json!({"intrinsics": given, "target": target["target"]}),
            ),
            &t,
        );
        let xt = mt.initial_own(&poses.view(false), &[0.0; 21]).unwrap();
        let (x2, _) = lm(&mt, &poses, xt, &all);
        let diff = (0..21)
            .map(|i| (x1[i] - x2[i]).abs() / std[i])
            .fold(0.0, f64::max);
        eprintln!("{mount:?}: the two starts' answers differ by {diff:.2e} std at most");
        // measured 5e-8 / 2.2e-6 std (the solver's stopping tolerance)
        assert!(diff < 1e-4, "{mount:?}: {diff} std");
    }
}

#[test]
fn camera_refinement_gradient_matches_central_differences_and_is_exact_on_exact_data() {
    use crate::start::{camera_poses, moved, normal_equations, refine};
    let mount = Mount::EyeInHand;
    let mut x = truth(mount);
    x[4..9].copy_from_slice(&[-0.12, 0.05, 0.0, 0.0, 0.0]);
    let frames = views(mount, &x, &grid(), 6, 31);
    let (_, t) = observe(mount, &x, &grid(), &frames, 0, 0.0, 33);
    let m = camera(&block(mount, json!({})), &t);
    let view = start_view(&m);
    let kt = Intrinsics::from_array(x[..9].try_into().unwrap(), 1280, 960);
    // exact data: the true intrinsics undistort to exact poses (closed_form_start_is_exact)
    let exact = camera_poses(&view, true, Some(&kt), 1280, 960).unwrap().1;
    // J^T r = d(cost / 2) at a point off the truth, every parameter by central differences
    let mut k0 = kt;
    k0.fx *= 1.01;
    k0.cy += 3.0;
    k0.dist[0] += 0.02;
    let (_, a, g) = normal_equations(&view, &k0, &exact).unwrap();
    let n = g.len();
    let mut worst: f64 = 0.0;
    for i in 0..n {
        // steps ~1e-6 of each parameter's scale: px for fx..cy, 1 for k1 k2, rad / m for poses
        let h = if i < 4 { 1e-4 } else { 1e-7 };
        let mut d = DVector::zeros(n);
        d[i] = h;
        let (kp, pp) = moved(&k0, &exact, &d);
        let (km, pm) = moved(&k0, &exact, &-d);
        let cp = normal_equations(&view, &kp, &pp).unwrap().0;
        let cm = normal_equations(&view, &km, &pm).unwrap().0;
        let fd = (cp - cm) / (4.0 * h);
        worst = worst.max((fd - g[i]).abs() / (g[i].abs() + a[(i, i)].sqrt() * 1e-3));
    }
    eprintln!("refinement gradient vs central differences: {worst:.1e} (relative)");
    assert!(worst < 1e-6, "gradient off by {worst} (relative)");
    // from Zhang's start the refinement reaches the truth on exact data
    let (k, poses) = camera_poses(&view, true, None, 1280, 960).unwrap();
    let (k1, p1) = refine(&view, &k, &poses);
    // at its own minimum the refinement stays
    for (a, b) in k1.to_array().iter().zip(k.to_array()) {
        assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
    }
    assert!((p1.iter().zip(&poses)).all(|(a, b)| (a.t - b.t).norm() < 1e-12));
    let worst_k = (k.to_array().iter().zip(kt.to_array()))
        .map(|(a, b)| (a - b).abs() / (1.0 + b.abs()))
        .fold(0.0, f64::max);
    eprintln!("exact data: intrinsics {worst_k:.1e} (relative) off the truth");
    for (q, (a, b)) in k.to_array().iter().zip(kt.to_array()).enumerate() {
        assert!(
            (a - b).abs() < 1e-10 * (1.0 + b.abs()),
            "intrinsic {q}: {a} vs {b}"
        );
    }
    for (p, e) in poses.iter().zip(&exact) {
        let dr = so3::log(&(p.r.transpose() * e.r)).norm();
        assert!((p.t - e.t).norm() < 1e-9 && dr < 1e-9, "{dr} rad");
    }
}
