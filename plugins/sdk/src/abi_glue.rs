//! The plugin-side glue both C ABIs share ([`crate::abi`] for measurements,
//! [`crate::abi_extension`] for model extensions): strings handed to the host, every call
//! inside `catch_unwind`, the objects behind handles, the factory description and the JSON
//! arguments. Written once; each vtable only adds the calls of its own trait.
#![allow(unsafe_code)]

use crate::PluginError;
use crate::abi_base::{Handle, STATUS_OK, STATUS_PANIC, status_of};
use std::ffi::{CString, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};

/// Allocate a C string for the host (interior NULs are replaced).
fn c_string(s: String) -> *mut c_char {
    let s = s.replace('\0', "\u{FFFD}");
    CString::new(s).unwrap_or_default().into_raw()
}

/// Write `s` to `*dst` if `dst` is non-null.
///
/// # Safety
/// `dst` is null or valid for a write of a pointer.
pub(crate) unsafe fn put_string(dst: *mut *mut c_char, s: String) {
    if !dst.is_null() {
        // SAFETY: non-null and writable by the caller's contract.
        unsafe { *dst = c_string(s) };
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "panic with a non-string payload".to_string()
    }
}

/// Run `f` with panics caught; errors and panics become a status code and a message in `*err`.
///
/// # Safety
/// `err` is null or valid for a write of a pointer.
pub(crate) unsafe fn guard(
    err: *mut *mut c_char,
    f: impl FnOnce() -> Result<(), PluginError>,
) -> i32 {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => STATUS_OK,
        Ok(Err(e)) => {
            let msg = match &e {
                PluginError::Config(m) | PluginError::Data(m) | PluginError::Other(m) => m.clone(),
            };
            // SAFETY: forwarded from the caller.
            unsafe { put_string(err, msg) };
            status_of(&e)
        }
        Err(payload) => {
            // SAFETY: forwarded from the caller.
            unsafe { put_string(err, panic_message(payload.as_ref())) };
            STATUS_PANIC
        }
    }
}

/// `free_string` of every vtable: release a string this library allocated.
///
/// # Safety
/// `s` is null or came from [`put_string`] of this library and is freed once.
pub(crate) unsafe extern "C" fn free_string_impl(s: *mut c_char) {
    if !s.is_null() {
        // SAFETY: `s` came from `CString::into_raw` in this library (contract); freed once.
        let _ = catch_unwind(|| drop(unsafe { CString::from_raw(s) }));
    }
}

/// A handle for the host: the object boxed once more (a thin pointer).
pub(crate) fn into_handle<T: ?Sized>(object: Box<T>) -> Handle {
    Box::into_raw(Box::new(object)).cast()
}

/// `destroy` of every vtable: drop the object behind a handle (a panic inside is swallowed).
///
/// # Safety
/// `m` is null or came from [`into_handle`] with the same `T` and is destroyed once.
pub(crate) unsafe extern "C" fn destroy_impl<T: ?Sized>(m: Handle) {
    if !m.is_null() {
        // SAFETY: `m` came from `Box::into_raw` in `into_handle`; the host destroys it once.
        let b = unsafe { Box::from_raw(m.cast::<Box<T>>()) };
        let _ = catch_unwind(AssertUnwindSafe(move || drop(b)));
    }
}

/// The object behind a handle; `what` names it in the error of a null handle.
///
/// # Safety
/// `m` is null or came from [`into_handle`] with the same `T` and is not destroyed yet.
pub(crate) unsafe fn object<'a, T: ?Sized>(m: Handle, what: &str) -> Result<&'a T, PluginError> {
    if m.is_null() {
        return Err(PluginError::Other(format!("null {what} handle")));
    }
    // SAFETY: `into_handle` made the handle from `Box<Box<T>>`; alive per contract.
    Ok(unsafe { &**(m as *const Box<T>) })
}

/// The factory description both `describe` functions return:
/// `{"type_name", "version", "config_keys", "parameters", "sdk_version"}`.
pub(crate) fn describe_json(
    type_name: &str,
    version: &str,
    config_keys: &[&str],
    parameters: &[&str],
) -> String {
    serde_json::json!({
        "type_name": type_name,
        "version": version,
        "config_keys": config_keys,
        "parameters": parameters,
        "sdk_version": env!("CARGO_PKG_VERSION"),
    })
    .to_string()
}

/// A JSON argument of `create` (config block, robot description): empty bytes are `{}`.
pub(crate) fn json_or_empty(bytes: &[u8]) -> Result<serde_json::Value, serde_json::Error> {
    if bytes.is_empty() {
        Ok(serde_json::Value::Object(Default::default()))
    } else {
        serde_json::from_slice(bytes)
    }
}

/// An optional output buffer of the host: `None` for a null pointer ("not wanted").
///
/// # Safety
/// As [`crate::abi_base::slice_mut`] when `ptr` is non-null.
pub(crate) unsafe fn optional_mut<'a>(ptr: *mut f64, len: usize) -> Option<&'a mut [f64]> {
    // SAFETY: forwarded to the caller.
    (!ptr.is_null()).then(|| unsafe { crate::abi_base::slice_mut(ptr, len) })
}

/// The error of a required output pointer the host passed null.
pub(crate) fn null_output() -> PluginError {
    PluginError::Other("null output".into())
}
