//! Unit tests of the tracker: closed forms against exact data, Jacobians against central
//! differences, averaging and scatter against hand computations, blocks, errors.

use super::*;

#[test]
fn blocks_give_what_the_whole_evaluation_gives() {
    use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};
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

use kincal_plugin_sdk::testing::{OwnedPoses, block_difference};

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
