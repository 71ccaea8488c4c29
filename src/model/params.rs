//! The parameter graph: every quantity calibration may change is a named parameter with a
//! nominal value, a current value, a unit and a status.

use globset::GlobBuilder;
pub use kincal_plugin_sdk::Unit;
use serde::Deserialize;

use crate::input::ValueError;

/// What the solver may do with a parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Status {
    /// Estimated, unbounded.
    Identify,
    /// Held at its current value.
    Fixed,
    /// Estimated within `[lo, hi]` (SI units).
    Bounded(f64, f64),
}

/// One named parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// Name as in DESIGN.md, e.g. `shoulder_lift_joint.a`, `tool.z`.
    pub name: String,
    /// Unit.
    pub unit: Unit,
    /// Nominal value (SI).
    pub nominal: f64,
    /// Current value (SI).
    pub value: f64,
    /// Status requested by the user (rules).
    pub status: Status,
    /// Prior knowledge `(mean, sigma)` (SI): the estimate is pulled toward `mean` with the
    /// weight of a measurement of standard deviation `sigma` (MAP), or `None`.
    pub prior: Option<(f64, f64)>,
}

/// An ordered list of parameters; kinematic parameters first, then plugin parameters.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ParamSet {
    /// The parameters.
    pub params: Vec<Param>,
}

/// A rule of the run config: `{match: glob, status: identify|fixed}` or
/// `{match: glob, bounds: [lo, hi], relative: bool}`, applied in order.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Rule {
    /// Glob on parameter names (`*`, `?`, `[..]`, `{a,b}`).
    #[serde(rename = "match")]
    pub pattern: String,
    /// `identify` or `fixed`.
    #[serde(default)]
    pub status: Option<String>,
    /// Bounds (in the config's units); with `relative: true`, relative to the nominal value.
    #[serde(default)]
    pub bounds: Option<[f64; 2]>,
    /// Bounds relative to nominal.
    #[serde(default)]
    pub relative: bool,
    /// Set the current (starting) value.
    #[serde(default)]
    pub value: Option<f64>,
    /// Prior knowledge (config units): `{sigma: S}` (mean = nominal) or `{sigma: S, mean: M}`.
    #[serde(default)]
    pub prior: Option<PriorSpec>,
}

/// `prior:` of a parameter rule, in the config's units.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PriorSpec {
    /// Standard deviation of the prior (> 0).
    pub sigma: f64,
    /// Mean (default: the nominal value).
    #[serde(default)]
    pub mean: Option<f64>,
}

/// Errors of rule application.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RuleError {
    /// The glob does not parse.
    #[error("parameters[{index}].match: invalid pattern `{pattern}`: {message}")]
    BadPattern {
        /// Rule index.
        index: usize,
        /// The pattern.
        pattern: String,
        /// Why.
        message: String,
    },
    /// No parameter matches the rule.
    #[error("parameters[{index}].match: `{pattern}` matches no parameter (known: {known})")]
    NoMatch {
        /// Rule index.
        index: usize,
        /// The pattern.
        pattern: String,
        /// A few known names.
        known: String,
    },
    /// The rule itself is inconsistent.
    #[error("parameters[{index}]: {message}")]
    Invalid {
        /// Rule index.
        index: usize,
        /// Why.
        message: String,
    },
}

impl ParamSet {
    /// Add a parameter with status `identify` and value = nominal; returns its index.
    pub fn push(&mut self, name: impl Into<String>, unit: Unit, nominal: f64) -> usize {
        self.params.push(Param {
            name: name.into(),
            unit,
            nominal,
            value: nominal,
            status: Status::Identify,
            prior: None,
        });
        self.params.len() - 1
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// True if there is no parameter.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Index of a parameter by name.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.params.iter().position(|p| p.name == name)
    }

    /// Current values.
    pub fn values(&self) -> Vec<f64> {
        self.params.iter().map(|p| p.value).collect()
    }

    /// Nominal values.
    pub fn nominals(&self) -> Vec<f64> {
        self.params.iter().map(|p| p.nominal).collect()
    }

    /// Apply rules in order. `length_scale` and `angle_scale` convert config units to SI
    /// (1.0 when the config declares none).
    pub fn apply_rules(
        &mut self,
        rules: &[Rule],
        length_scale: f64,
        angle_scale: f64,
    ) -> Result<(), RuleError> {
        for (index, rule) in rules.iter().enumerate() {
            let glob = GlobBuilder::new(&rule.pattern)
                .literal_separator(false)
                .build()
                .map_err(|e| RuleError::BadPattern {
                    index,
                    pattern: rule.pattern.clone(),
                    message: e.to_string(),
                })?
                .compile_matcher();
            let status = rule_status(index, rule)?;
            let mut hits = 0;
            for p in self.params.iter_mut().filter(|p| glob.is_match(&p.name)) {
                hits += 1;
                apply_rule(p, index, rule, status, length_scale, angle_scale)?;
            }
            if hits == 0 {
                let known: Vec<&str> = self
                    .params
                    .iter()
                    .take(6)
                    .map(|p| p.name.as_str())
                    .collect();
                let all: Vec<&str> = self.params.iter().map(|p| p.name.as_str()).collect();
                return Err(RuleError::NoMatch {
                    index,
                    pattern: crate::input::shorten(&rule.pattern),
                    known: format!(
                        "{}, ... ({} in all){}",
                        known.join(", "),
                        self.params.len(),
                        crate::input::did_you_mean(&rule.pattern, &all)
                    ),
                });
            }
        }
        Ok(())
    }
}

/// The status rule `index` sets (`None`: it keeps the status), the rule checked on its own.
fn rule_status(index: usize, rule: &Rule) -> Result<Option<Status>, RuleError> {
    let status = match (rule.status.as_deref(), rule.bounds) {
        (Some(_), Some(_)) => {
            return Err(RuleError::Invalid {
                index,
                message: "give either `status` or `bounds`, not both".into(),
            });
        }
        (Some("identify"), None) => Some(Status::Identify),
        (Some("fixed"), None) => Some(Status::Fixed),
        (Some(other), None) => {
            return Err(RuleError::Invalid {
                index,
                message: format!(
                    "status: unknown status `{other}` (use identify or fixed, or give bounds)"
                ),
            });
        }
        (None, Some([lo, hi])) => {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(RuleError::Invalid {
                    index,
                    message: format!("bounds: [{lo}, {hi}] is not an interval"),
                });
            }
            Some(Status::Bounded(lo, hi))
        }
        (None, None) => {
            if rule.value.is_none() && rule.prior.is_none() {
                return Err(RuleError::Invalid {
                    index,
                    message: format!(
                        "the rule for `{}` has no `status`, `bounds`, `value` or `prior`: it would do nothing \
                         (add `status: identify` or `status: fixed`)",
                        crate::input::shorten(&rule.pattern)
                    ),
                });
            }
            None
        }
    };
    if let Some(pr) = rule.prior
        && !(pr.sigma.is_finite() && pr.sigma > 0.0 && pr.mean.is_none_or(f64::is_finite))
    {
        return Err(RuleError::Invalid {
            index,
            message: "prior: sigma must be a positive number and mean finite".into(),
        });
    }
    if rule.relative && rule.bounds.is_none() {
        return Err(RuleError::Invalid {
            index,
            message: "relative: applies to `bounds`, and the rule has none".into(),
        });
    }
    if rule.value.is_some_and(|v| !v.is_finite()) {
        return Err(RuleError::Invalid {
            index,
            message: "value: must be a finite number".into(),
        });
    }
    Ok(status)
}

/// Apply rule `index` (whose status is `status`) to parameter `p`, which it matches.
fn apply_rule(
    p: &mut Param,
    index: usize,
    rule: &Rule,
    status: Option<Status>,
    length_scale: f64,
    angle_scale: f64,
) -> Result<(), RuleError> {
    let scale = match p.unit {
        Unit::Metre => length_scale,
        Unit::Radian => angle_scale,
        _ => 1.0,
    };
    let plausible = |key: &str, v: f64| -> Result<(), RuleError> {
        plausible_value(p.unit, v).map_err(|m| RuleError::Invalid {
            index,
            message: format!(
                "{key}: cannot be meant for `{}`: {m}",
                crate::input::shorten(&p.name)
            ),
        })
    };
    if let Some(v) = rule.value {
        plausible("value", v * scale)?;
        p.value = v * scale;
    }
    if let Some(pr) = rule.prior {
        let mean = pr.mean.map_or(p.nominal, |m| m * scale);
        plausible("prior.mean", mean)?;
        plausible("prior.sigma", pr.sigma * scale)?;
        p.prior = Some((mean, pr.sigma * scale));
    }
    p.status = match status {
        Some(Status::Bounded(lo, hi)) => {
            let (lo, hi) = (lo * scale, hi * scale);
            if rule.relative {
                Status::Bounded(p.nominal + lo, p.nominal + hi)
            } else {
                Status::Bounded(lo, hi)
            }
        }
        Some(s) => s,
        None => p.status,
    };
    if let Status::Bounded(lo, hi) = p.status {
        plausible("bounds", lo)?;
        plausible("bounds", hi)?;
        if status.is_some() {
            // a new interval must hold the start (nominal or the `value:`)
            let tol = 1e-12 * lo.abs().max(hi.abs()).max(p.value.abs());
            if !(p.value >= lo - tol && p.value <= hi + tol) {
                let (k, u) = display_scale(p.unit, scale);
                return Err(RuleError::Invalid {
                    index,
                    message: format!(
                        "bounds: [{}, {}] excludes the start value {} of `{}` (its nominal, start estimate or `value:`; config units{u}): widen the bounds, use `relative: true`, or set a `value:` inside them",
                        lo / k,
                        hi / k,
                        p.value / k,
                        crate::input::shorten(&p.name)
                    ),
                });
            }
        }
        p.value = p.value.clamp(lo, hi);
    }
    Ok(())
}

/// Largest magnitude of a rule number in a unit other than lengths and angles (compliance in
/// rad/(N m), dimensionless factors): beyond it the number cannot be meant.
pub const MAX_OTHER: f64 = 1e6;

/// An error if `v` (SI) cannot be meant for a parameter of `unit`: not finite, a length
/// beyond [`crate::input::MAX_LENGTH_M`], an angle beyond [`crate::input::MAX_ANGLE_RAD`], any
/// other value beyond [`MAX_OTHER`]. Checked before any solve (`value: 1e300` once ran for
/// minutes).
pub fn plausible_value(unit: Unit, v: f64) -> Result<(), ValueError> {
    match unit {
        Unit::Metre => crate::input::check_length(v),
        Unit::Radian => crate::input::check_angle(v),
        _ if !v.is_finite() => Err(ValueError::NotFinite(v)),
        _ if v.abs() > MAX_OTHER => Err(ValueError::Other {
            value: v,
            unit: unit.symbol(),
            max: MAX_OTHER,
        }),
        _ => Ok(()),
    }
}

/// The factor from SI to the config's units of `unit` (`scale` of the rule) and a label.
fn display_scale(unit: Unit, scale: f64) -> (f64, String) {
    match unit {
        Unit::Metre | Unit::Radian => (scale, String::new()),
        u => (1.0, format!(", {}", u.symbol())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set() -> ParamSet {
        let mut s = ParamSet::default();
        s.push("j1.theta", Unit::Radian, 0.0);
        s.push("j1.d", Unit::Metre, 0.18);
        s.push("tool.x", Unit::Metre, 0.0);
        s
    }

    #[test]
    fn rules_apply_in_order_with_units() {
        let mut s = set();
        let rules = vec![
            Rule {
                pattern: "*".into(),
                status: Some("fixed".into()),
                bounds: None,
                relative: false,
                value: None,
                prior: None,
            },
            Rule {
                pattern: "j1.*".into(),
                status: None,
                bounds: Some([-1.0, 1.0]),
                relative: true,
                value: None,
                prior: None,
            },
        ];
        s.apply_rules(&rules, 1e-3, 1.0).unwrap();
        assert_eq!(
            s.params[1].status,
            Status::Bounded(0.18 - 1e-3, 0.18 + 1e-3)
        );
        assert_eq!(s.params[0].status, Status::Bounded(-1.0, 1.0));
        assert_eq!(s.params[2].status, Status::Fixed);
    }

    #[test]
    fn a_rule_matching_nothing_is_an_error() {
        let mut s = set();
        let rules = vec![Rule {
            pattern: "elbow.*".into(),
            status: Some("fixed".into()),
            bounds: None,
            relative: false,
            value: None,
            prior: None,
        }];
        let e = s.apply_rules(&rules, 1.0, 1.0).unwrap_err();
        assert!(
            e.to_string().contains("`elbow.*` matches no parameter"),
            "{e}"
        );
    }
}
