//! Unit tests of the tracker: closed forms against exact data, Jacobians against central
//! differences, averaging and scatter against hand computations, blocks, errors.

use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};
use kincal_plugin_sdk::{
    Block, Measurement, MeasurementFactory, Output, PluginError, Poses, ResidualGroup, Table,
};
use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::{
    BLOCK_ROWS, Tracker, TrackerFactory, initial_frame, kabsch, orientation_spread, rotation_rpy,
    sightings,
};

#[test]
fn blocks_give_what_the_whole_evaluation_gives() {
    // two full blocks and a short one
    let rows = 2 * BLOCK_ROWS + 37;
    let poses = OwnedPoses::random(rows, 9, 5);
    let measured: Vec<Vector3<f64>> = (0..rows)
        .map(|i| Vector3::new(i as f64 * 1e-3, 0.5 - i as f64 * 2e-3, 1.0))
        .collect();
    let m = Tracker::new(measured, 2.5).unwrap();
    let blocks = m.blocks();
    assert_eq!(blocks.len(), 3);
    assert_eq!(blocks[2].rows, (2 * BLOCK_ROWS..rows).collect::<Vec<_>>());
    Block::check_cover(&blocks, m.residual_count(), rows).unwrap();
    let own = [0.3, -0.2, 1.1, 0.05, -0.4, 2.0];
    let d = block_difference(&m, &poses, &own).unwrap();
    assert!(d <= 1e-12, "{d}");
}

#[test]
fn rotation_matches_nalgebra_and_its_derivatives_match_differences() {
    let (r, p, y) = (0.3, -0.4, 1.2);
    let [m, dr, dp, dy] = rotation_rpy(r, p, y);
    let na = Rotation3::from_euler_angles(r, p, y).into_inner();
    assert!((m - na).norm() < 1e-14);
    let h = 1e-7;
    let fd = |k: usize| {
        let mut a = [r, p, y];
        a[k] += h;
        (rotation_rpy(a[0], a[1], a[2])[0] - m) / h
    };
    for (k, d) in [dr, dp, dy].iter().enumerate() {
        assert!((fd(k) - d).norm() < 1e-6, "angle {k}");
    }
}

#[test]
fn initial_frame_is_the_exact_pose_for_exact_data() {
    let truth = [0.5, -1.0, 0.2, 0.1, -0.2, 2.5];
    let [r, ..] = rotation_rpy(truth[3], truth[4], truth[5]);
    let t = Vector3::new(truth[0], truth[1], truth[2]);
    let pts: Vec<[f64; 3]> = (0..8)
        .map(|i| {
            let f = i as f64;
            [0.3 * f.cos(), 0.5 * (f * 0.7).sin(), 0.1 * f]
        })
        .collect();
    let measured = pts.iter().map(|p| r * Vector3::from(*p) + t).collect();
    let tr = Tracker::new(measured, 1.0).unwrap();
    let rot = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; 8];
    let poses = Poses {
        rows: 8,
        n_kin: 0,
        position: &pts,
        rotation: &rot,
        dpos: &[],
        drot: &[],
    };
    let x0 = tr.initial_own(&poses, &[0.0; 6]).unwrap();
    for (a, b) in x0.iter().zip(truth) {
        assert!((a - b).abs() < 1e-12, "{x0:?}");
    }
    let mut res = vec![1.0; 24];
    tr.evaluate(
        &poses,
        &x0,
        Output {
            residuals: &mut res,
            jac_kin: None,
            jac_own: None,
        },
    )
    .unwrap();
    assert!(res.iter().all(|v| v.abs() < 1e-12));
}

#[test]
fn initial_frame_is_unbiased_by_a_wrong_tcp_start() {
    // true target 0.15 m out along the tool z axis; the modelled points use TCP = 0
    let truth = [0.5, -1.0, 0.2, 0.1, -0.2, 2.5];
    let [r, ..] = rotation_rpy(truth[3], truth[4], truth[5]);
    let t = Vector3::new(truth[0], truth[1], truth[2]);
    let d = Vector3::new(0.01, -0.02, 0.15);
    let mut flange = Vec::new();
    let mut rots = Vec::new();
    for i in 0..12 {
        let f = i as f64;
        flange.push([0.4 * f.cos(), 0.6 * (f * 0.7).sin(), 0.3 + 0.05 * f]);
        let ri = Rotation3::from_euler_angles(0.5 * f.sin(), 0.7 * (1.3 * f).cos(), f);
        let mut c = [0.0; 9];
        c.copy_from_slice(ri.matrix().as_slice());
        rots.push(c);
    }
    let measured: Vec<Vector3<f64>> = flange
        .iter()
        .zip(&rots)
        .map(|(p, c)| r * (Vector3::from(*p) + Matrix3::from_column_slice(c) * d) + t)
        .collect();
    let poses = Poses {
        rows: 12,
        n_kin: 0,
        position: &flange,
        rotation: &rots,
        dpos: &[],
        drot: &[],
    };
    let (r0, t0) = kabsch(
        &flange.iter().map(|p| Vector3::from(*p)).collect::<Vec<_>>(),
        &measured,
    )
    .unwrap();
    let ((r1, t1), d1) = initial_frame(&poses, &measured).unwrap();
    assert!((d1.unwrap() - d).norm() < 1e-9, "{d1:?}");
    let tr = Tracker::new(measured.clone(), 1.0).unwrap();
    let dt = tr.initial_tool(&poses).unwrap().unwrap();
    assert!((Vector3::from(dt) - d).norm() < 1e-9);
    assert!(
        (r1 - r).norm() < 1e-9 && (t1 - t).norm() < 1e-9,
        "{r1} {t1}"
    );
    assert!(
        (r0 - r).norm() > 1e-3 || (t0 - t).norm() > 1e-3,
        "plain Kabsch is biased"
    );
}

/// A table of measured points `xyz` from `data.csv` (row `i` at line `i + 2`) with the
/// optional `target` and `pose` label columns.
fn table(xyz: &[Vector3<f64>], target: Option<&[String]>, pose: Option<&[String]>) -> Table {
    let n = xyz.len();
    let mut t = Table {
        rows: n,
        origin: (0..n).map(|i| format!("data.csv:{}", i + 2)).collect(),
        ..Table::default()
    };
    for (c, name) in ["x", "y", "z"].iter().enumerate() {
        t.columns
            .insert((*name).into(), xyz.iter().map(|p| p[c]).collect());
    }
    if let Some(l) = target {
        t.labels.insert("target".into(), l.iter().collect());
    }
    if let Some(l) = pose {
        t.labels.insert("pose".into(), l.iter().collect());
    }
    t
}

/// A tracker of the built-in type from `t`.
fn create(t: &Table) -> Result<Box<dyn Measurement>, PluginError> {
    TrackerFactory.create(&serde_json::json!({}), t)
}

/// The frame and offsets of a truth as the own-parameter vector.
fn own_of(frame: [f64; 6], d: &[Vector3<f64>]) -> Vec<f64> {
    let mut x = frame.to_vec();
    x.extend(d.iter().flat_map(|d| [d.x, d.y, d.z]));
    x
}

/// Exact measurements `R (F_p + F_R d_j) + t` of row `i` (pose `i` of `poses`) sighting
/// target `target[i]`.
fn exact(poses: &OwnedPoses, own: &[f64], target: &[usize]) -> Vec<Vector3<f64>> {
    let [r, ..] = rotation_rpy(own[3], own[4], own[5]);
    let t = Vector3::new(own[0], own[1], own[2]);
    (target.iter().enumerate())
        .map(|(row, &j)| {
            let d = Vector3::new(own[6 + 3 * j], own[7 + 3 * j], own[8 + 3 * j]);
            let f = Matrix3::from_column_slice(&poses.rotation[row]);
            r * (Vector3::from(poses.position[row]) + f * d) + t
        })
        .collect()
}

/// The poses of `rows` of `poses` (a row per sighting from a pose per robot pose).
fn expand(poses: &OwnedPoses, rows: &[usize]) -> OwnedPoses {
    let w = 3 * poses.n_kin;
    let pick = |d: &[f64]| -> Vec<f64> {
        (rows.iter())
            .flat_map(|&r| d[r * w..(r + 1) * w].iter().copied())
            .collect()
    };
    OwnedPoses {
        n_kin: poses.n_kin,
        position: rows.iter().map(|&r| poses.position[r]).collect(),
        rotation: rows.iter().map(|&r| poses.rotation[r]).collect(),
        dpos: pick(&poses.dpos),
        drot: pick(&poses.drot),
    }
}

/// Three targets (labels A, B, C) at `poses` rows, about 10 % of the sightings missing:
/// the sightings `(row, target)` in row order and their target labels.
fn three_targets(rows: usize) -> (Vec<(usize, usize)>, Vec<String>) {
    let s: Vec<(usize, usize)> = (0..rows)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .filter(|(i, j)| (7 * i + 3 * j) % 10 != 4)
        .collect();
    let labels = s
        .iter()
        .map(|&(_, j)| ["A", "B", "C"][j].to_string())
        .collect();
    (s, labels)
}

/// Residuals (and both Jacobians when `jac`) of `m` at `poses`, `own`.
fn eval(m: &dyn Measurement, poses: &OwnedPoses, own: &[f64], jac: bool) -> [Vec<f64>; 3] {
    let n = m.residual_count();
    let mut r = vec![0.0; n];
    let mut jk = vec![0.0; if jac { n * poses.n_kin } else { 0 }];
    let mut jo = vec![0.0; if jac { n * own.len() } else { 0 }];
    m.evaluate(
        &poses.view(jac),
        own,
        Output {
            residuals: &mut r,
            jac_kin: jac.then_some(&mut jk[..]),
            jac_own: jac.then_some(&mut jo[..]),
        },
    )
    .unwrap();
    [r, jk, jo]
}

const OFFSETS: [[f64; 3]; 3] = [[0.05, 0.0, 0.1], [-0.04, 0.06, 0.02], [0.0, -0.07, 0.12]];

fn offsets() -> Vec<Vector3<f64>> {
    OFFSETS.iter().map(|d| Vector3::from(*d)).collect()
}

/// A multi-target tracker on 40 random tip poses with a few sightings missing, its poses and
/// a frame-and-offsets vector near which it is evaluated.
fn multi_case(seed: u64) -> (Box<dyn Measurement>, OwnedPoses, Vec<f64>) {
    let (s, labels) = three_targets(40);
    let rows: Vec<usize> = s.iter().map(|p| p.0).collect();
    let target: Vec<usize> = s.iter().map(|p| p.1).collect();
    let poses = expand(&OwnedPoses::random(40, 7, seed), &rows);
    let own = own_of([0.3, -0.2, 1.1, 0.05, -0.4, 2.0], &offsets());
    // the measured points off the model by a few mm, so the residuals are not zero
    let m: Vec<Vector3<f64>> = (exact(&poses, &own, &target).iter().enumerate())
        .map(|(i, p)| p + Vector3::new(1e-3 * (i as f64).sin(), 2e-3, -1e-3))
        .collect();
    (create(&table(&m, Some(&labels), None)).unwrap(), poses, own)
}

#[test]
fn own_jacobian_matches_central_differences_in_both_modes() {
    let (multi, poses, own) = multi_case(3);
    let single = Tracker::new(
        (0..poses.position.len())
            .map(|i| Vector3::new(0.01 * i as f64, 0.5, -0.2))
            .collect(),
        2.5,
    )
    .unwrap();
    let h = 1e-6;
    let mut worst: f64 = 0.0;
    for (m, own) in [
        (multi.as_ref(), own.clone()),
        (&single as &dyn Measurement, own[..6].to_vec()),
    ] {
        let no = own.len();
        assert_eq!(m.own_params().len(), no);
        let [_, _, jo] = eval(m, &poses, &own, true);
        for k in 0..no {
            let (mut a, mut b) = (own.clone(), own.clone());
            a[k] += h;
            b[k] -= h;
            let (ra, rb) = (
                eval(m, &poses, &a, false)[0].clone(),
                eval(m, &poses, &b, false)[0].clone(),
            );
            for i in 0..m.residual_count() {
                let fd = (ra[i] - rb[i]) / (2.0 * h);
                worst = worst.max((fd - jo[i * no + k]).abs());
            }
        }
    }
    // measured 6.1e-10: rounding of residuals of ~1 m over h (1e-16 / 1e-6), 3x margin
    assert!(worst < 2e-9, "{worst}");
}

/// Tip poses as smooth functions of `nk` parameters `th`: `p(th) = p0 + A th`,
/// `R(th) = E_1 .. E_nk R0` with `E_k = exp([u_k] th_k)`; `A` and the axes `u_k` taken from
/// the (random) Jacobians of `base`. Returns the poses with their exact Jacobians (the angular
/// one of a product of exponentials: column `k` is `E_1 .. E_(k-1) u_k`).
fn chain(base: &OwnedPoses, th: &[f64]) -> OwnedPoses {
    let nk = base.n_kin;
    let mut out = base.clone();
    for r in 0..base.position.len() {
        let b = r * 3 * nk;
        let col = |d: &[f64], k: usize| Vector3::new(d[b + k], d[b + nk + k], d[b + 2 * nk + k]);
        let mut p = Vector3::from(base.position[r]);
        let mut e = Matrix3::identity();
        for k in 0..nk {
            p += col(&base.dpos, k) * th[k];
            let u = col(&base.drot, k);
            let w = e * u;
            for c in 0..3 {
                out.drot[b + c * nk + k] = w[c];
            }
            e *= Rotation3::new(u * th[k]).into_inner();
        }
        let rot = e * Matrix3::from_column_slice(&base.rotation[r]);
        out.position[r] = [p.x, p.y, p.z];
        out.rotation[r].copy_from_slice(rot.as_slice());
    }
    out
}

#[test]
fn kinematic_jacobian_matches_central_differences_with_the_tip_turning() {
    let (multi, base, own) = multi_case(11);
    let single = Tracker::new(
        (0..base.position.len())
            .map(|i| Vector3::new(0.01 * i as f64, 0.5, -0.2))
            .collect(),
        0.7,
    )
    .unwrap();
    let th: Vec<f64> = (0..base.n_kin).map(|k| 0.3 - 0.1 * k as f64).collect();
    let at = chain(&base, &th);
    let h = 1e-5;
    let mut worst: f64 = 0.0;
    for (m, own) in [
        (multi.as_ref(), own.clone()),
        (&single as &dyn Measurement, own[..6].to_vec()),
    ] {
        let [_, jk, _] = eval(m, &at, &own, true);
        let nk = at.n_kin;
        for k in 0..nk {
            let (mut a, mut b) = (th.clone(), th.clone());
            a[k] += h;
            b[k] -= h;
            let ra = eval(m, &chain(&base, &a), &own, false)[0].clone();
            let rb = eval(m, &chain(&base, &b), &own, false)[0].clone();
            for i in 0..m.residual_count() {
                let fd = (ra[i] - rb[i]) / (2.0 * h);
                worst = worst.max((fd - jk[i * nk + k]).abs());
            }
        }
    }
    // measured 3.4e-11 (rounding 1e-16 / 1e-5, truncation h^2); a missing `w_k x F_R d`
    // term would be ~0.1
    assert!(worst < 1e-10, "{worst}");
}

/// The frame `rpy` of a rotation by `angle` about `axis`.
fn rpy_of(axis: Vector3<f64>, angle: f64) -> [f64; 3] {
    let (r, p, y) =
        Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).euler_angles();
    [r, p, y]
}

#[test]
fn the_closed_form_recovers_frame_and_offsets_exactly_with_missing_sightings() {
    let (s, labels) = three_targets(40);
    assert!(s.len() < 120 && s.len() > 100, "{}", s.len());
    let rows: Vec<usize> = s.iter().map(|p| p.0).collect();
    let target: Vec<usize> = s.iter().map(|p| p.1).collect();
    let poses = expand(&OwnedPoses::random(40, 0, 21), &rows);
    // 20 mm / 10 deg off the identity every start assumes, and a frame far from it
    let [r1, p1, y1] = rpy_of(Vector3::new(0.3, -1.0, 0.5), 10f64.to_radians());
    let [r2, p2, y2] = rpy_of(Vector3::new(-0.7, 0.2, 0.4), 2.5);
    for frame in [
        [0.012, -0.016, 0.0, r1, p1, y1],
        [1.5, -2.0, 0.4, r2, p2, y2],
    ] {
        let truth = own_of(frame, &offsets());
        let m = exact(&poses, &truth, &target);
        let tr = create(&table(&m, Some(&labels), None)).unwrap();
        let x0 = tr.initial_own(&poses.view(false), &[0.0; 15]).unwrap();
        let err = (x0.iter().zip(&truth))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        // exact data: exact to rounding (measured 2.9e-16 and 2.2e-16; values up to 2.5)
        assert!(err < 2e-15, "{err:e}: {x0:?}");
        let [r, ..] = eval(tr.as_ref(), &poses, &x0, false);
        assert!(r.iter().all(|v| v.abs() < 1e-12));
        assert_eq!(tr.initial_tool(&poses.view(false)).unwrap(), None);
    }
}

#[test]
fn repeated_shots_are_averaged_and_their_scatter_is_the_hand_computed_one() {
    // 5 poses, targets A and B; pose p0: A 3 shots, B 1; p1: A 2, B 2; p2..p4: A 1, B 1
    let shots: [(&str, &str, [f64; 3]); 14] = [
        ("p0", "A", [1.0003, 2.0, 3.0]),
        ("p0", "A", [0.9997, 2.0, 3.0]),
        ("p0", "B", [5.0, 5.0, 5.0]),
        ("p0", "A", [1.0, 2.0, 3.0]),
        ("p1", "A", [0.0, 0.0004, 1.0]),
        ("p1", "B", [0.2, 0.0, 0.0002]),
        ("p1", "A", [0.0, -0.0004, 1.0]),
        ("p1", "B", [0.2, 0.0, -0.0002]),
        ("p2", "A", [0.5, 0.5, 0.5]),
        ("p2", "B", [0.6, 0.5, 0.5]),
        ("p3", "B", [0.7, 0.5, 0.5]),
        ("p3", "A", [0.8, 0.5, 0.5]),
        ("p4", "A", [0.9, 0.5, 0.5]),
        ("p4", "B", [1.0, 0.5, 0.5]),
    ];
    let m: Vec<Vector3<f64>> = shots.iter().map(|s| Vector3::from(s.2)).collect();
    let pose: Vec<String> = shots.iter().map(|s| s.0.to_string()).collect();
    let target: Vec<String> = shots.iter().map(|s| s.1.to_string()).collect();
    let t = table(&m, Some(&target), Some(&pose));
    let s = sightings(&t).unwrap();
    // points by target then first row: A at rows 0, 4, 8, 11, 12; B at rows 2, 5, 9, 10, 13
    assert_eq!(s.rows, [0, 4, 8, 11, 12, 2, 5, 9, 10, 13]);
    assert_eq!(s.target, [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]);
    assert_eq!(s.targets, ["A", "B"]);
    assert_eq!(s.first_seen, ["data.csv:2", "data.csv:4"]);
    assert!((s.measured[0] - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-15);
    assert!((s.measured[1] - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-15);
    assert!((s.measured[6] - Vector3::new(0.2, 0.0, 0.0)).norm() < 1e-15);
    // by hand: squared deviations 2 (0.3 mm)^2 + 2 (0.4 mm)^2 + 2 (0.2 mm)^2 over
    // 3 (14 shots - 10 points) = 12 dof; points of 3, 2, 2 shots and 7 single ones
    let ss = 2.0 * (0.3e-3f64).powi(2) + 2.0 * (0.4e-3f64).powi(2) + 2.0 * (0.2e-3f64).powi(2);
    let shot = (ss / 12.0).sqrt();
    let sigma = shot * ((1.0 / 3.0 + 0.5 + 0.5 + 7.0) / 10.0f64).sqrt();
    let w = 2.0;
    let tr = TrackerFactory
        .create(&serde_json::json!({"weight": w}), &t)
        .unwrap();
    let sc = tr.repeat_scatter().unwrap();
    assert_eq!((sc.dof, sc.averaged, sc.shots), (12, 3, 14));
    assert!((sc.shot_sigma - w * shot).abs() < 1e-15, "{sc:?}");
    assert!((sc.sigma - w * sigma).abs() < 1e-15, "{sc:?}");
    // the residual of an averaged point is its mean against the pose of its first shot
    let mut poses = OwnedPoses::random(14, 2, 4);
    poses.position[4] = [0.1, 0.2, 0.3];
    poses.position[6] = [9.0, 9.0, 9.0];
    let own = [0.0; 12];
    let [r, ..] = eval(tr.as_ref(), &poses, &own, false);
    assert_eq!(r.len(), 30);
    let f = Matrix3::from_column_slice(&poses.rotation[4]);
    let want = (Vector3::new(0.1, 0.2, 0.3) + f * Vector3::zeros() - s.measured[1]) * w;
    assert!((Vector3::new(r[3], r[4], r[5]) - want).norm() < 1e-15);
    // one target, the rows of a pose averaged; without shots to average no scatter
    let one = table(&m, None, Some(&pose));
    let s1 = sightings(&one).unwrap();
    assert_eq!(s1.rows, [0, 4, 8, 10, 12]);
    assert!(s1.targets.is_empty());
    assert!(create(&one).unwrap().repeat_scatter().is_some());
    assert_eq!(
        create(&table(&m, None, None)).unwrap().repeat_scatter(),
        None
    );
    let each: Vec<String> = (0..14).map(|i| format!("q{i}")).collect();
    assert_eq!(
        create(&table(&m, None, Some(&each)))
            .unwrap()
            .repeat_scatter(),
        None
    );
}

#[test]
fn blocks_of_several_targets_give_what_the_whole_evaluation_gives() {
    let n = 2 * BLOCK_ROWS + 37;
    let (s, labels) = three_targets(n / 3 + 30);
    let s = &s[..n];
    let target: Vec<usize> = s.iter().map(|p| p.1).collect();
    let poses = expand(
        &OwnedPoses::random(n / 3 + 30, 6, 8),
        &s.iter().map(|p| p.0).collect::<Vec<_>>(),
    );
    let own = own_of([0.3, -0.2, 1.1, 0.05, -0.4, 2.0], &offsets());
    let m: Vec<Vector3<f64>> = (exact(&poses, &own, &target).iter())
        .map(|p| p + Vector3::new(1e-3, -2e-3, 0.5e-3))
        .collect();
    let tr = create(&table(&m, Some(&labels[..n]), None)).unwrap();
    let blocks = tr.blocks();
    assert_eq!(blocks.len(), 3);
    Block::check_cover(&blocks, tr.residual_count(), n).unwrap();
    // the points are in target order: block rows are their pose rows, not 0..n
    assert_ne!(blocks[0].rows, (0..BLOCK_ROWS).collect::<Vec<_>>());
    let d = block_difference(tr.as_ref(), &poses, &own).unwrap();
    assert!(d <= 1e-12, "{d}");
}

#[test]
fn groups_parameters_and_modes() {
    let (multi, poses, _) = multi_case(5);
    let groups = multi.groups();
    let names: Vec<&str> = groups.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(names, ["A", "B", "C"]);
    let mut next = 0;
    for g in &groups {
        assert_eq!(g.stride, 3);
        assert_eq!(g.residuals.start, next);
        assert_eq!(g.residuals.len(), 3 * g.rows.len());
        next = g.residuals.end;
    }
    assert_eq!(next, multi.residual_count());
    // every sighting a point of its own, each in its target's group
    let all: usize = groups.iter().map(|g| g.rows.len()).sum();
    assert_eq!(all, poses.position.len());
    let p: Vec<String> = multi.own_params().into_iter().map(|p| p.name).collect();
    assert_eq!(
        p,
        [
            "x", "y", "z", "roll", "pitch", "yaw", "A.x", "A.y", "A.z", "B.x", "B.y", "B.z", "C.x",
            "C.y", "C.z"
        ]
    );
    assert!(!multi.uses_tool() && multi.uses_rotation_jacobian());
    let single = Tracker::new(vec![Vector3::new(1.0, 0.0, 0.0); 5], 1.0).unwrap();
    assert!(single.uses_tool() && !single.uses_rotation_jacobian());
    assert_eq!(
        single.groups(),
        vec![ResidualGroup {
            name: "tracker".into(),
            rows: (0..5).collect(),
            residuals: 0..15,
            stride: 3,
        }]
    );
    assert_eq!(single.own_params().len(), 6);
}

#[test]
fn bad_data_is_an_error_naming_the_target_and_its_lines() {
    let (s, mut labels) = three_targets(10);
    let rows: Vec<usize> = s.iter().map(|p| p.0).collect();
    let target: Vec<usize> = s.iter().map(|p| p.1).collect();
    let poses = expand(&OwnedPoses::random(10, 0, 2), &rows);
    let own = own_of([0.3, -0.2, 1.1, 0.05, -0.4, 2.0], &offsets());
    let m = exact(&poses, &own, &target);
    // B seen at two poses only (its other sightings relabelled C)
    let mut two = labels.clone();
    let b: Vec<usize> = (0..two.len()).filter(|&i| two[i] == "B").collect();
    for &i in &b[2..] {
        two[i] = "C".into();
    }
    let e = create(&table(&m, Some(&two), None)).err().unwrap();
    assert_eq!(
        e,
        PluginError::Data(format!(
            "target `B` is seen in 2 poses (data.csv:{}, data.csv:{}); its offset needs at \
             least 3, better 10+",
            b[0] + 2,
            b[1] + 2
        ))
    );
    // two shots of B at one pose are one pose
    let pose: Vec<String> = rows.iter().map(|r| format!("p{r}")).collect();
    let mut same = two.clone();
    same[b[1]] = "B".into();
    let mut p2 = pose.clone();
    p2[b[1]] = pose[b[0]].clone();
    let e = create(&table(&m, Some(&same), Some(&p2))).err().unwrap();
    assert!(
        e.to_string()
            .contains("target `B` is seen in 1 pose (data.csv:"),
        "{e}"
    );
    // a label that cannot name a parameter, at its first row
    labels[5] = "B 2".into();
    let e = create(&table(&m, Some(&labels), None)).err().unwrap();
    assert_eq!(
        e,
        PluginError::Data(
            "data.csv:7: target label `B 2` is not usable in a parameter name (letters, \
             digits, `_` and `-` only)"
                .into()
        )
    );
    labels[5] = String::new();
    let e = create(&table(&m, Some(&labels), None)).err().unwrap();
    assert!(
        e.to_string()
            .starts_with("data: data.csv:7: target label ``"),
        "{e}"
    );
    // an empty pose label; a label column of the wrong length; a NaN
    let mut p3 = pose.clone();
    p3[3] = String::new();
    let e = create(&table(&m, None, Some(&p3))).err().unwrap();
    assert_eq!(
        e,
        PluginError::Data("data.csv:5: the `pose` label is empty".into())
    );
    let e = create(&table(&m, None, Some(&pose[1..]))).err().unwrap();
    assert!(e.to_string().contains("`pose` column has"), "{e}");
    let mut nan = m.clone();
    nan[4].y = f64::NAN;
    let e = create(&table(&nan, None, None)).err().unwrap();
    assert_eq!(
        e,
        PluginError::Data("data.csv:6: `y` is not a finite number".into())
    );
}

#[test]
fn check_refuses_a_target_whose_sightings_do_not_turn_the_tool() {
    let (multi, poses, _) = multi_case(9);
    multi.check(&poses.view(false)).unwrap();
    // target B only ever seen with the tool turned about the tip z axis: its z offset is
    // not observable
    let groups = multi.groups();
    let mut turned = poses.clone();
    let f0 = Matrix3::from_column_slice(&poses.rotation[0]);
    for (i, &r) in groups[1].rows.iter().enumerate() {
        let f = f0 * Rotation3::from_axis_angle(&Vector3::z_axis(), 0.4 * i as f64).into_inner();
        turned.rotation[r].copy_from_slice(f.as_slice());
    }
    let e = multi.check(&turned.view(false)).err().unwrap().to_string();
    assert!(
        e.contains("target `B` (first at data.csv:3) do not vary the tool orientation")
            && e.contains("0.000, 1.000)")
            && e.contains("`B.x|y|z` is not observable"),
        "{e}"
    );
    let (spread, _) = orientation_spread(
        &(groups[1].rows.iter())
            .map(|&r| Matrix3::from_column_slice(&turned.rotation[r]))
            .collect::<Vec<_>>(),
    );
    assert!(spread < 1e-12, "{spread}");
    // a small wobble about x as well: observable, and the spread is its RMS angle
    let n = groups[1].rows.len();
    let f: Vec<Matrix3<f64>> = (0..n)
        .map(|i| {
            let s = if i % 2 == 0 { 1e-2 } else { -1e-2 };
            Rotation3::from_axis_angle(&Vector3::x_axis(), s).into_inner()
                * Rotation3::from_axis_angle(&Vector3::z_axis(), 0.4 * i as f64).into_inner()
        })
        .collect();
    let (spread, _) = orientation_spread(&f);
    assert!((spread / 1e-2 - 1.0).abs() < 0.01, "{spread}");
}
