//! SVG plots of a camera's reprojection errors (pixels; returned as SVG text): the RMS corner
//! residual per image before and after the calibration ([`image_rms_svg`]), and the residual
//! vectors of every corner across the image plane ([`image_plane_svg`]). Colours as the other
//! plots: the start of the solve in grey, the calibration in blue.

use crate::plot::PlotError;
use crate::report_camera::{CameraFit, CornerResidual};
use plotters::prelude::*;

const WIDTH: u32 = 960;
const HEIGHT: u32 = 540;
const FONT: &str = "sans-serif";
const NOMINAL: RGBColor = RGBColor(128, 128, 128);
const CALIBRATED: RGBColor = RGBColor(31, 119, 180);
/// Most residual vectors drawn in the image plane (the largest ones; the rest are said).
pub const MAX_VECTORS: usize = 5000;

fn drawing(title: &str) -> impl Fn(String) -> PlotError + '_ {
    move |message| PlotError::Drawing {
        title: title.to_string(),
        message,
    }
}

/// The RMS corner residual of each image of camera `c` at the start of the solve and at the
/// estimate (px, one point per image in data order; a logarithmic axis when they span more
/// than a factor 20).
pub fn image_rms_svg(c: &CameraFit) -> Result<String, PlotError> {
    let title = format!("Reprojection RMS per image, camera `{}`", c.measurement);
    let fail = drawing(&title);
    let finite = |v: f64| v.is_finite() && v > 0.0;
    let ys: Vec<f64> = (c.per_image.iter())
        .flat_map(|i| [i.rms, i.rms_before])
        .filter(|v| finite(*v))
        .collect();
    if ys.is_empty() {
        return Err(PlotError::NoData {
            title: title.clone(),
        });
    }
    let (lo, hi) = ys
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(*v), b.max(*v)));
    let n = c.per_image.len() as f64;
    let series = |before: bool| -> Vec<(f64, f64)> {
        (c.per_image.iter().enumerate())
            .map(|(k, i)| (k as f64, if before { i.rms_before } else { i.rms }))
            .filter(|p| finite(p.1))
            .collect()
    };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&title, (FONT, 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5..n - 0.5, (lo / 1.5..hi * 6.0).log_scale())
            .map_err(|e| fail(e.to_string()))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .bold_line_style(BLACK.mix(0.12))
            .light_line_style(TRANSPARENT)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .x_desc("image (data order)")
            .y_desc("RMS corner residual (px)")
            .draw()
            .map_err(|e| fail(e.to_string()))?;
        for (before, color, label) in [
            (
                true,
                NOMINAL,
                format!("start of the solve: RMS {:.3} px", c.rms_before),
            ),
            (
                false,
                CALIBRATED,
                format!("calibrated: RMS {:.3} px", c.rms),
            ),
        ] {
            chart
                .draw_series(
                    series(before)
                        .into_iter()
                        .map(|p| Circle::new(p, 4, color.filled())),
                )
                .map_err(|e| fail(e.to_string()))?
                .label(label)
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 15))
            .draw()
            .map_err(|e| fail(e.to_string()))?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    Ok(svg)
}

/// The scale a residual vector is drawn at: its length times the scale is in pixels of the
/// image; the RMS residual draws as 3 % of the image's larger side.
fn vector_scale(c: &CameraFit, side: f64) -> f64 {
    if c.rms.is_finite() && c.rms > 0.0 {
        0.03 * side / c.rms
    } else {
        1.0
    }
}

/// The residual vector `(du, dv)` of every corner of camera `c` at the estimate, drawn from the
/// measured pixel across the image plane (u right, v down, as the image), magnified by a stated
/// factor; at most [`MAX_VECTORS`] (the largest).
pub fn image_plane_svg(c: &CameraFit) -> Result<String, PlotError> {
    let title = format!(
        "Reprojection residuals across the image, camera `{}`",
        c.measurement
    );
    let fail = drawing(&title);
    let mut pts: Vec<&CornerResidual> = (c.all.iter())
        .filter(|r| r.uv.is_some_and(|p| p[0].is_finite() && p[1].is_finite()))
        .filter(|r| r.duv.iter().all(|v| v.is_finite()))
        .collect();
    if pts.is_empty() {
        return Err(PlotError::NoData {
            title: title.clone(),
        });
    }
    let left = pts.len().saturating_sub(MAX_VECTORS);
    pts.sort_by(|a, b| b.residual.total_cmp(&a.residual));
    pts.truncate(MAX_VECTORS);
    let uv = |r: &CornerResidual| r.uv.unwrap_or_default();
    let [w, h] = match c.image_size {
        [w, h] if w > 0 && h > 0 => [f64::from(w), f64::from(h)],
        _ => pts.iter().fold([1.0f64, 1.0f64], |[a, b], r| {
            let p = uv(r);
            [a.max(p[0] + 1.0), b.max(p[1] + 1.0)]
        }),
    };
    let s = vector_scale(c, w.max(h));
    // pixels drawn: the image's aspect ratio kept within the plot area
    let plot_h = HEIGHT;
    let plot_w = ((f64::from(plot_h - 100) * w / h) as u32 + 110).clamp(300, 1600);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (plot_w, plot_h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&title, (FONT, 18))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5..w - 0.5, h - 0.5..-0.5)
            .map_err(|e| fail(e.to_string()))?;
        let note = if left > 0 {
            format!(
                ", the {MAX_VECTORS} largest of {} shown",
                left + MAX_VECTORS
            )
        } else {
            String::new()
        };
        chart
            .configure_mesh()
            .disable_mesh()
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .x_desc(format!("u (px); residual vectors x {s:.0}{note}"))
            .y_desc("v (px)")
            .draw()
            .map_err(|e| fail(e.to_string()))?;
        chart
            .draw_series(pts.iter().map(|r| {
                let p = uv(r);
                PathElement::new(
                    vec![(p[0], p[1]), (p[0] + s * r.duv[0], p[1] + s * r.duv[1])],
                    CALIBRATED.stroke_width(1),
                )
            }))
            .map_err(|e| fail(e.to_string()))?
            .label(format!(
                "predicted - measured at the estimate (RMS {:.3} px, max {:.3} px)",
                c.rms, c.max
            ))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], CALIBRATED));
        chart
            .draw_series(
                pts.iter()
                    .map(|r| Circle::new((uv(r)[0], uv(r)[1]), 1, NOMINAL.filled())),
            )
            .map_err(|e| fail(e.to_string()))?
            .label("measured corner")
            .legend(|(x, y)| Circle::new((x + 8, y), 2, NOMINAL.filled()));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 13))
            .draw()
            .map_err(|e| fail(e.to_string()))?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    Ok(svg)
}
