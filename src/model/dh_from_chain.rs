//! The standard-DH form of an arbitrary chain ([`dh_of_chain`]): DH frames built from the
//! joint axes as lines at q = 0, so that the DH model with the same joint values reproduces the
//! chain's FK exactly, with a fixed base pose and a fixed flange transform.
//!
//! Construction (frames in the chain's base frame at q = 0): `z_{k-1}` is the line of joint
//! `k` (same direction, so q keeps its sign); `x_k` is along the common normal of the lines of
//! joints `k` and `k+1` and the origin of frame `k` is where it meets line `k+1`. Parallel
//! lines have no unique common normal: the one through the previous DH origin is taken
//! (d = 0). Coincident lines keep the previous x (a = 0, d = 0). A prismatic joint's line
//! only has a direction: it is placed through the previous DH origin. Frame `n` has its z
//! along the last axis and its x along the tip frame's x projected on the plane normal to it;
//! the fixed `flange` takes frame `n` to the chain's tip frame. The sign of each x is chosen
//! to keep |theta| <= 90 degrees where the geometry allows.

use super::ModelError;
use super::chain::{Chain, JointKind};
use super::dh::{Convention, DhModel, DhRow, Units, dh_constant};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Cross-product norm below which two unit axes are taken as parallel.
const PARALLEL: f64 = 1e-12;
/// Distance (m) below which two parallel lines are taken as coincident.
const COINCIDENT: f64 = 1e-12;
/// DH values (m, rad) below this are rounding noise and are written as 0.
const SNAP: f64 = 1e-15;
/// Cross-product norm below which non-parallel axes give a note about ill-conditioning.
const NEARLY_PARALLEL: f64 = 1e-3;

/// The standard DH form (convention `dh`) of `chain`.
///
/// Returns the DH table (rows named after the chain joints, with their kinds and limits;
/// `base` = pose of DH frame 0 in the chain's base frame; `tool` = `chain.tool`; SI units),
/// the fixed `flange` transform from DH frame n to the chain's tip frame, and notes on
/// choices the DH form does not fix (parallel or coincident axes, prismatic lines). For all q,
/// `dh.to_chain().tip_pose(q) * flange == chain.tip_pose(q)` (to rounding).
pub fn dh_of_chain(chain: &Chain) -> Result<(DhModel, Isometry3<f64>, Vec<String>), ModelError> {
    let n = chain.joints.len();
    if n == 0 {
        return Err(invalid(
            chain,
            "joints".into(),
            "the chain has no joints".into(),
        ));
    }
    let (points, dirs, tip_world) = joint_lines(chain)?;
    let name = |k: usize| chain.joints[k].name.as_str();
    let mut notes = Vec::new();

    // DH frame 0: z along joint 1, origin = base origin projected on the line, x from base x.
    let z1 = dirs[0];
    let p1 = match chain.joints[0].kind {
        JointKind::Revolute => points[0],
        JointKind::Prismatic => {
            notes.push(format!("joint '{}' is prismatic: only its direction matters; its line was placed through the base origin", name(0)));
            Vector3::zeros()
        }
    };
    let o0 = p1 - z1 * p1.dot(&z1);
    let x0 = perp_unit(&Vector3::x(), &z1)
        .or_else(|| perp_unit(&Vector3::y(), &z1))
        .unwrap_or_else(Vector3::x);
    let base = frame(&o0, &x0, &z1);

    let mut prev = base; // DH frame k-1 as the product of the DH transforms so far
    let mut rows = Vec::with_capacity(n);
    for k in 0..n {
        let target = if k + 1 < n {
            next_frame(chain, k, &prev, &points, &dirs, &mut notes)
        } else {
            let o = prev.translation.vector;
            let z = prev.rotation * Vector3::z();
            let xp = prev.rotation * Vector3::x();
            // Last frame: z along the last axis, x from the tip's x (or y), origin nearest the tip.
            let tr = tip_world.rotation;
            let x = perp_unit(&(tr * Vector3::x()), &z)
                .or_else(|| perp_unit(&(tr * Vector3::y()), &z))
                .unwrap_or(xp);
            let v = tip_world.translation.vector - o;
            frame(&(o + z * v.dot(&z) + x * v.dot(&x)), &x, &z)
        };
        let (step, [theta, d, a, alpha]) = dh_step(&prev, &target)
            .map_err(|e| invalid(chain, format!("joint '{}'", name(k)), e.to_string()))?;
        let j = &chain.joints[k];
        rows.push(DhRow {
            name: j.name.clone(),
            kind: j.kind,
            theta,
            d,
            a,
            alpha,
            lower: j.lower,
            upper: j.upper,
            effort: None,
            velocity: None,
        });
        prev *= step;
    }
    let flange = prev.inverse() * tip_world;
    let dh = DhModel {
        name: chain.name.clone(),
        convention: Convention::Dh,
        units: Units::default(),
        rows,
        tool: chain.tool,
        base,
    };
    Ok((dh, flange, notes))
}

/// A [`ModelError::Invalid`] of `chain`.
fn invalid(chain: &Chain, element: String, message: String) -> ModelError {
    ModelError::Invalid {
        file: format!("chain '{}'", chain.name),
        element,
        message,
    }
}

/// The joint lines at q = 0 in the base frame (a point and a unit direction per joint) and the
/// tip frame, checked finite.
#[allow(clippy::type_complexity)]
fn joint_lines(
    chain: &Chain,
) -> Result<(Vec<Vector3<f64>>, Vec<Vector3<f64>>, Isometry3<f64>), ModelError> {
    let n = chain.joints.len();
    let invalid = |element: String, message: String| invalid(chain, element, message);
    let mut t = Isometry3::identity();
    let mut points = Vec::with_capacity(n);
    let mut dirs = Vec::with_capacity(n);
    for j in &chain.joints {
        let finite = j
            .origin
            .translation
            .vector
            .iter()
            .chain(j.origin.rotation.coords.iter())
            .all(|v| v.is_finite());
        if !finite {
            return Err(invalid(
                format!("joint '{}'", j.name),
                "origin is not finite".into(),
            ));
        }
        let norm = j.axis.norm();
        if !norm.is_finite() || norm < 1e-12 {
            return Err(invalid(
                format!("joint '{}'", j.name),
                "axis is zero or not finite".into(),
            ));
        }
        t *= j.origin;
        points.push(t.translation.vector);
        dirs.push((t.rotation * j.axis / norm).normalize());
    }
    let tip_world = t * chain.tip;
    if !tip_world
        .translation
        .vector
        .iter()
        .chain(tip_world.rotation.coords.iter())
        .all(|v| v.is_finite())
    {
        return Err(invalid("tip".into(), "tip transform is not finite".into()));
    }
    Ok((points, dirs, tip_world))
}

/// DH frame `k + 1` after DH frame `k` (`prev`): z along joint `k + 1`'s line, x along the
/// common normal (see the module documentation); notes on the choices it makes.
fn next_frame(
    chain: &Chain,
    k: usize,
    prev: &Isometry3<f64>,
    points: &[Vector3<f64>],
    dirs: &[Vector3<f64>],
    notes: &mut Vec<String>,
) -> Isometry3<f64> {
    let name = |k: usize| chain.joints[k].name.as_str();
    let o = prev.translation.vector;
    let z = prev.rotation * Vector3::z();
    let xp = prev.rotation * Vector3::x();
    let z2 = dirs[k + 1];
    let p2 = match chain.joints[k + 1].kind {
        JointKind::Revolute => points[k + 1],
        JointKind::Prismatic => {
            notes.push(format!(
                "joint '{}' is prismatic: only its direction matters; its line was placed through the previous DH origin",
                name(k + 1)
            ));
            o
        }
    };
    let c = z.cross(&z2);
    let s = c.norm();
    if s > PARALLEL {
        if s < NEARLY_PARALLEL {
            notes.push(format!(
                "joints '{}' and '{}' have nearly parallel axes ({:.3e} rad): their DH parameters are ill-conditioned \
                 (use the full error model)",
                name(k),
                name(k + 1),
                s.asin()
            ));
        }
        let w0 = o - p2;
        let b = z.dot(&z2);
        let (d, e) = (z.dot(&w0), z2.dot(&w0));
        let t2 = (e - b * d) / (s * s);
        let foot = p2 + z2 * t2;
        let mut x = c / s;
        if x.dot(&xp) < 0.0 {
            x = -x;
        }
        frame(&foot, &x, &z2)
    } else {
        let v = p2 - o;
        let perp = v - z * v.dot(&z);
        if perp.norm() > COINCIDENT {
            if chain.joints[k + 1].kind == JointKind::Revolute {
                notes.push(format!(
                    "joints '{}' and '{}' have parallel axes: DH d is not unique; chose the common normal through the \
                     previous DH origin",
                    name(k),
                    name(k + 1)
                ));
            }
            let mut x = perp / perp.norm();
            if x.dot(&xp) < 0.0 {
                x = -x;
            }
            frame(&(o + perp), &x, &z2)
        } else {
            if chain.joints[k + 1].kind == JointKind::Revolute {
                notes.push(format!(
                    "joints '{}' and '{}' have coincident axes: DH theta and d are not unique; kept the previous x and origin",
                    name(k),
                    name(k + 1)
                ));
            }
            frame(&o, &xp, &z2)
        }
    }
}

/// A frame that is not one DH step after the previous one (a bug of the construction).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("internal error: DH frame not representable (residual {err_t:.3e} m, {err_r:.3e} rad)")]
struct NotRepresentable {
    /// Translation residual, m.
    err_t: f64,
    /// Rotation residual, rad.
    err_r: f64,
}

/// The DH transform from frame `prev` to frame `target` and its `[theta, d, a, alpha]`
/// (rounding noise snapped to 0); an error when `target` is not a DH step away.
fn dh_step(
    prev: &Isometry3<f64>,
    target: &Isometry3<f64>,
) -> Result<(Isometry3<f64>, [f64; 4]), NotRepresentable> {
    let rel = prev.inverse() * target;
    let m: Matrix3<f64> = rel.rotation.to_rotation_matrix().into_inner();
    let theta = m[(1, 0)].atan2(m[(0, 0)]);
    let alpha = m[(2, 1)].atan2(m[(2, 2)]);
    let tv = rel.translation.vector;
    let d = tv.z;
    let a = tv.x * theta.cos() + tv.y * theta.sin();
    // Rounding noise reads badly in exported tables; snapping it changes FK by < 1e-14.
    let [theta, d, a, alpha] = [theta, d, a, alpha].map(|v| if v.abs() < SNAP { 0.0 } else { v });
    let step = dh_constant(theta, d, a, alpha);
    let err_t = (step.translation.vector - tv).norm();
    let err_r = step.rotation.angle_to(&rel.rotation);
    let scale = 1.0 + tv.norm();
    if !(err_t <= 1e-9 * scale && err_r <= 1e-9) {
        return Err(NotRepresentable { err_t, err_r });
    }
    Ok((step, [theta, d, a, alpha]))
}

/// Unit vector of the part of `v` normal to the unit vector `z`, if it is not too small.
fn perp_unit(v: &Vector3<f64>, z: &Vector3<f64>) -> Option<Vector3<f64>> {
    let p = v - z * v.dot(z);
    let n = p.norm();
    (n > 1e-9).then(|| p / n)
}

/// Frame with origin `o`, z along unit `z` and x along `x` made normal to z.
fn frame(o: &Vector3<f64>, x: &Vector3<f64>, z: &Vector3<f64>) -> Isometry3<f64> {
    let z = z.normalize();
    let x = (x - z * x.dot(&z)).normalize();
    let y = z.cross(&x);
    let m = Matrix3::from_columns(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(*o),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)),
    )
}
