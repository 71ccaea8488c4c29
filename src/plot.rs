//! SVG plots of calibration results (returned as SVG text; writing them is the caller's job).
//!
//! All values are in millimetres. The y axis is logarithmic when the data span a large ratio
//! (more than 20 between the largest and smallest value, all values positive), linear from zero
//! otherwise. Non-finite values are not drawn; how many were left out is said under the x axis.
//! The nominal model is drawn in grey and the calibrated one in blue, as in the seed paper's Fig. 4,
//! in every plot. Sizes are bounded whatever the row count: at most about [`MAX_POINTS`] drawn
//! points per curve, chosen deterministically (quantiles of sorted values, or the largest value
//! of each run of consecutive rows); the axis description says when values were thinned.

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
/// Most points drawn per curve.
pub const MAX_POINTS: usize = 2000;
/// Most series drawn as blocks of their own; more are pooled.
pub const MAX_BLOCKS: usize = 24;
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
    /// Where the line breaks: the points are joined within each range only (empty: one line).
    segments: Vec<std::ops::Range<usize>>,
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

impl Series {
    /// A series of `points` in `color`, markers joined by a line (`line`) or not, filled
    /// (`filled`: the calibrated style) or open; one line through all points.
    fn new(
        label: String,
        color: RGBColor,
        points: Vec<(f64, f64)>,
        line: bool,
        filled: bool,
    ) -> Series {
        Series {
            label,
            color,
            points,
            line,
            filled,
            segments: Vec::new(),
        }
    }
}

impl<'a> Spec<'a> {
    /// The layout of a figure against an index `1..=n` (row, point, series, fold): x from 0
    /// to `n + 1` with numeric labels, no groups, separators or bars.
    fn indexed(
        title: &'a str,
        x_desc: String,
        y_desc: &'a str,
        n: usize,
        series: Vec<Series>,
    ) -> Spec<'a> {
        Spec {
            title,
            x_desc,
            y_desc,
            x: (0.0, n as f64 + 1.0),
            groups: Vec::new(),
            separators: Vec::new(),
            series,
            bars: Vec::new(),
        }
    }

    /// The layout of named groups side by side (one panel per series): group `k` is centred
    /// at `first + k` and spans one unit, its name under the axis, a separator between
    /// neighbours.
    fn grouped(
        title: &'a str,
        x_desc: String,
        y_desc: &'a str,
        first: f64,
        names: Vec<String>,
        series: Vec<Series>,
        bars: Vec<(f64, f64, f64, RGBColor)>,
    ) -> Spec<'a> {
        let n = names.len();
        Spec {
            title,
            x_desc,
            y_desc,
            x: (first - 0.5, first + n.max(1) as f64 - 0.5),
            groups: (names.into_iter().enumerate())
                .map(|(k, name)| (first + k as f64, name))
                .collect(),
            separators: (1..n).map(|g| first + g as f64 - 0.5).collect(),
            series,
            bars,
        }
    }
}

/// Count, mean, max and RMS of the drawable values.
fn stats(v: &[f64]) -> (usize, f64, f64, f64) {
    let f: Vec<f64> = v.iter().copied().filter(|&x| drawable(x)).collect();
    if f.is_empty() {
        return (0, f64::NAN, f64::NAN, f64::NAN);
    }
    let mean = f.iter().sum::<f64>() / f.len() as f64;
    let max = f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let rms = (f.iter().map(|x| x * x).sum::<f64>() / f.len() as f64).sqrt();
    (f.len(), mean, max, rms)
}

/// Up to `k` values of `v` sorted ascending, at evenly spaced ranks (smallest and largest
/// included): the quantile curve of `v`, with their rank fraction in [0, 1].
fn quantiles(v: &[f64], k: usize) -> Vec<(f64, f64)> {
    let mut f: Vec<f64> = v.iter().copied().filter(|&x| drawable(x)).collect();
    f.sort_by(f64::total_cmp);
    let n = f.len();
    if n == 0 {
        return Vec::new();
    }
    let k = k.clamp(2, n.max(2)).min(n);
    if n == 1 {
        return vec![(0.5, f[0])];
    }
    (0..k)
        .map(|i| {
            let t = i as f64 / (k - 1) as f64;
            let idx = ((n - 1) as f64 * t).round() as usize;
            (idx as f64 / (n - 1) as f64, f[idx])
        })
        .collect()
}

/// Points `(index + 1, value)` of `v`, at most `k`: runs of consecutive values are replaced by
/// their largest (at the run's centre). Returns the points and the run length.
fn thinned(v: &[f64], k: usize) -> (Vec<(f64, f64)>, usize) {
    let run = v.len().div_ceil(k.max(1)).max(1);
    if run == 1 {
        return (indexed(v), 1);
    }
    let mut out = Vec::new();
    for (c, chunk) in v.chunks(run).enumerate() {
        if let Some(m) = chunk
            .iter()
            .copied()
            .filter(|&x| drawable(x))
            .max_by(f64::total_cmp)
        {
            out.push(((c * run) as f64 + (chunk.len() as f64 + 1.0) / 2.0, m));
        }
    }
    (out, run)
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

/// Legend with the RMS (the statistic the terminal prints) and the maximum.
fn legend_rms(name: &str, v: &[f64]) -> String {
    let (n, _, max, rms) = stats(v);
    if n == 0 {
        format!("{name} (no values to show)")
    } else {
        format!("{name}: RMS {} mm, max {} mm", mm(rms), mm(max))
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
            draw(&root, spec, (min / 1.5..max * 6.0).log_scale())?;
        } else {
            let (lo, hi) = (min.min(0.0), max.max(0.0));
            let span = if hi > lo { hi - lo } else { 1.0 };
            draw(
                &root,
                spec,
                lo - 0.02 * span * f64::from(u8::from(lo < 0.0))..hi + 0.3 * span,
            )?;
        }
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    Ok(svg)
}

fn draw<Y>(
    root: &DrawingArea<SVGBackend<'_>, Shift>,
    spec: &Spec<'_>,
    y: Y,
) -> Result<(), PlotError>
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let e = |e: DrawingAreaErrorKind<_>| PlotError::Drawing {
        title: spec.title.to_string(),
        message: e.to_string(),
    };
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
    let radius = if many { 1 } else { 3 };
    for s in &spec.series {
        let color = s.color;
        if s.line && s.points.len() > 1 {
            let whole = std::iter::once(0..s.points.len()).collect::<Vec<_>>();
            let segments = if s.segments.is_empty() {
                &whole
            } else {
                &s.segments
            };
            for seg in segments {
                let pts = s.points.get(seg.clone()).unwrap_or_default();
                if pts.len() > 1 {
                    chart
                        .draw_series(LineSeries::new(
                            pts.iter().copied(),
                            color.stroke_width(if s.filled { 2 } else { 1 }),
                        ))
                        .map_err(e)?;
                }
            }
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

/// The pair distances of one series for [`distances_svg`] (mm).
#[derive(Debug, Clone, Default)]
pub struct PairBlock {
    /// Series name.
    pub name: String,
    /// Pair distances with the nominal (start) model: every pair, or a sample.
    pub before_mm: Vec<f64>,
    /// The same pairs with the calibrated model.
    pub after_mm: Vec<f64>,
    /// RMS over all pairs with the nominal model (exact, from moments).
    pub rms_before_mm: f64,
    /// RMS over all pairs with the calibrated model.
    pub rms_after_mm: f64,
    /// Number of pairs of the series.
    pub pairs: usize,
    /// Whether `before_mm`/`after_mm` are a sample of the pairs.
    pub sampled: bool,
}

/// The seed paper's Fig. 4 as distributions: for every series (a block between separators,
/// named under the axis) its pair distances sorted from smallest to largest, with the nominal
/// model (grey) and the calibrated one (blue); no line joins unrelated pairs. More than
/// [`MAX_BLOCKS`] series are pooled into one block. At most [`MAX_POINTS`] points per curve
/// (quantiles). The legend gives the RMS over all pairs and the largest distance shown.
/// Error if there is no finite value.
pub fn distances_svg(title: &str, blocks: &[PairBlock]) -> Result<String, PlotError> {
    let pooled;
    let blocks: &[PairBlock] = if blocks.len() > MAX_BLOCKS {
        let pairs: usize = blocks.iter().map(|b| b.pairs).sum();
        let ms = |f: fn(&PairBlock) -> f64| {
            (blocks
                .iter()
                .map(|b| b.pairs as f64 * f(b).powi(2))
                .sum::<f64>()
                / pairs.max(1) as f64)
                .sqrt()
        };
        pooled = [PairBlock {
            name: format!("all {} series pooled", blocks.len()),
            before_mm: blocks
                .iter()
                .flat_map(|b| b.before_mm.iter().copied())
                .collect(),
            after_mm: blocks
                .iter()
                .flat_map(|b| b.after_mm.iter().copied())
                .collect(),
            rms_before_mm: ms(|b| b.rms_before_mm),
            rms_after_mm: ms(|b| b.rms_after_mm),
            pairs,
            sampled: blocks.iter().any(|b| b.sampled),
        }];
        &pooled
    } else {
        blocks
    };
    let n = blocks.len();
    let per = (MAX_POINTS / n.max(1)).max(2);
    let mut series = Vec::new();
    let mut skipped = 0;
    for (name, color, filled, pick, rms) in [
        (
            "nominal",
            NOMINAL,
            false,
            (|b: &PairBlock| &b.before_mm) as fn(&PairBlock) -> &Vec<f64>,
            (|b: &PairBlock| b.rms_before_mm) as fn(&PairBlock) -> f64,
        ),
        (
            "calibrated",
            CALIBRATED,
            true,
            |b: &PairBlock| &b.after_mm,
            |b: &PairBlock| b.rms_after_mm,
        ),
    ] {
        let mut points = Vec::new();
        let mut segments = Vec::new();
        let mut max = f64::NEG_INFINITY;
        for (i, b) in blocks.iter().enumerate() {
            let v = pick(b);
            skipped += non_finite(v);
            let start = points.len();
            for (t, y) in quantiles(v, per) {
                points.push((i as f64 + 0.06 + 0.88 * t, y));
                max = max.max(y);
            }
            segments.push(start..points.len());
        }
        let pairs: usize = blocks.iter().map(|b| b.pairs).sum();
        let rms = (blocks
            .iter()
            .map(|b| b.pairs as f64 * rms(b).powi(2))
            .sum::<f64>()
            / pairs.max(1) as f64)
            .sqrt();
        let label = if points.is_empty() {
            format!("{name} (no values to show)")
        } else {
            format!(
                "{name}: RMS {} mm over all pairs, max {} mm",
                mm(rms),
                mm(max)
            )
        };
        series.push(Series {
            segments,
            ..Series::new(label, color, points, true, filled)
        });
    }
    let sampled: Vec<String> = blocks
        .iter()
        .filter(|b| b.sampled)
        .map(|b| format!("{} of {}", b.before_mm.len(), b.pairs))
        .collect();
    let sample_note = if sampled.is_empty() {
        String::new()
    } else {
        format!("; random pair sample ({})", sampled[0])
    };
    let spec = Spec::grouped(
        title,
        format!(
            "series: pair distances sorted, smallest to largest{sample_note}{}",
            skipped_note(skipped)
        ),
        "distance between the tool points of a pair (mm)",
        0.5,
        blocks.iter().map(|b| b.name.clone()).collect(),
        series,
        Vec::new(),
    );
    render(&spec)
}

/// Residual of every row (mm), before (`nominal`, grey) and after (`calibrated`, blue), against
/// the row index; more than [`MAX_POINTS`] rows are thinned to the largest |value| of each run
/// of consecutive rows. The legend gives the RMS and the largest |value|.
pub fn rows_svg(
    title: &str,
    y_desc: &str,
    before_mm: &[f64],
    after_mm: &[f64],
) -> Result<String, PlotError> {
    let abs = |v: &[f64]| v.iter().map(|x| x.abs()).collect::<Vec<f64>>();
    let (b, a) = (abs(before_mm), abs(after_mm));
    let n = b.len().max(a.len()).max(1);
    let (pb, run) = thinned(&b, MAX_POINTS);
    let (pa, _) = thinned(&a, MAX_POINTS);
    let run_note = if run > 1 {
        format!(" (each point: the largest of {run} consecutive rows)")
    } else {
        String::new()
    };
    let spec = Spec::indexed(
        title,
        format!(
            "row / residual index{run_note}{}",
            skipped_note(non_finite(&b) + non_finite(&a))
        ),
        y_desc,
        n,
        vec![
            Series::new(
                legend_rms("nominal |residual|", &b),
                NOMINAL,
                pb,
                false,
                false,
            ),
            Series::new(
                legend_rms("calibrated |residual|", &a),
                CALIBRATED,
                pa,
                false,
                true,
            ),
        ],
    );
    render(&spec)
}

/// Count, maximum and RMS of the drawable values of a sequence fed in pieces
/// ([`Running::add`]): the same numbers, bit for bit, as [`stats`] of the whole sequence (the
/// squares are summed in the same order), without holding it.
#[derive(Debug, Clone, Copy)]
struct Running {
    n: usize,
    max: f64,
    sum_sq: f64,
}

impl Running {
    fn new() -> Running {
        Running {
            n: 0,
            max: f64::NEG_INFINITY,
            sum_sq: 0.0,
        }
    }

    fn add(&mut self, v: &[f64]) {
        for &x in v.iter().filter(|&&x| drawable(x)) {
            self.n += 1;
            self.max = self.max.max(x);
            self.sum_sq += x * x;
        }
    }

    /// [`legend_rms`] of everything added.
    fn legend(&self, name: &str) -> String {
        if self.n == 0 {
            format!("{name} (no values to show)")
        } else {
            let rms = (self.sum_sq / self.n as f64).sqrt();
            format!("{name}: RMS {} mm, max {} mm", mm(rms), mm(self.max))
        }
    }
}

/// [`residuals_svg`] fed one series at a time ([`ResidualsPlot::add`], in order), so that the
/// caller never holds the residuals of every row: it keeps only what the plot draws (at most
/// [`MAX_POINTS`] points per curve, one bar or one RMS per series) and running sums for the
/// legends. The SVG is the same, byte for byte, as [`residuals_svg`] of all the series.
pub struct ResidualsPlot {
    /// The number of series that will be added (it decides the layout).
    count: usize,
    added: usize,
    skipped: usize,
    all_before: Running,
    all_after: Running,
    /// More than [`MAX_BLOCKS`] series: the RMS of each.
    rms_before: Vec<f64>,
    rms_after: Vec<f64>,
    /// Up to [`MAX_BLOCKS`] series: the points, group names and bars drawn.
    before: Series,
    after: Series,
    groups: Vec<String>,
    bars: Vec<(f64, f64, f64, RGBColor)>,
    thinned_any: bool,
}

impl ResidualsPlot {
    /// A plot of `count` series (exactly as many calls of [`ResidualsPlot::add`] follow).
    pub fn new(count: usize) -> ResidualsPlot {
        ResidualsPlot {
            count,
            added: 0,
            skipped: 0,
            all_before: Running::new(),
            all_after: Running::new(),
            rms_before: Vec::new(),
            rms_after: Vec::new(),
            before: Series::new(String::new(), NOMINAL, Vec::new(), false, false),
            after: Series::new(String::new(), CALIBRATED, Vec::new(), false, true),
            groups: Vec::new(),
            bars: Vec::new(),
            thinned_any: false,
        }
    }

    /// The next series: its name and the residual of each pose (mm) before and after.
    pub fn add(&mut self, name: &str, b: &[f64], a: &[f64]) {
        let g = self.added;
        self.added += 1;
        self.skipped += non_finite(b) + non_finite(a);
        self.all_before.add(b);
        self.all_after.add(a);
        if self.count > MAX_BLOCKS {
            self.rms_before.push(stats(b).3);
            self.rms_after.push(stats(a).3);
            return;
        }
        let centre = g as f64;
        self.groups.push(name.to_string());
        let per = (MAX_POINTS / self.count.max(1)).max(2);
        for (vals, side, out, color) in [
            (b, -1.0, &mut self.before, NOMINAL),
            (a, 1.0, &mut self.after, CALIBRATED),
        ] {
            let x0 = if side < 0.0 {
                centre - 0.40
            } else {
                centre + 0.04
            };
            if vals.len() > per {
                // too many poses: the sorted quantiles
                self.thinned_any = true;
                for (t, v) in quantiles(vals, per) {
                    out.points.push((x0 + 0.36 * t, v));
                }
            } else {
                // every pose in order over its half of the group (0.04 to 0.40 from the centre)
                let m = vals.len().max(1) as f64;
                for (i, &v) in vals.iter().enumerate() {
                    if drawable(v) {
                        let t = if vals.len() > 1 {
                            i as f64 / (m - 1.0)
                        } else {
                            0.5
                        };
                        out.points.push((x0 + 0.36 * t, v));
                    }
                }
            }
            let (n, _, _, rms) = stats(vals);
            if n > 0 {
                let (x0, x1) = if side < 0.0 {
                    (centre - 0.42, centre - 0.02)
                } else {
                    (centre + 0.02, centre + 0.42)
                };
                self.bars.push((x0, x1, rms, color));
            }
        }
    }

    /// The SVG. Error if there is no finite value at all, or if the number of series added is
    /// not the number announced to [`ResidualsPlot::new`].
    pub fn finish(self, title: &str) -> Result<String, PlotError> {
        if self.added != self.count {
            return Err(PlotError::Drawing {
                title: title.to_string(),
                message: format!("{} series announced, {} added", self.count, self.added),
            });
        }
        let n = self.count;
        if n > MAX_BLOCKS {
            let (pb, run) = thinned(&self.rms_before, MAX_POINTS);
            let (pa, _) = thinned(&self.rms_after, MAX_POINTS);
            let run_note = if run > 1 {
                format!(", each point the largest of {run} consecutive series")
            } else {
                String::new()
            };
            let spec = Spec::indexed(
                title,
                format!(
                    "series index ({n} series{run_note}){}",
                    skipped_note(self.skipped)
                ),
                "RMS distance of a series' poses from its mean (mm)",
                n,
                vec![
                    Series::new(
                        self.all_before.legend("nominal, all poses"),
                        NOMINAL,
                        pb,
                        false,
                        false,
                    ),
                    Series::new(
                        self.all_after.legend("calibrated, all poses"),
                        CALIBRATED,
                        pa,
                        false,
                        true,
                    ),
                ],
            );
            return render(&spec);
        }
        let (mut before, mut after) = (self.before, self.after);
        before.label = self.all_before.legend("nominal");
        after.label = self.all_after.legend("calibrated");
        let spec = Spec::grouped(
            title,
            format!(
                "series (bars: RMS of the series){}{}",
                if self.thinned_any {
                    "; poses sorted (quantiles) where a series has many"
                } else {
                    ""
                },
                skipped_note(self.skipped)
            ),
            "distance of a pose from its series mean (mm)",
            0.0,
            self.groups,
            vec![before, after],
            self.bars,
        );
        render(&spec)
    }
}

/// Residuals per series: for every series `(name, before_mm, after_mm)` one group on the x axis,
/// holding the residual of each pose (distance of its tool point from the series mean, mm) with
/// the nominal model (grey, left half) and the calibrated one (blue, right half), and a bar at
/// each series' RMS (the figure the terminal prints). A series with more poses than its share
/// of [`MAX_POINTS`] shows its sorted quantiles instead of every pose. More than [`MAX_BLOCKS`]
/// series: one point per series, its RMS, against the series index. Error if there is no
/// finite value at all. (All series at once; [`ResidualsPlot`] takes them one at a time.)
pub fn residuals_svg(
    title: &str,
    series: &[(String, Vec<f64>, Vec<f64>)],
) -> Result<String, PlotError> {
    let mut plot = ResidualsPlot::new(series.len());
    for (name, b, a) in series {
        plot.add(name, b, a);
    }
    plot.finish(title)
}

/// The colour of a model by name: `nominal`/`start` grey and `calibrated` blue as in every
/// other plot, other models from the palette (without grey and blue).
fn model_color(name: &str, k: usize) -> RGBColor {
    let l = name.to_ascii_lowercase();
    if l.contains("nominal") || l.contains("start") {
        NOMINAL
    } else if l.contains("calibrated") {
        CALIBRATED
    } else {
        let others: Vec<RGBColor> = PALETTE
            .iter()
            .copied()
            .filter(|&c| c != NOMINAL && c != CALIBRATED && c != RGBColor(127, 127, 127))
            .collect();
        others[k % others.len()]
    }
}

/// Validation: the deviation (mm) of every point for several models `(name, deviations)`, one
/// coloured line with markers per model, against the point index; the legend gives each model's
/// mean and maximum. Error if there is no finite value at all.
pub fn deviations_svg(title: &str, models: &[(String, Vec<f64>)]) -> Result<String, PlotError> {
    let n = models.iter().map(|m| m.1.len()).max().unwrap_or(0).max(1);
    let series = models
        .iter()
        .enumerate()
        .map(|(k, (name, v))| {
            let (points, _) = thinned(v, MAX_POINTS);
            let filled = !name.to_ascii_lowercase().contains("nominal");
            Series::new(
                legend_rms(name, v),
                model_color(name, k),
                points,
                true,
                filled,
            )
        })
        .collect();
    let skipped = models.iter().map(|m| non_finite(&m.1)).sum();
    let x_desc = format!("point index{}", skipped_note(skipped));
    render(&Spec::indexed(title, x_desc, "deviation (mm)", n, series))
}

/// Cross-validation: for every setting, the left-out consistency of each fold (mm; for row
/// folds their left-out RMS, mm or px: [`crate::crossval::ScoreUnit`]) against the
/// fold index, the start model (grey) and each setting's refit; the legend gives each
/// setting's geometric mean, the best marked with `*`. Returns an SVG (or a short error text
/// as SVG comment if nothing is finite).
pub fn crossval_svg(cv: &crate::crossval::CrossValidation) -> String {
    const PALETTE: [RGBColor; 5] = [
        CALIBRATED,
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
    ];
    let unit = cv.score_unit();
    let (f, sym) = (unit.factor(), unit.symbol());
    let n = cv.settings.first().map_or(0, |s| s.folds.len()).max(1);
    let idx = |v: Vec<f64>| -> Vec<(f64, f64)> {
        v.into_iter()
            .enumerate()
            .map(|(i, y)| (i as f64 + 1.0, y))
            .collect()
    };
    let mut series = Vec::new();
    if let Some(first) = cv.settings.first() {
        let points = idx(first
            .folds
            .iter()
            .map(|d| d.nominal.consistency * f)
            .collect());
        series.push(Series::new(
            "start model".into(),
            NOMINAL,
            points,
            false,
            false,
        ));
    }
    for (k, s) in cv.settings.iter().enumerate() {
        let label = format!(
            "{}{}: geometric mean {:.4} {sym}",
            if k == cv.best { "* " } else { "" },
            s.setting,
            s.consistency_gmean * f
        );
        let points = idx(s
            .folds
            .iter()
            .map(|d| d.calibrated.consistency * f)
            .collect());
        series.push(Series::new(
            label,
            PALETTE[k % PALETTE.len()],
            points,
            true,
            true,
        ));
    }
    let title = format!(
        "cross-validation by {}: left-out {}",
        cv.by,
        unit.what().trim_start_matches("left-out ")
    );
    let y = if unit.rows {
        format!("left-out RMS of a residual point, {sym}")
    } else {
        "consistency (mean distance from the series mean), mm".to_string()
    };
    let spec = Spec::indexed(
        &title,
        "left-out group (see crossval.json for names)".into(),
        &y,
        n,
        series,
    );
    render(&spec)
        .unwrap_or_else(|e| format!("<svg xmlns=\"http://www.w3.org/2000/svg\"><!-- {e} --></svg>"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The implementation before [`ResidualsPlot`] (all series at once), the reference of
    /// the streamed plot. Residuals per series: for every series `(name, before_mm, after_mm)` one group on the x axis,
    /// holding the residual of each pose (distance of its tool point from the series mean, mm) with
    /// the nominal model (grey, left half) and the calibrated one (blue, right half), and a bar at
    /// each series' RMS (the figure the terminal prints). A series with more poses than its share
    /// of [`MAX_POINTS`] shows its sorted quantiles instead of every pose. More than [`MAX_BLOCKS`]
    /// series: one point per series, its RMS, against the series index. Error if there is no
    /// finite value at all.
    fn residuals_svg_reference(
        title: &str,
        series: &[(String, Vec<f64>, Vec<f64>)],
    ) -> Result<String, PlotError> {
        let (mut all_before, mut all_after) = (Vec::new(), Vec::new());
        let mut skipped = 0;
        for (_, b, a) in series {
            skipped += non_finite(b) + non_finite(a);
            all_before.extend_from_slice(b);
            all_after.extend_from_slice(a);
        }
        if series.len() > MAX_BLOCKS {
            let rms = |v: &[f64]| stats(v).3;
            let rb: Vec<f64> = series.iter().map(|s| rms(&s.1)).collect();
            let ra: Vec<f64> = series.iter().map(|s| rms(&s.2)).collect();
            let (pb, run) = thinned(&rb, MAX_POINTS);
            let (pa, _) = thinned(&ra, MAX_POINTS);
            let run_note = if run > 1 {
                format!(", each point the largest of {run} consecutive series")
            } else {
                String::new()
            };
            let spec = Spec {
                title,
                x_desc: format!(
                    "series index ({} series{run_note}){}",
                    series.len(),
                    skipped_note(skipped)
                ),
                y_desc: "RMS distance of a series' poses from its mean (mm)",
                x: (0.0, series.len() as f64 + 1.0),
                groups: Vec::new(),
                separators: Vec::new(),
                series: vec![
                    Series {
                        label: legend_rms("nominal, all poses", &all_before),
                        color: NOMINAL,
                        points: pb,
                        line: false,
                        filled: false,
                        segments: Vec::new(),
                    },
                    Series {
                        label: legend_rms("calibrated, all poses", &all_after),
                        color: CALIBRATED,
                        points: pa,
                        line: false,
                        filled: true,
                        segments: Vec::new(),
                    },
                ],
                bars: Vec::new(),
            };
            return render(&spec);
        }
        let empty = || Series {
            label: String::new(),
            color: NOMINAL,
            points: Vec::new(),
            line: false,
            filled: false,
            segments: Vec::new(),
        };
        let mut before = empty();
        let mut after = Series {
            color: CALIBRATED,
            filled: true,
            ..empty()
        };
        let mut groups = Vec::new();
        let mut bars = Vec::new();
        let per = (MAX_POINTS / series.len().max(1)).max(2);
        let mut thinned_any = false;
        for (g, (name, b, a)) in series.iter().enumerate() {
            let centre = g as f64;
            groups.push((centre, name.clone()));
            for (vals, side, out, color) in [
                (b, -1.0, &mut before, NOMINAL),
                (a, 1.0, &mut after, CALIBRATED),
            ] {
                let x0 = if side < 0.0 {
                    centre - 0.40
                } else {
                    centre + 0.04
                };
                if vals.len() > per {
                    // too many poses: the sorted quantiles
                    thinned_any = true;
                    for (t, v) in quantiles(vals, per) {
                        out.points.push((x0 + 0.36 * t, v));
                    }
                } else {
                    // every pose in order over its half of the group (0.04 to 0.40 from the centre)
                    let m = vals.len().max(1) as f64;
                    for (i, &v) in vals.iter().enumerate() {
                        if drawable(v) {
                            let t = if vals.len() > 1 {
                                i as f64 / (m - 1.0)
                            } else {
                                0.5
                            };
                            out.points.push((x0 + 0.36 * t, v));
                        }
                    }
                }
                let (n, _, _, rms) = stats(vals);
                if n > 0 {
                    let (x0, x1) = if side < 0.0 {
                        (centre - 0.42, centre - 0.02)
                    } else {
                        (centre + 0.02, centre + 0.42)
                    };
                    bars.push((x0, x1, rms, color));
                }
            }
        }
        before.label = legend_rms("nominal", &all_before);
        after.label = legend_rms("calibrated", &all_after);
        let n = series.len();
        let spec = Spec {
            title,
            x_desc: format!(
                "series (bars: RMS of the series){}{}",
                if thinned_any {
                    "; poses sorted (quantiles) where a series has many"
                } else {
                    ""
                },
                skipped_note(skipped)
            ),
            y_desc: "distance of a pose from its series mean (mm)",
            x: (-0.5, n.max(1) as f64 - 0.5),
            groups,
            separators: (1..n).map(|g| g as f64 - 0.5).collect(),
            series: vec![before, after],
            bars,
        };
        render(&spec)
    }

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

    fn block(name: &str, before: Vec<f64>, after: Vec<f64>) -> PairBlock {
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
        PairBlock {
            name: name.into(),
            rms_before_mm: rms(&before),
            rms_after_mm: rms(&after),
            pairs: before.len(),
            sampled: false,
            before_mm: before,
            after_mm: after,
        }
    }

    /// Number of drawn markers and polylines in an SVG.
    fn elements(svg: &str) -> (usize, usize) {
        (
            svg.matches("<circle").count(),
            svg.matches("<polyline").count(),
        )
    }

    #[test]
    fn distances_plot_is_svg_with_title_and_legend() {
        let before: Vec<f64> = (0..630)
            .map(|i| 3.0 + 5.0 * ((i as f64) * 0.37).sin().abs())
            .collect();
        let after: Vec<f64> = (0..630)
            .map(|i| 0.1 + 0.2 * ((i as f64) * 0.91).cos().abs())
            .collect();
        let svg = distances_svg(
            "UR10e: distances in all pairs",
            &[
                block("points/p0", before.clone(), after.clone()),
                block("points/p1", after, before),
            ],
        )
        .unwrap();
        check(
            &svg,
            &[
                "UR10e: distances in all pairs",
                "nominal: RMS",
                "calibrated: RMS",
                "over all pairs",
                "points/p0",
                "points/p1",
                "pair distances sorted",
            ],
        );
        // small ratio: linear axis works too
        let svg = distances_svg("lin", &[block("a", vec![1.0, 2.0], vec![0.5, 0.9])]).unwrap();
        check(&svg, &["lin", "nominal", "calibrated"]);
    }

    #[test]
    fn distance_curves_are_sorted_per_series_and_not_joined_across_series() {
        let b0 = vec![5.0, 1.0, 3.0];
        let b1 = vec![9.0, 7.0];
        let svg = distances_svg(
            "t",
            &[block("s0", b0, vec![0.1; 3]), block("s1", b1, vec![0.2; 2])],
        )
        .unwrap();
        // a second series adds one line per model and a separator, nothing joins the two
        let one = distances_svg("t", &[block("s0", vec![5.0, 1.0, 3.0], vec![0.1; 3])]).unwrap();
        assert_eq!(elements(&svg).1, elements(&one).1 + 3);
        // the quantile curve of s0 is sorted
        let q = quantiles(&[5.0, 1.0, 3.0], 10);
        assert_eq!(q, vec![(0.0, 1.0), (0.5, 3.0), (1.0, 5.0)]);
        let q = quantiles(&(0..10_000).rev().map(f64::from).collect::<Vec<_>>(), 5);
        assert_eq!(
            q.iter().map(|p| p.1).collect::<Vec<_>>(),
            [0.0, 2500.0, 5000.0, 7499.0, 9999.0]
        );
    }

    #[test]
    fn plots_are_bounded_whatever_the_row_count() {
        // 3 series of 500k pairs each (a sample would be smaller, but the plot must cope)
        let big: Vec<PairBlock> = (0..3)
            .map(|k| {
                block(
                    &format!("s{k}"),
                    (0..500_000).map(|i| 1.0 + (i % 977) as f64).collect(),
                    (0..500_000)
                        .map(|i| 0.01 + (i % 13) as f64 * 0.01)
                        .collect(),
                )
            })
            .collect();
        let svg = distances_svg("big", &big).unwrap();
        let (circles, _) = elements(&svg);
        assert!(circles <= 2 * MAX_POINTS + 10, "{circles} markers");
        assert!(svg.len() < 1_000_000, "{} bytes", svg.len());
        // 5000 series are pooled into one block
        let many: Vec<PairBlock> = (0..5000)
            .map(|k| block(&format!("s{k}"), vec![1.0 + k as f64; 210], vec![0.1; 210]))
            .collect();
        let svg = distances_svg("many", &many).unwrap();
        check(&svg, &["all 5000 series pooled"]);
        assert!(elements(&svg).0 <= 2 * MAX_POINTS + 10);
        assert!(svg.len() < 1_000_000, "{} bytes", svg.len());
        // residuals: 3 series x 40k poses, and 5000 series x 21 poses
        let r3: Vec<(String, Vec<f64>, Vec<f64>)> = (0..3)
            .map(|k| {
                (
                    format!("s{k}"),
                    (0..40_000).map(|i| (i % 101) as f64).collect(),
                    vec![0.1; 40_000],
                )
            })
            .collect();
        let svg = residuals_svg("r", &r3).unwrap();
        assert!(
            elements(&svg).0 <= 2 * MAX_POINTS + 10,
            "{}",
            elements(&svg).0
        );
        check(&svg, &["quantiles"]);
        let r5k: Vec<(String, Vec<f64>, Vec<f64>)> = (0..5000)
            .map(|k| (format!("s{k}"), vec![k as f64 + 1.0; 21], vec![0.1; 21]))
            .collect();
        let svg = residuals_svg("r", &r5k).unwrap();
        assert!(
            elements(&svg).0 <= 2 * MAX_POINTS + 10,
            "{}",
            elements(&svg).0
        );
        check(
            &svg,
            &[
                "5000 series",
                "each point the largest of 3 consecutive series",
            ],
        );
        // per-row residuals
        let rows: Vec<f64> = (0..100_000).map(|i| (i % 7) as f64 - 3.0).collect();
        let svg = rows_svg("rows", "residual (mm)", &rows, &rows).unwrap();
        assert!(elements(&svg).0 <= 2 * MAX_POINTS + 10);
        check(
            &svg,
            &["largest of 50 consecutive rows", "RMS 2.00 mm, max 3.00 mm"],
        );
    }

    #[test]
    fn thinning_keeps_the_largest_of_each_run() {
        let v: Vec<f64> = (0..10).map(f64::from).collect();
        let (p, run) = thinned(&v, 3);
        assert_eq!(run, 4);
        assert_eq!(p.iter().map(|p| p.1).collect::<Vec<_>>(), [3.0, 7.0, 9.0]);
        let (p, run) = thinned(&v, 100);
        assert_eq!((p.len(), run), (10, 1));
    }

    #[test]
    fn nominal_and_calibrated_keep_their_colours_in_every_plot() {
        assert_eq!(model_color("nominal", 1), NOMINAL);
        assert_eq!(model_color("calibrated", 0), CALIBRATED);
        let o = model_color("other", 0);
        assert!(o != NOMINAL && o != CALIBRATED);
        let svg = deviations_svg(
            "v",
            &[
                ("calibrated".into(), vec![1.0, 2.0]),
                ("nominal".into(), vec![3.0, 4.0]),
            ],
        )
        .unwrap();
        let grey = "#808080";
        let blue = "#1F77B4";
        let (gi, bi) = (svg.find(grey), svg.find(blue));
        assert!(gi.is_some() && bi.is_some(), "both colours used");
    }

    #[test]
    fn empty_and_non_finite_inputs_do_not_panic() {
        assert!(matches!(
            distances_svg("t", &[]),
            Err(PlotError::NoData { .. })
        ));
        assert!(matches!(
            distances_svg("t", &[block("a", vec![f64::NAN], vec![f64::INFINITY])]),
            Err(PlotError::NoData { .. })
        ));
        let svg = distances_svg("t", &[block("a", vec![1.0, f64::NAN, 2.0], vec![])]).unwrap();
        check(
            &svg,
            &[
                "1 non-finite or huge value(s) not shown",
                "calibrated (no values to show)",
            ],
        );
        let svg = distances_svg("t", &[block("a", vec![0.0, 0.0], vec![0.0])]).unwrap();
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
            let svg = distances_svg("t", &[block("a", b.clone(), a.clone())]).unwrap();
            check(&svg, &["nominal"]);
            let svg = rows_svg("t", "r", &b, &a).unwrap();
            check(&svg, &["nominal"]);
        }
        assert!(rows_svg("t", "r", &[], &[]).is_err());
        assert!(residuals_svg("t", &[]).is_err());
        assert!(residuals_svg("t", &[("a".into(), vec![], vec![f64::NAN])]).is_err());
        assert!(deviations_svg("t", &[]).is_err());
        assert!(deviations_svg("t", &[("m".into(), vec![])]).is_err());
        let svg = deviations_svg("t", &[("m".into(), vec![f64::NAN, 1.0])]).unwrap();
        check(&svg, &["m: RMS 1.00 mm"]);
    }

    /// Series of residuals with every case the plot distinguishes: empty, one pose, few,
    /// more than a series' share of the points, non-finite and huge values.
    fn residual_series(count: usize, seed: u64) -> Vec<(String, Vec<f64>, Vec<f64>)> {
        let mut rng = crate::rng::Rng::new(seed);
        (0..count)
            .map(|i| {
                let len = match i % 5 {
                    0 if i > 0 => (rng.next_u64() % 3) as usize,
                    1 => 5,
                    2 => 50 + (rng.next_u64() % 100) as usize,
                    _ => 2000 + (rng.next_u64() % 3000) as usize,
                };
                let mut draw = |scale: f64| -> Vec<f64> {
                    (0..len)
                        .map(|j| match (j + i) % 997 {
                            13 => f64::NAN,
                            14 => 1e13,
                            15 => f64::INFINITY,
                            _ => scale * rng.normal().abs(),
                        })
                        .collect()
                };
                let (b, a) = (draw(3.0), draw(0.05));
                (format!("m/p{i}"), b, a)
            })
            .collect()
    }

    #[test]
    fn streamed_residuals_plot_is_the_reference_byte_for_byte() {
        for (count, seed) in [(1, 1), (3, 2), (24, 3), (25, 4), (300, 5)] {
            let s = residual_series(count, seed);
            let want = residuals_svg_reference("r", &s).unwrap();
            let mut plot = ResidualsPlot::new(count);
            for (name, b, a) in &s {
                plot.add(name, b, a);
            }
            assert_eq!(plot.finish("r").unwrap(), want, "{count} series");
            assert_eq!(residuals_svg("r", &s).unwrap(), want, "{count} series");
        }
        // announced and added counts must agree (the layout depends on the count)
        let mut plot = ResidualsPlot::new(2);
        plot.add("a", &[1.0], &[0.5]);
        assert!(plot.finish("r").is_err());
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
