//! Stage 4, *rules* ([`apply_rules`]): the default priors of `identifiability.prior`, then the
//! config's `parameters:` rules (status, bounds, priors) over the started parameters.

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
    // Rules with their own `prior:` keep it.
    Ok(auto_prior
        .into_iter()
        .filter(|&(i, s0)| {
            let p = &problem.params.params[i];
            p.prior == Some((p.nominal, s0))
        })
        .collect())
}
