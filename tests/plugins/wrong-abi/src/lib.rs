//! Test fixture: what a plugin built against a future SDK (ABI major 2) exports: the entry
//! symbol of major 2 only, with a header saying so.

use kincal_plugin_sdk::abi::AbiHeader;

/// Header of the (imaginary) ABI 2 vtable.
#[repr(C)]
pub struct VTableV2 {
    header: AbiHeader,
}

static VTABLE: VTableV2 = VTableV2 {
    header: AbiHeader {
        abi_major: 2,
        abi_minor: 0,
        struct_size: std::mem::size_of::<VTableV2>() as u32,
    },
};

/// The entry point of ABI major 2.
#[unsafe(no_mangle)]
pub extern "C" fn kincal_plugin_entry_v2() -> *const VTableV2 {
    &VTABLE
}
