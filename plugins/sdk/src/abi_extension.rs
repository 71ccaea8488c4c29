//! The C ABI of model extensions (ABI 1.1, an addition: measurement plugins of 1.0 load
//! unchanged). A library exports [`EXTENSION_ENTRY_SYMBOL`] (`kincal_extension_entry_v1`),
//! returning a static [`ExtensionVTable`] that starts with the same [`AbiHeader`]; a library may
//! export it beside the measurement entry, or alone. Conventions as in [`crate::abi`]: plain C
//! types, config and robot description as JSON bytes, rows and outputs as pointers + lengths
//! (checked on both sides), plugin-allocated strings freed by `free_string`, every call inside
//! `catch_unwind`. [`export_plugin!`](crate::export_plugin)`(extension: Factory)` generates it.
#![allow(unsafe_code)]

use crate::abi::{AbiHeader, DecodeError, Handle, StrRef, slice, slice_mut, str_of};
use crate::abi_glue::{
    describe_json, destroy_impl, free_string_impl, guard, into_handle, json_or_empty, null_output,
    object, optional_mut, put_string,
};
use crate::extension::frames_len;
use crate::{
    ABI_MAJOR, ExtensionOutput, ExtensionRows, Inertial, JointType, LinkBody, ModelExtension,
    ModelExtensionFactory, ModelInfo, ParamSpec, PluginError,
};
use std::ffi::c_char;

/// Entry symbol of model extensions, ABI major 1.
pub const EXTENSION_ENTRY_SYMBOL: &str = "kincal_extension_entry_v1";
/// The ABI minor that introduced model extensions.
pub const EXTENSION_MINOR: u32 = 1;

/// Rows of a correction call (layouts of [`ExtensionRows`]).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct ExtensionRowsRef {
    /// Rows.
    pub rows: usize,
    /// Joints per row.
    pub n_joints: usize,
    /// `rows x n_joints` readings.
    pub q: *const f64,
    /// Length of `q`.
    pub q_len: usize,
    /// `rows` loads.
    pub load: *const f64,
    /// Length of `load`.
    pub load_len: usize,
    /// Frames (`rows x frames_len(n_joints)`) or null.
    pub frames: *const f64,
    /// Length of `frames` (0 when not passed).
    pub frames_len: usize,
    /// Current TCP (m, flange frame).
    pub tool: [f64; 3],
}

/// Output buffers of a correction call (zeroed by the host; a null Jacobian: not wanted).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct ExtensionOutputRef {
    /// `rows x n_joints` corrections.
    pub dq: *mut f64,
    /// Length of `dq`.
    pub dq_len: usize,
    /// `rows x n_joints x n_own`, or null.
    pub jac_own: *mut f64,
    /// Length of `jac_own`.
    pub jac_own_len: usize,
    /// `rows x n_joints x n_joints`, or null.
    pub jac_q: *mut f64,
    /// Length of `jac_q`.
    pub jac_q_len: usize,
}

/// The function table of a model-extension library (ABI 1.1).
#[repr(C)]
pub struct ExtensionVTable {
    /// Versions and size; checked by the host first.
    pub header: AbiHeader,
    /// Release a string this library allocated.
    pub free_string: unsafe extern "C" fn(s: *mut c_char),
    /// Factory description as JSON: `{"type_name", "version", "config_keys", "parameters"}`.
    pub describe: unsafe extern "C" fn(out: *mut *mut c_char, err: *mut *mut c_char) -> i32,
    /// Create an extension from its config block and the robot ([`model_info_json`]), both
    /// JSON bytes.
    pub create: unsafe extern "C" fn(
        config: *const u8,
        config_len: usize,
        model: *const u8,
        model_len: usize,
        out: *mut Handle,
        err: *mut *mut c_char,
    ) -> i32,
    /// Destroy an extension.
    pub destroy: unsafe extern "C" fn(m: Handle),
    /// `{"own_params": [...], "needs_frames", "has_jac_q"}`.
    pub info: unsafe extern "C" fn(m: Handle, out: *mut *mut c_char, err: *mut *mut c_char) -> i32,
    /// The load of a row into `*out` (`has_payload` 0: no payload column).
    pub load: unsafe extern "C" fn(
        m: Handle,
        measurement: StrRef,
        series: StrRef,
        payload: f64,
        has_payload: u32,
        out: *mut f64,
        err: *mut *mut c_char,
    ) -> i32,
    /// Corrections (and Jacobians where asked) into the caller's buffers.
    pub correct: unsafe extern "C" fn(
        m: Handle,
        rows: *const ExtensionRowsRef,
        own: *const f64,
        n_own: usize,
        out: *const ExtensionOutputRef,
        err: *mut *mut c_char,
    ) -> i32,
}

/// Size of the ABI 1.1 extension vtable: the smallest a host accepts.
pub const EXTENSION_VTABLE_SIZE_V1_1: u32 = std::mem::size_of::<ExtensionVTable>() as u32;

/// The robot description as JSON (what `create` receives).
pub fn model_info_json(m: &ModelInfo) -> serde_json::Value {
    serde_json::json!({
        "joint_names": m.joint_names,
        "joint_types": m.joint_types.iter().map(|t| match t {
            JointType::Revolute => "revolute",
            JointType::Prismatic => "prismatic",
        }).collect::<Vec<_>>(),
        "links": m.links.iter().map(|l| serde_json::json!({
            "name": l.name, "parent": l.parent, "origin": l.origin.to_vec(),
            "inertial": l.inertial.map(|i| serde_json::json!({"mass": i.mass, "com": i.com.to_vec()})),
        })).collect::<Vec<_>>(),
        "robot_file": m.robot_file,
        "base_dir": m.base_dir,
    })
}

/// Decode [`model_info_json`].
pub fn parse_model_info(v: &serde_json::Value) -> Result<ModelInfo, DecodeError> {
    let strs = |k: &str| -> Result<Vec<String>, DecodeError> {
        v.get(k)
            .and_then(|a| a.as_array())
            .ok_or_else(|| DecodeError::Missing {
                doc: "model",
                key: k.into(),
            })?
            .iter()
            .map(|x| {
                x.as_str()
                    .map(str::to_string)
                    .ok_or_else(|| DecodeError::NotAString { key: k.into() })
            })
            .collect()
    };
    let nums = |x: Option<&serde_json::Value>,
                n: usize,
                what: &'static str|
     -> Result<Vec<f64>, DecodeError> {
        let a: Vec<f64> = x
            .and_then(|a| a.as_array())
            .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
            .unwrap_or_default();
        if a.len() == n {
            Ok(a)
        } else {
            Err(DecodeError::Numbers { what, n })
        }
    };
    let joint_types = strs("joint_types")?
        .iter()
        .map(|t| match t.as_str() {
            "revolute" => Ok(JointType::Revolute),
            "prismatic" => Ok(JointType::Prismatic),
            o => Err(DecodeError::JointType { found: o.into() }),
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut links = Vec::new();
    for l in v
        .get("links")
        .and_then(|a| a.as_array())
        .into_iter()
        .flatten()
    {
        let name = l
            .get("name")
            .and_then(|x| x.as_str())
            .unwrap_or_default()
            .to_string();
        let mut origin = [0.0; 12];
        origin.copy_from_slice(&nums(l.get("origin"), 12, "link origin")?);
        let inertial = match l.get("inertial") {
            Some(i) if !i.is_null() => {
                let c = nums(i.get("com"), 3, "link com")?;
                Some(Inertial {
                    mass: i.get("mass").and_then(|m| m.as_f64()).unwrap_or(0.0),
                    com: [c[0], c[1], c[2]],
                })
            }
            _ => None,
        };
        links.push(LinkBody {
            name,
            parent: l.get("parent").and_then(|p| p.as_u64()).map(|p| p as usize),
            origin,
            inertial,
        });
    }
    let s = |k: &str| {
        v.get(k)
            .and_then(|x| x.as_str())
            .unwrap_or_default()
            .to_string()
    };
    Ok(ModelInfo {
        joint_names: strs("joint_names")?,
        joint_types,
        links,
        robot_file: s("robot_file"),
        base_dir: s("base_dir"),
    })
}

/// Metadata of an extension as the JSON of [`ExtensionVTable::info`].
pub fn extension_info_json(e: &dyn ModelExtension) -> serde_json::Value {
    // the own parameters in the measurement metadata's format
    struct P(Vec<ParamSpec>);
    impl crate::Measurement for P {
        fn gauge(&self) -> crate::Gauge {
            crate::Gauge::SIMILARITY
        }
        fn own_params(&self) -> Vec<ParamSpec> {
            self.0.clone()
        }
        fn residual_count(&self) -> usize {
            0
        }
        fn evaluate(
            &self,
            _: &crate::Poses<'_>,
            _: &[f64],
            _: crate::Output<'_>,
        ) -> Result<(), PluginError> {
            Ok(())
        }
    }
    let mut v = crate::abi::info_json(&P(e.own_params()));
    v["needs_frames"] = e.needs_frames().into();
    v["has_jac_q"] = e.has_jac_q().into();
    v
}

/// Metadata decoded by the host from [`extension_info_json`].
#[derive(Debug, Clone, PartialEq)]
pub struct ExtensionInfo {
    /// Own parameters.
    pub own_params: Vec<ParamSpec>,
    /// Whether frames are needed.
    pub needs_frames: bool,
    /// Whether `jac_q` is filled.
    pub has_jac_q: bool,
}

/// Decode [`extension_info_json`].
pub fn parse_extension_info(v: &serde_json::Value) -> Result<ExtensionInfo, DecodeError> {
    let info = crate::abi::parse_info(v)?;
    let flag = |k: &str| v.get(k).and_then(|x| x.as_bool()).unwrap_or(false);
    Ok(ExtensionInfo {
        own_params: info.own_params,
        needs_frames: flag("needs_frames"),
        has_jac_q: flag("has_jac_q"),
    })
}

// ---------------------------------------------------------------------------------------------
// Plugin side.

/// # Safety
/// `m` came from `create` of this library and is alive.
unsafe fn extension<'a>(m: Handle) -> Result<&'a dyn ModelExtension, PluginError> {
    // SAFETY: forwarded to the caller; `create` made the handle with `into_handle`.
    unsafe { object::<dyn ModelExtension>(m, "extension") }
}

fn json_of(bytes: &[u8], what: &str) -> Result<serde_json::Value, PluginError> {
    json_or_empty(bytes).map_err(|e| PluginError::Other(format!("{what}: not JSON: {e}")))
}

/// Plugin-side implementations of the extension vtable for factory `E`.
pub struct ExtensionExports<E>(std::marker::PhantomData<E>);

impl<E: ModelExtensionFactory + Default + 'static> ExtensionExports<E> {
    /// The vtable of `E`.
    pub const VTABLE: ExtensionVTable = ExtensionVTable {
        header: AbiHeader {
            abi_major: ABI_MAJOR,
            abi_minor: EXTENSION_MINOR,
            struct_size: EXTENSION_VTABLE_SIZE_V1_1,
        },
        free_string: free_string_impl,
        describe: Self::describe,
        create: Self::create,
        destroy: destroy_impl::<dyn ModelExtension>,
        info: info_impl,
        load: load_impl,
        correct: correct_impl,
    };

    unsafe extern "C" fn describe(out: *mut *mut c_char, err: *mut *mut c_char) -> i32 {
        // SAFETY: pointers writable per the ABI contract.
        unsafe {
            guard(err, || {
                let f = E::default();
                let d = describe_json(f.type_name(), f.version(), f.config_keys(), f.parameters());
                put_string(out, d);
                Ok(())
            })
        }
    }

    unsafe extern "C" fn create(
        config: *const u8,
        config_len: usize,
        model: *const u8,
        model_len: usize,
        out: *mut Handle,
        err: *mut *mut c_char,
    ) -> i32 {
        // SAFETY: buffers valid for the call per the ABI contract.
        unsafe {
            guard(err, || {
                if out.is_null() {
                    return Err(PluginError::Other("null output handle".into()));
                }
                let cfg = json_of(slice(config, config_len), "config block")?;
                let info = parse_model_info(&json_of(slice(model, model_len), "model")?)?;
                *out = into_handle(E::default().create(&cfg, &info)?);
                Ok(())
            })
        }
    }
}

unsafe extern "C" fn info_impl(m: Handle, out: *mut *mut c_char, err: *mut *mut c_char) -> i32 {
    // SAFETY: handle alive, pointers writable.
    unsafe {
        guard(err, || {
            let e = extension(m)?;
            put_string(out, extension_info_json(e).to_string());
            Ok(())
        })
    }
}

unsafe extern "C" fn load_impl(
    m: Handle,
    measurement: StrRef,
    series: StrRef,
    payload: f64,
    has_payload: u32,
    out: *mut f64,
    err: *mut *mut c_char,
) -> i32 {
    // SAFETY: handle alive, strings valid for the call, `out` writable.
    unsafe {
        guard(err, || {
            let e = extension(m)?;
            if out.is_null() {
                return Err(null_output());
            }
            let p = (has_payload != 0).then_some(payload);
            *out = e.load(&str_of(&measurement), &str_of(&series), p)?;
            Ok(())
        })
    }
}

unsafe extern "C" fn correct_impl(
    m: Handle,
    rows: *const ExtensionRowsRef,
    own: *const f64,
    n_own: usize,
    out: *const ExtensionOutputRef,
    err: *mut *mut c_char,
) -> i32 {
    // SAFETY: handle alive; buffers of the stated lengths, valid and exclusive for the call.
    unsafe {
        guard(err, || {
            let e = extension(m)?;
            if rows.is_null() || out.is_null() {
                return Err(PluginError::Other("null rows or output".into()));
            }
            let (r, o) = (&*rows, &*out);
            let (n, nj) = (r.rows, r.n_joints);
            let cells = n
                .checked_mul(nj)
                .ok_or(PluginError::Other("size overflow".into()))?;
            let sizes_ok = r.q_len == cells
                && r.load_len == n
                && (r.frames_len == 0 || Some(r.frames_len) == n.checked_mul(frames_len(nj)))
                && o.dq_len == cells
                && (o.jac_own.is_null() || Some(o.jac_own_len) == cells.checked_mul(n_own))
                && (o.jac_q.is_null() || Some(o.jac_q_len) == cells.checked_mul(nj));
            if !sizes_ok {
                return Err(PluginError::Other(format!(
                    "correct: buffer sizes do not match {n} rows of {nj} joints and {n_own} parameters"
                )));
            }
            let jac_own = optional_mut(o.jac_own, o.jac_own_len);
            let jac_q = optional_mut(o.jac_q, o.jac_q_len);
            e.correct(
                &ExtensionRows {
                    rows: n,
                    n_joints: nj,
                    q: slice(r.q, r.q_len),
                    load: slice(r.load, r.load_len),
                    frames: slice(r.frames, r.frames_len),
                    tool: r.tool,
                },
                slice(own, n_own),
                ExtensionOutput {
                    dq: slice_mut(o.dq, o.dq_len),
                    jac_own,
                    jac_q,
                },
            )
        })
    }
}
