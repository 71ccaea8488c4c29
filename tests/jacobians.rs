//! Analytic Jacobians against central finite differences, for every parameter of every
//! robot and both error models, over random q and random parameter perturbations.

use crate::common::{PRISMATIC_DH, Rng, SKEWED7_MDH, UR10E_DH, dh};
use kincal::kinematics::KinematicModel;
use proptest::prelude::*;

/// Every shipped robot (and the inline test arms) with both error models: 16 models.
fn models() -> Vec<KinematicModel> {
    let mut out = Vec::new();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots");
    let mut tables: Vec<kincal::model::DhModel> = [UR10E_DH, SKEWED7_MDH, PRISMATIC_DH]
        .iter()
        .map(|t| dh(t))
        .collect();
    for f in ["ur10e.dh.yaml", "prismatic.dh.yaml"] {
        tables.push(kincal::model::DhModel::load(&root.join(f)).expect(f));
    }
    for m in &tables {
        out.push(KinematicModel::from_dh(m));
        out.push(KinematicModel::full(&m.to_chain()));
    }
    for f in ["ur10e.urdf", "skewed7.urdf", "prismatic.urdf"] {
        let src = kincal::model::urdf::load_urdf(&root.join(f), None, None).expect(f);
        out.push(KinematicModel::full(&src.chain));
        out.push(KinematicModel::dh_of_chain(&src.chain).expect(f));
    }
    out
}

/// Max relative error between analytic and central-difference Jacobians (position and
/// orientation, parameters and q), relative to the Jacobian's scale.
fn check(model: &KinematicModel, p: &[f64], q: &[f64]) -> Result<(), String> {
    let np = model.n_params();
    let nj = model.dof();
    let prep = model.prepare(p);
    let mut dp = vec![0.0; 3 * np];
    let mut dr = vec![0.0; 3 * np];
    let mut qp = vec![0.0; 3 * nj];
    let mut qr = vec![0.0; 3 * nj];
    let pose = prep.pose_jacobian(q, &mut dp, &mut dr, &mut qp, &mut qr);
    let fk = prep.pose(q);
    if (pose.position - fk.position).norm() > 1e-14 || (pose.rotation - fk.rotation).norm() > 1e-14
    {
        return Err("pose_jacobian and pose disagree".into());
    }
    let h = 1e-6;
    let numeric = |k: usize, is_q: bool| {
        let (mut pp, mut pm) = (p.to_vec(), p.to_vec());
        let (mut qq, mut qm) = (q.to_vec(), q.to_vec());
        if is_q {
            qq[k] += h;
            qm[k] -= h;
        } else {
            pp[k] += h;
            pm[k] -= h;
        }
        let a = model.prepare(&pp).pose(&qq);
        let b = model.prepare(&pm).pose(&qm);
        let dpos = (a.position - b.position) / (2.0 * h);
        // angular: skew part of dR R^T
        let dr = (a.rotation - b.rotation) / (2.0 * h) * fk.rotation.transpose();
        let w = nalgebra::Vector3::new(
            dr[(2, 1)] - dr[(1, 2)],
            dr[(0, 2)] - dr[(2, 0)],
            dr[(1, 0)] - dr[(0, 1)],
        ) / 2.0;
        (dpos, w)
    };
    for (is_q, n, pos, rot) in [(false, np, &dp, &dr), (true, nj, &qp, &qr)] {
        for k in 0..n {
            let (num_p, num_w) = numeric(k, is_q);
            for c in 0..3 {
                let (ap, aw) = (pos[c * n + k], rot[c * n + k]);
                let scale = 1.0 + num_p.norm().max(num_w.norm());
                if (ap - num_p[c]).abs() > 1e-6 * scale || (aw - num_w[c]).abs() > 1e-6 * scale {
                    return Err(format!(
                        "{} column {k} ({}), coord {c}: analytic ({ap}, {aw}) vs numeric ({}, {})",
                        if is_q { "q" } else { "param" },
                        if is_q {
                            model.joint_names[k].clone()
                        } else {
                            model.params.params[k].name.clone()
                        },
                        num_p[c],
                        num_w[c]
                    ));
                }
            }
        }
    }
    Ok(())
}

thread_local! {
    static MODELS: Vec<KinematicModel> = models();
}

#[test]
fn every_model_is_covered() {
    assert_eq!(models().len(), 16);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]
    #[test]
    fn analytic_jacobians_match_finite_differences(seed in 0u64..u64::MAX, scale in 0.0f64..1.0) {
        let models = MODELS.with(|m| m.clone());
        for model in &models {
        let mut rng = Rng(seed | 1);
        let q: Vec<f64> = (0..model.dof()).map(|_| rng.range(-3.0, 3.0)).collect();
        let p: Vec<f64> = model.params.params.iter().map(|par| {
            let d = match par.unit { kincal::params::Unit::Metre => 0.01, _ => 0.02 };
            par.nominal + scale * d * rng.range(-1.0, 1.0)
        }).collect();
        prop_assert!(check(model, &p, &q).is_ok(), "{}", check(model, &p, &q).unwrap_err());
        }
    }

    #[test]
    fn calibrated_chain_reproduces_the_model(seed in 0u64..u64::MAX) {
        let models = MODELS.with(|m| m.clone());
        for model in &models {
        let mut rng = Rng(seed | 1);
        let p: Vec<f64> = model.params.params.iter().map(|par| par.nominal + 0.01 * rng.range(-1.0, 1.0)).collect();
        let chain = model.calibrated_chain(&p);
        for _ in 0..5 {
            let q: Vec<f64> = (0..model.dof()).map(|_| rng.range(-3.0, 3.0)).collect();
            let a = model.prepare(&p).pose(&q).position;
            let b = chain.tool_point(&q);
            prop_assert!((a - b).norm() < 1e-12, "{} vs {}", a, b);
        }
        }
    }
}

#[test]
fn ur10e_dh_fk_matches_hand_computed_poses() {
    let model = KinematicModel::from_dh(&dh(UR10E_DH));
    let p = model.params.nominals();
    let prep = model.prepare(&p);
    // Worked by hand from eq. (2). q = 0: the arm lies stretched along -x:
    // x = a2 + a3, y = -(d4 + d6) (z1 = z2 = z3 = z5 = -y0), z = d1 - d5 (z4 = -z0).
    let pose = prep.pose(&[0.0; 6]);
    let expect = nalgebra::Vector3::new(-0.6127 - 0.5715, -0.1741 - 0.1165, 0.1807 - 0.1198);
    assert!((pose.position - expect).norm() < 1e-12, "{}", pose.position);
    // q2 = -90 deg: x2 = -z0, so a2 + a3 point up; z4 = -x0 so d5 goes to -x.
    let pose = prep.pose(&[0.0, -std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0]);
    let expect = nalgebra::Vector3::new(-0.1198, -0.1741 - 0.1165, 0.1807 + 0.6127 + 0.5715);
    assert!((pose.position - expect).norm() < 1e-12, "{}", pose.position);
    // q1 = 90 deg turns the q = 0 pose about z0: (x, y) -> (-y, x).
    let pose = prep.pose(&[std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let expect = nalgebra::Vector3::new(0.1741 + 0.1165, -0.6127 - 0.5715, 0.1807 - 0.1198);
    assert!((pose.position - expect).norm() < 1e-12, "{}", pose.position);
}

/// Poses and both Jacobians of more rows than the parallel threshold equal those of the rows
/// filled one block at a time below it (the angular Jacobian of every block included).
#[test]
fn parallel_pose_fill_equals_the_sequential_one_for_every_jacobian() {
    use kincal::data::JointRows;
    use kincal::problem::{PARALLEL_ROWS, PoseBuffers};
    let model = kincal::kinematics::KinematicModel::from_dh(&dh(UR10E_DH));
    let p = model.params.nominals();
    let prep = model.prepare(&p);
    let mut rng = Rng(7);
    let rows: Vec<Vec<f64>> = (0..PARALLEL_ROWS + 1500)
        .map(|_| (0..6).map(|_| rng.uniform() * 4.0 - 2.0).collect())
        .collect();
    let mut all = PoseBuffers::default();
    all.fill(&prep, &JointRows::from_vecs(&rows).unwrap(), true);
    let nk = prep.n_params;
    let w = 3 * nk;
    for (c, chunk) in rows.chunks(1000).enumerate() {
        let mut one = PoseBuffers::default();
        one.fill(&prep, &JointRows::from_vecs(chunk).unwrap(), true);
        let s = c * 1000;
        let e = s + chunk.len();
        assert_eq!(one.position[..], all.position[s..e]);
        assert_eq!(one.rotation[..], all.rotation[s..e]);
        assert_eq!(one.dpos[..], all.dpos[s * w..e * w]);
        assert_eq!(
            one.drot[..],
            all.drot[s * w..e * w],
            "angular Jacobian, rows {s}..{e}"
        );
    }
    assert!(all.drot.iter().any(|v| *v != 0.0));
}

/// `Prepared::pose_near` / `pose_jacobian_near` (the walk at `q + dq` with the joint sines and
/// cosines kept by `extension_frames_trig` at `q`) against the plain walk at `q + dq`, for
/// every model (prismatic joints and skewed axes included): shifts of zero (the same bits),
/// small ones (the series, to rounding) and large ones (`sin_cos` again, the same bits).
#[test]
fn pose_near_equals_the_pose_at_the_shifted_joints() {
    use kincal::kinematics::JointTrig;
    let models = MODELS.with(|m| m.clone());
    let mut rng = Rng(11);
    for model in &models {
        let (np, nj) = (model.n_params(), model.dof());
        let p: Vec<f64> = (model.params.params.iter())
            .map(|par| par.nominal + 0.01 * rng.range(-1.0, 1.0))
            .collect();
        let prep = model.prepare(&p);
        let mut frames = vec![0.0; kincal_plugin_sdk::extension::frames_len(nj)];
        let mut trig = vec![JointTrig::default(); nj];
        for (case, size) in [(0, 0.0), (1, 1e-9), (2, 3e-3), (3, 0.015), (4, 0.06)] {
            let q: Vec<f64> = (0..nj).map(|_| rng.range(-3.0, 3.0)).collect();
            model.extension_frames_trig(&prep, &q, &mut frames, &mut trig);
            let mut plain_frames = vec![0.0; frames.len()];
            model.extension_frames(&prep, &q, &mut plain_frames);
            assert_eq!(frames, plain_frames, "the frames do not change");
            // |dq| in [size / 2, size] (joints 1, 4: no shift)
            let dq: Vec<f64> = (0..nj)
                .map(|j| {
                    let d = size * rng.range(0.5, 1.0);
                    match j % 3 {
                        1 => 0.0,
                        0 => d,
                        _ => -d,
                    }
                })
                .collect();
            let qe: Vec<f64> = q.iter().zip(&dq).map(|(a, b)| a + b).collect();
            let (mut dp, mut dr, mut dqp, mut dqr) = (
                vec![0.0; 3 * np],
                vec![0.0; 3 * np],
                vec![0.0; 3 * nj],
                vec![0.0; 3 * nj],
            );
            let want = prep.pose_jacobian(&qe, &mut dp, &mut dr, &mut dqp, &mut dqr);
            let (mut dp2, mut dr2, mut dqp2, mut dqr2) = (
                vec![0.0; 3 * np],
                vec![0.0; 3 * np],
                vec![0.0; 3 * nj],
                vec![0.0; 3 * nj],
            );
            let got = prep.pose_jacobian_near(
                &q, &dq, &qe, &trig, &mut dp2, &mut dr2, &mut dqp2, &mut dqr2,
            );
            let near = prep.pose_near(&q, &dq, &qe, &trig);
            let plain = prep.pose(&qe);
            let exact = case == 0 || case == 4;
            let close = |a: &[f64], b: &[f64], what: &str| {
                let scale = a.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                for (x, y) in a.iter().zip(b) {
                    if exact {
                        assert_eq!(x, y, "case {case} {what}");
                    } else {
                        assert!(
                            (x - y).abs() <= 1e-14 * scale,
                            "case {case} {what}: {x} vs {y}"
                        );
                    }
                }
            };
            close(
                want.position.as_slice(),
                got.position.as_slice(),
                "position",
            );
            close(
                want.rotation.as_slice(),
                got.rotation.as_slice(),
                "rotation",
            );
            close(
                plain.position.as_slice(),
                near.position.as_slice(),
                "pose_near position",
            );
            close(
                plain.rotation.as_slice(),
                near.rotation.as_slice(),
                "pose_near rotation",
            );
            close(&dp, &dp2, "d pos / d p");
            close(&dr, &dr2, "d rot / d p");
            close(&dqp, &dqp2, "d pos / d q");
            close(&dqr, &dqr2, "d rot / d q");
            if case == 2 {
                // the series path is taken (not bit-equal to sin_cos in general)
                assert!(dq.iter().any(|d| *d != 0.0));
            }
        }
    }
}

/// `Prepared::pose_jacobian_strided` / `pose_jacobian_near_strided` (the parameter Jacobians
/// written into rows of a wider Jacobian, as `Applied::fill` uses them) against the unstrided
/// walk, for every model: the same bits in the first `n_params` columns of each row, the
/// columns past them zero although the buffers start as NaN, the `q` Jacobians and the pose
/// the same bits; with and without the angular rows.
#[test]
fn strided_pose_jacobian_equals_the_unstrided_one_to_the_bit() {
    use kincal::kinematics::JointTrig;
    let models = MODELS.with(|m| m.clone());
    let mut rng = Rng(17);
    for model in &models {
        let (np, nj) = (model.n_params(), model.dof());
        let p: Vec<f64> = (model.params.params.iter())
            .map(|par| par.nominal + 0.01 * rng.range(-1.0, 1.0))
            .collect();
        let prep = model.prepare(&p);
        let mut frames = vec![0.0; kincal_plugin_sdk::extension::frames_len(nj)];
        let mut trig = vec![JointTrig::default(); nj];
        for extra in [0, 1, 7] {
            let w = np + extra;
            let q: Vec<f64> = (0..nj).map(|_| rng.range(-3.0, 3.0)).collect();
            model.extension_frames_trig(&prep, &q, &mut frames, &mut trig);
            let dq: Vec<f64> = (0..nj).map(|_| 3e-3 * rng.range(-1.0, 1.0)).collect();
            let qe: Vec<f64> = q.iter().zip(&dq).map(|(a, b)| a + b).collect();
            for rot in [true, false] {
                for near in [false, true] {
                    let (mut dp, mut dr, mut dqp, mut dqr) = (
                        vec![0.0; 3 * np],
                        vec![0.0; if rot { 3 * np } else { 0 }],
                        vec![0.0; 3 * nj],
                        vec![0.0; 3 * nj],
                    );
                    let (mut sp, mut sr, mut sqp, mut sqr) = (
                        vec![f64::NAN; 3 * w],
                        vec![f64::NAN; if rot { 3 * w } else { 0 }],
                        vec![f64::NAN; 3 * nj],
                        vec![f64::NAN; 3 * nj],
                    );
                    let (want, got) = if near {
                        (
                            prep.pose_jacobian_near(
                                &q, &dq, &qe, &trig, &mut dp, &mut dr, &mut dqp, &mut dqr,
                            ),
                            prep.pose_jacobian_near_strided(
                                &q, &dq, &qe, &trig, w, &mut sp, &mut sr, &mut sqp, &mut sqr,
                            ),
                        )
                    } else {
                        (
                            prep.pose_jacobian(&qe, &mut dp, &mut dr, &mut dqp, &mut dqr),
                            prep.pose_jacobian_strided(
                                &qe, w, &mut sp, &mut sr, &mut sqp, &mut sqr,
                            ),
                        )
                    };
                    let what = format!("extra {extra} rot {rot} near {near}");
                    assert_eq!(want.position, got.position, "{what}");
                    assert_eq!(want.rotation, got.rotation, "{what}");
                    assert_eq!(dqp, sqp, "{what} d pos / d q");
                    assert_eq!(dqr, sqr, "{what} d rot / d q");
                    for (un, st, name) in [(&dp, &sp, "pos"), (&dr, &sr, "rot")] {
                        for c in 0..un.len() / np.max(1) {
                            let row = &st[c * w..(c + 1) * w];
                            // bitwise (a NaN left over would fail here too)
                            let bits =
                                |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                            assert_eq!(
                                bits(&row[..np]),
                                bits(&un[c * np..(c + 1) * np]),
                                "{what} d {name} / d p, component {c}"
                            );
                            assert!(
                                row[np..].iter().all(|v| v.to_bits() == 0),
                                "{what} d {name} / d p, component {c}: columns past n_params {:?}",
                                &row[np..]
                            );
                        }
                    }
                    assert!(dp.iter().any(|v| *v != 0.0), "{what}: a Jacobian");
                }
            }
        }
    }
}
