//! URDF robot models (placeholder; filled in by the URDF work).
