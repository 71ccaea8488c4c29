//! Kinematics as a pure function of (parameters, q): the tool pose of a batch of joint
//! vectors and the analytic Jacobians of the tool point and orientation with respect to every
//! kinematic parameter and to q (seed eq. 1, 2, 6).
//!
//! A model is a sequence of *elementary transforms* (rotations or translations about or along
//! an axis, or fixed isometries). The value of an elementary transform is
//! `constant + p[param] + q[joint]` (each term optional). The tool point is the origin of the
//! last frame; the derivative of the tool point with respect to a rotation about world axis
//! `w` through point `o` is `w x (p - o)`, and with respect to a translation along `w` it is `w`.

use crate::chain::{Chain, JointKind};
use crate::dh::{Convention, DhModel};
use crate::params::{ParamSet, Unit};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Axis of an elementary transform, in the current frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Axis {
    /// x.
    X,
    /// y.
    Y,
    /// z.
    Z,
    /// Any unit vector.
    Unit(Vector3<f64>),
}

/// One elementary transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Op {
    /// Rotation about an axis.
    Rot(Axis),
    /// Translation along an axis.
    Trans(Axis),
    /// A fixed isometry.
    Fixed(Isometry3<f64>),
}

/// An elementary transform with its value sources.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Et {
    /// What it does.
    pub op: Op,
    /// Constant part of the value.
    pub constant: f64,
    /// Parameter adding to the value.
    pub param: Option<usize>,
    /// Joint adding to the value.
    pub joint: Option<usize>,
}

/// Which error model turned a chain into parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorModel {
    /// The seed paper's 4 DH parameters per joint + TCP.
    Dh,
    /// Complete model: a 6-parameter origin correction and a zero offset per joint, base, TCP.
    Full,
}

/// A kinematic model: elementary transforms, its parameters and joint names.
#[derive(Debug, Clone)]
pub struct KinematicModel {
    /// The transforms, base to tool point.
    pub ets: Vec<Et>,
    /// Kinematic parameters (names, units, nominal values).
    pub params: ParamSet,
    /// Joint names in order.
    pub joint_names: Vec<String>,
    /// Joint kinds.
    pub joint_kinds: Vec<JointKind>,
    /// Joint limits (lower, upper).
    pub limits: Vec<(Option<f64>, Option<f64>)>,
    /// Error model used.
    pub error_model: ErrorModel,
    /// Index of the first tool transform (`tool.x`) in `ets`.
    pub tool_start: usize,
    /// Parameter indices of `tool.x`, `tool.y`, `tool.z`.
    pub tool_params: [usize; 3],
    /// DH table this model came from (DH error model only): parameter indices per row of
    /// (theta, d, a, alpha).
    pub dh: Option<(DhModel, Vec<[usize; 4]>)>,
    /// The nominal chain the model was built from.
    pub nominal_chain: Chain,
    /// Per joint and for the tip, the fixed transform from the model's frame (after the joint
    /// motion at q = 0) to the chain's joint frame (see [`KinematicModel::calibrated_chain`]).
    frame_links: Vec<Isometry3<f64>>,
    /// Notes about how the model was built (e.g. non-unique DH form).
    pub notes: Vec<String>,
}

/// A running frame (rotation matrix and origin).
#[derive(Debug, Clone, Copy)]
struct Frame {
    r: Matrix3<f64>,
    t: Vector3<f64>,
}

impl Frame {
    fn identity() -> Frame {
        Frame {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    #[inline(always)]
    fn rot_elem(&mut self, axis: &Axis, c: f64, s: f64) {
        let r = &mut self.r;
        match axis {
            Axis::X => {
                let (c1, c2) = (r.column(1).into_owned(), r.column(2).into_owned());
                r.set_column(1, &(c1 * c + c2 * s));
                r.set_column(2, &(c2 * c - c1 * s));
            }
            Axis::Y => {
                let (c0, c2) = (r.column(0).into_owned(), r.column(2).into_owned());
                r.set_column(0, &(c0 * c - c2 * s));
                r.set_column(2, &(c0 * s + c2 * c));
            }
            Axis::Z => {
                let (c0, c1) = (r.column(0).into_owned(), r.column(1).into_owned());
                r.set_column(0, &(c0 * c + c1 * s));
                r.set_column(1, &(c1 * c - c0 * s));
            }
            Axis::Unit(a) => {
                let m = rodrigues(a, c, s);
                *r *= m;
            }
        }
    }

    #[inline(always)]
    fn trans_elem(&mut self, axis: &Axis, v: f64) {
        match axis {
            Axis::X => self.t += self.r.column(0) * v,
            Axis::Y => self.t += self.r.column(1) * v,
            Axis::Z => self.t += self.r.column(2) * v,
            Axis::Unit(a) => self.t += self.r * (a * v),
        }
    }

    #[inline(always)]
    fn fixed(&mut self, r: &Matrix3<f64>, t: &Vector3<f64>) {
        self.t += self.r * t;
        self.r *= r;
    }

    /// The unit vector of `axis` of this frame in the world (the joint axis `w` of the
    /// Jacobian columns and of the extension frames).
    #[inline(always)]
    fn world_axis(&self, axis: &Axis) -> Vector3<f64> {
        match axis {
            Axis::X => self.r.column(0).into_owned(),
            Axis::Y => self.r.column(1).into_owned(),
            Axis::Z => self.r.column(2).into_owned(),
            Axis::Unit(a) => self.r * a,
        }
    }

    fn to_iso(self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.t),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.r)),
        )
    }
}

#[inline(always)]
fn rodrigues(a: &Vector3<f64>, c: f64, s: f64) -> Matrix3<f64> {
    let k = 1.0 - c;
    Matrix3::new(
        c + k * a.x * a.x,
        k * a.x * a.y - s * a.z,
        k * a.x * a.z + s * a.y,
        k * a.x * a.y + s * a.z,
        c + k * a.y * a.y,
        k * a.y * a.z - s * a.x,
        k * a.x * a.z - s * a.y,
        k * a.y * a.z + s * a.x,
        c + k * a.z * a.z,
    )
}

/// A step of a prepared model: parameter-only transforms are evaluated once per parameter
/// vector (sin/cos included), joint transforms keep their offset.
#[derive(Debug, Clone, Copy)]
enum Step {
    Fixed {
        r: Matrix3<f64>,
        t: Vector3<f64>,
    },
    Rot {
        axis: Axis,
        c: f64,
        s: f64,
    },
    Trans {
        axis: Axis,
        v: f64,
    },
    JointRot {
        axis: Axis,
        offset: f64,
        joint: usize,
    },
    JointTrans {
        axis: Axis,
        offset: f64,
        joint: usize,
    },
}

/// A model evaluated at one parameter vector, ready for fast FK and Jacobians of many q.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Steps for FK: consecutive q-independent transforms merged.
    fk: Vec<Step>,
    /// Steps for Jacobians: one per elementary transform, with the parameter it carries.
    jac: Vec<(Step, Option<usize>)>,
    /// Steps for [`KinematicModel::extension_frames`]: the FK steps with a break before the
    /// tool translation (the flange frame) and, per joint step, the chain link frame in its
    /// moving frame (`None`: the identity).
    frames: Vec<FrameStep>,
    /// Number of kinematic parameters.
    pub n_params: usize,
    /// Number of joints.
    pub n_joints: usize,
}

/// A step of [`Prepared::frames`].
#[derive(Debug, Clone, Copy)]
enum FrameStep {
    /// A q-independent transform (runs of them merged).
    Fixed { r: Matrix3<f64>, t: Vector3<f64> },
    /// A joint's motion, with the chain link frame of its moving frame.
    Joint {
        step: Step,
        axis: Axis,
        joint: usize,
        link: Option<(Matrix3<f64>, Vector3<f64>)>,
    },
    /// The flange frame (just before the tool translation).
    Flange,
}

/// Tool pose with optional Jacobians, written into caller-provided buffers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolPose {
    /// Tool point in the base frame.
    pub position: Vector3<f64>,
    /// Tool orientation.
    pub rotation: Matrix3<f64>,
}

impl Prepared {
    /// Tool pose (tool point and orientation) at `q`.
    #[inline]
    pub fn pose(&self, q: &[f64]) -> ToolPose {
        self.pose_by(q, &sin_cos_of(q))
    }

    /// [`Prepared::pose`] at `q + dq` for a row `q` whose joint sines and cosines `trig` were
    /// kept by [`KinematicModel::extension_frames_trig`] (`q_eff` is `q + dq`, the values of
    /// the prismatic joints and of any joint whose correction is not small): the angles of
    /// the revolute joints by the addition theorem with `dq` (same values up to rounding,
    /// without a `sin_cos` per joint).
    pub fn pose_near(&self, q: &[f64], dq: &[f64], q_eff: &[f64], trig: &[JointTrig]) -> ToolPose {
        self.pose_by(q_eff, &|j, offset| near(trig, q, dq, q_eff, j, offset))
    }

    #[inline(always)]
    fn pose_by(&self, q: &[f64], trig: &impl Fn(usize, f64) -> (f64, f64)) -> ToolPose {
        let mut f = Frame::identity();
        for s in &self.fk {
            apply(&mut f, s, q, trig);
        }
        ToolPose {
            position: f.t,
            rotation: f.r,
        }
    }

    /// Tool pose and Jacobians. `dpos` and `drot` are `3 x n_params` row-major
    /// (`[c * n_params + k]`); `dq_pos`/`dq_rot` are `3 x n_joints` row-major. Any may be
    /// empty slices to skip them (a position Jacobian without its angular twin allocates a
    /// scratch buffer: pass both on hot paths).
    pub fn pose_jacobian(
        &self,
        q: &[f64],
        dpos: &mut [f64],
        drot: &mut [f64],
        dq_pos: &mut [f64],
        dq_rot: &mut [f64],
    ) -> ToolPose {
        let n = self.n_params;
        self.pose_jacobian_by(q, &sin_cos_of(q), n, dpos, drot, dq_pos, dq_rot)
    }

    /// [`Prepared::pose_jacobian`] with the parameter Jacobians in rows of `stride >=
    /// n_params` values (`dpos[c * stride + k]`, `3 * stride` values or empty, every one
    /// written: the columns past `n_params` are zero), e.g. a row block of a wider Jacobian.
    #[allow(clippy::too_many_arguments)]
    pub fn pose_jacobian_strided(
        &self,
        q: &[f64],
        stride: usize,
        dpos: &mut [f64],
        drot: &mut [f64],
        dq_pos: &mut [f64],
        dq_rot: &mut [f64],
    ) -> ToolPose {
        self.pose_jacobian_by(q, &sin_cos_of(q), stride, dpos, drot, dq_pos, dq_rot)
    }

    /// [`Prepared::pose_jacobian`] at `q_eff = q + dq` with the joint sines and cosines of
    /// `q` kept by [`KinematicModel::extension_frames_trig`] (see [`Prepared::pose_near`]).
    #[allow(clippy::too_many_arguments)]
    pub fn pose_jacobian_near(
        &self,
        q: &[f64],
        dq: &[f64],
        q_eff: &[f64],
        trig: &[JointTrig],
        dpos: &mut [f64],
        drot: &mut [f64],
        dq_pos: &mut [f64],
        dq_rot: &mut [f64],
    ) -> ToolPose {
        let n = self.n_params;
        self.pose_jacobian_near_strided(q, dq, q_eff, trig, n, dpos, drot, dq_pos, dq_rot)
    }

    /// [`Prepared::pose_jacobian_near`] with the parameter Jacobians in rows of `stride`
    /// values (see [`Prepared::pose_jacobian_strided`]).
    #[allow(clippy::too_many_arguments)]
    pub fn pose_jacobian_near_strided(
        &self,
        q: &[f64],
        dq: &[f64],
        q_eff: &[f64],
        trig: &[JointTrig],
        stride: usize,
        dpos: &mut [f64],
        drot: &mut [f64],
        dq_pos: &mut [f64],
        dq_rot: &mut [f64],
    ) -> ToolPose {
        let by = |j, offset| near(trig, q, dq, q_eff, j, offset);
        self.pose_jacobian_by(q_eff, &by, stride, dpos, drot, dq_pos, dq_rot)
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn pose_jacobian_by(
        &self,
        q: &[f64],
        trig: &impl Fn(usize, f64) -> (f64, f64),
        stride: usize,
        dpos: &mut [f64],
        drot: &mut [f64],
        dq_pos: &mut [f64],
        dq_rot: &mut [f64],
    ) -> ToolPose {
        debug_assert!(
            stride >= self.n_params,
            "a Jacobian row narrower than the parameters"
        );
        let mut scratch_p = Vec::new();
        let mut scratch_q = Vec::new();
        let drot: &mut [f64] = if !dpos.is_empty() && drot.is_empty() {
            scratch_p.resize(3 * stride, 0.0);
            &mut scratch_p
        } else {
            drot
        };
        let dq_rot: &mut [f64] = if !dq_pos.is_empty() && dq_rot.is_empty() {
            scratch_q.resize(3 * self.n_joints, 0.0);
            &mut scratch_q
        } else {
            dq_rot
        };
        let f = self.jacobian_pass(q, trig, stride, dpos, drot, dq_pos, dq_rot);
        // d p / d(rotation about w through o) = w x (p - o): pass 1 stored -(w x o) in the
        // position columns and w in the angular ones (zero for translations).
        let p = f.t;
        finish_cross(dpos, drot, self.n_params, stride, &p);
        finish_cross(dq_pos, dq_rot, self.n_joints, self.n_joints, &p);
        ToolPose {
            position: f.t,
            rotation: f.r,
        }
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn jacobian_pass(
        &self,
        q: &[f64],
        trig: &impl Fn(usize, f64) -> (f64, f64),
        stride: usize,
        dpos: &mut [f64],
        drot: &mut [f64],
        dq_pos: &mut [f64],
        dq_rot: &mut [f64],
    ) -> Frame {
        let nj = self.n_joints;
        for buf in [&mut *dpos, &mut *drot, &mut *dq_pos, &mut *dq_rot] {
            buf.iter_mut().for_each(|v| *v = 0.0);
        }
        let mut f = Frame::identity();
        for (step, param) in &self.jac {
            let (axis, is_rot, joint) = match step {
                Step::Rot { axis, .. } => (*axis, true, None),
                Step::Trans { axis, .. } => (*axis, false, None),
                Step::JointRot { axis, joint, .. } => (*axis, true, Some(*joint)),
                Step::JointTrans { axis, joint, .. } => (*axis, false, Some(*joint)),
                Step::Fixed { .. } => {
                    apply(&mut f, step, q, trig);
                    continue;
                }
            };
            let w = f.world_axis(&axis);
            let lin = if is_rot { -w.cross(&f.t) } else { w };
            for (k, n, pos, rot) in [
                (*param, stride, &mut *dpos, &mut *drot),
                (joint, nj, &mut *dq_pos, &mut *dq_rot),
            ] {
                let Some(k) = k else { continue };
                if !pos.is_empty() {
                    for c in 0..3 {
                        pos[c * n + k] += lin[c];
                    }
                }
                if is_rot && !rot.is_empty() {
                    for c in 0..3 {
                        rot[c * n + k] += w[c];
                    }
                }
            }
            apply(&mut f, step, q, trig);
        }
        f
    }
}

/// The sine and cosine of a revolute joint's angle (`offset + q_j` of its step) in a row,
/// as [`KinematicModel::extension_frames_trig`] keeps them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct JointTrig {
    /// The angle `offset + q_j` (rad).
    pub angle: f64,
    /// Its sine.
    pub s: f64,
    /// Its cosine.
    pub c: f64,
}

/// Largest joint correction shifted by the addition theorem in [`near`]: the series of
/// `sin d` and `cos d - 1` below are exact to far below rounding (`d^9 / 9! < 1e-21`).
const NEAR_SHIFT: f64 = 1.0 / 64.0;

/// Sine and cosine of `offset + q_eff[j]` from those of `offset + q[j]` (`trig[j]`) and the
/// shift `dq[j]`: `sin(a + d) = sin a + (sin a (cos d - 1) + cos a sin d)` and its cosine
/// twin, with `sin d`, `cos d - 1` by their (alternating, quickly converging) series. The
/// exact values when `dq[j] == 0`; `sin_cos` itself when the kept angle is not this step's
/// (a joint with several steps) or the shift is not small.
#[inline(always)]
fn near(
    trig: &[JointTrig],
    q: &[f64],
    dq: &[f64],
    q_eff: &[f64],
    j: usize,
    offset: f64,
) -> (f64, f64) {
    let t = trig[j];
    let d = dq[j];
    if offset + q[j] != t.angle || d.is_nan() || d.abs() > NEAR_SHIFT {
        return (offset + q_eff[j]).sin_cos();
    }
    if d == 0.0 {
        return (t.s, t.c);
    }
    let d2 = d * d;
    let sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)));
    let cm1 = -0.5 * d2 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)));
    (t.s + (t.s * cm1 + t.c * sd), t.c + (t.c * cm1 - t.s * sd))
}

#[inline(always)]
fn finish_cross(pos: &mut [f64], rot: &[f64], n: usize, stride: usize, p: &Vector3<f64>) {
    if pos.is_empty() {
        return;
    }
    for k in 0..n {
        let w = Vector3::new(rot[k], rot[stride + k], rot[2 * stride + k]);
        let wp = w.cross(p);
        for c in 0..3 {
            pos[c * stride + k] += wp[c];
        }
    }
}

/// The sine and cosine of a joint step's angle `offset + q[joint]`.
#[inline(always)]
fn sin_cos_of(q: &[f64]) -> impl Fn(usize, f64) -> (f64, f64) + '_ {
    move |j, offset| (offset + q[j]).sin_cos()
}

/// Apply step `s` at joint values `q`, the sine and cosine of a revolute joint's angle from
/// `trig(joint, offset)` (`(offset + q[joint]).sin_cos()`, or a kept value).
#[inline(always)]
fn apply(f: &mut Frame, s: &Step, q: &[f64], trig: &impl Fn(usize, f64) -> (f64, f64)) {
    match s {
        Step::Fixed { r, t } => f.fixed(r, t),
        Step::Rot { axis, c, s } => f.rot_elem(axis, *c, *s),
        Step::Trans { axis, v } => f.trans_elem(axis, *v),
        Step::JointRot {
            axis,
            offset,
            joint,
        } => {
            let (s, c) = trig(*joint, *offset);
            f.rot_elem(axis, c, s)
        }
        Step::JointTrans {
            axis,
            offset,
            joint,
        } => f.trans_elem(axis, offset + q[*joint]),
    }
}

/// An item of [`merge_fixed`].
enum Merged {
    /// A run of q-independent steps as one transform.
    Fixed(Frame),
    /// A joint step, with its axis and joint.
    Joint {
        step: Step,
        axis: Axis,
        joint: usize,
    },
    /// The flange (before the step at the `flange` index).
    Flange,
}

/// Walk the steps of `jac` with each run of q-independent steps merged into one fixed
/// transform (`Merged::Fixed`, in order), the joint steps as they are; with `flange`, a run is
/// broken before the step of that index (or after the last one) and `Merged::Flange` marks it.
fn merge_fixed(jac: &[(Step, Option<usize>)], flange: Option<usize>, mut out: impl FnMut(Merged)) {
    let mut acc: Option<Frame> = None;
    let flush = |acc: &mut Option<Frame>, out: &mut dyn FnMut(Merged)| {
        if let Some(f) = acc.take() {
            out(Merged::Fixed(f));
        }
    };
    for (i, (s, _)) in jac.iter().enumerate() {
        if flange == Some(i) {
            flush(&mut acc, &mut out);
            out(Merged::Flange);
        }
        match s {
            Step::JointRot { axis, joint, .. } | Step::JointTrans { axis, joint, .. } => {
                flush(&mut acc, &mut out);
                out(Merged::Joint {
                    step: *s,
                    axis: *axis,
                    joint: *joint,
                });
            }
            _ => apply(
                acc.get_or_insert_with(Frame::identity),
                s,
                &[],
                &sin_cos_of(&[]),
            ),
        }
    }
    flush(&mut acc, &mut out);
    if flange.is_some_and(|f| f >= jac.len()) {
        out(Merged::Flange);
    }
}

fn iso_parts(iso: &Isometry3<f64>) -> (Matrix3<f64>, Vector3<f64>) {
    (
        iso.rotation.to_rotation_matrix().into_inner(),
        iso.translation.vector,
    )
}

impl KinematicModel {
    /// The seed paper's error model on a DH table: `<joint>.theta|d|a|alpha` per row and
    /// `tool.x|y|z` (27 parameters for a 6-axis arm).
    pub fn from_dh(dh: &DhModel) -> KinematicModel {
        Self::from_dh_with_frames(dh, None)
    }

    /// DH error model with an explicit chain it represents (URDF input: the DH form of the
    /// chain, with fixed base and flange transforms).
    pub(crate) fn from_dh_with_frames(
        dh: &DhModel,
        chain: Option<(Chain, Isometry3<f64>, Vec<String>)>,
    ) -> KinematicModel {
        let mut params = ParamSet::default();
        let mut ets = Vec::new();
        let mut idx = Vec::new();
        if dh.base != Isometry3::identity() {
            ets.push(Et {
                op: Op::Fixed(dh.base),
                constant: 0.0,
                param: None,
                joint: None,
            });
        }
        for (j, r) in dh.rows.iter().enumerate() {
            let it = params.push(format!("{}.theta", r.name), Unit::Radian, r.theta);
            let id = params.push(format!("{}.d", r.name), Unit::Metre, r.d);
            let ia = params.push(format!("{}.a", r.name), Unit::Metre, r.a);
            let ial = params.push(format!("{}.alpha", r.name), Unit::Radian, r.alpha);
            idx.push([it, id, ia, ial]);
            let (jr, jp) = match r.kind {
                JointKind::Revolute => (Some(j), None),
                JointKind::Prismatic => (None, Some(j)),
            };
            let rz = Et {
                op: Op::Rot(Axis::Z),
                constant: 0.0,
                param: Some(it),
                joint: jr,
            };
            let tz = Et {
                op: Op::Trans(Axis::Z),
                constant: 0.0,
                param: Some(id),
                joint: jp,
            };
            let tx = Et {
                op: Op::Trans(Axis::X),
                constant: 0.0,
                param: Some(ia),
                joint: None,
            };
            let rx = Et {
                op: Op::Rot(Axis::X),
                constant: 0.0,
                param: Some(ial),
                joint: None,
            };
            match dh.convention {
                Convention::Dh => ets.extend([rz, tz, tx, rx]),
                Convention::Mdh => ets.extend([rx, tx, rz, tz]),
            }
        }
        let (nominal_chain, flange, notes) = match chain {
            Some((c, flange, notes)) => (c, flange, notes),
            None => (dh.to_chain(), Isometry3::identity(), Vec::new()),
        };
        if flange != Isometry3::identity() {
            ets.push(Et {
                op: Op::Fixed(flange),
                constant: 0.0,
                param: None,
                joint: None,
            });
        }
        let tool = dh
            .tool
            .or(nominal_chain.tool)
            .unwrap_or_else(Vector3::zeros);
        let mut model = KinematicModel {
            ets,
            params,
            joint_names: dh.rows.iter().map(|r| r.name.clone()).collect(),
            joint_kinds: dh.rows.iter().map(|r| r.kind).collect(),
            limits: dh.rows.iter().map(|r| (r.lower, r.upper)).collect(),
            error_model: ErrorModel::Dh,
            tool_start: 0,
            tool_params: [0; 3],
            dh: Some((dh.clone(), idx)),
            nominal_chain,
            frame_links: Vec::new(),
            notes,
        };
        model.push_tool(tool);
        model.link_frames();
        model
    }

    /// The complete error model on any chain: `base.x|y|z|roll|pitch|yaw`, per joint
    /// `<joint>.x|y|z|roll|pitch|yaw` (a small rigid correction of its origin, applied as
    /// `origin * T(x, y, z) * Rz(yaw) Ry(pitch) Rx(roll)`, the URDF rpy convention) and
    /// `<joint>.offset`, then `tool.x|y|z`.
    pub fn full(chain: &Chain) -> KinematicModel {
        let mut params = ParamSet::default();
        let mut ets = Vec::new();
        let correction = |params: &mut ParamSet, ets: &mut Vec<Et>, prefix: &str| {
            for (n, ax) in [("x", Axis::X), ("y", Axis::Y), ("z", Axis::Z)] {
                let i = params.push(format!("{prefix}.{n}"), Unit::Metre, 0.0);
                ets.push(Et {
                    op: Op::Trans(ax),
                    constant: 0.0,
                    param: Some(i),
                    joint: None,
                });
            }
            for (n, ax) in [("yaw", Axis::Z), ("pitch", Axis::Y), ("roll", Axis::X)] {
                let i = params.push(format!("{prefix}.{n}"), Unit::Radian, 0.0);
                ets.push(Et {
                    op: Op::Rot(ax),
                    constant: 0.0,
                    param: Some(i),
                    joint: None,
                });
            }
        };
        correction(&mut params, &mut ets, "base");
        for (j, joint) in chain.joints.iter().enumerate() {
            ets.push(Et {
                op: Op::Fixed(joint.origin),
                constant: 0.0,
                param: None,
                joint: None,
            });
            correction(&mut params, &mut ets, &joint.name);
            let off = params.push(
                format!("{}.offset", joint.name),
                match joint.kind {
                    JointKind::Revolute => Unit::Radian,
                    JointKind::Prismatic => Unit::Metre,
                },
                0.0,
            );
            let axis = axis_of(&joint.axis);
            let op = match joint.kind {
                JointKind::Revolute => Op::Rot(axis),
                JointKind::Prismatic => Op::Trans(axis),
            };
            ets.push(Et {
                op,
                constant: 0.0,
                param: Some(off),
                joint: Some(j),
            });
        }
        ets.push(Et {
            op: Op::Fixed(chain.tip),
            constant: 0.0,
            param: None,
            joint: None,
        });
        let mut model = KinematicModel {
            ets,
            params,
            joint_names: chain.joint_names(),
            joint_kinds: chain.joints.iter().map(|j| j.kind).collect(),
            limits: chain.joints.iter().map(|j| (j.lower, j.upper)).collect(),
            error_model: ErrorModel::Full,
            tool_start: 0,
            tool_params: [0; 3],
            dh: None,
            nominal_chain: chain.clone(),
            frame_links: Vec::new(),
            notes: Vec::new(),
        };
        model.push_tool(chain.tool.unwrap_or_else(Vector3::zeros));
        model.link_frames();
        model
    }

    fn push_tool(&mut self, tool: Vector3<f64>) {
        self.tool_start = self.ets.len();
        for (c, (n, ax)) in [("x", Axis::X), ("y", Axis::Y), ("z", Axis::Z)]
            .into_iter()
            .enumerate()
        {
            let i = self.params.push(format!("tool.{n}"), Unit::Metre, tool[c]);
            self.tool_params[c] = i;
            self.ets.push(Et {
                op: Op::Trans(ax),
                constant: 0.0,
                param: Some(i),
                joint: None,
            });
        }
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joint_names.len()
    }

    /// Number of kinematic parameters.
    pub fn n_params(&self) -> usize {
        self.params.len()
    }

    /// Evaluate the q-independent parts at parameter vector `p`.
    pub fn prepare(&self, p: &[f64]) -> Prepared {
        let value = |et: &Et| et.constant + et.param.map_or(0.0, |k| p[k]);
        let mut jac = Vec::with_capacity(self.ets.len());
        for et in &self.ets {
            let v = value(et);
            let step = match (et.op, et.joint) {
                (Op::Fixed(iso), _) => {
                    let (r, t) = iso_parts(&iso);
                    Step::Fixed { r, t }
                }
                (Op::Rot(axis), None) => {
                    let (s, c) = v.sin_cos();
                    Step::Rot { axis, c, s }
                }
                (Op::Trans(axis), None) => Step::Trans { axis, v },
                (Op::Rot(axis), Some(joint)) => Step::JointRot {
                    axis,
                    offset: v,
                    joint,
                },
                (Op::Trans(axis), Some(joint)) => Step::JointTrans {
                    axis,
                    offset: v,
                    joint,
                },
            };
            jac.push((step, et.param));
        }
        // FK steps: runs of q-independent steps merged into one fixed transform.
        let mut fk = Vec::new();
        merge_fixed(&jac, None, |m| match m {
            Merged::Fixed(f) => fk.push(Step::Fixed { r: f.r, t: f.t }),
            Merged::Joint { step, .. } => fk.push(step),
            Merged::Flange => {}
        });
        // frame steps: the same merging, broken at the flange, with the link frames
        let mut frames = Vec::new();
        merge_fixed(&jac, Some(self.tool_start), |m| match m {
            Merged::Fixed(f) => frames.push(FrameStep::Fixed { r: f.r, t: f.t }),
            Merged::Flange => frames.push(FrameStep::Flange),
            Merged::Joint { step, axis, joint } => {
                let link = (self.frame_links.get(joint))
                    .filter(|l| **l != Isometry3::identity())
                    .map(iso_parts);
                frames.push(FrameStep::Joint {
                    step,
                    axis,
                    joint,
                    link,
                });
            }
        });
        Prepared {
            fk,
            jac,
            frames,
            n_params: self.n_params(),
            n_joints: self.dof(),
        }
    }

    /// World frames at joint values `q` just *after* each joint's motion, and the frame just
    /// before the tool translation (the flange).
    fn frames(&self, p: &[f64], q: &[f64]) -> (Vec<Isometry3<f64>>, Isometry3<f64>) {
        let prep = self.prepare(p);
        let mut f = Frame::identity();
        let mut out = vec![Isometry3::identity(); self.dof()];
        let mut flange = Isometry3::identity();
        for (i, (s, _)) in prep.jac.iter().enumerate() {
            if i == self.tool_start {
                flange = f.to_iso();
            }
            apply(&mut f, s, q, &sin_cos_of(q));
            if let Step::JointRot { joint, .. } | Step::JointTrans { joint, .. } = s {
                out[*joint] = f.to_iso();
            }
        }
        (out, flange)
    }

    /// Joint frames of row `q` at prepared parameters, in the layout of
    /// [`kincal_plugin_sdk::extension`] (what model extensions see): per joint the world pose
    /// of the chain's moving frame (the child link frame), the joint axis and a point on it,
    /// then the flange frame (the tool frame without the TCP translation). `out` has
    /// `frames_len(dof)` values.
    pub fn extension_frames(&self, prep: &Prepared, q: &[f64], out: &mut [f64]) {
        self.extension_frames_trig(prep, q, out, &mut []);
    }

    /// [`KinematicModel::extension_frames`] that also keeps, in `trig` (`dof` values, or
    /// empty), the angle of every revolute joint with its sine and cosine for
    /// [`Prepared::pose_jacobian_near`] at the corrected joint values of the same row (one
    /// `sin_cos` per joint and row for both walks).
    pub fn extension_frames_trig(
        &self,
        prep: &Prepared,
        q: &[f64],
        out: &mut [f64],
        trig: &mut [JointTrig],
    ) {
        use kincal_plugin_sdk::extension::FRAME_STRIDE;
        let nj = self.dof();
        let mut f = Frame::identity();
        let put = |out: &mut [f64], at: usize, r: &Matrix3<f64>, t: &Vector3<f64>| {
            out[at..at + 9].copy_from_slice(r.as_slice());
            out[at + 9..at + 12].copy_from_slice(t.as_slice());
        };
        // one FK walk over merged steps (the Jacobian steps' frames up to rounding)
        for s in &prep.frames {
            match s {
                FrameStep::Fixed { r, t } => f.fixed(r, t),
                FrameStep::Flange => put(out, nj * FRAME_STRIDE, &f.r, &f.t),
                FrameStep::Joint {
                    step,
                    axis,
                    joint,
                    link,
                } => {
                    let w = f.world_axis(axis);
                    let b = joint * FRAME_STRIDE;
                    out[b + 12..b + 15].copy_from_slice(w.as_slice());
                    out[b + 15..b + 18].copy_from_slice(f.t.as_slice());
                    match step {
                        Step::JointRot { offset, joint, .. } => {
                            let angle = offset + q[*joint];
                            let (s, c) = angle.sin_cos();
                            if let Some(t) = trig.get_mut(*joint) {
                                *t = JointTrig { angle, s, c };
                            }
                            f.rot_elem(axis, c, s);
                        }
                        _ => apply(&mut f, step, q, &sin_cos_of(q)),
                    }
                    match link {
                        Some((lr, lt)) => put(out, b, &(f.r * lr), &(f.t + f.r * lt)),
                        None => put(out, b, &f.r, &f.t),
                    }
                }
            }
        }
    }

    fn link_frames(&mut self) {
        let p = self.params.nominals();
        let zeros = vec![0.0; self.dof()];
        let (jf, flange) = self.frames(&p, &zeros);
        let (wf, wtip) = chain_frames(&self.nominal_chain);
        let mut links: Vec<Isometry3<f64>> =
            jf.iter().zip(&wf).map(|(j, w)| j.inverse() * w).collect();
        links.push(flange.inverse() * wtip);
        self.frame_links = links;
    }

    /// A chain with the nominal chain's joint axes and names whose FK equals this model's
    /// FK at parameters `p` for every q (the joint offsets folded into the origins). Used to
    /// export calibrated URDFs.
    pub fn calibrated_chain(&self, p: &[f64]) -> Chain {
        let n = self.dof();
        // Frames after each joint's motion at q = 0 (joint offsets and DH theta included);
        // the fixed links map them onto chain frames, whose motion is zero at q = 0.
        let (jf, flange) = self.frames(p, &vec![0.0; n]);
        let mut chain = self.nominal_chain.clone();
        let w: Vec<Isometry3<f64>> = jf
            .iter()
            .zip(&self.frame_links)
            .map(|(j, l)| j * l)
            .collect();
        let wtip = flange * self.frame_links[n];
        let mut prev = Isometry3::identity();
        for (k, joint) in chain.joints.iter_mut().enumerate() {
            joint.origin = prev.inverse() * w[k];
            prev = w[k];
        }
        chain.tip = prev.inverse() * wtip;
        let tp = self.tool_params;
        chain.tool = Some(Vector3::new(p[tp[0]], p[tp[1]], p[tp[2]]));
        chain
    }

    /// The calibrated DH table (DH error model only).
    pub fn calibrated_dh(&self, p: &[f64]) -> Option<DhModel> {
        let (dh, idx) = self.dh.as_ref()?;
        let mut out = dh.clone();
        for (row, i) in out.rows.iter_mut().zip(idx) {
            row.theta = p[i[0]];
            row.d = p[i[1]];
            row.a = p[i[2]];
            row.alpha = p[i[3]];
        }
        let tp = self.tool_params;
        out.tool = Some(Vector3::new(p[tp[0]], p[tp[1]], p[tp[2]]));
        Some(out)
    }
}

/// World frames of the chain's joints at q = 0, and of the tip.
pub fn chain_frames(chain: &Chain) -> (Vec<Isometry3<f64>>, Isometry3<f64>) {
    let mut t = Isometry3::identity();
    let mut out = Vec::with_capacity(chain.joints.len());
    for j in &chain.joints {
        t *= j.origin;
        out.push(t);
    }
    (out, t * chain.tip)
}

fn axis_of(v: &Vector3<f64>) -> Axis {
    if *v == Vector3::x() {
        Axis::X
    } else if *v == Vector3::y() {
        Axis::Y
    } else if *v == Vector3::z() {
        Axis::Z
    } else {
        Axis::Unit(*v)
    }
}

/// The tool point at `q` for an isometry-valued reference (used in tests).
pub fn point_of(iso: &Isometry3<f64>, tool: &Vector3<f64>) -> Vector3<f64> {
    (iso * Point3::from(*tool)).coords
}

impl KinematicModel {
    /// The DH error model of an arbitrary chain: its standard-DH form (from the joint axes),
    /// with fixed base and flange transforms so the FK is the chain's.
    pub fn dh_of_chain(chain: &Chain) -> Result<KinematicModel, crate::ModelError> {
        let (dh, flange, notes) = crate::dh_from_chain::dh_of_chain(chain)?;
        Ok(Self::from_dh_with_frames(
            &dh,
            Some((chain.clone(), flange, notes)),
        ))
    }
}
