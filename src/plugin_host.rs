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
    self, ENTRY_SYMBOL, ENTRY_SYMBOL_PREFIX, Handle, OutputRef, PluginVTable, PluginVTableBlocks,
    PosesRef, STATUS_OK, STATUS_PANIC, StrRef, TableRef, VTABLE_SIZE_V1_0, VTABLE_SIZE_V1_2,
};
use kincal_plugin_sdk::abi_extension::{
    EXTENSION_ENTRY_SYMBOL, EXTENSION_VTABLE_SIZE_V1_1, ExtensionInfo, ExtensionOutputRef,
    ExtensionRowsRef, ExtensionVTable, model_info_json, parse_extension_info,
};
use kincal_plugin_sdk::{
    ABI_MAJOR, Block, ExtensionOutput, ExtensionRows, Gauge, Measurement, MeasurementFactory,
    ModelExtension, ModelExtensionFactory, ModelInfo, Output, ParamSpec, PluginError, Poses,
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
    /// The library exports only a model extension (`kincal_extension_entry_v1`): not an
    /// error for the measurement loader, which skips it.
    #[error("plugin {path}: exports a model extension only")]
    ExtensionOnly {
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

/// Why a plugin file, or what a plugin reports about itself, is refused before it is used
/// ([`check_library_file`], [`check_elf`], [`check_names`], [`check_info`]).
#[derive(Debug, thiserror::Error)]
pub enum CheckError {
    /// The file cannot be read (metadata, open, header or a table).
    #[error("cannot {action} the file: {error}")]
    Io {
        /// `read` or `open`.
        action: &'static str,
        /// The system's reason.
        error: std::io::Error,
    },
    /// The first 64 bytes cannot be read.
    #[error("cannot read the header: {error}")]
    Header {
        /// The system's reason.
        error: std::io::Error,
    },
    /// A directory, device or other non-file.
    #[error("not a regular file")]
    NotAFile,
    /// Smaller than [`MIN_LIBRARY_BYTES`].
    #[error("only {size} bytes: too small to be a shared library")]
    TooSmall {
        /// File size.
        size: u64,
    },
    /// Larger than [`MAX_LIBRARY_BYTES`].
    #[error("{size} bytes: larger than the {} MiB a plugin may have", MAX_LIBRARY_BYTES >> 20)]
    TooLarge {
        /// File size.
        size: u64,
    },
    /// A library of another platform (`Mach-O (macOS)` or `Windows (PE)`).
    #[error("a {format} library: it cannot be loaded on this platform")]
    ForeignFormat {
        /// The format.
        format: &'static str,
    },
    /// No object-file magic at all.
    #[error("not a shared library (no ELF, Mach-O or PE header)")]
    NotALibrary,
    /// An ELF identification byte of no known value (`class`, `data encoding`).
    #[error("ELF: unknown {field} {value}")]
    ElfIdent {
        /// The field.
        field: &'static str,
        /// Its value.
        value: u8,
    },
    /// An ELF file that is not a shared object.
    #[error("ELF type {e_type} is not a shared object (ET_DYN): build the plugin as a `cdylib`")]
    ElfType {
        /// `e_type` of the header.
        e_type: u64,
    },
    /// No program headers.
    #[error("ELF: no program headers: not a loadable library")]
    ElfNoProgramHeaders,
    /// A header table or segment beyond the end of the file.
    #[error(
        "ELF: the {what} (bytes {offset}..{end}) lies beyond the end of the {size}-byte file: the file is truncated or corrupt"
    )]
    ElfTruncated {
        /// `program header table`, `section header table`, `segment N`.
        what: String,
        /// Its first byte.
        offset: u64,
        /// Its end (saturated).
        end: u64,
        /// File size.
        size: u64,
    },
    /// An empty (or blank) name in a list the plugin reports.
    #[error("{what}: an empty name")]
    EmptyName {
        /// The list.
        what: String,
    },
    /// A name longer than [`MAX_PLUGIN_NAME`] or with control characters (shortened).
    #[error(
        "{what}: name `{name}` is longer than {MAX_PLUGIN_NAME} bytes or has control characters"
    )]
    BadName {
        /// The list.
        what: String,
        /// The name, shortened.
        name: String,
    },
    /// A name that appears twice (shortened).
    #[error("{what}: `{name}` appears twice")]
    DuplicateName {
        /// The list.
        what: String,
        /// The name, shortened.
        name: String,
    },
    /// Implausible or inconsistent metadata of a measurement (the field is named).
    #[error("info: {0}")]
    Info(InfoProblem),
}

/// What is wrong in a measurement's metadata ([`check_info`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InfoProblem {
    /// More residuals than the rows can carry.
    #[error("residual count {n} is implausible for {rows} data rows (at most {max})")]
    ResidualCount {
        /// Residual count.
        n: usize,
        /// Data rows.
        rows: usize,
        /// The bound.
        max: usize,
    },
    /// More degrees of freedom than residuals.
    #[error("dof {dof} is larger than the residual count {n}")]
    Dof {
        /// Reported dof.
        dof: usize,
        /// Residual count.
        n: usize,
    },
    /// More than 10,000 own parameters.
    #[error("{0} own parameters is implausible")]
    OwnParams(usize),
    /// A non-finite nominal (the name shortened).
    #[error("own parameter `{name}` has a non-finite nominal {nominal}")]
    Nominal {
        /// The parameter.
        name: String,
        /// Its nominal.
        nominal: f64,
    },
    /// Bounds with a NaN or `lo > hi`.
    #[error("own parameter `{name}` has bounds [{lo}, {hi}] that are not ordered")]
    Bounds {
        /// The parameter.
        name: String,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// More groups than residuals and rows.
    #[error("{groups} residual groups for {n} residuals")]
    Groups {
        /// Group count.
        groups: usize,
        /// Residual count.
        n: usize,
    },
    /// A group's residuals outside `0..n`.
    #[error("group {k} (`{name}`) has residuals {start}..{end} outside 0..{n}")]
    GroupRange {
        /// Group index.
        k: usize,
        /// Its name, shortened.
        name: String,
        /// First residual.
        start: usize,
        /// End.
        end: usize,
        /// Residual count.
        n: usize,
    },
    /// A stride of 0 or one that does not divide the group.
    #[error("group {k} (`{name}`) has stride {stride} that does not divide its {len} residuals")]
    GroupStride {
        /// Group index.
        k: usize,
        /// Its name, shortened.
        name: String,
        /// Stride.
        stride: usize,
        /// Residuals in the group.
        len: usize,
    },
    /// A group naming a row outside the table.
    #[error("group {k} (`{name}`) names row {row}, the table has {rows} rows")]
    GroupRow {
        /// Group index.
        k: usize,
        /// Its name, shortened.
        name: String,
        /// The row.
        row: usize,
        /// Rows of the table.
        rows: usize,
    },
}

/// The function table of one kind of plugin library (measurements, model extensions): what
/// the host's glue ([`Library`]) needs of it, and the words its messages use.
trait VTable {
    /// The library's `free_string`.
    fn free_string(&self) -> unsafe extern "C" fn(s: *mut c_char);
    /// Whether an error message of this kind is taken like a text ([`Library::take_text`]:
    /// bounded, UTF-8, else the reason replaces it) rather than lossily.
    const BOUNDED_MESSAGES: bool;
    /// The message of a text (`what`: `description`, `info`) the library returned that
    /// cannot be used.
    fn text_error(what: &str, e: TextError) -> String;
}

impl VTable for PluginVTable {
    fn free_string(&self) -> unsafe extern "C" fn(s: *mut c_char) {
        self.free_string
    }
    const BOUNDED_MESSAGES: bool = false;
    fn text_error(what: &str, e: TextError) -> String {
        match e {
            TextError::TooLong(n) => {
                format!("its {what} has {n} bytes, more than {MAX_PLUGIN_JSON}")
            }
            TextError::NotUtf8 => format!("its {what} is not valid UTF-8"),
        }
    }
}

impl VTable for ExtensionVTable {
    fn free_string(&self) -> unsafe extern "C" fn(s: *mut c_char) {
        self.free_string
    }
    const BOUNDED_MESSAGES: bool = true;
    fn text_error(_what: &str, e: TextError) -> String {
        e.to_string()
    }
}

/// Why a text a plugin returned cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
enum TextError {
    /// More than [`MAX_PLUGIN_JSON`] bytes.
    #[error("a text of {0} bytes")]
    TooLong(usize),
    /// Not UTF-8.
    #[error("a text that is not UTF-8")]
    NotUtf8,
}

/// A loaded library and its vtable (kept alive by every factory and object made from it).
struct Library<V> {
    vt: *const V,
    path: PathBuf,
    // Dropped last (after every user of `vt`, which hold this `Arc`).
    _lib: libloading::Library,
}

// SAFETY: the vtable is a `static` of the plugin (immutable function pointers and integers);
// the plugin's functions are safe to call from any thread because they only touch their
// arguments and `Send + Sync` objects (the SDK traits require it).
unsafe impl<V> Send for Library<V> {}
// SAFETY: as above; nothing in `Library` is mutated after loading.
unsafe impl<V> Sync for Library<V> {}

impl<V: VTable> Library<V> {
    fn vt(&self) -> &V {
        // SAFETY: checked non-null, of this major and of sufficient size at load; it points
        // into the library, which lives as long as `self`.
        unsafe { &*self.vt }
    }

    fn name(&self) -> String {
        self.path.display().to_string()
    }

    /// Take a plugin-allocated text that must be UTF-8 and at most [`MAX_PLUGIN_JSON`]
    /// bytes (descriptions, infos, the messages of extensions).
    fn take_text(&self, s: *mut c_char) -> Result<String, TextError> {
        match self.take_bytes(s) {
            Ok(t) if t.len() <= MAX_PLUGIN_JSON => Ok(t),
            Ok(t) => Err(TextError::TooLong(t.len())),
            Err(b) if b.len() > MAX_PLUGIN_JSON => Err(TextError::TooLong(b.len())),
            Err(_) => Err(TextError::NotUtf8),
        }
    }

    /// The bytes of a plugin-allocated string (`Err` with them if not UTF-8), released.
    fn take_bytes(&self, s: *mut c_char) -> Result<String, Vec<u8>> {
        if s.is_null() {
            return Ok(String::new());
        }
        // SAFETY: a non-null string returned by this plugin is NUL-terminated (CString).
        let bytes = unsafe { CStr::from_ptr(s) }.to_bytes().to_vec();
        // SAFETY: the plugin allocated it; it is released exactly once, here.
        unsafe { (self.vt().free_string())(s) };
        String::from_utf8(bytes).map_err(|e| e.into_bytes())
    }

    /// Turn a status and error string into a result; panics name the library and the call.
    fn result(&self, call: &str, status: i32, err: *mut c_char) -> Result<(), PluginError> {
        let msg = if V::BOUNDED_MESSAGES {
            self.take_text(err).unwrap_or_else(|e| e.to_string())
        } else {
            (self.take_bytes(err)).unwrap_or_else(|b| String::from_utf8_lossy(&b).into_owned())
        };
        match status {
            STATUS_OK => Ok(()),
            STATUS_PANIC => Err(PluginError::Other(format!(
                "plugin {} panicked in `{call}`: {msg}",
                self.name()
            ))),
            s => Err(abi::error_of(s, msg)),
        }
    }

    /// Call `f` with the vtable and an error out-pointer; the result of its status.
    fn call(
        &self,
        name: &str,
        f: impl FnOnce(&V, *mut *mut c_char) -> i32,
    ) -> Result<(), PluginError> {
        let mut err: *mut c_char = std::ptr::null_mut();
        let status = f(self.vt(), &mut err);
        self.result(name, status, err)
    }

    /// The text `f` writes to its out-pointer (a description, an info), taken also when the
    /// call fails; the outer error is the call's, the inner the text's.
    fn call_for_text(
        &self,
        name: &str,
        f: impl FnOnce(&V, *mut *mut c_char, *mut *mut c_char) -> i32,
    ) -> Result<Result<String, TextError>, PluginError> {
        let mut out: *mut c_char = std::ptr::null_mut();
        let mut err: *mut c_char = std::ptr::null_mut();
        let status = f(self.vt(), &mut out, &mut err);
        let text = self.take_text(out);
        self.result(name, status, err).map(|()| text)
    }
}

impl Library<PluginVTable> {
    /// The ABI 1.2 table (block functions) when the plugin has one.
    fn blocks_vt(&self) -> Option<&PluginVTableBlocks> {
        (self.vt().header.struct_size >= VTABLE_SIZE_V1_2)
            // SAFETY: the plugin's table is `struct_size` bytes long, at least a whole
            // `PluginVTableBlocks` (whose first field is the 1.0 table the pointer addresses).
            .then(|| unsafe { &*self.vt.cast::<PluginVTableBlocks>() })
    }
}

/// What a library says about its factory (`describe`), checked.
struct Description {
    type_name: String,
    version: String,
    // Leaked once per loaded library: the traits hand out `&[&str]`.
    config_keys: &'static [&'static str],
    parameters: &'static [&'static str],
}

/// The words of one kind of library in the checks of its description.
struct DescriptionWords {
    /// The list name of its type in [`check_names`] (`measurement type`, `extension type`).
    type_label: &'static str,
    /// Whether an empty type name is refused before [`check_names`] sees it.
    empty_type_first: bool,
    /// The message of a non-string entry of `config_keys` / `parameters`.
    non_string: fn(&str) -> String,
}

impl Description {
    /// Parse and check a description text of the library `name`.
    fn parse(name: &str, text: &str, words: &DescriptionWords) -> Result<Description, HostError> {
        let bad = |message: String| HostError::Invalid {
            path: name.into(),
            message,
        };
        let desc: serde_json::Value =
            serde_json::from_str(text).map_err(|e| bad(format!("malformed description: {e}")))?;
        let field = |k: &str| {
            desc.get(k)
                .and_then(|v| v.as_str())
                .map(str::to_string)
                .ok_or_else(|| bad(format!("description without `{k}`")))
        };
        let type_name = field("type_name")?;
        if words.empty_type_first && type_name.is_empty() {
            return Err(bad("empty measurement type name".into()));
        }
        let version = field("version")?;
        let named = |e: CheckError| bad(e.to_string());
        check_names(words.type_label, &[type_name.as_str()]).map_err(named)?;
        if version.len() > MAX_PLUGIN_NAME {
            return Err(bad("version: longer than 256 bytes".into()));
        }
        for key in ["config_keys", "parameters"] {
            let list = match desc.get(key) {
                None | Some(serde_json::Value::Null) => Vec::new(),
                Some(serde_json::Value::Array(a)) => a
                    .iter()
                    .map(|v| v.as_str().ok_or_else(|| bad((words.non_string)(key))))
                    .collect::<Result<Vec<&str>, _>>()?,
                Some(_) => return Err(bad(format!("description: `{key}` is not a list"))),
            };
            check_names(&format!("description: `{key}`"), &list).map_err(named)?;
        }
        Ok(Description {
            type_name,
            version,
            config_keys: leak_strs(&desc["config_keys"]),
            parameters: leak_strs(&desc["parameters"]),
        })
    }
}

/// Open a plugin file (`path` as given, for messages): [`check_library_file`], then the
/// dynamic loader, whose own reason is kept in the error.
fn open_library(path: &Path) -> Result<(String, PathBuf, libloading::Library), HostError> {
    let name = path.display().to_string();
    let path = library_path(path);
    check_library_file(&path).map_err(|e| HostError::Load {
        path: name.clone(),
        message: e.to_string(),
    })?;
    // SAFETY: loading a library runs its initialisers; the user named this file as a kincal
    // plugin (config or plugin directory), which is the trust decision of any plugin system.
    let lib = unsafe { libloading::Library::new(&path) }.map_err(|e| HostError::Load {
        path: name.clone(),
        message: error_chain(&e),
    })?;
    Ok((name, path, lib))
}

/// The header of a vtable pointer an entry returned: non-null (else `null`) and of this
/// major.
///
/// # Safety
/// `vt` is null or points to at least an [`abi::AbiHeader`].
unsafe fn header_of<'a>(
    vt: *const abi::AbiHeader,
    name: &str,
    null: &str,
) -> Result<&'a abi::AbiHeader, HostError> {
    if vt.is_null() {
        return Err(HostError::Invalid {
            path: name.into(),
            message: null.into(),
        });
    }
    // SAFETY: the header is the first field of every vtable (repr(C)).
    let h = unsafe { &*vt };
    if h.abi_major != ABI_MAJOR {
        return Err(HostError::WrongMajor {
            path: name.into(),
            found: h.abi_major,
        });
    }
    Ok(h)
}

/// A measurement factory served by a dynamic plugin.
pub struct DynamicFactory {
    lib: Arc<Library<PluginVTable>>,
    desc: Description,
}

impl std::fmt::Debug for DynamicFactory {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DynamicFactory")
            .field("type_name", &self.desc.type_name)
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

/// Smallest file that can be a shared library (an ELF header alone is 64 bytes).
pub const MIN_LIBRARY_BYTES: u64 = 256;
/// Largest plugin library accepted (1 GiB).
pub const MAX_LIBRARY_BYTES: u64 = 1 << 30;
/// Residuals a plugin may declare per data row (plus [`RESIDUALS_SLACK`] for row-less ones).
pub const MAX_RESIDUALS_PER_ROW: usize = 64;
/// Residuals a plugin may declare beyond `rows x MAX_RESIDUALS_PER_ROW`.
pub const RESIDUALS_SLACK: usize = 1024;
/// Largest description or info text a plugin may return (bytes).
pub const MAX_PLUGIN_JSON: usize = 16 << 20;
/// Longest name (type, key, parameter, group) a plugin may report.
pub const MAX_PLUGIN_NAME: usize = 256;

/// `path` as the loader should see it: a bare file name means the file in the current
/// directory (as every user expects), not a search of the system library path.
pub fn library_path(path: &Path) -> PathBuf {
    let mut c = path.components();
    match (c.next(), c.next()) {
        (Some(std::path::Component::Normal(_)), None) => Path::new(".").join(path),
        _ => path.to_path_buf(),
    }
}

/// Checks of a plugin file before it is handed to the dynamic loader, which maps it into the
/// process: a truncated or foreign file must be an error, not a SIGBUS. The file must be a
/// regular file of plausible size with the object-file magic of this platform (ELF, Mach-O
/// or PE); for ELF, the program and section header tables and every loadable segment must
/// lie within the file, and the type must be a shared object.
pub fn check_library_file(path: &Path) -> Result<(), CheckError> {
    use std::io::{Read, Seek, SeekFrom};
    let io = |action| move |error| CheckError::Io { action, error };
    let meta = std::fs::metadata(path).map_err(io("read"))?;
    if !meta.is_file() {
        return Err(CheckError::NotAFile);
    }
    let size = meta.len();
    if size < MIN_LIBRARY_BYTES {
        return Err(CheckError::TooSmall { size });
    }
    if size > MAX_LIBRARY_BYTES {
        return Err(CheckError::TooLarge { size });
    }
    let mut f = std::fs::File::open(path).map_err(io("open"))?;
    let mut head = [0u8; 64];
    f.read_exact(&mut head)
        .map_err(|error| CheckError::Header { error })?;
    if head.starts_with(b"\x7fELF") {
        let mut read_at = |off: u64, len: usize| -> std::io::Result<Vec<u8>> {
            let mut buf = vec![0u8; len];
            f.seek(SeekFrom::Start(off))
                .and_then(|_| f.read_exact(&mut buf))?;
            Ok(buf)
        };
        return check_elf(&head, size, &mut read_at);
    }
    let magic = u32::from_be_bytes([head[0], head[1], head[2], head[3]]);
    let mach_o = [
        0xfeed_face,
        0xfeed_facf,
        0xcefa_edfe,
        0xcffa_edfe,
        0xcafe_babe,
    ];
    if mach_o.contains(&magic) {
        return if cfg!(target_vendor = "apple") {
            Ok(())
        } else {
            Err(CheckError::ForeignFormat {
                format: "Mach-O (macOS)",
            })
        };
    }
    if head.starts_with(b"MZ") {
        return if cfg!(windows) {
            Ok(())
        } else {
            Err(CheckError::ForeignFormat {
                format: "Windows (PE)",
            })
        };
    }
    Err(CheckError::NotALibrary)
}

/// The ELF checks of [`check_library_file`] on the 64-byte header `h` of a file of `size`
/// bytes; `read_at(offset, len)` reads the header tables.
pub fn check_elf(
    h: &[u8; 64],
    size: u64,
    read_at: &mut dyn FnMut(u64, usize) -> std::io::Result<Vec<u8>>,
) -> Result<(), CheckError> {
    let ident = |field, value| CheckError::ElfIdent { field, value };
    let class64 = match h[4] {
        1 => false,
        2 => true,
        c => return Err(ident("class", c)),
    };
    let le = match h[5] {
        1 => true,
        2 => false,
        d => return Err(ident("data encoding", d)),
    };
    let u16_at = |b: &[u8], o: usize| -> u64 {
        let v = [b[o], b[o + 1]];
        u64::from(if le {
            u16::from_le_bytes(v)
        } else {
            u16::from_be_bytes(v)
        })
    };
    let u32_at = |b: &[u8], o: usize| -> u64 {
        let v = [b[o], b[o + 1], b[o + 2], b[o + 3]];
        u64::from(if le {
            u32::from_le_bytes(v)
        } else {
            u32::from_be_bytes(v)
        })
    };
    let u64_at = |b: &[u8], o: usize| -> u64 {
        let mut v = [0u8; 8];
        v.copy_from_slice(&b[o..o + 8]);
        if le {
            u64::from_le_bytes(v)
        } else {
            u64::from_be_bytes(v)
        }
    };
    let word = |b: &[u8], o64: usize, o32: usize| {
        if class64 {
            u64_at(b, o64)
        } else {
            u32_at(b, o32)
        }
    };
    let e_type = u16_at(h, 16);
    if e_type != 3 {
        return Err(CheckError::ElfType { e_type });
    }
    let (phoff, shoff) = (word(h, 32, 28), word(h, 40, 32));
    let (phentsize, phnum) = if class64 {
        (u16_at(h, 54), u16_at(h, 56))
    } else {
        (u16_at(h, 42), u16_at(h, 44))
    };
    let (shentsize, shnum) = if class64 {
        (u16_at(h, 58), u16_at(h, 60))
    } else {
        (u16_at(h, 46), u16_at(h, 48))
    };
    let within = |what: &str, off: u64, len: u64| -> Result<(), CheckError> {
        match off.checked_add(len) {
            Some(end) if end <= size => Ok(()),
            _ => Err(CheckError::ElfTruncated {
                what: what.into(),
                offset: off,
                end: off.saturating_add(len),
                size,
            }),
        }
    };
    let min_ph = if class64 { 56 } else { 32 };
    if phnum == 0 || phentsize < min_ph {
        return Err(CheckError::ElfNoProgramHeaders);
    }
    within("program header table", phoff, phentsize * phnum)?;
    if shnum > 0 {
        within("section header table", shoff, shentsize * shnum)?;
    }
    let table = read_at(
        phoff,
        usize::try_from(phentsize * phnum).unwrap_or(usize::MAX),
    )
    .map_err(|error| CheckError::Io {
        action: "read",
        error,
    })?;
    for k in 0..usize::try_from(phnum).unwrap_or(0) {
        let e = &table[k * phentsize as usize..];
        let p_type = u32_at(e, 0);
        let (off, filesz) = if class64 {
            (u64_at(e, 8), u64_at(e, 32))
        } else {
            (u32_at(e, 4), u32_at(e, 16))
        };
        // PT_LOAD and PT_DYNAMIC are mapped / read by the loader.
        if p_type == 1 || p_type == 2 {
            within(&format!("segment {k}"), off, filesz)?;
        }
    }
    Ok(())
}

/// The checks of a plugin's self-description: non-empty, bounded, unique names.
pub fn check_names(what: &str, names: &[&str]) -> Result<(), CheckError> {
    let mut seen = std::collections::HashSet::new();
    for n in names {
        if n.trim().is_empty() {
            return Err(CheckError::EmptyName { what: what.into() });
        }
        if n.len() > MAX_PLUGIN_NAME || n.chars().any(char::is_control) {
            return Err(CheckError::BadName {
                what: what.into(),
                name: crate::input::shorten(n),
            });
        }
        if !seen.insert(*n) {
            return Err(CheckError::DuplicateName {
                what: what.into(),
                name: crate::input::shorten(n),
            });
        }
    }
    Ok(())
}

/// Everything a plugin reports about a measurement, checked against the table it was made
/// from (`rows` data rows): residual count bounded by `rows x MAX_RESIDUALS_PER_ROW +
/// RESIDUALS_SLACK`, dof at most the residual count, own parameters with unique non-empty
/// names, finite nominals and ordered bounds, groups with residual ranges inside the count
/// (a whole number of `stride`s) and rows inside the table.
pub fn check_info(info: &abi::Info, rows: usize) -> Result<(), CheckError> {
    let max = rows
        .saturating_mul(MAX_RESIDUALS_PER_ROW)
        .saturating_add(RESIDUALS_SLACK);
    let n = info.residual_count;
    let bad = |p: InfoProblem| Err(CheckError::Info(p));
    if n > max {
        return bad(InfoProblem::ResidualCount { n, rows, max });
    }
    if info.dof > n {
        return bad(InfoProblem::Dof { dof: info.dof, n });
    }
    if info.own_params.len() > 10_000 {
        return bad(InfoProblem::OwnParams(info.own_params.len()));
    }
    let names: Vec<&str> = info.own_params.iter().map(|p| p.name.as_str()).collect();
    check_names("info: own parameters", &names)?;
    for p in &info.own_params {
        let name = crate::input::shorten(&p.name);
        if !p.nominal.is_finite() {
            let nominal = p.nominal;
            return bad(InfoProblem::Nominal { name, nominal });
        }
        if let Some((lo, hi)) = p.bounds
            && (lo.is_nan() || hi.is_nan() || lo > hi)
        {
            return bad(InfoProblem::Bounds { name, lo, hi });
        }
    }
    if info.groups.len() > n.max(1).saturating_add(rows) {
        let groups = info.groups.len();
        return bad(InfoProblem::Groups { groups, n });
    }
    for (k, g) in info.groups.iter().enumerate() {
        let name = crate::input::shorten(&g.name);
        let (start, end) = (g.residuals.start, g.residuals.end);
        if start > end || end > n {
            return bad(InfoProblem::GroupRange {
                k,
                name,
                start,
                end,
                n,
            });
        }
        if g.stride == 0 || (end - start) % g.stride != 0 {
            return bad(InfoProblem::GroupStride {
                k,
                name,
                stride: g.stride,
                len: end - start,
            });
        }
        if let Some(&row) = g.rows.iter().find(|&&i| i >= rows) {
            return bad(InfoProblem::GroupRow { k, name, row, rows });
        }
    }
    Ok(())
}

/// Load one plugin library.
///
/// A bare file name means the file in the current directory; the file is checked by
/// [`check_library_file`] before the dynamic loader sees it; the loader's own reason is kept
/// in the error.
pub fn load(path: &Path) -> Result<DynamicFactory, HostError> {
    let (name, path, lib) = open_library(path)?;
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
        // SAFETY: only the presence of the symbol is checked here.
        if unsafe { lib.get::<*const ()>(EXTENSION_ENTRY_SYMBOL.as_bytes()) }.is_ok() {
            return Err(HostError::ExtensionOnly { path: name });
        }
        return Err(HostError::NoEntry { path: name });
    };
    // SAFETY: the entry of ABI 1 takes nothing and returns a pointer to a static vtable.
    let vt = unsafe { entry() };
    // SAFETY: non-null pointers from the entry point to a vtable that starts with the header.
    unsafe { check_header(vt, &name)? };
    let lib = Arc::new(Library {
        vt,
        path,
        _lib: lib,
    });
    let bad = |message: String| HostError::Invalid {
        path: name.clone(),
        message,
    };
    let text = lib
        .call_for_text("describe", |vt, out, err| {
            // SAFETY: header checked: the vtable has every ABI 1.0 function; out-pointers
            // are valid.
            unsafe { (vt.describe)(out, err) }
        })
        .map_err(|e| bad(format!("describe failed: {e}")))?
        .map_err(|e| bad(PluginVTable::text_error("description", e)))?;
    let words = DescriptionWords {
        type_label: "measurement type",
        empty_type_first: true,
        non_string: |key| format!("description: `{key}` has a non-string entry"),
    };
    let desc = Description::parse(&name, &text, &words)?;
    Ok(DynamicFactory { lib, desc })
}

/// An error and its sources (libloading's `dlopen failed` keeps dlopen's reason in its
/// source).
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(c) = src {
        s.push_str(": ");
        s.push_str(&c.to_string());
        src = c.source();
    }
    s
}

/// Check the header of a vtable pointer returned by an entry point.
///
/// # Safety
/// `vt` is null or points to at least an [`abi::AbiHeader`] (and to `struct_size` bytes).
unsafe fn check_header(vt: *const PluginVTable, name: &str) -> Result<(), HostError> {
    let null = "the entry point returned a null function table";
    // SAFETY: forwarded to the caller.
    let h = unsafe { header_of(vt.cast(), name, null)? };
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
                .find(|f| f.desc.type_name == t)
                .map(|f| f.lib.path.display().to_string())
        }
    };
    for p in explicit {
        let f = match load(p) {
            Err(HostError::ExtensionOnly { .. }) => continue,
            r => r?,
        };
        if let Some(other) = owner(&out, &f.desc.type_name) {
            return Err(HostError::Duplicate {
                path: p.display().to_string(),
                type_name: f.desc.type_name.clone(),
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
            Ok(f) => match owner(&out, &f.desc.type_name) {
                Some(other) => warnings.push(HostError::Duplicate {
                    path: p.display().to_string(),
                    type_name: f.desc.type_name.clone(),
                    other,
                }),
                None => out.push(f),
            },
            Err(HostError::ExtensionOnly { .. }) => {}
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
    let builtin = crate::builtins::builtin_factories();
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
        &self.desc.type_name
    }

    fn version(&self) -> &str {
        &self.desc.version
    }

    fn config_keys(&self) -> &[&str] {
        self.desc.config_keys
    }

    fn parameters(&self) -> &[&str] {
        self.desc.parameters
    }

    fn create(
        &self,
        config: &serde_json::Value,
        table: &Table,
    ) -> Result<Box<dyn Measurement>, PluginError> {
        let cfg = config.to_string();
        // the C ABI carries one string per row: the text of each origin for the call
        let origin_text = table.origin.to_strings();
        let origin: Vec<StrRef> = origin_text.iter().map(|s| StrRef::new(s)).collect();
        let series: Vec<StrRef> = table.series.iter().map(StrRef::new).collect();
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
            blocks: Vec::new(),
            info: abi::Info {
                gauge: Gauge::NONE,
                residual_count: 0,
                dof: 0,
                own_params: Vec::new(),
                groups: Vec::new(),
            },
        };
        let named =
            |e: &dyn std::fmt::Display| PluginError::Other(format!("plugin {}: {e}", lib.name()));
        let text = lib
            .call_for_text("info", |vt, out, err| {
                // SAFETY: the handle is alive; out-pointers are valid.
                unsafe { (vt.info)(handle, out, err) }
            })?
            .map_err(|e| named(&PluginVTable::text_error("info", e)))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| named(&format!("malformed info: {e}")))?;
        let info = abi::parse_info(&v).map_err(|e| named(&e))?;
        check_info(&info, table.rows).map_err(|e| named(&e))?;
        m.info = info;
        m.blocks = m.fetch_blocks(table.rows)?;
        Ok(Box::new(m))
    }
}

/// A measurement living in a dynamic plugin.
pub struct DynamicMeasurement {
    lib: Arc<Library<PluginVTable>>,
    handle: Handle,
    info: abi::Info,
    /// Its blocks (ABI 1.2; none for older plugins), asked once at creation.
    blocks: Vec<Block>,
}

/// At most this many block rows per data row are accepted from a plugin (a row may belong
/// to several blocks; more is taken as a broken plugin and the blocks are ignored).
const MAX_BLOCK_ROWS_PER_ROW: usize = 16;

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
    /// The plugin's blocks (empty for a plugin older than ABI 1.2, and when the arrays it
    /// returns are inconsistent or implausibly large: the measurement is then evaluated
    /// whole, as for blocks that break the rules of [`Measurement::blocks`]). A failing call
    /// (error, panic) is an error naming the plugin.
    fn fetch_blocks(&self, table_rows: usize) -> Result<Vec<Block>, PluginError> {
        let Some(vt) = self.lib.blocks_vt() else {
            return Ok(Vec::new());
        };
        let (mut nb, mut nr) = (0usize, 0usize);
        let null = std::ptr::null_mut();
        self.call("blocks", |_, err| {
            // SAFETY: zero capacities: the plugin writes the two counts only.
            unsafe { (vt.blocks)(self.handle, 0, null, null, 0, null, &mut nb, &mut nr, err) }
        })?;
        let max_rows = table_rows
            .saturating_mul(MAX_BLOCK_ROWS_PER_ROW)
            .saturating_add(MAX_BLOCK_ROWS_PER_ROW);
        if nb == 0 || nb > self.info.residual_count.saturating_add(1) || nr > max_rows {
            return Ok(Vec::new());
        }
        let (mut row_end, mut res_end, mut rows) =
            (vec![0usize; nb], vec![0usize; nb], vec![0usize; nr]);
        let (mut nb2, mut nr2) = (0usize, 0usize);
        self.call("blocks", |_, err| {
            // SAFETY: the arrays hold the capacities passed; the counts are writable.
            unsafe {
                (vt.blocks)(
                    self.handle,
                    nb,
                    row_end.as_mut_ptr(),
                    res_end.as_mut_ptr(),
                    nr,
                    rows.as_mut_ptr(),
                    &mut nb2,
                    &mut nr2,
                    err,
                )
            }
        })?;
        if (nb2, nr2) != (nb, nr) {
            return Ok(Vec::new());
        }
        Ok(abi::blocks_of(&row_end, &res_end, &rows).unwrap_or_default())
    }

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
        let o = output_ref(out);
        self.call("evaluate", |vt, err| {
            // SAFETY: poses, own and the output buffers are live, exclusive for the call and
            // of the stated lengths.
            unsafe { (vt.evaluate)(self.handle, &p, own.as_ptr(), own.len(), &o, err) }
        })
    }

    fn blocks(&self) -> Vec<Block> {
        self.blocks.clone()
    }

    fn evaluate_block(
        &self,
        block: usize,
        poses: &Poses<'_>,
        own: &[f64],
        out: Output<'_>,
    ) -> Result<(), PluginError> {
        let vt = match self.lib.blocks_vt() {
            Some(vt) if block < self.blocks.len() => vt,
            _ => {
                return Err(PluginError::Other(format!(
                    "evaluate_block({block}): the plugin declares {} blocks",
                    self.blocks.len()
                )));
            }
        };
        let p = PosesRef::new(poses);
        let o = output_ref(out);
        self.call("evaluate_block", |_, err| {
            // SAFETY: poses, own and the output buffers are live, exclusive for the call and
            // of the stated lengths.
            unsafe { (vt.evaluate_block)(self.handle, block, &p, own.as_ptr(), own.len(), &o, err) }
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

/// The C view of an [`Output`] (null Jacobian pointers for the ones not wanted).
fn output_ref(out: Output<'_>) -> OutputRef {
    let (jk, jkl) = match out.jac_kin {
        Some(j) => (j.as_mut_ptr(), j.len()),
        None => (std::ptr::null_mut(), 0),
    };
    let (jo, jol) = match out.jac_own {
        Some(j) => (j.as_mut_ptr(), j.len()),
        None => (std::ptr::null_mut(), 0),
    };
    OutputRef {
        residuals: out.residuals.as_mut_ptr(),
        n_residuals: out.residuals.len(),
        jac_kin: jk,
        jac_kin_len: jkl,
        jac_own: jo,
        jac_own_len: jol,
    }
}

// ---------------------------------------------------------------------------------------------
// Model extensions (ABI 1.1): `kincal_extension_entry_v1`.

/// A model-extension factory served by a dynamic plugin.
pub struct DynamicExtensionFactory {
    lib: Arc<Library<ExtensionVTable>>,
    desc: Description,
}

impl DynamicExtensionFactory {
    /// The library this factory comes from.
    pub fn path(&self) -> &Path {
        &self.lib.path
    }
}

/// Load the model-extension entry of a library (`Ok(None)`: the library has none).
pub fn load_extension(path: &Path) -> Result<Option<DynamicExtensionFactory>, HostError> {
    let (name, path, lib) = open_library(path)?;
    type Entry = unsafe extern "C" fn() -> *const ExtensionVTable;
    // SAFETY: the symbol, if present, is the extension entry of ABI 1 with this signature.
    let Some(entry) = (unsafe { lib.get::<Entry>(EXTENSION_ENTRY_SYMBOL.as_bytes()) })
        .ok()
        .map(|s| *s)
    else {
        return Ok(None);
    };
    // SAFETY: the entry takes nothing and returns a pointer to a static vtable.
    let vt = unsafe { entry() };
    let bad = |message: String| HostError::Invalid {
        path: name.clone(),
        message,
    };
    let null = "the extension entry returned a null function table";
    // SAFETY: null or a vtable, which starts with the header (repr(C)).
    let h = unsafe { header_of(vt.cast(), &name, null)? };
    if h.struct_size < EXTENSION_VTABLE_SIZE_V1_1 {
        return Err(bad(format!(
            "its extension function table has {} bytes, ABI 1.1 needs at least {EXTENSION_VTABLE_SIZE_V1_1}",
            h.struct_size
        )));
    }
    let lib = Arc::new(Library {
        vt,
        path,
        _lib: lib,
    });
    let text = lib
        .call_for_text("describe", |vt, out, err| {
            // SAFETY: header checked; out-pointers valid.
            unsafe { (vt.describe)(out, err) }
        })
        .map_err(|e| bad(format!("describe failed: {e}")))?
        .map_err(|e| bad(format!("description: {e}")))?;
    let words = DescriptionWords {
        type_label: "extension type",
        empty_type_first: false,
        non_string: |key| format!("`{key}`: not a string"),
    };
    let desc = Description::parse(&name, &text, &words)?;
    Ok(Some(DynamicExtensionFactory { lib, desc }))
}

/// The dynamic extension factories of a run: the config's `plugins:` (errors name the key) and
/// `KINCAL_PLUGIN_PATH` (failures become warnings); libraries without the extension entry are
/// skipped.
pub fn extension_factories_for(
    cfg: &crate::config::Config,
    builtin_types: &[&str],
    warnings: &mut Vec<String>,
) -> Result<Vec<DynamicExtensionFactory>, crate::config::ConfigError> {
    let explicit: Vec<PathBuf> = cfg.raw.plugins.iter().map(|p| cfg.resolve(p)).collect();
    let mut out: Vec<DynamicExtensionFactory> = Vec::new();
    let env: Vec<PathBuf> = env_plugin_files()
        .into_iter()
        .filter(|p| !explicit.iter().any(|e| same_file(e, p)))
        .collect();
    for (p, strict) in explicit
        .iter()
        .map(|p| (p, true))
        .chain(env.iter().map(|p| (p, false)))
    {
        let res = load_extension(p).and_then(|f| match f {
            Some(f)
                if builtin_types.contains(&f.desc.type_name.as_str())
                    || out.iter().any(|o| o.desc.type_name == f.desc.type_name) =>
            {
                Err(HostError::Duplicate {
                    path: p.display().to_string(),
                    type_name: f.desc.type_name.clone(),
                    other: "another extension".into(),
                })
            }
            other => Ok(other),
        });
        match res {
            Ok(Some(f)) => out.push(f),
            Ok(None) => {}
            Err(e) if strict => return Err(cfg.invalid(format!("plugins: {e}"))),
            Err(e) => warnings.push(format!("{e} (skipped)")),
        }
    }
    Ok(out)
}

impl ModelExtensionFactory for DynamicExtensionFactory {
    fn type_name(&self) -> &str {
        &self.desc.type_name
    }
    fn version(&self) -> &str {
        &self.desc.version
    }
    fn config_keys(&self) -> &[&str] {
        self.desc.config_keys
    }
    fn parameters(&self) -> &[&str] {
        self.desc.parameters
    }
    fn create(
        &self,
        config: &serde_json::Value,
        model: &ModelInfo,
    ) -> Result<Box<dyn ModelExtension>, PluginError> {
        let cfg = config.to_string();
        let info = model_info_json(model).to_string();
        let mut handle: Handle = std::ptr::null_mut();
        self.lib.call("create", |vt, err| {
            // SAFETY: JSON buffers live for the call; `handle` is writable.
            unsafe {
                (vt.create)(
                    cfg.as_ptr(),
                    cfg.len(),
                    info.as_ptr(),
                    info.len(),
                    &mut handle,
                    err,
                )
            }
        })?;
        if handle.is_null() {
            return Err(PluginError::Other(format!(
                "plugin {}: create returned no extension",
                self.lib.path.display()
            )));
        }
        // owns the handle from here on: destroyed on every error path
        let mut ext = DynamicExtension {
            lib: self.lib.clone(),
            handle,
            info: ExtensionInfo {
                own_params: Vec::new(),
                needs_frames: false,
                has_jac_q: false,
            },
        };
        let text = (ext.lib)
            .call_for_text("info", |vt, out, err| {
                // SAFETY: handle alive; out-pointers writable.
                unsafe { (vt.info)(handle, out, err) }
            })?
            .map_err(|e| PluginError::Other(e.to_string()))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| PluginError::Other(format!("malformed info: {e}")))?;
        let info = parse_extension_info(&v)?;
        let names: Vec<&str> = info.own_params.iter().map(|p| p.name.as_str()).collect();
        check_names("info: own parameter", &names)
            .map_err(|e| PluginError::Other(e.to_string()))?;
        if info.own_params.len() > MAX_EXTENSION_PARAMS {
            return Err(PluginError::Other(format!(
                "info: {} parameters, at most {MAX_EXTENSION_PARAMS}",
                info.own_params.len()
            )));
        }
        ext.info = info;
        Ok(Box::new(ext))
    }
}

/// Parameters a dynamic extension may declare.
pub const MAX_EXTENSION_PARAMS: usize = 4096;

/// A model extension living in a dynamic plugin.
pub struct DynamicExtension {
    lib: Arc<Library<ExtensionVTable>>,
    handle: Handle,
    info: ExtensionInfo,
}

// SAFETY: the handle is a `Box<dyn ModelExtension>` of the plugin (`Send + Sync`).
unsafe impl Send for DynamicExtension {}
// SAFETY: as above; the plugin side takes the extension by shared reference.
unsafe impl Sync for DynamicExtension {}

impl Drop for DynamicExtension {
    fn drop(&mut self) {
        // SAFETY: the handle came from `create` of this library and is destroyed once.
        unsafe { (self.lib.vt().destroy)(self.handle) };
    }
}

impl ModelExtension for DynamicExtension {
    fn own_params(&self) -> Vec<ParamSpec> {
        self.info.own_params.clone()
    }
    fn needs_frames(&self) -> bool {
        self.info.needs_frames
    }
    fn has_jac_q(&self) -> bool {
        self.info.has_jac_q
    }
    fn load(
        &self,
        measurement: &str,
        series: &str,
        payload: Option<f64>,
    ) -> Result<f64, PluginError> {
        let mut v = f64::NAN;
        self.lib.call("load", |vt, err| {
            // SAFETY: the strings live for the call; `v` is writable.
            unsafe {
                (vt.load)(
                    self.handle,
                    StrRef::new(measurement),
                    StrRef::new(series),
                    payload.unwrap_or(0.0),
                    u32::from(payload.is_some()),
                    &mut v,
                    err,
                )
            }
        })?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(PluginError::Other(format!("load {v} is not finite")))
        }
    }
    fn correct(
        &self,
        rows: &ExtensionRows<'_>,
        own: &[f64],
        out: ExtensionOutput<'_>,
    ) -> Result<(), PluginError> {
        let r = ExtensionRowsRef {
            rows: rows.rows,
            n_joints: rows.n_joints,
            q: rows.q.as_ptr(),
            q_len: rows.q.len(),
            load: rows.load.as_ptr(),
            load_len: rows.load.len(),
            frames: rows.frames.as_ptr(),
            frames_len: rows.frames.len(),
            tool: rows.tool,
        };
        let ptr = |b: Option<&mut [f64]>| match b {
            Some(b) => (b.as_mut_ptr(), b.len()),
            None => (std::ptr::null_mut(), 0),
        };
        let (jo, jol) = ptr(out.jac_own);
        let (jq, jql) = ptr(out.jac_q);
        let o = ExtensionOutputRef {
            dq: out.dq.as_mut_ptr(),
            dq_len: out.dq.len(),
            jac_own: jo,
            jac_own_len: jol,
            jac_q: jq,
            jac_q_len: jql,
        };
        self.lib.call("correct", |vt, err| {
            // SAFETY: rows, own and the output buffers are live, exclusive and of the stated
            // lengths for the call.
            unsafe { (vt.correct)(self.handle, &r, own.as_ptr(), own.len(), &o, err) }
        })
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
