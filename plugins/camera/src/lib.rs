//! `camera`: pixels of the corners of a known target (a checkerboard or a point list) seen by
//! a camera on the tip link (eye-in-hand) or fixed in the cell (eye-to-hand).
#![warn(missing_docs)]

pub mod info;
pub mod model;
