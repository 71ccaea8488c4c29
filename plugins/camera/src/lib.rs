//! `camera`: pixels of the corners of a known target (a checkerboard grid or a point list)
//! seen by a camera on the tip link (`mount: eye-in-hand`) or fixed in the cell looking at a
//! target on the tip link (`mount: eye-to-hand`); the robot's geometry, the camera's
//! intrinsics, the camera frame (hand-eye) and the target frame in one least-squares problem.
//!
//! Data ([`data`]): one CSV row per detected corner: `image` (label), the joints, `corner`
//! (id), `u, v` (pixels, origin at the centre of the top-left pixel as OpenCV). The rows of one
//! image are consecutive; bad rows are data errors naming the file and line.
//!
//! Model ([`model`]): pinhole with OpenCV's distortion `k1, k2, p1, p2, k3`; the camera optical
//! frame as ROS (z forward, x right, y down). With `F = (R_F, p)` the modelled tip frame (DH
//! frame n; the TCP `tool.*` is not used, [`Measurement::uses_tool`] is false), `C` the camera
//! frame and `T` the target frame, a corner `P` (target frame) is seen at
//! `X_c = C^-1 F^-1 T P` (eye-in-hand: `C` in the tip frame, `T` in the base frame) or
//! `X_c = C^-1 F T P` (eye-to-hand: `C` in the base frame, `T` in the tip frame), and projected.
//!
//! Own parameters, in this order (named `<name>.` + these by the host): `fx fy cx cy` (px),
//! `k1 k2 p1 p2 k3` (1), `x y z roll pitch yaw` (`C`, m and rad), `target.x .. target.yaw`
//! (`T`); `R = Rz(yaw) Ry(pitch) Rx(roll)`. Each may be identified, fixed or bounded by the
//! run's rules like any parameter.
//!
//! Residuals: per corner, in row order, `w (u_pred - u)` and `w (v_pred - v)` (px, `w` =
//! `weight`); one report group and one evaluation block per image. `pixel_sigma` (default
//! 0.5 px) is the measurement's noise ([`Measurement::noise_hint`]). The Jacobians are exact
//! (kinematic through the tip's `dpos` and `drot`).
//!
//! Start ([`start`]): closed form when the config gives none (per-image homography or DLT,
//! Zhang's intrinsics refined with `k1, k2` and the poses on the pixels, hand-eye `A X = X B`,
//! the target frame by averaging), with the nominal
//! robot; the config's `intrinsics`, `extrinsics` and `target_pose` override their part.
//!
//! Gauge: [`Gauge::NONE`]: a known square (or point list) fixes the scale; a rigid motion of
//! the base is absorbed exactly by the frame fixed in the cell (`T` eye-in-hand, `C`
//! eye-to-hand, [`FrameRole::InBase`]), and a change of the tip frame by the frame on the tip
//! ([`FrameRole::InTip`]), so the camera extrinsic is redundant with the last link's
//! parameters: the identifiability analysis finds these redundancies and holds the kinematic
//! parameters involved. The rpy parameterisations are singular at `pitch = +-90 deg`.
#![warn(missing_docs)]

pub mod config;
pub mod data;
pub mod info;
pub mod model;
pub mod so3;
pub mod start;

use config::CameraConfig;
use kincal_plugin_sdk::{
    Block, FrameRole, Gauge, Measurement, MeasurementFactory, Output, OwnFrame, ParamSpec,
    PluginError, Poses, ResidualGroup, Table, Unit,
};
use model::{Intrinsics, Mount, project_jacobian};
use nalgebra::{Matrix2x3, Matrix3, Vector3};
use so3::{Rigid, rotation_rpy};

/// Names of the own parameters, in order.
pub const PARAMS: [&str; 21] = [
    "fx",
    "fy",
    "cx",
    "cy",
    "k1",
    "k2",
    "p1",
    "p2",
    "k3",
    "x",
    "y",
    "z",
    "roll",
    "pitch",
    "yaw",
    "target.x",
    "target.y",
    "target.z",
    "target.roll",
    "target.pitch",
    "target.yaw",
];

/// Index of the camera frame's first parameter (`x`) in [`PARAMS`].
pub const CAMERA: usize = 9;
/// Index of the target frame's first parameter (`target.x`) in [`PARAMS`].
pub const TARGET: usize = 15;

/// The camera measurement.
#[derive(Debug, Clone)]
pub struct Camera {
    config: CameraConfig,
    images: Vec<data::Image>,
    /// `file:line` of the first row of every image.
    at: Vec<String>,
}

/// The own parameters as transforms, with the rpy derivatives.
struct Own {
    k: Intrinsics,
    cam: Rigid,
    dcam: [Matrix3<f64>; 3],
    tgt: Rigid,
    dtgt: [Matrix3<f64>; 3],
}

impl Own {
    fn of(own: &[f64], width: u32, height: u32) -> Own {
        let mut a = [0.0; 9];
        a.copy_from_slice(&own[..9]);
        let [rc, c0, c1, c2] = rotation_rpy(own[12], own[13], own[14]);
        let [rt, t0, t1, t2] = rotation_rpy(own[18], own[19], own[20]);
        Own {
            k: Intrinsics::from_array(&a, width, height),
            cam: Rigid {
                r: rc,
                t: Vector3::new(own[9], own[10], own[11]),
            },
            dcam: [c0, c1, c2],
            tgt: Rigid {
                r: rt,
                t: Vector3::new(own[15], own[16], own[17]),
            },
            dtgt: [t0, t1, t2],
        }
    }
}

/// A corner's point in the camera frame with its derivatives: `a` (by the tip position), `b`
/// (by the tip's world-frame rotation vector), the 12 columns of the camera and target frames.
struct Seen {
    xc: Vector3<f64>,
    a: Matrix3<f64>,
    b: Matrix3<f64>,
    own: [Vector3<f64>; 12],
}

/// The corner `point` (target frame) in the camera frame at the tip pose `(p, rf)`.
fn seen(mount: Mount, o: &Own, p: &Vector3<f64>, rf: &Matrix3<f64>, point: &Vector3<f64>) -> Seen {
    let rct = o.cam.r.transpose();
    let mut own = [Vector3::zeros(); 12];
    let q = o.tgt.apply(point);
    let (xc, a, b, g) = match mount {
        Mount::EyeInHand => {
            // X = T P (base), y = F^-1 X (tip), X_c = C^-1 y
            let d = rf.transpose() * (q - p) - o.cam.t;
            let g = rct * rf.transpose();
            (rct * d, -g, g * (q - p).cross_matrix(), (d, g))
        }
        Mount::EyeToHand => {
            // Q = T P (tip), X = F Q (base), X_c = C^-1 X
            let fq = rf * q;
            let d = p + fq - o.cam.t;
            (rct * d, rct, -(rct * fq.cross_matrix()), (d, rct * rf))
        }
    };
    let (d, g) = g;
    for i in 0..3 {
        own[i] = -rct.column(i).into_owned();
        own[3 + i] = o.dcam[i].transpose() * d;
        own[6 + i] = g.column(i).into_owned();
        own[9 + i] = g * (o.dtgt[i] * point);
    }
    Seen { xc, a, b, own }
}

impl Camera {
    /// A measurement of the images `images` (from [`data::read`]) with the config `config`;
    /// `at[i]` is the `file:line` of image `i`'s first row.
    pub fn new(
        config: CameraConfig,
        images: Vec<data::Image>,
        at: Vec<String>,
    ) -> Result<Self, PluginError> {
        if images.len() < 3 {
            return Err(PluginError::Data(format!(
                "camera data needs at least 3 images (better 20 or more), got {}",
                images.len()
            )));
        }
        Ok(Camera { config, images, at })
    }

    /// The parsed config.
    pub fn config(&self) -> &CameraConfig {
        &self.config
    }

    /// The images.
    pub fn images(&self) -> &[data::Image] {
        &self.images
    }

    fn rows(&self) -> usize {
        self.images.last().map_or(0, |i| i.rows.end)
    }

    fn check_jacobians(poses: &Poses<'_>, out: &Output<'_>) -> Result<(), PluginError> {
        if out.jac_kin.is_some() && !poses.dpos.is_empty() && poses.drot.len() != poses.dpos.len() {
            return Err(PluginError::Other(
                "camera: the kinematic Jacobian needs the angular Jacobians of the poses (`drot`)"
                    .into(),
            ));
        }
        Ok(())
    }

    /// The residuals (and Jacobians) of image `i`, its row `k` at pose row `first + k` of
    /// `poses`, into `out` (sized for the image).
    fn image_into(
        &self,
        i: usize,
        first: usize,
        poses: &Poses<'_>,
        own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        let img = &self.images[i];
        let (w, nk, no) = (self.config.weight, poses.n_kin, PARAMS.len());
        let o = Own::of(
            own,
            self.config.intrinsics.width,
            self.config.intrinsics.height,
        );
        let (mut jk, mut jo) = (out.jac_kin, out.jac_own);
        for (k, (point, uv)) in img.points.iter().zip(&img.uv).enumerate() {
            let r = first + k;
            let p = Vector3::from(poses.position[r]);
            let rf = Matrix3::from_column_slice(&poses.rotation[r]);
            let s = seen(self.config.mount, &o, &p, &rf, point);
            let pr = project_jacobian(&o.k, &s.xc).ok_or_else(|| {
                PluginError::Data(format!(
                    "image `{}` ({}): corner {} is behind the camera (z = {:.4} m in the camera frame); check `mount` ({}), `extrinsics` and `target_pose`",
                    img.name, self.at[i], img.ids[k], s.xc.z, self.config.mount.name()
                ))
            })?;
            let e = (pr.uv - uv) * w;
            out.residuals[2 * k] = e.x;
            out.residuals[2 * k + 1] = e.y;
            let jp: Matrix2x3<f64> = pr.d_point * w;
            if let Some(jk) = jk.as_deref_mut()
                && !poses.dpos.is_empty()
            {
                let (ga, gb) = (jp * s.a, jp * s.b);
                let dp = &poses.dpos[r * 3 * nk..(r + 1) * 3 * nk];
                let dr = &poses.drot[r * 3 * nk..(r + 1) * 3 * nk];
                for c in 0..2 {
                    let dst = &mut jk[(2 * k + c) * nk..(2 * k + c + 1) * nk];
                    for j in 0..3 {
                        let (fa, fb) = (ga[(c, j)], gb[(c, j)]);
                        let (sp, sr) = (&dp[j * nk..(j + 1) * nk], &dr[j * nk..(j + 1) * nk]);
                        for ((d, x), y) in dst.iter_mut().zip(sp).zip(sr) {
                            *d += fa * x + fb * y;
                        }
                    }
                }
            }
            if let Some(jo) = jo.as_deref_mut() {
                for c in 0..2 {
                    let row = &mut jo[(2 * k + c) * no..(2 * k + c + 1) * no];
                    for q in 0..9 {
                        row[q] = pr.d_intrinsics[(c, q)] * w;
                    }
                    for (q, col) in s.own.iter().enumerate() {
                        row[CAMERA + q] = (jp.row(c) * col)[0];
                    }
                }
            }
        }
        Ok(())
    }

    /// The tip pose of every image (of its first row).
    fn tip_frames(&self, poses: &Poses<'_>) -> Result<Vec<Rigid>, PluginError> {
        if poses.rows < self.rows() {
            return Err(PluginError::Other(format!(
                "camera: {} poses for a table of {} rows",
                poses.rows,
                self.rows()
            )));
        }
        Ok((self.images.iter())
            .map(|img| Rigid {
                r: Matrix3::from_column_slice(&poses.rotation[img.rows.start]),
                t: Vector3::from(poses.position[img.rows.start]),
            })
            .collect())
    }

    /// The closed-form start ([`start`]) with the config's given values, as own parameters.
    pub fn start(&self, poses: &Poses<'_>) -> Result<Vec<f64>, PluginError> {
        let f = self.tip_frames(poses)?;
        let cfg = &self.config;
        let view = start::View {
            points: self.images.iter().map(|i| i.points.as_slice()).collect(),
            uv: self.images.iter().map(|i| i.uv.as_slice()).collect(),
            names: self.images.iter().map(|i| i.name.as_str()).collect(),
        };
        let is = &cfg.intrinsics;
        let (k, t) = start::camera_poses(
            &view,
            cfg.target.is_planar(),
            is.given.as_ref(),
            is.width,
            is.height,
        )?;
        let cam = match &cfg.extrinsics {
            Some(e) => Rigid::of(&e.xyz, &e.rpy),
            None => start::hand_eye(&f, &t, cfg.mount)?,
        };
        let tgt = match &cfg.target_pose {
            Some(e) => Rigid::of(&e.xyz, &e.rpy),
            None => start::target_frame(&cam, &f, &t, cfg.mount)
                .ok_or_else(|| PluginError::Data("the target frame does not average".into()))?,
        };
        let mut x = k.to_array().to_vec();
        x.extend(cam.params());
        x.extend(tgt.params());
        Ok(x)
    }

    /// An error naming the first image with a corner behind the camera at `own`.
    fn check_in_front(&self, poses: &Poses<'_>, own: &[f64]) -> Result<(), PluginError> {
        let o = Own::of(own, 0, 0);
        for (i, img) in self.images.iter().enumerate() {
            let r = img.rows.start;
            let p = Vector3::from(poses.position[r]);
            let rf = Matrix3::from_column_slice(&poses.rotation[r]);
            let behind = (img.points.iter())
                .filter(|pt| seen(self.config.mount, &o, &p, &rf, pt).xc.z <= 0.0)
                .count();
            if behind > 0 {
                return Err(PluginError::Data(format!(
                    "image `{}` ({}): {behind} of {} corners are behind the camera at the start; check `mount` (`{}`: is the camera on the tip link or fixed in the cell?), `extrinsics` and `target_pose` (or leave them out for the closed-form start)",
                    img.name,
                    self.at[i],
                    img.points.len(),
                    self.config.mount.name()
                )));
            }
        }
        Ok(())
    }
}

/// RMS reprojection error at the start, as a fraction of the image's larger side, above which
/// the start is refused: the nominal robot's errors (mm, mrad) move corners by pixels to tens
/// of pixels, a wrong mount or wrong joints by hundreds.
pub const MAX_START_RMS: f64 = 0.1;

impl Camera {
    /// An error when the start reprojects the corners far off (RMS above [`MAX_START_RMS`] of
    /// the image size): the data do not fit the mount or the given frames.
    fn check_start_fit(&self, poses: &Poses<'_>, own: &[f64]) -> Result<(), PluginError> {
        let mut r = vec![0.0; self.residual_count()];
        let out = Output {
            residuals: &mut r,
            jac_kin: None,
            jac_own: None,
        };
        let view = Poses {
            dpos: &[],
            drot: &[],
            ..*poses
        };
        self.evaluate(&view, own, out)?;
        let rms = (r.iter().map(|v| v * v).sum::<f64>() / r.len().max(1) as f64).sqrt()
            / self.config.weight;
        let is = &self.config.intrinsics;
        let size = match is.width.max(is.height) {
            0 => 2.0 * own[2].abs().max(own[3].abs()),
            s => f64::from(s),
        };
        if rms > MAX_START_RMS * size {
            return Err(PluginError::Data(format!(
                "the closed-form start reprojects the corners {rms:.0} px RMS off (more than {:.0} % of the image size): the images do not fit `mount: {}` or the given `extrinsics` / `target_pose`; check the mount (is the camera on the tip link or fixed in the cell?), the frames and the joint columns",
                MAX_START_RMS * 100.0,
                self.config.mount.name()
            )));
        }
        Ok(())
    }
}

impl Measurement for Camera {
    fn gauge(&self) -> Gauge {
        Gauge::NONE
    }

    fn own_params(&self) -> Vec<ParamSpec> {
        let is = &self.config.intrinsics;
        let size = f64::from(is.width.max(is.height).max(1));
        let k = is.given.map_or(
            [
                size,
                size,
                f64::from(is.width) / 2.0 - 0.5,
                f64::from(is.height) / 2.0 - 0.5,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            |k| k.to_array(),
        );
        let frame = |f: &Option<config::FrameStart>| {
            f.map_or([0.0; 6], |f| Rigid::of(&f.xyz, &f.rpy).params())
        };
        let (c, t) = (
            frame(&self.config.extrinsics),
            frame(&self.config.target_pose),
        );
        PARAMS
            .iter()
            .enumerate()
            .map(|(i, n)| ParamSpec {
                name: (*n).into(),
                unit: match i {
                    0..4 => Unit::Pixel,
                    4..9 => Unit::One,
                    _ if (i - CAMERA) % 6 < 3 => Unit::Metre,
                    _ => Unit::Radian,
                },
                nominal: match i {
                    0..9 => k[i],
                    9..15 => c[i - CAMERA],
                    _ => t[i - TARGET],
                },
                bounds: None,
            })
            .collect()
    }

    fn residual_count(&self) -> usize {
        2 * self.rows()
    }

    fn groups(&self) -> Vec<ResidualGroup> {
        (self.images.iter())
            .map(|img| ResidualGroup {
                name: img.name.clone(),
                rows: img.rows.clone().collect(),
                residuals: 2 * img.rows.start..2 * img.rows.end,
                stride: 2,
            })
            .collect()
    }

    fn group_unit(&self, _group: usize) -> (f64, Unit) {
        (self.config.weight, Unit::Pixel)
    }

    fn uses_tool(&self) -> bool {
        false
    }

    fn frames(&self) -> Vec<OwnFrame> {
        let (camera, target) = match self.config.mount {
            Mount::EyeInHand => (FrameRole::InTip, FrameRole::InBase),
            Mount::EyeToHand => (FrameRole::InBase, FrameRole::InTip),
        };
        vec![
            OwnFrame {
                prefix: String::new(),
                role: camera,
                link: Some(format!("{}_optical_frame", self.config.name)),
            },
            OwnFrame {
                prefix: "target.".into(),
                role: target,
                link: None,
            },
        ]
    }

    fn noise_hint(&self) -> Option<f64> {
        Some(self.config.pixel_sigma * self.config.weight)
    }

    fn initial_own(&self, poses: &Poses<'_>, _nominal: &[f64]) -> Result<Vec<f64>, PluginError> {
        let x = self.start(poses)?;
        self.check_in_front(poses, &x)?;
        self.check_start_fit(poses, &x)?;
        Ok(x)
    }

    fn evaluate(&self, poses: &Poses<'_>, own: &[f64], out: Output<'_>) -> Result<(), PluginError> {
        if poses.rows < self.rows() || out.residuals.len() != self.residual_count() {
            return Err(PluginError::Other(format!(
                "camera: {} poses for a table of {} rows",
                poses.rows,
                self.rows()
            )));
        }
        Camera::check_jacobians(poses, &out)?;
        let (nk, no) = (poses.n_kin, PARAMS.len());
        let (mut res, mut jk, mut jo) = (out.residuals, out.jac_kin, out.jac_own);
        for (i, img) in self.images.iter().enumerate() {
            let n = 2 * img.rows.len();
            let (r, rest) = std::mem::take(&mut res).split_at_mut(n);
            res = rest;
            let k = jk.take().map(|j| j.split_at_mut(n * nk));
            let o = jo.take().map(|j| j.split_at_mut(n * no));
            let (k0, k1) = k.map_or((None, None), |(a, b)| (Some(a), Some(b)));
            let (o0, o1) = o.map_or((None, None), |(a, b)| (Some(a), Some(b)));
            jk = k1;
            jo = o1;
            let out = Output {
                residuals: r,
                jac_kin: k0,
                jac_own: o0,
            };
            self.image_into(i, img.rows.start, poses, own, out)?;
        }
        Ok(())
    }

    fn blocks(&self) -> Vec<Block> {
        (self.images.iter())
            .map(|img| Block {
                rows: img.rows.clone().collect(),
                residuals: 2 * img.rows.start..2 * img.rows.end,
            })
            .collect()
    }

    fn evaluate_block(
        &self,
        block: usize,
        poses: &Poses<'_>,
        own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        match self.images.get(block) {
            Some(img)
                if poses.rows == img.rows.len() && out.residuals.len() == 2 * img.rows.len() =>
            {
                Camera::check_jacobians(poses, &out)?;
                self.image_into(block, 0, poses, own, out)
            }
            _ => Err(PluginError::Other(format!(
                "evaluate_block({block}): {} poses do not fit the block",
                poses.rows
            ))),
        }
    }
}

/// Factory of the built-in `camera` type.
#[derive(Debug, Default, Clone, Copy)]
pub struct CameraFactory;

impl MeasurementFactory for CameraFactory {
    fn type_name(&self) -> &str {
        "camera"
    }

    fn version(&self) -> &str {
        env!("CARGO_PKG_VERSION")
    }

    fn config_keys(&self) -> &[&str] {
        &[
            "mount",
            "target",
            "intrinsics",
            "extrinsics",
            "target_pose",
            "pixel_sigma",
            "weight",
        ]
    }

    fn parameters(&self) -> &[&str] {
        &PARAMS
    }

    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let cfg = CameraConfig::parse(config)?;
        let is = &cfg.intrinsics;
        let images = data::read(table, &cfg.target, is.width, is.height)?;
        let at = (images.iter())
            .map(|i| data::at(table, i.rows.start))
            .collect();
        Ok(Box::new(Camera::new(cfg, images, at)?))
    }
}

#[cfg(test)]
mod tests;
