//! Ctrl-C during a run that holds no GIL: while a [`Guard`] lives, SIGINT also requests
//! [`kincal_solver::cancel`] (the solvers stop before their next iteration); Python's own
//! handler still runs (chained), so the interpreter raises `KeyboardInterrupt` once the run
//! returns ([`Guard::finish`]).

use pyo3::prelude::*;

/// The SIGINT action of one run.
pub struct Guard {
    #[cfg(unix)]
    id: Option<signal_hook_registry::SigId>,
}

impl Guard {
    /// Clear an old request and hook SIGINT (a failure to hook leaves Ctrl-C to Python alone,
    /// which then interrupts after the run).
    pub fn new() -> Guard {
        kincal_solver::cancel::clear();
        #[cfg(unix)]
        {
            // SAFETY: the action is one atomic store, async-signal-safe.
            let id = unsafe {
                signal_hook_registry::register(libc_sigint(), kincal_solver::cancel::request)
            };
            Guard { id: id.ok() }
        }
        #[cfg(not(unix))]
        Guard {}
    }

    /// After the run: `KeyboardInterrupt` if Ctrl-C stopped it (Python's handler, or ours
    /// when Python's does not raise), else `Ok`.
    pub fn finish(self, py: Python<'_>) -> PyResult<()> {
        drop(self);
        if kincal_solver::cancel::requested() {
            kincal_solver::cancel::clear();
            py.check_signals()?;
            return Err(pyo3::exceptions::PyKeyboardInterrupt::new_err(
                "the run was stopped by Ctrl-C",
            ));
        }
        Ok(())
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        #[cfg(unix)]
        if let Some(id) = self.id.take() {
            signal_hook_registry::unregister(id);
        }
    }
}

/// SIGINT (2 on every unix).
#[cfg(unix)]
fn libc_sigint() -> std::os::raw::c_int {
    2
}
