//! The standard DH form of a chain (placeholder; filled in by the URDF work).
