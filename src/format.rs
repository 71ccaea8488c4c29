//! Numbers for humans (terminal, report.md, report.html): the bottom floor of the core, used
//! by the pipeline, the reports and the commands alike.

/// Value and unit for humans: lengths in mm, angles in deg, other units as they are
/// (dimensionless `1` without a symbol).
pub fn human(v: f64, unit: &str) -> (f64, &str) {
    match unit {
        "m" => (v * 1e3, "mm"),
        "rad" => (v.to_degrees(), "deg"),
        "rad/(N*m)" => (v.to_degrees() * 1e3, "deg/(kN*m)"),
        "1" => (v, ""),
        other => (v, other),
    }
}

/// A value with its unit for humans ([`human`]): 4 decimals in mm and deg, scientific notation
/// in other units (compliances are ~1e-6); `+` sign if `signed`.
pub fn human_value(v: f64, unit: &str, signed: bool) -> String {
    let (x, u) = human(v, unit);
    let num = match (unit, signed) {
        ("m" | "rad" | "rad/(N*m)", true) => format!("{x:+.4}"),
        ("m" | "rad" | "rad/(N*m)", false) => format!("{x:.4}"),
        (_, true) => format!("{x:+.4e}"),
        (_, false) => format!("{x:.4e}"),
    };
    if u.is_empty() {
        num
    } else {
        format!("{num} {u}")
    }
}

/// A criterion value J for humans: mm^2, 6 decimals, scientific below 1e-3 mm^2.
fn cost_mm2(j: f64) -> String {
    let v = j * 1e6;
    if v != 0.0 && v.abs() < 1e-3 {
        format!("{v:.3e} mm^2")
    } else {
        format!("{v:.6} mm^2")
    }
}

/// J at the start and at the estimate, and how much lower: `a mm^2 -> b mm^2 (20.2x lower)`;
/// "to numerical zero" when the final J is below 1e-20 m^2 or the ratio above 1e12 (a noise-free
/// run), "higher" if it rose.
pub fn cost_summary(initial: f64, fin: f64) -> String {
    let how = if !(initial.is_finite() && fin.is_finite()) {
        "not finite".to_string()
    } else if fin < 1e-20 || initial > 1e12 * fin {
        "to numerical zero".to_string()
    } else if fin <= initial {
        format!("{:.1}x lower", initial / fin)
    } else {
        format!("{:.1}x higher", fin / initial)
    };
    format!("{} -> {} ({how})", cost_mm2(initial), cost_mm2(fin))
}
