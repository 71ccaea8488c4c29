//! The primitives every side of the C ABIs shares (status codes, handles, slices from
//! pointers): the bottom of the SDK's ABI modules, re-exported by [`crate::abi`].
#![allow(unsafe_code)]

use crate::PluginError;
use std::ffi::c_void;

/// Success.
pub const STATUS_OK: i32 = 0;
/// [`PluginError::Config`].
pub const STATUS_CONFIG: i32 = 1;
/// [`PluginError::Data`].
pub const STATUS_DATA: i32 = 2;
/// [`PluginError::Other`] or a malformed call.
pub const STATUS_OTHER: i32 = 3;
/// The plugin panicked inside the call (the message is the panic message).
pub const STATUS_PANIC: i32 = 4;

/// Opaque handle of a measurement created by a plugin.
pub type Handle = *mut c_void;

/// A slice from a pointer and a length; empty when `len == 0` or the pointer is null.
///
/// # Safety
/// If `len > 0` and `ptr` is non-null, `ptr` must point to `len` initialised, aligned values
/// that stay valid and unaliased by writers for `'a`.
pub unsafe fn slice<'a, T>(ptr: *const T, len: usize) -> &'a [T] {
    if len == 0 || ptr.is_null() {
        &[]
    } else {
        // SAFETY: guaranteed by the caller (non-null, aligned, `len` valid values).
        unsafe { std::slice::from_raw_parts(ptr, len) }
    }
}

/// A mutable slice from a pointer and a length; empty when `len == 0` or the pointer is null.
///
/// # Safety
/// As [`slice()`], and nothing else may access the memory for `'a`.
pub unsafe fn slice_mut<'a, T>(ptr: *mut T, len: usize) -> &'a mut [T] {
    if len == 0 || ptr.is_null() {
        &mut []
    } else {
        // SAFETY: guaranteed by the caller (non-null, aligned, exclusive, `len` values).
        unsafe { std::slice::from_raw_parts_mut(ptr, len) }
    }
}

/// The status code of a plugin error.
pub fn status_of(e: &PluginError) -> i32 {
    match e {
        PluginError::Config(_) => STATUS_CONFIG,
        PluginError::Data(_) => STATUS_DATA,
        PluginError::Other(_) => STATUS_OTHER,
    }
}
