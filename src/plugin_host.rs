//! Dynamic measurement plugins: loading `cdylib`s through the versioned C ABI of
//! [`kincal_plugin_sdk::abi`] and serving them as ordinary [`MeasurementFactory`] /
//! [`Measurement`] objects, so `calibrate::prepare` treats them exactly like the built-ins.
//!
//! Where plugins come from: the config's `plugins: [path, ...]` (relative to the config file)
//! and every `*.so` / `*.dylib` / `*.dll` in the directories of `KINCAL_PLUGIN_PATH`
//! (separated like `PATH`: `:` on Unix, `;` on Windows).
//!
//! Loading checks, in order: the library opens; it exports `kincal_plugin_entry_v1` (if not,
//! whether it exports the entry of another major, to say so); the entry returns a non-null
//! vtable whose header has ABI major 1 and a `struct_size` at least that of ABI 1.0. Every
//! failure, and every panic inside a plugin call (caught on the plugin side), is an error that
//! names the library path; the host carries on.
//!
//! All `unsafe` of the host side is in this module.
#![allow(unsafe_code)]

use kincal_plugin_sdk::abi::{
    self, ENTRY_SYMBOL, ENTRY_SYMBOL_PREFIX, Handle, OutputRef, PluginVTable, PosesRef, STATUS_OK,
    STATUS_PANIC, StrRef, TableRef, VTABLE_SIZE_V1_0,
};
use kincal_plugin_sdk::{
    ABI_MAJOR, Gauge, Measurement, MeasurementFactory, Output, ParamSpec, PluginError, Poses,
    ResidualGroup, Table,
};
use std::ffi::{CStr, c_char};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Environment variable with plugin directories.
pub const PLUGIN_PATH_ENV: &str = "KINCAL_PLUGIN_PATH";

/// Errors of loading a plugin library; each names the library.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HostError {
    /// The file cannot be opened as a shared library.
    #[error("plugin {path}: cannot load the library: {message}")]
    Load {
        /// Library path.
        path: String,
        /// Loader message.
        message: String,
    },
    /// No entry symbol of this ABI major (and none of another).
    #[error(
        "plugin {path}: not a kincal plugin: it does not export `{ENTRY_SYMBOL}` (build it with `kincal_plugin_sdk::export_plugin!`)"
    )]
    NoEntry {
        /// Library path.
        path: String,
    },
    /// The plugin was built for another ABI major.
    #[error(
        "plugin {path}: built for plugin ABI major {found}, this kincal speaks ABI major {ABI_MAJOR}: rebuild the plugin against kincal-plugin-sdk {ABI_MAJOR}.x"
    )]
    WrongMajor {
        /// Library path.
        path: String,
        /// The plugin's major.
        found: u32,
    },
    /// The vtable is smaller than ABI 1.0's (a corrupt or foreign plugin).
    #[error(
        "plugin {path}: its function table has {found} bytes, ABI {ABI_MAJOR}.0 needs at least {VTABLE_SIZE_V1_0}"
    )]
    WrongSize {
        /// Library path.
        path: String,
        /// The plugin's struct size.
        found: u32,
    },
    /// The entry returned null, the description is malformed, or describing panicked.
    #[error("plugin {path}: {message}")]
    Invalid {
        /// Library path.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// Two libraries (or a library and a built-in) provide the same measurement type.
    #[error("plugin {path}: measurement type `{type_name}` is already provided by {other}")]
    Duplicate {
        /// Library path.
        path: String,
        /// The type.
        type_name: String,
        /// Who provides it already (`built-in` or a path).
        other: String,
    },
}

/// A loaded library and its vtable (kept alive by every factory and measurement made from it).
struct Library {
    vt: *const PluginVTable,
    path: PathBuf,
    // Dropped last (after every user of `vt`, which hold this `Arc`).
    _lib: libloading::Library,
}

// SAFETY: the vtable is a `static` of the plugin (immutable function pointers and integers);
// the plugin's functions are safe to call from any thread because they only touch their
// arguments and `Send + Sync` measurement objects (the SDK traits require it).
unsafe impl Send for Library {}
// SAFETY: as above; nothing in `Library` is mutated after loading.
unsafe impl Sync for Library {}

impl Library {
    fn vt(&self) -> &PluginVTable {
        // SAFETY: checked non-null, of this major and of sufficient size at load; it points
        // into the library, which lives as long as `self`.
        unsafe { &*self.vt }
    }

    fn name(&self) -> String {
        self.path.display().to_string()
    }

    /// Take a plugin-allocated string and release it through the plugin.
    fn take_string(&self, s: *mut c_char) -> String {
        if s.is_null() {
            return String::new();
        }
        // SAFETY: a non-null string returned by this plugin is NUL-terminated (CString).
        let text = unsafe { CStr::from_ptr(s) }.to_string_lossy().into_owned();
        // SAFETY: the plugin allocated it; it is released exactly once, here.
        unsafe { (self.vt().free_string)(s) };
        text
    }

    /// Turn a status and error string into a result; panics name the library and the call.
    fn result(&self, call: &str, status: i32, err: *mut c_char) -> Result<(), PluginError> {
        let msg = self.take_string(err);
        match status {
            STATUS_OK => Ok(()),
            STATUS_PANIC => Err(PluginError::Other(format!(
                "plugin {} panicked in `{call}`: {msg}",
                self.name()
            ))),
            s => Err(abi::error_of(s, msg)),
        }
    }
}

/// A measurement factory served by a dynamic plugin.
pub struct DynamicFactory {
    lib: Arc<Library>,
    type_name: String,
    version: String,
    // Leaked once per loaded library: the trait hands out `&[&str]`.
    config_keys: &'static [&'static str],
    parameters: &'static [&'static str],
}

impl std::fmt::Debug for DynamicFactory {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DynamicFactory")
            .field("type_name", &self.type_name)
            .field("path", &self.lib.path)
            .finish()
    }
}

fn leak_strs(v: &serde_json::Value) -> &'static [&'static str] {
    let list: Vec<&'static str> = v
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|x| x.as_str())
                .map(|s| &*Box::leak(s.to_string().into_boxed_str()))
                .collect()
        })
        .unwrap_or_default();
    Box::leak(list.into_boxed_slice())
}

impl DynamicFactory {
    /// The library this factory comes from.
    pub fn path(&self) -> &Path {
        &self.lib.path
    }
}

/// Load one plugin library.
pub fn load(path: &Path) -> Result<DynamicFactory, HostError> {
    let name = path.display().to_string();
    // SAFETY: loading a library runs its initialisers; the user named this file as a kincal
    // plugin (config or plugin directory), which is the trust decision of any plugin system.
    let lib = unsafe { libloading::Library::new(path) }.map_err(|e| HostError::Load {
        path: name.clone(),
        message: e.to_string(),
    })?;
    type Entry = unsafe extern "C" fn() -> *const PluginVTable;
    // SAFETY: the symbol, if present, is the entry of ABI 1 with exactly this signature.
    let entry: Option<Entry> = unsafe { lib.get::<Entry>(ENTRY_SYMBOL.as_bytes()) }
        .ok()
        .map(|s| *s);
    let Some(entry) = entry else {
        for major in (0..=16u32).filter(|m| *m != ABI_MAJOR) {
            let sym = format!("{ENTRY_SYMBOL_PREFIX}{major}");
            // SAFETY: only the presence of the symbol is checked; it is never called.
            if unsafe { lib.get::<*const ()>(sym.as_bytes()) }.is_ok() {
                return Err(HostError::WrongMajor {
                    path: name,
                    found: major,
                });
            }
        }
        return Err(HostError::NoEntry { path: name });
    };
    // SAFETY: the entry of ABI 1 takes nothing and returns a pointer to a static vtable.
    let vt = unsafe { entry() };
    // SAFETY: non-null pointers from the entry point to a vtable that starts with the header.
    unsafe { check_header(vt, &name)? };
    let lib = Arc::new(Library {
        vt,
        path: path.to_path_buf(),
        _lib: lib,
    });
    let mut out: *mut c_char = std::ptr::null_mut();
    let mut err: *mut c_char = std::ptr::null_mut();
    // SAFETY: header checked: the vtable has every ABI 1.0 function; out-pointers are valid.
    let status = unsafe { (lib.vt().describe)(&mut out, &mut err) };
    let text = lib.take_string(out);
    lib.result("describe", status, err)
        .map_err(|e| HostError::Invalid {
            path: name.clone(),
            message: format!("describe failed: {e}"),
        })?;
    let desc: serde_json::Value = serde_json::from_str(&text).map_err(|e| HostError::Invalid {
        path: name.clone(),
        message: format!("malformed description: {e}"),
    })?;
    let field = |k: &str| {
        desc.get(k)
            .and_then(|v| v.as_str())
            .map(str::to_string)
            .ok_or_else(|| HostError::Invalid {
                path: name.clone(),
                message: format!("description without `{k}`"),
            })
    };
    let type_name = field("type_name")?;
    if type_name.is_empty() {
        return Err(HostError::Invalid {
            path: name,
            message: "empty measurement type name".into(),
        });
    }
    Ok(DynamicFactory {
        type_name,
        version: field("version")?,
        config_keys: leak_strs(&desc["config_keys"]),
        parameters: leak_strs(&desc["parameters"]),
        lib,
    })
}

/// Check the header of a vtable pointer returned by an entry point.
///
/// # Safety
/// `vt` is null or points to at least an [`abi::AbiHeader`] (and to `struct_size` bytes).
unsafe fn check_header(vt: *const PluginVTable, name: &str) -> Result<(), HostError> {
    if vt.is_null() {
        return Err(HostError::Invalid {
            path: name.into(),
            message: "the entry point returned a null function table".into(),
        });
    }
    // SAFETY: the header is the first field of every major's vtable (repr(C)).
    let h = unsafe { &*vt.cast::<abi::AbiHeader>() };
    if h.abi_major != ABI_MAJOR {
        return Err(HostError::WrongMajor {
            path: name.into(),
            found: h.abi_major,
        });
    }
    if h.struct_size < VTABLE_SIZE_V1_0 {
        return Err(HostError::WrongSize {
            path: name.into(),
            found: h.struct_size,
        });
    }
    Ok(())
}

/// The shared libraries in the directories of `KINCAL_PLUGIN_PATH` (`*.so`, `*.dylib`,
/// `*.dll`), sorted per directory; missing directories are skipped.
pub fn env_plugin_files() -> Vec<PathBuf> {
    let Some(dirs) = std::env::var_os(PLUGIN_PATH_ENV) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for dir in std::env::split_paths(&dirs).filter(|d| !d.as_os_str().is_empty()) {
        let Ok(rd) = std::fs::read_dir(&dir) else {
            continue;
        };
        let mut files: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.is_file()
                    && p.extension()
                        .and_then(|e| e.to_str())
                        .is_some_and(|e| ["so", "dylib", "dll"].contains(&e))
            })
            .collect();
        files.sort();
        out.extend(files);
    }
    out
}

/// Plugins of a run: the libraries `explicit` (already resolved, e.g. from the config; any
/// failure is an error) and those of `KINCAL_PLUGIN_PATH` (a failure there is a warning,
/// returned in the second list, so one broken file in a shared directory does not stop runs
/// that do not use it). Types must not repeat the built-ins' (`builtin_types`) or each other.
pub fn load_plugins(
    explicit: &[PathBuf],
    builtin_types: &[&str],
) -> Result<(Vec<DynamicFactory>, Vec<HostError>), HostError> {
    let mut out: Vec<DynamicFactory> = Vec::new();
    let mut warnings = Vec::new();
    let owner = |out: &[DynamicFactory], t: &str| {
        if builtin_types.contains(&t) {
            Some("built-in".to_string())
        } else {
            out.iter()
                .find(|f| f.type_name == t)
                .map(|f| f.lib.path.display().to_string())
        }
    };
    for p in explicit {
        let f = load(p)?;
        if let Some(other) = owner(&out, &f.type_name) {
            return Err(HostError::Duplicate {
                path: p.display().to_string(),
                type_name: f.type_name.clone(),
                other,
            });
        }
        out.push(f);
    }
    for p in env_plugin_files() {
        if explicit.iter().any(|e| same_file(e, &p)) {
            continue;
        }
        match load(&p) {
            Ok(f) => match owner(&out, &f.type_name) {
                Some(other) => warnings.push(HostError::Duplicate {
                    path: p.display().to_string(),
                    type_name: f.type_name.clone(),
                    other,
                }),
                None => out.push(f),
            },
            Err(e) => warnings.push(e),
        }
    }
    Ok((out, warnings))
}

/// The dynamic factories of a run: the config's `plugins:` (relative to the config file; a
/// failure is an error naming the key) and `KINCAL_PLUGIN_PATH` (failures become warnings).
pub fn factories_for(
    cfg: &crate::config::Config,
    warnings: &mut Vec<String>,
) -> Result<Vec<Box<dyn MeasurementFactory>>, crate::config::ConfigError> {
    let explicit: Vec<PathBuf> = cfg.raw.plugins.iter().map(|p| cfg.resolve(p)).collect();
    let builtin = crate::calibrate::builtin_factories();
    let names: Vec<&str> = builtin.iter().map(|f| f.type_name()).collect();
    let (found, skipped) =
        load_plugins(&explicit, &names).map_err(|e| cfg.invalid(format!("plugins: {e}")))?;
    warnings.extend(skipped.iter().map(|e| format!("{e} (skipped)")));
    Ok(found
        .into_iter()
        .map(|f| Box::new(f) as Box<dyn MeasurementFactory>)
        .collect())
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

impl MeasurementFactory for DynamicFactory {
    fn type_name(&self) -> &str {
        &self.type_name
    }

    fn version(&self) -> &str {
        &self.version
    }

    fn config_keys(&self) -> &[&str] {
        self.config_keys
    }

    fn parameters(&self) -> &[&str] {
        self.parameters
    }

    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let cfg = config.to_string();
        let origin: Vec<StrRef> = table.origin.iter().map(|s| StrRef::new(s)).collect();
        let series: Vec<StrRef> = table.series.iter().map(|s| StrRef::new(s)).collect();
        let mut names = Vec::new();
        let mut data = Vec::new();
        for (n, v) in &table.columns {
            if v.len() != table.rows {
                return Err(PluginError::Data(format!(
                    "column `{n}` has {} values for {} rows",
                    v.len(),
                    table.rows
                )));
            }
            names.push(StrRef::new(n));
            data.push(v.as_ptr());
        }
        let t = TableRef {
            rows: table.rows,
            origin: origin.as_ptr(),
            n_origin: origin.len(),
            series: series.as_ptr(),
            n_series: series.len(),
            column_names: names.as_ptr(),
            column_data: data.as_ptr(),
            n_columns: names.len(),
        };
        let mut handle: Handle = std::ptr::null_mut();
        let mut err: *mut c_char = std::ptr::null_mut();
        let lib = &self.lib;
        // SAFETY: every pointer refers to live local buffers of the stated lengths for the
        // duration of the call; the vtable was validated at load.
        let status =
            unsafe { (lib.vt().create)(cfg.as_ptr(), cfg.len(), &t, &mut handle, &mut err) };
        lib.result("create", status, err)?;
        if handle.is_null() {
            return Err(PluginError::Other(format!(
                "plugin {}: `create` returned no measurement",
                lib.name()
            )));
        }
        // From here the handle is owned (destroyed on drop, also on the error paths below).
        let mut m = DynamicMeasurement {
            lib: lib.clone(),
            handle,
            info: abi::Info {
                gauge: Gauge::NONE,
                residual_count: 0,
                dof: 0,
                own_params: Vec::new(),
                groups: Vec::new(),
            },
        };
        let mut out: *mut c_char = std::ptr::null_mut();
        let mut err: *mut c_char = std::ptr::null_mut();
        // SAFETY: the handle is alive; out-pointers are valid.
        let status = unsafe { (lib.vt().info)(handle, &mut out, &mut err) };
        let text = lib.take_string(out);
        lib.result("info", status, err)?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
            PluginError::Other(format!("plugin {}: malformed info: {e}", lib.name()))
        })?;
        m.info = abi::parse_info(&v)
            .map_err(|e| PluginError::Other(format!("plugin {}: {e}", lib.name())))?;
        Ok(Box::new(m))
    }
}

/// A measurement living in a dynamic plugin.
pub struct DynamicMeasurement {
    lib: Arc<Library>,
    handle: Handle,
    info: abi::Info,
}

// SAFETY: the handle is a `Box<dyn Measurement>` of the plugin, and `Measurement: Send + Sync`.
unsafe impl Send for DynamicMeasurement {}
// SAFETY: as above; all calls take the measurement by shared reference on the plugin side.
unsafe impl Sync for DynamicMeasurement {}

impl Drop for DynamicMeasurement {
    fn drop(&mut self) {
        // SAFETY: the handle came from `create` of this library and is destroyed once.
        unsafe { (self.lib.vt().destroy)(self.handle) };
    }
}

impl DynamicMeasurement {
    fn call(
        &self,
        name: &str,
        f: impl FnOnce(&PluginVTable, *mut *mut c_char) -> i32,
    ) -> Result<(), PluginError> {
        let mut err: *mut c_char = std::ptr::null_mut();
        let status = f(self.lib.vt(), &mut err);
        self.lib.result(name, status, err)
    }
}

impl Measurement for DynamicMeasurement {
    fn gauge(&self) -> Gauge {
        self.info.gauge
    }

    fn own_params(&self) -> Vec<ParamSpec> {
        self.info.own_params.clone()
    }

    fn residual_count(&self) -> usize {
        self.info.residual_count
    }

    fn dof(&self) -> usize {
        self.info.dof
    }

    fn groups(&self) -> Vec<ResidualGroup> {
        self.info.groups.clone()
    }

    fn initial_own(&self, poses: &Poses<'_>, nominal: &[f64]) -> Result<Vec<f64>, PluginError> {
        let p = PosesRef::new(poses);
        let mut out = vec![0.0; nominal.len()];
        self.call("initial_own", |vt, err| {
            // SAFETY: poses, nominal and out are live buffers of the stated lengths.
            unsafe {
                (vt.initial_own)(
                    self.handle,
                    &p,
                    nominal.as_ptr(),
                    nominal.len(),
                    out.as_mut_ptr(),
                    err,
                )
            }
        })?;
        Ok(out)
    }

    fn initial_tool(&self, poses: &Poses<'_>) -> Result<Option<[f64; 3]>, PluginError> {
        let p = PosesRef::new(poses);
        let mut out = [0.0; 3];
        let mut found = 0u32;
        self.call("initial_tool", |vt, err| {
            // SAFETY: poses are live; `out` holds 3 values; `found` is writable.
            unsafe { (vt.initial_tool)(self.handle, &p, out.as_mut_ptr(), &mut found, err) }
        })?;
        Ok((found != 0).then_some(out))
    }

    fn check(&self, poses: &Poses<'_>) -> Result<(), PluginError> {
        let p = PosesRef::new(poses);
        // SAFETY: the poses are live buffers of the stated lengths.
        self.call("check", |vt, err| unsafe {
            (vt.check)(self.handle, &p, err)
        })
    }

    fn evaluate(&self, poses: &Poses<'_>, own: &[f64], out: Output<'_>) -> Result<(), PluginError> {
        let p = PosesRef::new(poses);
        let (jk, jkl) = match out.jac_kin {
            Some(j) => (j.as_mut_ptr(), j.len()),
            None => (std::ptr::null_mut(), 0),
        };
        let (jo, jol) = match out.jac_own {
            Some(j) => (j.as_mut_ptr(), j.len()),
            None => (std::ptr::null_mut(), 0),
        };
        let o = OutputRef {
            residuals: out.residuals.as_mut_ptr(),
            n_residuals: out.residuals.len(),
            jac_kin: jk,
            jac_kin_len: jkl,
            jac_own: jo,
            jac_own_len: jol,
        };
        self.call("evaluate", |vt, err| {
            // SAFETY: poses, own and the output buffers are live, exclusive for the call and
            // of the stated lengths.
            unsafe { (vt.evaluate)(self.handle, &p, own.as_ptr(), own.len(), &o, err) }
        })
    }

    fn criterion(&self, residuals: &[f64]) -> f64 {
        let mut v = f64::NAN;
        let r = self.call("criterion", |vt, err| {
            // SAFETY: the residuals are live; `v` is writable.
            unsafe {
                (vt.criterion)(
                    self.handle,
                    residuals.as_ptr(),
                    residuals.len(),
                    &mut v,
                    err,
                )
            }
        });
        // The trait's criterion cannot fail: an error becomes NaN, which the solver reports.
        if r.is_err() { f64::NAN } else { v }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers_of_another_major_or_too_small_are_refused() {
        let wrong = abi::AbiHeader {
            abi_major: 2,
            abi_minor: 0,
            struct_size: VTABLE_SIZE_V1_0,
        };
        let small = abi::AbiHeader {
            abi_major: 1,
            abi_minor: 0,
            struct_size: 12,
        };
        // SAFETY: the pointers refer to live headers; only the header is read when it fails.
        let (a, b, c) = unsafe {
            (
                check_header((&wrong as *const abi::AbiHeader).cast(), "w.so"),
                check_header((&small as *const abi::AbiHeader).cast(), "s.so"),
                check_header(std::ptr::null(), "n.so"),
            )
        };
        assert_eq!(
            a,
            Err(HostError::WrongMajor {
                path: "w.so".into(),
                found: 2
            })
        );
        assert!(matches!(b, Err(HostError::WrongSize { found: 12, .. })));
        assert!(c.unwrap_err().to_string().contains("n.so"));
    }

    #[test]
    fn a_missing_file_is_a_load_error_naming_it() {
        let e = load(Path::new("/nonexistent/libnothing.so")).unwrap_err();
        assert!(
            matches!(&e, HostError::Load { path, .. } if path == "/nonexistent/libnothing.so"),
            "{e}"
        );
    }
}
