//! The outputs of a run's camera measurements (`type: camera`): per image the reprojection RMS
//! and largest corner residual (px), the worst corners, the residual vectors across the image
//! plane ([`camera_fits`], report.json `cameras`); `<name>.camera_info.yaml` at the estimated
//! intrinsics ([`camera_info_files`]); the frames a measurement exports as URDF links (a
//! camera's `<name>_optical_frame`, [`linked_frames`], [`add_frame_links`]).
//!
//! A camera's residuals are, per data row (one detected corner), `u_pred - u_meas` and
//! `v_pred - v_meas` times the measurement's weight, in row order; its report groups are its
//! images (stride 2), each answering `group_unit` `(weight, px)`. The corner ids and measured
//! pixels are read back from the measurement's data as the run read it.

use crate::frames::FrameEstimate;
use crate::model::ModelError;
use crate::run::{Outcome, RobotSource, Run};
use kincal_plugin_sdk::{FrameRole, Measurement, Unit};
use serde::Serialize;

/// Worst corners listed per camera in report.json.
pub const WORST_CORNERS: usize = 10;

/// The reprojection fit of one image (px).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ImageFit {
    /// The image label.
    pub image: String,
    /// Corners detected in it.
    pub corners: usize,
    /// RMS corner residual (the length of `(du, dv)`) at the estimate.
    pub rms: f64,
    /// Largest corner residual at the estimate.
    pub max: f64,
    /// RMS corner residual at the start of the solve.
    pub rms_before: f64,
}

/// One corner's reprojection residual at the estimate (px).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CornerResidual {
    /// The image label.
    pub image: String,
    /// Corner id (NaN-free; `null` when the data could not be read back).
    pub corner: Option<u32>,
    /// Data row within the measurement.
    pub row: usize,
    /// Where the row came from (`file:line`).
    pub origin: String,
    /// Measured pixel (null when the data could not be read back).
    pub uv: Option<[f64; 2]>,
    /// Predicted minus measured pixel.
    pub duv: [f64; 2],
    /// Its length.
    pub residual: f64,
}

/// The reprojection fit of one camera measurement (px).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CameraFit {
    /// Measurement name.
    pub measurement: String,
    /// `eye-in-hand` or `eye-to-hand`.
    pub mount: String,
    /// Image size `[width, height]` (px; 0 where the config does not say).
    pub image_size: [u32; 2],
    /// Images.
    pub images: usize,
    /// Corners (data rows).
    pub corners: usize,
    /// RMS corner residual over every corner at the estimate.
    pub rms: f64,
    /// Largest corner residual at the estimate.
    pub max: f64,
    /// RMS corner residual at the start of the solve.
    pub rms_before: f64,
    /// Per image, in data order.
    pub per_image: Vec<ImageFit>,
    /// The [`WORST_CORNERS`] largest corner residuals, largest first.
    pub worst: Vec<CornerResidual>,
    /// Every corner's residual (for the image-plane plot; not in report.json).
    #[serde(skip)]
    pub all: Vec<CornerResidual>,
    /// The file with the estimated intrinsics.
    pub camera_info: String,
}

/// Whether instance `k` of the run is a camera.
fn is_camera(run: &Run, k: usize) -> bool {
    run.problem.instances[k].type_name == "camera"
}

/// The config block of the run's measurement `name` and its index.
fn block_of<'a>(run: &'a Run, name: &str) -> Option<(usize, &'a serde_yaml::Mapping)> {
    (run.config.raw.measurements.iter().enumerate())
        .find(|(_, b)| b.get("name").and_then(|v| v.as_str()) == Some(name))
}

/// The image size a camera block states (`intrinsics: {width, height}` or the size in its
/// `intrinsics: {camera_info: file}`), `[0, 0]` where it states none.
fn image_size(run: &Run, block: &serde_yaml::Mapping) -> [u32; 2] {
    let Some(k) = block.get("intrinsics").and_then(|v| v.as_mapping()) else {
        return [0, 0];
    };
    let get = |key: &str| {
        k.get(key)
            .and_then(|v| v.as_u64())
            .and_then(|v| u32::try_from(v).ok())
    };
    if let (Some(w), Some(h)) = (get("width"), get("height")) {
        return [w, h];
    }
    (k.get("camera_info").and_then(|v| v.as_str()))
        .and_then(|p| kincal_camera::info::read(&run.config.resolve(std::path::Path::new(p))).ok())
        .map_or([0, 0], |i| [i.width, i.height])
}

/// The plain residuals of the run's problem at `x` (NaN where the evaluation fails).
fn residuals_at(run: &Run, x: &[f64]) -> Vec<f64> {
    let mut r = vec![0.0; run.problem.n_residuals];
    if run.problem.evaluate(x, &mut r, None).is_err() {
        r.fill(f64::NAN);
    }
    r
}

/// The corner ids and measured pixels of camera instance `k`, read back from its data (None
/// when they cannot be, or do not match the run's rows).
fn corner_data(run: &Run, k: usize) -> Option<(Vec<f64>, Vec<f64>, Vec<f64>)> {
    let inst = &run.problem.instances[k];
    let (i, _) = block_of(run, &inst.name)?;
    let t = crate::calibrate::measurement_table(&run.config, i, &run.problem.model).ok()?;
    let col = |n: &str| t.column(n).ok().map(<[f64]>::to_vec);
    let (c, u, v) = (col("corner")?, col("u")?, col("v")?);
    (c.len() == inst.q.len() && u.len() == c.len() && v.len() == c.len()).then_some((c, u, v))
}

/// The reprojection fit of every camera measurement of a solved run.
pub fn camera_fits(run: &Run, out: &Outcome) -> Vec<CameraFit> {
    let cams: Vec<usize> = (0..run.problem.instances.len())
        .filter(|&k| is_camera(run, k))
        .collect();
    if cams.is_empty() {
        return Vec::new();
    }
    let (r0, r1) = (residuals_at(run, &out.x0), residuals_at(run, &out.x));
    cams.into_iter()
        .map(|k| camera_fit(run, k, &r0, &r1))
        .collect()
}

/// [`camera_fits`] of instance `k` from the stacked residuals at the start and the estimate.
fn camera_fit(run: &Run, k: usize, r0: &[f64], r1: &[f64]) -> CameraFit {
    let inst = &run.problem.instances[k];
    let m: &dyn Measurement = inst.measurement.as_ref();
    let n = m.residual_count();
    let (a, b) = (&r0[inst.res_start..][..n], &r1[inst.res_start..][..n]);
    let data = corner_data(run, k);
    let block = block_of(run, &inst.name).map(|(_, b)| b);
    let mut per_image = Vec::new();
    let mut all = Vec::new();
    let (mut s0, mut s1, mut max) = (0.0, 0.0, 0.0f64);
    for (g, group) in m.groups().iter().enumerate() {
        let (w, unit) = m.group_unit(g);
        let w = if unit == Unit::Pixel && w > 0.0 {
            w
        } else {
            1.0
        };
        let range = group.residuals.clone();
        let pairs = |r: &[f64]| -> Vec<[f64; 2]> {
            (r.get(range.clone()).unwrap_or_default().chunks_exact(2))
                .map(|p| [p[0] / w, p[1] / w])
                .collect()
        };
        let (before, after) = (pairs(a), pairs(b));
        let len = |p: &[f64; 2]| p[0].hypot(p[1]);
        let (mut g0, mut g1, mut gmax) = (0.0, 0.0, 0.0f64);
        for (j, (p0, p1)) in before.iter().zip(&after).enumerate() {
            g0 += len(p0).powi(2);
            g1 += len(p1).powi(2);
            gmax = gmax.max(len(p1));
            let row = group.rows.get(j).copied().unwrap_or(usize::MAX);
            let at = |v: &Vec<f64>| v.get(row).copied();
            all.push(CornerResidual {
                image: group.name.clone(),
                corner: data.as_ref().and_then(|d| at(&d.0)).map(|c| c as u32),
                row,
                origin: inst
                    .origin
                    .get(row)
                    .map(|o| o.to_string())
                    .unwrap_or_default(),
                uv: data.as_ref().and_then(|d| Some([at(&d.1)?, at(&d.2)?])),
                duv: *p1,
                residual: len(p1),
            });
        }
        let c = after.len();
        s0 += g0;
        s1 += g1;
        max = max.max(gmax);
        per_image.push(ImageFit {
            image: group.name.clone(),
            corners: c,
            rms: (g1 / c.max(1) as f64).sqrt(),
            max: gmax,
            rms_before: (g0 / c.max(1) as f64).sqrt(),
        });
    }
    let corners = all.len();
    let mut worst = all.clone();
    worst.sort_by(|x, y| y.residual.total_cmp(&x.residual));
    worst.truncate(WORST_CORNERS);
    CameraFit {
        measurement: inst.name.clone(),
        mount: (block.and_then(|b| b.get("mount")).and_then(|v| v.as_str()))
            .unwrap_or("eye-in-hand")
            .to_string(),
        image_size: block.map_or([0, 0], |b| image_size(run, b)),
        images: per_image.len(),
        corners,
        rms: (s1 / corners.max(1) as f64).sqrt(),
        max,
        rms_before: (s0 / corners.max(1) as f64).sqrt(),
        per_image,
        worst,
        all,
        camera_info: camera_info_name(&inst.name),
    }
}

/// The file name of a camera's estimated intrinsics.
pub fn camera_info_name(measurement: &str) -> String {
    format!("{}.camera_info.yaml", file_safe(measurement))
}

/// A file-name-safe form of a measurement name (for the outputs named after one:
/// `<name>_frame.yaml`, `<name>.camera_info.yaml`, `residuals-<name>.svg`).
pub fn file_safe(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect();
    if s.is_empty() { "_".into() } else { s }
}

/// The value of the run's parameter `name` at `x` (None when the run has no such parameter).
fn param(run: &Run, x: &[f64], name: &str) -> Option<f64> {
    run.problem
        .params
        .index(name)
        .and_then(|i| x.get(i).copied())
}

/// `<name>.camera_info.yaml` of every camera of a solved run: the ROS camera_info YAML
/// (plumb_bob) of the estimated intrinsics and the image size of its config
/// ([`kincal_camera::info::to_yaml`]); (file name, text).
pub fn camera_info_files(run: &Run, out: &Outcome) -> Vec<(String, String)> {
    let mut files = Vec::new();
    for (k, inst) in run.problem.instances.iter().enumerate() {
        if !is_camera(run, k) {
            continue;
        }
        let mut a = [0.0; 9];
        let found =
            (kincal_camera::model::INTRINSICS.iter().zip(a.iter_mut())).all(
                |(n, slot)| match param(run, &out.x, &format!("{}.{n}", inst.name)) {
                    Some(v) => {
                        *slot = v;
                        true
                    }
                    None => false,
                },
            );
        if !found {
            continue;
        }
        let [w, h] = block_of(run, &inst.name).map_or([0, 0], |(_, b)| image_size(run, b));
        let k = kincal_camera::model::Intrinsics::from_array(&a, w, h);
        files.push((
            camera_info_name(&inst.name),
            kincal_camera::info::to_yaml(&k, &inst.name),
        ));
    }
    files
}

/// The link names of calibrated.urdf a frame hangs on: (base link, tip link).
pub fn export_links(run: &Run, out: &Outcome) -> (String, String) {
    let kin = &out.x[..run.problem.n_kin()];
    let model = &run.problem.model;
    match &run.robot {
        RobotSource::Urdf(src) => (src.chain.base_link.clone(), src.chain.tip_link.clone()),
        RobotSource::Dh(_) => {
            let chain = (model.calibrated_dh(kin))
                .map_or_else(|| model.calibrated_chain(kin), |d| d.to_chain());
            (
                "base_link".into(),
                crate::model::urdf::generated_tip_link(&chain),
            )
        }
    }
}

/// The frames of the run's measurements that are exported as URDF links
/// ([`kincal_plugin_sdk::OwnFrame::link`]: a camera's optical frame), at the estimate with
/// their standard deviations: `xyz`, `rpy` place the link in its `parent` (the tip link for a
/// frame in the tip frame, the base link for a frame in the base frame).
pub fn linked_frames(run: &Run, out: &Outcome) -> Vec<FrameEstimate> {
    let (base, tip) = export_links(run, out);
    let mut frames = Vec::new();
    for inst in &run.problem.instances {
        for f in inst.measurement.frames() {
            let Some(link) = f.link else {
                continue;
            };
            let parent = match f.role {
                FrameRole::InTip => tip.clone(),
                FrameRole::InBase => base.clone(),
                FrameRole::BaseInMeasuring => continue,
            };
            let idx: Vec<Option<usize>> = (["x", "y", "z", "roll", "pitch", "yaw"].iter())
                .map(|n| (run.problem.params).index(&format!("{}.{}{n}", inst.name, f.prefix)))
                .collect();
            let at = |v: &[f64], i: usize| idx[i].and_then(|j| v.get(j).copied());
            let (Some(v), s): (Option<Vec<f64>>, Vec<f64>) = (
                (0..6).map(|i| at(&out.x, i)).collect(),
                (0..6)
                    .map(|i| at(&out.std, i).unwrap_or(f64::NAN))
                    .collect(),
            ) else {
                continue;
            };
            frames.push(FrameEstimate {
                measurement: inst.name.clone(),
                xyz: [v[0], v[1], v[2]],
                rpy: [v[3], v[4], v[5]],
                std: [s[0], s[1], s[2], s[3], s[4], s[5]],
                link: Some(link),
                parent: Some(parent),
            });
        }
    }
    frames
}

/// The fixed joint of a linked frame: `<measurement>_joint` for the link
/// `<measurement>_optical_frame` (DESIGN), `<link>_joint` otherwise.
pub fn joint_name(f: &FrameEstimate) -> String {
    match f.link.as_deref() {
        Some(l) if l == format!("{}_optical_frame", f.measurement) => {
            format!("{}_joint", f.measurement)
        }
        Some(l) => format!("{l}_joint"),
        None => format!("{}_joint", f.measurement),
    }
}

/// `urdf` (calibrated.urdf's text) with a fixed joint and link for every frame of
/// [`linked_frames`].
pub fn add_frame_links(urdf: String, frames: &[FrameEstimate]) -> Result<String, Box<ModelError>> {
    let mut text = urdf;
    for f in frames {
        let (Some(link), Some(parent)) = (&f.link, &f.parent) else {
            continue;
        };
        text = crate::model::urdf::add_fixed_link(
            &text,
            "calibrated.urdf",
            parent,
            &joint_name(f),
            link,
            &f.isometry(),
        )
        .map_err(Box::new)?;
    }
    Ok(text)
}
