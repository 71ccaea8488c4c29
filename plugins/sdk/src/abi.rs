//! The versioned C ABI between kincal and dynamic measurement plugins.
//!
//! A plugin is a `cdylib` that exports one symbol, [`ENTRY_SYMBOL`]
//! (`kincal_plugin_entry_v1`: the ABI major is part of the name), returning a pointer to a
//! static [`PluginVTable`]. The vtable starts with an [`AbiHeader`] (major, minor, struct size)
//! that the host checks before it touches anything else. Plugin authors never write this by
//! hand: they implement the same safe [`MeasurementFactory`] / [`Measurement`] traits the
//! built-ins implement and invoke [`export_plugin!`](crate::export_plugin).
//!
//! # What crosses the boundary
//! Only plain C types:
//! - the config block as UTF-8 JSON bytes (pointer + length);
//! - the data [`Table`] flattened to arrays ([`TableRef`]: string slices and `f64` columns);
//! - the modelled [`Poses`] as pointers + lengths ([`PosesRef`], zero-copy);
//! - outputs (residuals, Jacobians, starting values) in caller-provided buffers ([`OutputRef`]);
//! - metadata (factory description, gauge, counts, own parameters, residual groups) as UTF-8
//!   JSON text allocated by the plugin;
//! - errors as NUL-terminated strings allocated by the plugin.
//!
//! The plugin frees what it allocates: every string a plugin hands out is released by the host
//! through the vtable's `free_string`, and every measurement handle through `destroy`.
//!
//! # Status codes
//! Every function returns [`STATUS_OK`] or an error code ([`STATUS_CONFIG`], [`STATUS_DATA`],
//! [`STATUS_OTHER`], [`STATUS_PANIC`]) and then writes a message to `*err`. Every call on the
//! plugin side runs inside [`std::panic::catch_unwind`]: a panic becomes [`STATUS_PANIC`] with
//! the panic message, never an unwind across the boundary (which would abort the host).
//!
//! # Versioning
//! A new major renames the entry symbol, so an old host does not even find a new plugin (and
//! says which major the plugin was built for). Minor versions only append fields to the vtable;
//! `struct_size` tells the host which fields exist. ABI 1.2 appended the block functions
//! ([`PluginVTableBlocks`]: [`Measurement::blocks`] and [`Measurement::evaluate_block`]), so a
//! dynamic plugin is evaluated block by block like a built-in; a 1.0 or 1.1 plugin still loads
//! and is evaluated whole.
#![allow(unsafe_code)]

pub use crate::abi_base::{
    Handle, STATUS_CONFIG, STATUS_DATA, STATUS_OK, STATUS_OTHER, STATUS_PANIC, slice, slice_mut,
    status_of,
};
use crate::abi_glue::{
    describe_json, destroy_impl, free_string_impl, guard, into_handle, json_or_empty, null_output,
    object, optional_mut, put_string,
};
use crate::{
    ABI_MAJOR, ABI_MINOR, Block, Gauge, Measurement, MeasurementFactory, Output, ParamSpec,
    PluginError, Poses, ResidualGroup, Table, Unit,
};
use std::ffi::c_char;

/// Name of the entry symbol of ABI major 1 (what [`export_plugin!`](crate::export_plugin)
/// exports).
pub const ENTRY_SYMBOL: &str = "kincal_plugin_entry_v1";
/// Prefix of the entry symbol of every ABI major (`kincal_plugin_entry_v<major>`).
pub const ENTRY_SYMBOL_PREFIX: &str = "kincal_plugin_entry_v";
// The entry symbol carries the major: bumping ABI_MAJOR must rename it (and the macro).
const _: () = assert!(
    ABI_MAJOR == 1,
    "rename ENTRY_SYMBOL and export_plugin! with the major"
);

/// The header every vtable starts with.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AbiHeader {
    /// ABI major the plugin was built for (must equal the host's).
    pub abi_major: u32,
    /// ABI minor the plugin was built for (additions only).
    pub abi_minor: u32,
    /// `size_of::<PluginVTable>()` as the plugin knows it.
    pub struct_size: u32,
}

/// A borrowed UTF-8 string: pointer and length in bytes (not NUL-terminated).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct StrRef {
    /// First byte (may be dangling when `len == 0`).
    pub ptr: *const u8,
    /// Length in bytes.
    pub len: usize,
}

impl StrRef {
    /// Borrow a Rust string.
    pub fn new(s: &str) -> StrRef {
        StrRef {
            ptr: s.as_ptr(),
            len: s.len(),
        }
    }
}

/// The data [`Table`] of a measurement, flattened. Valid for the duration of the call only.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct TableRef {
    /// Number of rows.
    pub rows: usize,
    /// Row provenance strings, `n_origin` of them (`rows` or 0).
    pub origin: *const StrRef,
    /// Number of provenance strings.
    pub n_origin: usize,
    /// Series labels, `n_series` of them (`rows` or 0).
    pub series: *const StrRef,
    /// Number of series labels.
    pub n_series: usize,
    /// Column names, `n_columns` of them.
    pub column_names: *const StrRef,
    /// Column data, `n_columns` pointers to `rows` values each.
    pub column_data: *const *const f64,
    /// Number of numeric columns.
    pub n_columns: usize,
}

/// The modelled [`Poses`], borrowed. Layouts as in [`Poses`]: `position` is `rows x 3`,
/// `rotation` is `rows x 9` (column-major 3x3), `dpos`/`drot` are `rows x 3 x n_kin` or empty.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PosesRef {
    /// Number of rows.
    pub rows: usize,
    /// Number of kinematic parameters (columns of the pose Jacobians).
    pub n_kin: usize,
    /// Tool points, `3 * rows` values.
    pub position: *const f64,
    /// Tool orientations, `9 * rows` values.
    pub rotation: *const f64,
    /// Position Jacobians.
    pub dpos: *const f64,
    /// Length of `dpos` (0 when not requested).
    pub dpos_len: usize,
    /// Angular Jacobians.
    pub drot: *const f64,
    /// Length of `drot` (0 when not requested).
    pub drot_len: usize,
}

impl PosesRef {
    /// Borrow the SDK view.
    pub fn new(p: &Poses<'_>) -> PosesRef {
        PosesRef {
            rows: p.rows,
            n_kin: p.n_kin,
            position: p.position.as_ptr().cast(),
            rotation: p.rotation.as_ptr().cast(),
            dpos: p.dpos.as_ptr(),
            dpos_len: p.dpos.len(),
            drot: p.drot.as_ptr(),
            drot_len: p.drot.len(),
        }
    }
}

/// Caller-provided output buffers of `evaluate` (zeroed by the host). A null Jacobian
/// pointer means "not wanted".
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct OutputRef {
    /// Residuals, `n_residuals` values.
    pub residuals: *mut f64,
    /// Number of residuals.
    pub n_residuals: usize,
    /// `n_residuals x n_kin` row-major, or null.
    pub jac_kin: *mut f64,
    /// Length of `jac_kin`.
    pub jac_kin_len: usize,
    /// `n_residuals x n_own` row-major, or null.
    pub jac_own: *mut f64,
    /// Length of `jac_own`.
    pub jac_own_len: usize,
}

/// The function table a plugin exports (ABI 1.0). Every function writes an error message to
/// `*err` (plugin-allocated, release it with `free_string`) when it returns a non-zero status;
/// `*out` strings likewise belong to the plugin.
#[repr(C)]
pub struct PluginVTable {
    /// Versions and size; checked by the host first.
    pub header: AbiHeader,
    /// Release a string this plugin allocated (`*out` or `*err` of any call). Null is a no-op.
    pub free_string: unsafe extern "C" fn(s: *mut c_char),
    /// Factory description as JSON:
    /// `{"type_name", "version", "config_keys": [..], "parameters": [..], "sdk_version"}`.
    pub describe: unsafe extern "C" fn(out: *mut *mut c_char, err: *mut *mut c_char) -> i32,
    /// Create a measurement from its config block (JSON bytes) and data table.
    pub create: unsafe extern "C" fn(
        config: *const u8,
        config_len: usize,
        table: *const TableRef,
        out: *mut Handle,
        err: *mut *mut c_char,
    ) -> i32,
    /// Destroy a measurement (never fails; a panic inside is swallowed).
    pub destroy: unsafe extern "C" fn(m: Handle),
    /// Measurement metadata as JSON: `{"gauge": {"translation", "rotation", "scale"},
    /// "residual_count", "dof", "own_params": [{"name", "unit", "nominal", "bounds"}],
    /// "groups": [{"name", "rows", "start", "end", "stride"}]}`.
    pub info: unsafe extern "C" fn(m: Handle, out: *mut *mut c_char, err: *mut *mut c_char) -> i32,
    /// Closed-form starting values of the own parameters: `n` nominal values in, `n` out.
    pub initial_own: unsafe extern "C" fn(
        m: Handle,
        poses: *const PosesRef,
        nominal: *const f64,
        n: usize,
        out: *mut f64,
        err: *mut *mut c_char,
    ) -> i32,
    /// Closed-form TCP correction: writes 3 values to `out` and 1 (found) or 0 to `*found`.
    pub initial_tool: unsafe extern "C" fn(
        m: Handle,
        poses: *const PosesRef,
        out: *mut f64,
        found: *mut u32,
        err: *mut *mut c_char,
    ) -> i32,
    /// Check the data at the given poses.
    pub check:
        unsafe extern "C" fn(m: Handle, poses: *const PosesRef, err: *mut *mut c_char) -> i32,
    /// Residuals and Jacobians into the caller's buffers.
    pub evaluate: unsafe extern "C" fn(
        m: Handle,
        poses: *const PosesRef,
        own: *const f64,
        n_own: usize,
        out: *const OutputRef,
        err: *mut *mut c_char,
    ) -> i32,
    /// The measurement's criterion of `n` residuals into `*out`.
    pub criterion: unsafe extern "C" fn(
        m: Handle,
        residuals: *const f64,
        n: usize,
        out: *mut f64,
        err: *mut *mut c_char,
    ) -> i32,
}

/// Size of the ABI 1.0 vtable: the smallest `struct_size` a host of this major accepts.
pub const VTABLE_SIZE_V1_0: u32 = std::mem::size_of::<PluginVTable>() as u32;

/// The function table of ABI 1.2: the 1.0 table followed by the block functions. The entry
/// symbol still returns a `*const PluginVTable` (the first field, `repr(C)`: the same
/// address); a host reads the fields after `base` only when `base.header.struct_size` is at
/// least [`VTABLE_SIZE_V1_2`].
#[repr(C)]
pub struct PluginVTableBlocks {
    /// The ABI 1.0 functions.
    pub base: PluginVTable,
    /// The measurement's [`Measurement::blocks`]: writes the block count to `*n_blocks` and
    /// the total number of block rows to `*n_rows`; when `cap_blocks >= *n_blocks` and
    /// `cap_rows >= *n_rows` (and the pointers are non-null) also, per block `i`, the end of
    /// its rows in `rows` (`row_end[i]`, the rows of block `i` being
    /// `rows[row_end[i - 1]..row_end[i]]`) and the end of its residuals (`res_end[i]`; blocks
    /// are contiguous from residual 0). The host calls it with zero capacities first.
    #[allow(clippy::type_complexity)]
    pub blocks: unsafe extern "C" fn(
        m: Handle,
        cap_blocks: usize,
        row_end: *mut usize,
        res_end: *mut usize,
        cap_rows: usize,
        rows: *mut usize,
        n_blocks: *mut usize,
        n_rows: *mut usize,
        err: *mut *mut c_char,
    ) -> i32,
    /// [`Measurement::evaluate_block`]: block `block`'s residuals and Jacobians from the poses
    /// of its rows into the caller's buffers (sized for the block's residuals, zeroed).
    pub evaluate_block: unsafe extern "C" fn(
        m: Handle,
        block: usize,
        poses: *const PosesRef,
        own: *const f64,
        n_own: usize,
        out: *const OutputRef,
        err: *mut *mut c_char,
    ) -> i32,
}

/// Size of the ABI 1.2 vtable ([`PluginVTableBlocks`]).
pub const VTABLE_SIZE_V1_2: u32 = std::mem::size_of::<PluginVTableBlocks>() as u32;

/// Blocks from the arrays of [`PluginVTableBlocks::blocks`]; `None` when they are not
/// consistent (ends that decrease or pass the row list).
pub fn blocks_of(row_end: &[usize], res_end: &[usize], rows: &[usize]) -> Option<Vec<Block>> {
    let (mut r0, mut e0) = (0, 0);
    let mut out = Vec::with_capacity(row_end.len());
    for (&r1, &e1) in row_end.iter().zip(res_end) {
        if r1 < r0 || r1 > rows.len() || e1 < e0 {
            return None;
        }
        out.push(Block {
            rows: rows[r0..r1].to_vec(),
            residuals: e0..e1,
        });
        (r0, e0) = (r1, e1);
    }
    (row_end.len() == res_end.len() && r0 == rows.len()).then_some(out)
}

// ---------------------------------------------------------------------------------------------
// Shared helpers (host and plugin side).

/// A string from a [`StrRef`] (invalid UTF-8 is replaced).
///
/// # Safety
/// As [`slice()`] for the bytes of `s`.
pub unsafe fn str_of(s: &StrRef) -> String {
    // SAFETY: forwarded to the caller.
    String::from_utf8_lossy(unsafe { slice(s.ptr, s.len) }).into_owned()
}

/// The plugin error of a non-panic status code and message.
pub fn error_of(status: i32, message: String) -> PluginError {
    match status {
        STATUS_CONFIG => PluginError::Config(message),
        STATUS_DATA => PluginError::Data(message),
        _ => PluginError::Other(message),
    }
}

/// The symbol of a unit as written in the metadata JSON, and back.
pub fn unit_from_symbol(s: &str) -> Option<Unit> {
    [
        Unit::Metre,
        Unit::Radian,
        Unit::RadianPerNewtonMetre,
        Unit::One,
        Unit::Pixel,
    ]
    .into_iter()
    .find(|u| u.symbol() == s)
}

fn finite_or_null(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

/// Metadata of a measurement as the JSON of [`PluginVTable::info`].
pub fn info_json(m: &dyn Measurement) -> serde_json::Value {
    let g = m.gauge();
    serde_json::json!({
        "gauge": {"translation": g.translation, "rotation": g.rotation, "scale": g.scale},
        "residual_count": m.residual_count(),
        "dof": m.dof(),
        "own_params": m.own_params().iter().map(|p| serde_json::json!({
            "name": p.name,
            "unit": p.unit.symbol(),
            "nominal": p.nominal,
            // +-inf travel as null
            "bounds": p.bounds.map(|(lo, hi)| vec![finite_or_null(lo), finite_or_null(hi)]),
        })).collect::<Vec<_>>(),
        "groups": m.groups().iter().map(|g| serde_json::json!({
            "name": g.name, "rows": g.rows, "start": g.residuals.start,
            "end": g.residuals.end, "stride": g.stride,
        })).collect::<Vec<_>>(),
    })
}

/// Metadata decoded by the host from [`info_json`].
#[derive(Debug, Clone, PartialEq)]
pub struct Info {
    /// Gauge.
    pub gauge: Gauge,
    /// Residual count.
    pub residual_count: usize,
    /// Degrees of freedom.
    pub dof: usize,
    /// Own parameters.
    pub own_params: Vec<ParamSpec>,
    /// Residual groups.
    pub groups: Vec<ResidualGroup>,
}

/// What is wrong in the metadata JSON a plugin returned (decoded by [`parse_info`],
/// [`crate::abi_extension::parse_model_info`] and
/// [`crate::abi_extension::parse_extension_info`]); each names the field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// A required field is absent (`doc` is `info` or `model`).
    #[error("{doc}: `{key}` is missing")]
    Missing {
        /// Which document: `info` or `model`.
        doc: &'static str,
        /// The field.
        key: String,
    },
    /// A count (`residual_count`, `dof`, a group's `start`, `end`, `stride`) is absent or not
    /// a non-negative integer.
    #[error("info: `{key}` is missing or not a count")]
    NotACount {
        /// The field.
        key: String,
    },
    /// An own parameter has no `name`.
    #[error("info: own parameter without a `name`")]
    UnnamedParam,
    /// An own parameter's `unit` is not a known symbol.
    #[error("info: own parameter `{name}` has an unknown unit")]
    ParamUnit {
        /// The parameter.
        name: String,
    },
    /// An own parameter's `nominal` is not a number.
    #[error("info: own parameter `{name}` has no finite nominal")]
    ParamNominal {
        /// The parameter.
        name: String,
    },
    /// An own parameter's `bounds` are not 2 values.
    #[error("info: own parameter `{name}`: bounds need 2 values")]
    ParamBounds {
        /// The parameter.
        name: String,
    },
    /// An entry of a list of names in the robot description is not a string.
    #[error("model: `{key}`")]
    NotAString {
        /// The list.
        key: String,
    },
    /// A numeric array of the robot description has the wrong length.
    #[error("model: {what} needs {n} numbers")]
    Numbers {
        /// What the array is (`link origin`, `link com`).
        what: &'static str,
        /// The length it needs.
        n: usize,
    },
    /// A joint type other than `revolute` or `prismatic`.
    #[error("model: unknown joint type `{found}`")]
    JointType {
        /// The type found.
        found: String,
    },
}

impl From<DecodeError> for PluginError {
    fn from(e: DecodeError) -> PluginError {
        PluginError::Other(e.to_string())
    }
}

/// Decode [`info_json`]; the error says which field is wrong.
pub fn parse_info(v: &serde_json::Value) -> Result<Info, DecodeError> {
    let usize_of = |v: &serde_json::Value, k: &str| -> Result<usize, DecodeError> {
        v.get(k)
            .and_then(|x| x.as_u64())
            .map(|x| x as usize)
            .ok_or_else(|| DecodeError::NotACount { key: k.into() })
    };
    let missing = |key: &str| DecodeError::Missing {
        doc: "info",
        key: key.into(),
    };
    let g = v.get("gauge").ok_or_else(|| missing("gauge"))?;
    let flag = |k: &str| g.get(k).and_then(|x| x.as_bool()).unwrap_or(false);
    let gauge = Gauge {
        translation: flag("translation"),
        rotation: flag("rotation"),
        scale: flag("scale"),
    };
    let mut own_params = Vec::new();
    for p in v
        .get("own_params")
        .and_then(|x| x.as_array())
        .ok_or_else(|| missing("own_params"))?
    {
        own_params.push(parse_param(p)?);
    }
    let mut groups = Vec::new();
    for g in v
        .get("groups")
        .and_then(|x| x.as_array())
        .ok_or_else(|| missing("groups"))?
    {
        groups.push(ResidualGroup {
            name: g
                .get("name")
                .and_then(|x| x.as_str())
                .unwrap_or_default()
                .to_string(),
            rows: g
                .get("rows")
                .and_then(|x| x.as_array())
                .map(|r| {
                    r.iter()
                        .filter_map(|x| x.as_u64())
                        .map(|x| x as usize)
                        .collect()
                })
                .unwrap_or_default(),
            residuals: usize_of(g, "start")?..usize_of(g, "end")?,
            stride: usize_of(g, "stride")?,
        });
    }
    Ok(Info {
        gauge,
        residual_count: usize_of(v, "residual_count")?,
        dof: usize_of(v, "dof")?,
        own_params,
        groups,
    })
}

/// One entry of `own_params` in [`info_json`].
fn parse_param(p: &serde_json::Value) -> Result<ParamSpec, DecodeError> {
    let name = p
        .get("name")
        .and_then(|x| x.as_str())
        .ok_or(DecodeError::UnnamedParam)?
        .to_string();
    let Some(unit) = (p.get("unit").and_then(|x| x.as_str())).and_then(unit_from_symbol) else {
        return Err(DecodeError::ParamUnit { name });
    };
    let Some(nominal) = p.get("nominal").and_then(|x| x.as_f64()) else {
        return Err(DecodeError::ParamNominal { name });
    };
    let bounds = match p.get("bounds").and_then(|b| b.as_array()) {
        None => None,
        Some(b) if b.len() == 2 => Some((
            b[0].as_f64().unwrap_or(f64::NEG_INFINITY),
            b[1].as_f64().unwrap_or(f64::INFINITY),
        )),
        Some(_) => return Err(DecodeError::ParamBounds { name }),
    };
    Ok(ParamSpec {
        name,
        unit,
        nominal,
        bounds,
    })
}

// ---------------------------------------------------------------------------------------------
// Plugin side: the generic implementations behind `export_plugin!` (the glue shared with
// model extensions is `crate::abi_glue`).

/// The measurement behind a handle.
///
/// # Safety
/// `m` was returned by `create` of this plugin and not destroyed yet.
unsafe fn measurement<'a>(m: Handle) -> Result<&'a dyn Measurement, PluginError> {
    // SAFETY: forwarded to the caller; `create` made the handle with `into_handle`.
    unsafe { object::<dyn Measurement>(m, "measurement") }
}

/// The SDK view of borrowed poses; checks the lengths against `rows` and `n_kin`.
///
/// # Safety
/// `p` is null or points to a valid [`PosesRef`] whose buffers have the lengths it states.
unsafe fn poses_of<'a>(p: *const PosesRef) -> Result<Poses<'a>, PluginError> {
    if p.is_null() {
        return Err(PluginError::Other("null poses".into()));
    }
    // SAFETY: non-null and valid per contract.
    let p = unsafe { &*p };
    let jac_len = p.rows * 3 * p.n_kin;
    if (p.dpos_len != 0 && p.dpos_len != jac_len) || (p.drot_len != 0 && p.drot_len != jac_len) {
        return Err(PluginError::Other(format!(
            "pose Jacobians of {} / {} values, expected {jac_len}",
            p.dpos_len, p.drot_len
        )));
    }
    // SAFETY: the host passes `rows` points and rotations; `[f64; N]` has the alignment of
    // `f64` and no padding, so the flat arrays reinterpret exactly.
    let (position, rotation) = unsafe {
        (
            slice(p.position.cast::<[f64; 3]>(), p.rows),
            slice(p.rotation.cast::<[f64; 9]>(), p.rows),
        )
    };
    Ok(Poses {
        rows: p.rows,
        n_kin: p.n_kin,
        position,
        rotation,
        // SAFETY: lengths checked above; valid per contract.
        dpos: unsafe { slice(p.dpos, p.dpos_len) },
        // SAFETY: as above.
        drot: unsafe { slice(p.drot, p.drot_len) },
    })
}

/// An owned [`Table`] from its flattened form.
///
/// # Safety
/// `t` points to a valid [`TableRef`] whose arrays have the lengths it states.
unsafe fn table_of(t: *const TableRef) -> Result<Table, PluginError> {
    if t.is_null() {
        return Err(PluginError::Other("null table".into()));
    }
    // SAFETY: non-null and valid per contract.
    let t = unsafe { &*t };
    // SAFETY: lengths as stated by the host, valid for the call.
    let (origin, series, names, data) = unsafe {
        (
            slice(t.origin, t.n_origin),
            slice(t.series, t.n_series),
            slice(t.column_names, t.n_columns),
            slice(t.column_data, t.n_columns),
        )
    };
    let mut table = Table {
        rows: t.rows,
        // SAFETY: each StrRef points to valid bytes for the call.
        origin: origin.iter().map(|s| unsafe { str_of(s) }).collect(),
        // SAFETY: as above.
        series: series.iter().map(|s| unsafe { str_of(s) }).collect(),
        columns: Default::default(),
        labels: Default::default(),
    };
    for (n, &d) in names.iter().zip(data) {
        // SAFETY: every column has `rows` values, valid for the call.
        let name = unsafe { str_of(n) };
        // SAFETY: as above.
        let values = unsafe { slice(d, t.rows) }.to_vec();
        table.columns.insert(name, values);
    }
    Ok(table)
}

/// Plugin-side implementations of the vtable for factory `F` (used by
/// [`export_plugin!`](crate::export_plugin); not meant to be called directly).
pub struct Exports<F>(std::marker::PhantomData<F>);

impl<F: MeasurementFactory + Default + 'static> Exports<F> {
    /// The vtable of `F` (ABI 1.2: the 1.0 functions and the block functions).
    pub const VTABLE: PluginVTableBlocks = PluginVTableBlocks {
        base: PluginVTable {
            header: AbiHeader {
                abi_major: ABI_MAJOR,
                abi_minor: ABI_MINOR,
                struct_size: VTABLE_SIZE_V1_2,
            },
            free_string: free_string_impl,
            describe: Self::describe,
            create: Self::create,
            destroy: destroy_impl::<dyn Measurement>,
            info: info_impl,
            initial_own: initial_own_impl,
            initial_tool: initial_tool_impl,
            check: check_impl,
            evaluate: evaluate_impl,
            criterion: criterion_impl,
        },
        blocks: blocks_impl,
        evaluate_block: evaluate_block_impl,
    };

    unsafe extern "C" fn describe(out: *mut *mut c_char, err: *mut *mut c_char) -> i32 {
        // SAFETY: `err` and `out` are valid for writes per the ABI contract.
        unsafe {
            guard(err, || {
                let f = F::default();
                let d = describe_json(f.type_name(), f.version(), f.config_keys(), f.parameters());
                put_string(out, d);
                Ok(())
            })
        }
    }

    unsafe extern "C" fn create(
        config: *const u8,
        config_len: usize,
        table: *const TableRef,
        out: *mut Handle,
        err: *mut *mut c_char,
    ) -> i32 {
        // SAFETY: pointers valid for the call per the ABI contract.
        unsafe {
            guard(err, || {
                if out.is_null() {
                    return Err(PluginError::Other("null output handle".into()));
                }
                let cfg = json_or_empty(slice(config, config_len)).map_err(|e| {
                    PluginError::Other(format!("config block is not valid JSON: {e}"))
                })?;
                let table = table_of(table)?;
                *out = into_handle(F::default().create(&cfg, &table)?);
                Ok(())
            })
        }
    }
}

unsafe extern "C" fn info_impl(m: Handle, out: *mut *mut c_char, err: *mut *mut c_char) -> i32 {
    // SAFETY: handle alive and pointers writable per the ABI contract.
    unsafe {
        guard(err, || {
            let m = measurement(m)?;
            put_string(out, info_json(m).to_string());
            Ok(())
        })
    }
}

unsafe extern "C" fn initial_own_impl(
    m: Handle,
    poses: *const PosesRef,
    nominal: *const f64,
    n: usize,
    out: *mut f64,
    err: *mut *mut c_char,
) -> i32 {
    // SAFETY: handle alive, `nominal` and `out` hold `n` values per the ABI contract.
    unsafe {
        guard(err, || {
            let m = measurement(m)?;
            let poses = poses_of(poses)?;
            let v = m.initial_own(&poses, slice(nominal, n))?;
            if v.len() != n {
                return Err(PluginError::Other(format!(
                    "initial_own returned {} values for {n} parameters",
                    v.len()
                )));
            }
            slice_mut(out, n).copy_from_slice(&v);
            Ok(())
        })
    }
}

unsafe extern "C" fn initial_tool_impl(
    m: Handle,
    poses: *const PosesRef,
    out: *mut f64,
    found: *mut u32,
    err: *mut *mut c_char,
) -> i32 {
    // SAFETY: handle alive, `out` holds 3 values and `found` is writable per the ABI contract.
    unsafe {
        guard(err, || {
            let m = measurement(m)?;
            if out.is_null() || found.is_null() {
                return Err(null_output());
            }
            match m.initial_tool(&poses_of(poses)?)? {
                Some(d) => {
                    slice_mut(out, 3).copy_from_slice(&d);
                    *found = 1;
                }
                None => *found = 0,
            }
            Ok(())
        })
    }
}

unsafe extern "C" fn check_impl(m: Handle, poses: *const PosesRef, err: *mut *mut c_char) -> i32 {
    // SAFETY: handle alive and poses valid per the ABI contract.
    unsafe {
        guard(err, || {
            let m = measurement(m)?;
            m.check(&poses_of(poses)?)
        })
    }
}

unsafe extern "C" fn evaluate_impl(
    m: Handle,
    poses: *const PosesRef,
    own: *const f64,
    n_own: usize,
    out: *const OutputRef,
    err: *mut *mut c_char,
) -> i32 {
    // SAFETY: handle alive; poses, own and the output buffers valid per the ABI contract.
    unsafe {
        guard(err, || {
            let m = measurement(m)?;
            let poses = poses_of(poses)?;
            if out.is_null() {
                return Err(null_output());
            }
            let o = &*out;
            if o.n_residuals != m.residual_count() {
                return Err(PluginError::Other(format!(
                    "{} residual slots for {} residuals",
                    o.n_residuals,
                    m.residual_count()
                )));
            }
            let jac_kin = optional_mut(o.jac_kin, o.jac_kin_len);
            let jac_own = optional_mut(o.jac_own, o.jac_own_len);
            m.evaluate(
                &poses,
                slice(own, n_own),
                Output {
                    residuals: slice_mut(o.residuals, o.n_residuals),
                    jac_kin,
                    jac_own,
                },
            )
        })
    }
}

#[allow(clippy::too_many_arguments)]
unsafe extern "C" fn blocks_impl(
    m: Handle,
    cap_blocks: usize,
    row_end: *mut usize,
    res_end: *mut usize,
    cap_rows: usize,
    rows: *mut usize,
    n_blocks: *mut usize,
    n_rows: *mut usize,
    err: *mut *mut c_char,
) -> i32 {
    // SAFETY: handle alive; the arrays hold their capacities and the counts are writable per
    // the ABI contract.
    unsafe {
        guard(err, || {
            let m = measurement(m)?;
            if n_blocks.is_null() || n_rows.is_null() {
                return Err(null_output());
            }
            let blocks = m.blocks();
            let total: usize = blocks.iter().map(|b| b.rows.len()).sum();
            *n_blocks = blocks.len();
            *n_rows = total;
            if cap_blocks < blocks.len()
                || cap_rows < total
                || (!blocks.is_empty() && (row_end.is_null() || res_end.is_null()))
                || (total > 0 && rows.is_null())
            {
                return Ok(());
            }
            let (re, ee) = (
                slice_mut(row_end, blocks.len()),
                slice_mut(res_end, blocks.len()),
            );
            let rs = slice_mut(rows, total);
            let mut at = 0;
            for (i, b) in blocks.iter().enumerate() {
                rs[at..at + b.rows.len()].copy_from_slice(&b.rows);
                at += b.rows.len();
                re[i] = at;
                ee[i] = b.residuals.end;
            }
            Ok(())
        })
    }
}

unsafe extern "C" fn evaluate_block_impl(
    m: Handle,
    block: usize,
    poses: *const PosesRef,
    own: *const f64,
    n_own: usize,
    out: *const OutputRef,
    err: *mut *mut c_char,
) -> i32 {
    // SAFETY: handle alive; poses, own and the output buffers valid per the ABI contract
    // (the host sizes the outputs for the block; writes are bounds-checked slices).
    unsafe {
        guard(err, || {
            let m = measurement(m)?;
            let poses = poses_of(poses)?;
            if out.is_null() {
                return Err(null_output());
            }
            let o = &*out;
            let jac_kin = optional_mut(o.jac_kin, o.jac_kin_len);
            let jac_own = optional_mut(o.jac_own, o.jac_own_len);
            m.evaluate_block(
                block,
                &poses,
                slice(own, n_own),
                Output {
                    residuals: slice_mut(o.residuals, o.n_residuals),
                    jac_kin,
                    jac_own,
                },
            )
        })
    }
}

unsafe extern "C" fn criterion_impl(
    m: Handle,
    residuals: *const f64,
    n: usize,
    out: *mut f64,
    err: *mut *mut c_char,
) -> i32 {
    // SAFETY: handle alive, `residuals` holds `n` values, `out` writable per the contract.
    unsafe {
        guard(err, || {
            let m = measurement(m)?;
            if out.is_null() {
                return Err(null_output());
            }
            *out = m.criterion(slice(residuals, n));
            Ok(())
        })
    }
}
