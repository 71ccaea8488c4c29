//! SVG plots of calibration results (returned as SVG text; writing them is the caller's job).
//!
//! All values are in millimetres. The y axis is logarithmic when the data span a large ratio
//! (more than 20 between the largest and smallest value, all values positive), linear from zero
//! otherwise. Non-finite values are not drawn; how many were left out is said under the x axis.
//! The nominal model is drawn in grey and the calibrated one in blue, as in the seed paper's Fig. 4.

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, Ranged, ValueFormatter};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// Why a plot could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// There is no finite value to plot.
    #[error("plot `{title}`: no finite values to plot (or all beyond 1e12 mm)")]
    NoData {
        /// The plot's title.
        title: String,
    },
    /// The drawing backend failed.
    #[error("plot `{title}`: drawing failed: {message}")]
    Drawing {
        /// The plot's title.
        title: String,
        /// The backend's message.
        message: String,
    },
}

const WIDTH: u32 = 960;
const HEIGHT: u32 = 540;
const FONT: &str = "sans-serif";
/// The nominal model (grey, as in the seed paper's Fig. 4).
const NOMINAL: RGBColor = RGBColor(128, 128, 128);
/// The calibrated model (blue).
const CALIBRATED: RGBColor = RGBColor(31, 119, 180);
/// Colours for several models (tab10).
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
/// Above this ratio of largest to smallest value the y axis is logarithmic...
const LOG_RATIO: f64 = 20.0;
/// ... unless the ratio is beyond this (then a linear axis shows the large values).
const MAX_LOG_RATIO: f64 = 1e9;
/// Values beyond this magnitude (mm) are not drawn (they are reported as not shown).
const MAX_ABS: f64 = 1e12;

/// A value that can be drawn.
fn drawable(v: f64) -> bool {
    v.is_finite() && v.abs() <= MAX_ABS
}

/// One set of points with a legend entry.
struct Series {
    label: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
    line: bool,
    filled: bool,
}

/// Everything a plot shows, independent of the y scale.
struct Spec<'a> {
    title: &'a str,
    x_desc: String,
    y_desc: &'a str,
    x: (f64, f64),
    /// Named groups: (centre x, name), drawn under the axis instead of numeric x labels.
    groups: Vec<(f64, String)>,
    /// Vertical separator lines.
    separators: Vec<f64>,
    series: Vec<Series>,
    /// Horizontal bars (x0, x1, y, colour), e.g. group means.
    bars: Vec<(f64, f64, f64, RGBColor)>,
}

fn stats(v: &[f64]) -> (usize, f64, f64) {
    let f: Vec<f64> = v.iter().copied().filter(|&x| drawable(x)).collect();
    if f.is_empty() {
        return (0, f64::NAN, f64::NAN);
    }
    let mean = f.iter().sum::<f64>() / f.len() as f64;
    let max = f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (f.len(), mean, max)
}

fn mm(v: f64) -> String {
    let a = v.abs();
    if !v.is_finite() {
        "-".into()
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else if a >= 0.01 {
        format!("{v:.3}")
    } else {
        format!("{v:.2e}")
    }
}

fn legend(name: &str, v: &[f64]) -> String {
    let (n, mean, max) = stats(v);
    if n == 0 {
        format!("{name} (no values to show)")
    } else {
        format!("{name}: mean {} mm, max {} mm", mm(mean), mm(max))
    }
}

fn skipped_note(count: usize) -> String {
    if count == 0 {
        String::new()
    } else {
        format!("   ({count} non-finite or huge value(s) not shown)")
    }
}

fn non_finite(v: &[f64]) -> usize {
    v.iter().filter(|&&x| !drawable(x)).count()
}

/// Points `(index + 1, value)` of the finite values.
fn indexed(v: &[f64]) -> Vec<(f64, f64)> {
    v.iter()
        .enumerate()
        .filter(|(_, y)| drawable(**y))
        .map(|(i, &y)| ((i + 1) as f64, y))
        .collect()
}

fn render(spec: &Spec<'_>) -> Result<String, PlotError> {
    let ys: Vec<f64> = spec
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .collect();
    if ys.is_empty() {
        return Err(PlotError::NoData {
            title: spec.title.to_string(),
        });
    }
    let max = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let log = min > 0.0 && max / min > LOG_RATIO && max / min <= MAX_LOG_RATIO;
    let fail = |message: String| PlotError::Drawing {
        title: spec.title.to_string(),
        message,
    };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        if log {
            // Head room above the data for the legend.
            draw(&root, spec, (min / 1.5..max * 6.0).log_scale()).map_err(fail)?;
        } else {
            let (lo, hi) = (min.min(0.0), max.max(0.0));
            let span = if hi > lo { hi - lo } else { 1.0 };
            draw(
                &root,
                spec,
                lo - 0.02 * span * f64::from(u8::from(lo < 0.0))..hi + 0.3 * span,
            )
            .map_err(fail)?;
        }
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    Ok(svg)
}

fn draw<Y>(root: &DrawingArea<SVGBackend<'_>, Shift>, spec: &Spec<'_>, y: Y) -> Result<(), String>
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    let grouped = !spec.groups.is_empty();
    let mut chart = ChartBuilder::on(root)
        .caption(spec.title, (FONT, 22))
        .margin(12)
        .x_label_area_size(if grouped { 56 } else { 44 })
        .y_label_area_size(70)
        .build_cartesian_2d(spec.x.0..spec.x.1, y)
        .map_err(e)?;
    let x_fmt = |x: &f64| {
        if (x - x.round()).abs() < 1e-9 {
            format!("{}", x.round() as i64)
        } else {
            String::new()
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(spec.x_desc.as_str())
        .y_desc(spec.y_desc)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .x_label_formatter(&x_fmt);
    if grouped {
        mesh.x_labels(0).disable_x_mesh();
    } else {
        // At most one label per integer index, so that no tick is left without a label.
        mesh.x_labels(((spec.x.1 - spec.x.0).ceil() as usize + 1).clamp(2, 12));
    }
    mesh.draw().map_err(e)?;

    for &x in &spec.separators {
        let (top, bottom) = (chart.y_range().end, chart.y_range().start);
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x, bottom), (x, top)],
                RGBColor(190, 190, 190),
            )))
            .map_err(e)?;
    }
    let many = spec
        .series
        .iter()
        .map(|s| s.points.len())
        .max()
        .unwrap_or(0)
        > 200;
    let radius = if many { 2 } else { 3 };
    for s in &spec.series {
        let color = s.color;
        if s.line && s.points.len() > 1 {
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied(),
                    color.stroke_width(1),
                ))
                .map_err(e)?;
        }
        let style = if s.filled {
            color.filled()
        } else {
            color.stroke_width(1)
        };
        let filled = s.filled;
        chart
            .draw_series(s.points.iter().map(|&p| Circle::new(p, radius, style)))
            .map_err(e)?
            .label(s.label.as_str())
            .legend(move |(x, y)| {
                let mark = if filled {
                    color.filled()
                } else {
                    color.stroke_width(1)
                };
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(-8, 0), (8, 0)], color.stroke_width(2))
                    + Circle::new((0, 0), 3, mark)
            });
    }
    for &(x0, x1, yv, color) in &spec.bars {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x0, yv), (x1, yv)],
                color.stroke_width(3),
            )))
            .map_err(e)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(170, 170, 170))
        .draw()
        .map_err(e)?;

    if grouped {
        let bottom = chart.y_range().start;
        let group_px = {
            let a = chart.backend_coord(&(0.0, bottom)).0;
            let b = chart.backend_coord(&(1.0, bottom)).0;
            (b - a).abs().max(1)
        };
        let max_chars = ((group_px as f64 / 7.5) as usize).max(3);
        let style = TextStyle::from((FONT, 13).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
        for (x, name) in &spec.groups {
            let (px, py) = chart.backend_coord(&(*x, bottom));
            let shown = if name.chars().count() > max_chars {
                let keep: String = name
                    .chars()
                    .rev()
                    .take(max_chars.saturating_sub(1))
                    .collect::<Vec<_>>()
                    .into_iter()
                    .rev()
                    .collect();
                format!("…{keep}")
            } else {
                name.clone()
            };
            root.draw(&Text::new(shown, (px, py + 8), style.clone()))
                .map_err(e)?;
        }
    }
    Ok(())
}

/// The seed paper's Fig. 4: the distance of every pair (or pose) before (`nominal`, grey) and
/// after (`calibrated`, blue) calibration, in index order, in mm; the y axis is logarithmic if the
/// values span a ratio above 20. The legend gives the mean and the maximum of each.
/// Error if neither input has a finite value.
pub fn distances_svg(
    title: &str,
    before_mm: &[f64],
    after_mm: &[f64],
) -> Result<String, PlotError> {
    let n = before_mm.len().max(after_mm.len()).max(1);
    let spec = Spec {
        title,
        x_desc: format!(
            "pair / pose index{}",
            skipped_note(non_finite(before_mm) + non_finite(after_mm))
        ),
        y_desc: "distance (mm)",
        x: (0.0, n as f64 + 1.0),
        groups: Vec::new(),
        separators: Vec::new(),
        series: vec![
            Series {
                label: legend("nominal", before_mm),
                color: NOMINAL,
                points: indexed(before_mm),
                line: true,
                filled: false,
            },
            Series {
                label: legend("calibrated", after_mm),
                color: CALIBRATED,
                points: indexed(after_mm),
                line: true,
                filled: true,
            },
        ],
        bars: Vec::new(),
    };
    render(&spec)
}

/// Residuals per series: for every series `(name, before_mm, after_mm)` one group on the x axis,
/// holding the residual of each pose (distance of its tool point from the series mean, mm) with
/// the nominal model (grey, left half) and the calibrated one (blue, right half), and a bar at
/// each mean. Error if there is no finite value at all.
pub fn residuals_svg(
    title: &str,
    series: &[(String, Vec<f64>, Vec<f64>)],
) -> Result<String, PlotError> {
    let mut before = Series {
        label: String::new(),
        color: NOMINAL,
        points: Vec::new(),
        line: false,
        filled: false,
    };
    let mut after = Series {
        label: String::new(),
        color: CALIBRATED,
        points: Vec::new(),
        line: false,
        filled: true,
    };
    let mut groups = Vec::new();
    let mut bars = Vec::new();
    let mut skipped = 0;
    let (mut all_before, mut all_after) = (Vec::new(), Vec::new());
    for (g, (name, b, a)) in series.iter().enumerate() {
        let centre = g as f64;
        groups.push((centre, name.clone()));
        for (vals, side, out, color) in [
            (b, -1.0, &mut before, NOMINAL),
            (a, 1.0, &mut after, CALIBRATED),
        ] {
            skipped += non_finite(vals);
            let m = vals.len().max(1) as f64;
            // Spread the poses in order over each half of the group (0.04 to 0.40 from its centre).
            for (i, &v) in vals.iter().enumerate() {
                if drawable(v) {
                    let t = if vals.len() > 1 {
                        i as f64 / (m - 1.0)
                    } else {
                        0.5
                    };
                    let x0 = if side < 0.0 {
                        centre - 0.40
                    } else {
                        centre + 0.04
                    };
                    out.points.push((x0 + 0.36 * t, v));
                }
            }
            let (n, mean, _) = stats(vals);
            if n > 0 {
                let (x0, x1) = if side < 0.0 {
                    (centre - 0.42, centre - 0.02)
                } else {
                    (centre + 0.02, centre + 0.42)
                };
                bars.push((x0, x1, mean, color));
            }
        }
        all_before.extend_from_slice(b);
        all_after.extend_from_slice(a);
    }
    before.label = legend("nominal", &all_before);
    after.label = legend("calibrated", &all_after);
    let n = series.len();
    let spec = Spec {
        title,
        x_desc: format!("series (bars: series mean){}", skipped_note(skipped)),
        y_desc: "residual from series mean (mm)",
        x: (-0.5, n.max(1) as f64 - 0.5),
        groups,
        separators: (1..n).map(|g| g as f64 - 0.5).collect(),
        series: vec![before, after],
        bars,
    };
    render(&spec)
}

/// Validation: the deviation (mm) of every point for several models `(name, deviations)`, one
/// coloured line with markers per model, against the point index; the legend gives each model's
/// mean and maximum. Error if there is no finite value at all.
pub fn deviations_svg(title: &str, models: &[(String, Vec<f64>)]) -> Result<String, PlotError> {
    let n = models.iter().map(|m| m.1.len()).max().unwrap_or(0).max(1);
    let series = models
        .iter()
        .enumerate()
        .map(|(k, (name, v))| Series {
            label: legend(name, v),
            color: PALETTE[k % PALETTE.len()],
            points: indexed(v),
            line: true,
            filled: k < PALETTE.len(),
        })
        .collect();
    let skipped = models.iter().map(|m| non_finite(&m.1)).sum();
    let spec = Spec {
        title,
        x_desc: format!("point index{}", skipped_note(skipped)),
        y_desc: "deviation (mm)",
        x: (0.0, n as f64 + 1.0),
        groups: Vec::new(),
        separators: Vec::new(),
        series,
        bars: Vec::new(),
    };
    render(&spec)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(svg: &str, needles: &[&str]) {
        assert!(
            svg.trim_start().starts_with("<svg"),
            "{}",
            &svg[..svg.len().min(200)]
        );
        assert!(svg.trim_end().ends_with("</svg>"));
        for n in needles {
            assert!(svg.contains(n), "missing `{n}`");
        }
    }

    #[test]
    fn distances_plot_is_svg_with_title_and_legend() {
        let before: Vec<f64> = (0..630)
            .map(|i| 3.0 + 5.0 * ((i as f64) * 0.37).sin().abs())
            .collect();
        let after: Vec<f64> = (0..630)
            .map(|i| 0.1 + 0.2 * ((i as f64) * 0.91).cos().abs())
            .collect();
        let svg = distances_svg("UR10e: distances in all pairs", &before, &after).unwrap();
        check(
            &svg,
            &[
                "UR10e: distances in all pairs",
                "nominal",
                "calibrated",
                "distance (mm)",
                "pair / pose index",
            ],
        );
        // small ratio: linear axis works too
        let svg = distances_svg("lin", &[1.0, 2.0], &[0.5, 0.9]).unwrap();
        check(&svg, &["lin", "nominal", "calibrated"]);
    }

    #[test]
    fn empty_and_non_finite_inputs_do_not_panic() {
        assert!(matches!(
            distances_svg("t", &[], &[]),
            Err(PlotError::NoData { .. })
        ));
        assert!(matches!(
            distances_svg("t", &[f64::NAN], &[f64::INFINITY]),
            Err(PlotError::NoData { .. })
        ));
        let svg = distances_svg("t", &[1.0, f64::NAN, 2.0], &[]).unwrap();
        check(
            &svg,
            &[
                "1 non-finite or huge value(s) not shown",
                "calibrated (no values to show)",
            ],
        );
        let svg = distances_svg("t", &[0.0, 0.0], &[0.0]).unwrap();
        check(&svg, &["nominal"]);
        for (b, a) in [
            (vec![-1.0, 1e300], vec![f64::MIN_POSITIVE]),
            (vec![f64::MAX, f64::MIN_POSITIVE], vec![1.0]),
            (vec![-f64::MAX, f64::MAX], vec![0.0]),
            (vec![-3.0, -1.0], vec![-2.0]),
            (vec![5.0; 3], vec![5.0]),
            (vec![1e3, 2e-6], vec![1e-6]),
            (vec![1e12, 1e-12], vec![f64::MIN_POSITIVE]),
            (vec![1e-300, 2e-300], vec![5e-324]),
            (vec![1.0, 1.0 + 1e-15], vec![1.0]),
        ] {
            let svg = distances_svg("t", &b, &a).unwrap();
            check(&svg, &["nominal"]);
        }
        assert!(residuals_svg("t", &[]).is_err());
        assert!(residuals_svg("t", &[("a".into(), vec![], vec![f64::NAN])]).is_err());
        assert!(deviations_svg("t", &[]).is_err());
        assert!(deviations_svg("t", &[("m".into(), vec![])]).is_err());
        let svg = deviations_svg("t", &[("m".into(), vec![f64::NAN, 1.0])]).unwrap();
        check(&svg, &["m: mean 1.00 mm"]);
    }

    #[test]
    fn residuals_plot_groups_series() {
        let s = vec![
            (
                "panda_1/front/hole_0".to_string(),
                vec![5.0, 7.5, 11.0, 6.0],
                vec![0.1, 0.2, 0.15, 0.3],
            ),
            (
                "panda_1/front/hole_1".to_string(),
                vec![4.0, 9.0],
                vec![0.25, 0.12],
            ),
            ("single".to_string(), vec![3.0], vec![]),
        ];
        let svg = residuals_svg("Residuals per series", &s).unwrap();
        check(
            &svg,
            &[
                "Residuals per series",
                "nominal",
                "calibrated",
                "hole_0",
                "hole_1",
                "single",
            ],
        );
    }

    #[test]
    fn deviations_plot_has_one_entry_per_model() {
        let models: Vec<(String, Vec<f64>)> = (0..12)
            .map(|k| (format!("model{k}"), vec![1.0 + k as f64, 2.0, 1.5]))
            .collect();
        let svg = deviations_svg("Validation <FARO>", &models).unwrap();
        check(
            &svg,
            &[
                "Validation &lt;FARO&gt;",
                "model0",
                "model11",
                "deviation (mm)",
            ],
        );
    }
}
