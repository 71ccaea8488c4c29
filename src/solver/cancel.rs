//! Stopping a solve from outside, between iterations: [`request`] sets a process-wide flag
//! that every solver loop reads before each iteration (it then ends with
//! [`Status::Cancelled`](crate::Status::Cancelled), a status that is not converged, so
//! nothing is published as a calibration); [`clear`] before the next run. The CLI never sets
//! it; the Python package sets it from its Ctrl-C handler while a run holds no GIL.

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Ask every running solve to stop before its next iteration (async-signal-safe: one atomic
/// store).
pub fn request() {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Withdraw a request (before a new run).
pub fn clear() {
    REQUESTED.store(false, Ordering::SeqCst);
}

/// Whether a stop was requested.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}
