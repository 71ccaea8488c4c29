//! The record of a `model: auto` selection ([`Selection`]): the candidates tried, their
//! held-out error and cost, and the one chosen. Made by [`crate::select`], carried on the
//! [`crate::run::Run`] it prepared and shown by the terminal, `report.md` and `report.json`.

use serde::Serialize;

/// One candidate of a selection.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CandidateRow {
    /// What it is: error model, weak policy, prior scale and extensions
    /// (e.g. `full weak=hold prior=1x +elastostatic`).
    pub candidate: String,
    /// Geometric mean of its held-out error over the folds (in [`Selection::unit`]: m, or px
    /// for camera data; NaN when it could not be scored).
    pub held_out: f64,
    /// Wall time of its cross-validation (s).
    pub seconds: f64,
    /// Held-out groups it was scored on (left-out placements or sets, or pose folds).
    pub fits: usize,
    /// The winner.
    pub chosen: bool,
    /// Why it was not scored (a fold failed, the data does not support it), if so.
    pub note: Option<String>,
}

/// A `model: auto` selection.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Selection {
    /// How the data was split (`measurement`, `folds=K`, `series`, `pose=K`), or `none` when it
    /// could not be (then `fallback` says what was used instead).
    pub by: String,
    /// The subsample the candidates were scored on (large data; e.g. `1 in 10 rows of 1 in 10
    /// series`), if any: the winner's fit uses every row.
    pub subsample: Option<String>,
    /// Relative tie tolerance: a candidate within it of the best held-out error counts as tied,
    /// and the simplest tied one wins.
    pub tie: f64,
    /// The unit of the candidates' held-out errors: `m` (probe-point consistency, the left-out
    /// RMS of tracker / pose points) or `px` (the left-out RMS of camera image points).
    pub unit: String,
    /// Every candidate tried, in order.
    pub candidates: Vec<CandidateRow>,
    /// What the winner is (the label of the chosen candidate, or the fallback default).
    pub chosen: String,
    /// The default used without cross-validation, and why, if so.
    pub fallback: Option<String>,
    /// The default priors in the winner (stated in the report).
    pub priors: String,
}

impl Selection {
    /// The factor and symbol the held-out errors are shown in: mm for `m`, px for `px`
    /// ([`crate::evaluate::display_symbol`]).
    pub fn display_unit(&self) -> (f64, &str) {
        crate::evaluate::display_symbol(&self.unit)
    }
}

/// The candidates table: one line per candidate (held-out error in mm, or px for camera data;
/// cost), the winner marked `*`, then the choice.
pub fn table(s: &Selection) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "model selection (model: auto) by {}-grouped cross-validation{}; ties within {:.0} % go to the simplest",
        s.by,
        (s.subsample.as_ref()).map_or(String::new(), |x| format!(" on a subsample ({x})")),
        s.tie * 100.0
    );
    let (factor, sym) = s.display_unit();
    if !s.candidates.is_empty() {
        let _ = writeln!(
            out,
            "  {:<46} {:>14} {:>9} {:>5}",
            "candidate",
            format!("held-out ({sym})"),
            "cost (s)",
            "groups"
        );
    }
    for c in &s.candidates {
        let err = if c.held_out.is_finite() {
            format!("{:.4}", c.held_out * factor)
        } else {
            "-".into()
        };
        let _ = writeln!(
            out,
            "{} {:<46} {:>14} {:>9.2} {:>5}{}",
            if c.chosen { "*" } else { " " },
            c.candidate,
            err,
            c.seconds,
            c.fits,
            c.note
                .as_deref()
                .map(|n| format!("  ({n})"))
                .unwrap_or_default()
        );
    }
    if let Some(f) = &s.fallback {
        let _ = writeln!(out, "  no cross-validation: {f}");
    }
    let _ = writeln!(out, "chosen: {}; priors: {}", s.chosen, s.priors);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_marks_the_winner_and_shows_millimetres() {
        let row = |c: &str, e: f64, chosen: bool| CandidateRow {
            candidate: c.into(),
            held_out: e,
            seconds: 0.5,
            fits: 2,
            chosen,
            note: None,
        };
        let s = Selection {
            by: "series".into(),
            subsample: None,
            tie: 0.01,
            unit: "m".into(),
            candidates: vec![row("dh", 2.5e-4, false), row("full", 2.0e-4, true)],
            chosen: "full".into(),
            fallback: None,
            priors: "none".into(),
        };
        let t = table(&s);
        assert!(t.contains("* full"), "{t}");
        assert!(t.contains("0.2000") && t.contains("0.2500"), "{t}");
        assert!(t.contains("within 1 %"), "{t}");
    }
}
