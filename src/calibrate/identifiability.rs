//! Stage 5, *identify* ([`identifiability`]): which parameters the data determines, and why
//! not ([`crate::identify::analyse`] with the config's `identifiability.scale_length`).

use crate::config::Config;
use crate::identify::{self, Identifiability};
use crate::problem::Problem;
use crate::run::RunError;

/// Stage 5: the structural identifiability of the ruled problem.
pub(super) fn identifiability(
    cfg: &Config,
    problem: &Problem,
) -> Result<Identifiability, RunError> {
    let opts = identify::Options {
        scale_length: cfg
            .raw
            .identifiability
            .as_ref()
            .and_then(|i| i.scale_length.clone()),
    };
    identify::analyse(problem, &opts).map_err(|e| cfg.invalid(e.to_string()).into())
}
