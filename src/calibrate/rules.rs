//! Stage 4, *rules* ([`apply_rules`]): the default priors of `identifiability.prior`, then the
//! config's `parameters:` rules (status, bounds, priors) over the started parameters; the TCP
//! fixed when no measurement uses it ([`crate::identify::tool_unused`]).

use super::priors::default_priors;
use crate::config::Config;
use crate::problem::Problem;
use crate::run::RunError;

/// Stage 4: the default priors and the `parameters:` rules applied to `problem`; returns the
/// parameters with the automatic (`prior_scale: auto`) tolerance prior and its sigma at scale
/// 1 (those whose rule gives a `prior:` of its own keep that one and are not returned).
pub(super) fn apply_rules(
    cfg: &Config,
    problem: &mut Problem,
) -> Result<Vec<(usize, f64)>, RunError> {
    let auto_prior = default_priors(cfg, problem)?;
    problem
        .params
        .apply_rules(&cfg.raw.parameters, cfg.units.length, cfg.units.angle)
        .map_err(|e| cfg.invalid(e.to_string()))?;
    // No measurement uses the TCP (each carries its own offsets on the tip link): fixed at
    // its start, whatever the rules say (its Jacobian columns are zero).
    if crate::identify::tool_unused(problem) {
        for i in problem.model.tool_params {
            problem.params.params[i].status = crate::params::Status::Fixed;
            problem.params.params[i].prior = None;
        }
    }
    // Rules with their own `prior:` keep it.
    Ok(auto_prior
        .into_iter()
        .filter(|&(i, s0)| {
            let p = &problem.params.params[i];
            p.prior == Some((p.nominal, s0))
        })
        .collect())
}
