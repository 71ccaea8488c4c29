//! Test fixture: a shared library that is not a kincal plugin (no entry symbol).

/// Some unrelated exported function.
#[unsafe(no_mangle)]
pub extern "C" fn not_a_kincal_plugin() -> i32 {
    42
}
