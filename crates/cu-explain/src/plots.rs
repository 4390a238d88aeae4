//! The PNG figures of `cu explain`, drawn with plotters' bitmap backend.
//!
//! Text uses DejaVu Sans embedded in the binary (`crates/cu-explain/assets/`, registered with
//! plotters' `ab_glyph` backend under the family name `sans-serif`), so the figures look the
//! same on any machine and never depend on system fonts.
//!
//! Colours: components x, y, z are blue, green, red everywhere; IoU is shown with a
//! viridis-like scale (dark purple = 0, yellow = 1); corner uncertainty in the sample views
//! goes from dark blue (lowest variance of the box) to dark red (highest), as in the paper.

use crate::error::{RenderError, Result};
use cu_core::Vec3;
use cu_core::uncertainty_maps::{LEVELS, Scores};
use cu_eval::explain::SampleView;
use cu_eval::explain::calibration::{CalibrationReport, ParamCalibration};
use cu_eval::explain::recalibrated::{QuantityScores, RecalibratedReport};
use cu_eval::explain::stats::{Correlation, DetectionRecord, DistanceBin, KLD_UD_HIGH};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;
use std::sync::OnceLock;

/// The embedded font (DejaVu Sans 2.37, see `assets/README.md`).
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

const FAMILY: &str = "sans-serif";
/// Colours of the components x, y, z.
pub const COMPONENT_COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
];
const PARAM_COLOURS: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(255, 127, 14),
];

type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

/// Registers the embedded font with plotters (once per process).
///
/// # Errors
/// [`RenderError::Plot`] if the embedded font does not parse (a broken build).
pub fn register_font() -> Result<()> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(RenderError::Plot {
            path: "assets/DejaVuSans.ttf".into(),
            msg: "the embedded font does not parse".into(),
        })
    }
}

fn finish(path: &Path, r: DrawResult) -> Result<()> {
    r.map_err(|e| RenderError::Plot {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })
}

fn lerp_stops(stops: &[(u8, u8, u8)], t: f64) -> RGBColor {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let n = stops.len() - 1;
    let x = t * n as f64;
    let i = (x.floor() as usize).min(n - 1);
    let f = x - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    let mix = |p: u8, q: u8| (f64::from(p) + (f64::from(q) - f64::from(p)) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// The IoU colour scale (viridis-like), `t` in [0, 1].
pub fn iou_colour(t: f64) -> RGBColor {
    lerp_stops(
        &[
            (68, 1, 84),
            (59, 82, 139),
            (33, 145, 140),
            (94, 201, 98),
            (253, 231, 37),
        ],
        t,
    )
}

/// The corner-uncertainty colour scale, dark blue (0) to dark red (1), `t` in [0, 1].
pub fn uncertainty_colour(t: f64) -> RGBColor {
    lerp_stops(
        &[
            (0, 0, 140),
            (0, 70, 255),
            (0, 200, 230),
            (250, 200, 0),
            (240, 40, 20),
            (130, 0, 0),
        ],
        t,
    )
}

fn font(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&BLACK)
}

fn range_of(v: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    v.filter(|x| x.is_finite()).fold(None, |acc, x| match acc {
        None => Some((x, x)),
        Some((a, b)) => Some((a.min(x), b.max(x))),
    })
}

/// `[0, max * 1.08]` of the values, at least `[0, min_top]`.
fn upper(v: impl Iterator<Item = f64>, min_top: f64) -> f64 {
    range_of(v).map_or(min_top, |(_, b)| (b * 1.08).max(min_top))
}

/// A vertical colour bar in `area` from `lo` to `hi`, with a caption.
fn colour_bar(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    lo: f64,
    hi: f64,
    caption: &str,
    cmap: fn(f64) -> RGBColor,
) -> DrawResult {
    let hi = if hi > lo { hi } else { lo + 1.0 };
    let mut c = ChartBuilder::on(area)
        .caption(caption, font(18))
        .margin_top(40)
        .margin_bottom(60)
        .margin_right(10)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..1f64, lo..hi)?;
    c.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(6)
        .y_label_formatter(&|v| {
            if hi - lo >= 0.5 {
                format!("{v:.2}")
            } else {
                format!("{v:.3}")
            }
        })
        .label_style(font(15))
        .draw()?;
    let steps = 100;
    c.draw_series((0..steps).map(|i| {
        let (a, b) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
        Rectangle::new(
            [(0.0, lo + a * (hi - lo)), (1.0, lo + b * (hi - lo))],
            cmap((a + b) / 2.0).filled(),
        )
    }))?;
    Ok(())
}

/// Fig. 2a: the mean overall variance of each component per distance bin, with +-1 standard
/// deviation error bars (as the paper); the number of boxes per bin is printed above.
///
/// # Errors
/// [`RenderError::Plot`] if the PNG cannot be drawn or written.
pub fn variance_vs_distance(bins: &[DistanceBin], path: &Path) -> Result<()> {
    register_font()?;
    finish(path, draw_variance_vs_distance(bins, path))
}

fn draw_variance_vs_distance(bins: &[DistanceBin], path: &Path) -> DrawResult {
    let root = BitMapBackend::new(path, (1100, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let used: Vec<&DistanceBin> = bins.iter().filter(|b| b.n > 0).collect();
    let xmax = bins.last().map_or(10.0, |b| b.hi);
    let ymax = upper(
        used.iter().flat_map(|b| {
            b.component_variance
                .iter()
                .flatten()
                .map(|m| m.mean + m.std)
        }),
        1e-3,
    ) * 1.06;
    let mut c = ChartBuilder::on(&root)
        .caption(
            format!(
                "Overall corner variance per component vs distance, {} m bins (Fig. 2a)",
                bins.first().map_or(5.0, |b| b.hi - b.lo)
            ),
            font(26),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(90)
        .build_cartesian_2d(0f64..xmax, 0f64..ymax)?;
    c.configure_mesh()
        .x_desc("Detection distance (ground range of the predicted box), m")
        .y_desc("Sum of the 8 corners' variances 2b², m²")
        .label_style(font(16))
        .axis_desc_style(font(19))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (j, name) in cu_eval::explain::stats::COMPONENTS.iter().enumerate() {
        let col = COMPONENT_COLOURS[j];
        let off = (j as f64 - 1.0) * 0.35;
        let pts: Vec<(f64, f64, f64)> = used
            .iter()
            .filter_map(|b| {
                b.component_variance[j].map(|m| ((b.lo + b.hi) / 2.0 + off, m.mean, m.std))
            })
            .collect();
        c.draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.1)),
            col.stroke_width(2),
        ))?
        .label(format!(
            "{name} (camera {}): mean ± 1 std. dev.",
            ["right", "down", "forward"][j]
        ))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], col.stroke_width(3)));
        c.draw_series(pts.iter().map(|p| Circle::new((p.0, p.1), 4, col.filled())))?;
        c.draw_series(pts.iter().map(|p| {
            ErrorBar::new_vertical(
                p.0,
                (p.1 - p.2).max(0.0),
                p.1,
                p.1 + p.2,
                col.stroke_width(1),
                8,
            )
        }))?;
    }
    c.draw_series(used.iter().map(|b| {
        Text::new(
            format!("n={}", b.n),
            ((b.lo + b.hi) / 2.0 - 1.2, ymax * 0.98),
            font(13),
        )
    }))?;
    c.configure_series_labels()
        .position(SeriesLabelPosition::Coordinate(15, 40))
        .margin(10)
        .label_font(font(17))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Fig. 2b: total variance vs IoU (every detection, its best IoU), with the least-squares line
/// and Pearson's r.
///
/// # Errors
/// [`RenderError::Plot`] if the PNG cannot be drawn or written.
pub fn variance_vs_iou(records: &[DetectionRecord], corr: &Correlation, path: &Path) -> Result<()> {
    register_font()?;
    finish(path, draw_variance_vs_iou(records, corr, path))
}

fn draw_variance_vs_iou(
    records: &[DetectionRecord],
    corr: &Correlation,
    path: &Path,
) -> DrawResult {
    let root = BitMapBackend::new(path, (1000, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let ymax = upper(records.iter().map(|r| r.total_variance), 1e-3);
    let r_text = corr
        .r
        .map_or_else(|| "undefined".to_string(), |r| format!("{r:.3}"));
    let mut c = ChartBuilder::on(&root)
        .caption(
            format!(
                "Total variance vs IoU (Fig. 2b): Pearson r = {r_text}, n = {}",
                corr.n
            ),
            font(24),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(90)
        .build_cartesian_2d(0f64..1f64, 0f64..ymax)?;
    c.configure_mesh()
        .x_desc("3D IoU with the best-overlapping ground-truth box")
        .y_desc("Total variance (24 components), m²")
        .label_style(font(16))
        .axis_desc_style(font(19))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    c.draw_series(records.iter().map(|r| {
        Circle::new(
            (r.iou, r.total_variance),
            3,
            RGBColor(31, 119, 180).mix(0.6).filled(),
        )
    }))?
    .label("detection")
    .legend(|(x, y)| Circle::new((x + 10, y), 4, RGBColor(31, 119, 180).filled()));
    if let (Some(slope), Some((mx, my))) = (corr.slope, mean_xy(records)) {
        let a = my - slope * mx;
        c.draw_series(LineSeries::new(
            (0..=50)
                .map(|i| i as f64 / 50.0)
                .map(|x| (x, a + slope * x))
                .filter(|p| p.1 >= 0.0 && p.1 <= ymax),
            BLACK.stroke_width(2),
        ))?
        .label(format!("least squares, slope {slope:.3} m² per unit IoU"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], BLACK.stroke_width(2)));
    }
    c.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .margin(15)
        .label_font(font(17))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

fn mean_xy(records: &[DetectionRecord]) -> Option<(f64, f64)> {
    if records.is_empty() {
        return None;
    }
    let n = records.len() as f64;
    Some((
        records.iter().map(|r| r.iou).sum::<f64>() / n,
        records.iter().map(|r| r.total_variance).sum::<f64>() / n,
    ))
}

/// A scatter plot of `(x, y, iou)` coloured by IoU with a colour bar.
#[allow(clippy::too_many_arguments)]
fn iou_scatter(
    pts: &[(f64, f64, f64)],
    title: &str,
    x_desc: &str,
    y_desc: &str,
    hline: Option<(f64, &str)>,
    path: &Path,
) -> DrawResult {
    let root = BitMapBackend::new(path, (1150, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let (main, bar) = root.split_horizontally(1010);
    let xmax = upper(pts.iter().map(|p| p.0), 1e-3);
    let ymax = upper(
        pts.iter().map(|p| p.1).chain(hline.map(|h| h.0 * 1.2)),
        1e-3,
    );
    let mut c = ChartBuilder::on(&main)
        .caption(title, font(24))
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(90)
        .build_cartesian_2d(0f64..xmax, 0f64..ymax)?;
    c.configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(font(16))
        .axis_desc_style(font(19))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    // Low IoU drawn last (on top): the paper's point is where they are.
    let mut order: Vec<&(f64, f64, f64)> = pts.iter().collect();
    order.sort_by(|a, b| b.2.total_cmp(&a.2));
    c.draw_series(order.iter().map(|p| {
        EmptyElement::at((p.0, p.1))
            + Circle::new((0, 0), 4, iou_colour(p.2).filled())
            + Circle::new((0, 0), 4, BLACK.mix(0.35).stroke_width(1))
    }))?
    .label(format!("detection (n = {}), colour = IoU", pts.len()))
    .legend(|(x, y)| Circle::new((x + 10, y), 5, iou_colour(0.6).filled()));
    if let Some((h, label)) = hline {
        c.draw_series(LineSeries::new(
            [(0.0, h), (xmax, h)],
            RGBColor(200, 0, 0).stroke_width(2),
        ))?
        .label(label.to_string())
        .legend(|(x, y)| {
            PathElement::new(
                vec![(x, y), (x + 24, y)],
                RGBColor(200, 0, 0).stroke_width(2),
            )
        });
    }
    c.configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .margin(15)
        .label_font(font(17))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    colour_bar(&bar, 0.0, 1.0, "3D IoU", iou_colour)?;
    root.present()?;
    Ok(())
}

/// Fig. KLDUDvsD: KLD-UD vs detection distance, coloured by IoU, with the 0.05 line.
///
/// # Errors
/// [`RenderError::Plot`] if the PNG cannot be drawn or written.
pub fn kld_ud_vs_distance(records: &[DetectionRecord], path: &Path) -> Result<()> {
    register_font()?;
    let pts: Vec<(f64, f64, f64)> = records
        .iter()
        .filter_map(|r| r.kld_ud.value().map(|k| (r.distance, k, r.iou)))
        .collect();
    finish(
        path,
        iou_scatter(
            &pts,
            "KLD-UD vs detection distance (boxes with points)",
            "Detection distance (ground range of the predicted box), m",
            "KLD-UD = KL(D || U), nats",
            Some((KLD_UD_HIGH, "KLD-UD = 0.05")),
            path,
        ),
    )
}

/// Fig. KLD-UD-R: KLD-R vs KLD-UD, coloured by IoU.
///
/// # Errors
/// [`RenderError::Plot`] if the PNG cannot be drawn or written.
pub fn kld_r_vs_kld_ud(records: &[DetectionRecord], path: &Path) -> Result<()> {
    register_font()?;
    let pts: Vec<(f64, f64, f64)> = records
        .iter()
        .filter_map(|r| match (r.kld_ud.value(), r.kld_r.value()) {
            (Some(u), Some(k)) => Some((u, k, r.iou)),
            _ => None,
        })
        .collect();
    finish(
        path,
        iou_scatter(
            &pts,
            "KLD-R vs KLD-UD (boxes with points)",
            "KLD-UD = KL(D || U), nats",
            "KLD-R = KL(R_d || R_σ), nats",
            None,
            path,
        ),
    )
}

/// The reliability diagram, raw against calibrated: observed vs expected coverage of the
/// corner components (Laplace) and of the 7 parameters (Gaussian; raw: the `wls`
/// variances), before (left) and after (right) the bundle's calibration, at the first
/// threshold of `recal` (the run's matching). Without calibrated values the right-hand
/// panels say so; without any threshold the raw panels come from `cal`.
///
/// # Errors
/// [`RenderError::Plot`] if the PNG cannot be drawn or written.
pub fn reliability(cal: &CalibrationReport, recal: &RecalibratedReport, path: &Path) -> Result<()> {
    register_font()?;
    finish(path, draw_reliability(cal, recal, path))
}

/// One curve of a reliability panel: name, observed coverage at [`LEVELS`], ECE, n.
type Curve = (String, Vec<f64>, f64, usize);

fn curves_of(items: &[QuantityScores], pick: fn(&QuantityScores) -> Option<&Scores>) -> Vec<Curve> {
    items
        .iter()
        .filter_map(|q| {
            pick(q).map(|s| {
                (
                    q.name.trim_start_matches("corner ").to_string(),
                    s.observed.clone(),
                    s.ece,
                    s.n,
                )
            })
        })
        .collect()
}

fn curves_of_report(items: &[ParamCalibration]) -> Vec<Curve> {
    items
        .iter()
        .filter(|it| !it.reliability.observed.is_empty())
        .map(|it| {
            let r = &it.reliability;
            (
                it.name.clone(),
                r.observed.clone(),
                r.ece.unwrap_or(f64::NAN),
                r.n,
            )
        })
        .collect()
}

fn draw_reliability(
    cal: &CalibrationReport,
    recal: &RecalibratedReport,
    path: &Path,
) -> DrawResult {
    let root = BitMapBackend::new(path, (1500, 1250)).into_drawing_area();
    root.fill(&WHITE)?;
    let first = recal.thresholds.first();
    let title = match first {
        Some(t) => format!(
            "Reliability, raw against calibrated ({} boxes matched at 3D IoU >= {}): observed vs expected coverage",
            t.all.n_boxes, t.min_iou
        ),
        None => format!(
            "Reliability of the raw intervals ({} matched boxes): observed vs expected coverage",
            cal.n_boxes
        ),
    };
    let root = root.margin(12, 0, 0, 0).titled(&title, font(24))?;
    let panels = root.split_evenly((2, 2));
    let (corner_raw, param_raw, corner_cal, param_cal) = match first {
        Some(t) => (
            curves_of(&t.all.corner_axes, |q| q.raw.as_ref()),
            curves_of(&t.all.params, |q| q.raw.as_ref()),
            curves_of(&t.all.corner_axes, |q| q.calibrated.as_ref()),
            curves_of(&t.all.params, |q| q.calibrated.as_ref()),
        ),
        None => (
            curves_of_report(&cal.corners),
            curves_of_report(&cal.wls),
            Vec::new(),
            Vec::new(),
        ),
    };
    let none = "no calibrated values in the sidecars";
    let method = recal.method.map_or(none, |m| m.name());
    let groups: [(String, Vec<Curve>, &[RGBColor]); 4] = [
        (
            "Corner components, raw (Laplace, 8 corners)".into(),
            corner_raw,
            &COMPONENT_COLOURS,
        ),
        (
            format!("Corner components, calibrated ({method})"),
            corner_cal,
            &COMPONENT_COLOURS,
        ),
        (
            "Box parameters, raw wls variances (Gaussian)".into(),
            param_raw,
            &PARAM_COLOURS,
        ),
        (
            format!("Box parameters, calibrated ({method})"),
            param_cal,
            &PARAM_COLOURS,
        ),
    ];
    for (area, (title, items, colours)) in panels.iter().zip(groups) {
        let mut c = ChartBuilder::on(area)
            .caption(&title, font(20))
            .margin(15)
            .x_label_area_size(55)
            .y_label_area_size(65)
            .build_cartesian_2d(0f64..1f64, 0f64..1f64)?;
        c.configure_mesh()
            .x_desc("Expected coverage (interval level)")
            .y_desc("Observed coverage")
            .label_style(font(15))
            .axis_desc_style(font(17))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        c.draw_series(LineSeries::new(
            [(0.0, 0.0), (1.0, 1.0)],
            RGBColor(120, 120, 120).stroke_width(1),
        ))?
        .label("ideal")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], RGBColor(120, 120, 120)));
        for (i, (name, observed, ece, n)) in items.iter().enumerate() {
            let col = colours[i % colours.len()];
            let pts: Vec<(f64, f64)> = LEVELS
                .iter()
                .copied()
                .zip(observed.iter().copied())
                .collect();
            let ece = if ece.is_finite() {
                format!("{ece:.3}")
            } else {
                "-".into()
            };
            c.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))?
                .label(format!("{name} (ECE {ece}, n {n})"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], col.stroke_width(3))
                });
            c.draw_series(pts.iter().map(|p| Circle::new(*p, 3, col.filled())))?;
        }
        if items.is_empty() {
            c.draw_series(std::iter::once(Text::new(none, (0.05, 0.5), font(18))))?;
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .margin(12)
            .label_font(font(14))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

/// Expands `(x0, x1, y0, y1)` so that one metre has the same pixel length on both axes of a
/// `w x h` pixel plot, with a margin.
fn equal_aspect(b: (f64, f64, f64, f64), w: f64, h: f64) -> (f64, f64, f64, f64) {
    let (cx, cy) = ((b.0 + b.1) / 2.0, (b.2 + b.3) / 2.0);
    let (mut sx, mut sy) = ((b.1 - b.0).max(0.5) * 1.15, (b.3 - b.2).max(0.5) * 1.15);
    if sx / w > sy / h {
        sy = sx * h / w;
    } else {
        sx = sy * w / h;
    }
    (cx - sx / 2.0, cx + sx / 2.0, cy - sy / 2.0, cy + sy / 2.0)
}

/// A sample view like the paper's Fig. sampleUD / sampleKLDR: a bird's-eye view and an
/// oblique view in the predicted box's frame, the points in the box (blue), the GT box in
/// black, the predicted box with its corners coloured by variance (dark blue low, dark red
/// high), labelled with KLD-UD, KLD-R, difficulty and IoU.
///
/// # Errors
/// [`RenderError::Plot`] if the PNG cannot be drawn or written.
pub fn sample_view(view: &SampleView, path: &Path) -> Result<()> {
    register_font()?;
    finish(path, draw_sample_view(view, path))
}

fn fmt_kld(v: &cu_core::kld::KldValue) -> String {
    match v {
        cu_core::kld::KldValue::Value(x) => format!("{x:.4}"),
        cu_core::kld::KldValue::Undefined(u) => format!("undefined ({u:?})"),
    }
}

type Projection = Box<dyn Fn(&Vec3) -> (f64, f64)>;

fn draw_sample_view(view: &SampleView, path: &Path) -> DrawResult {
    let r = &view.record;
    let root = BitMapBackend::new(path, (1500, 760)).into_drawing_area();
    root.fill(&WHITE)?;
    let diff = r.difficulty.map_or("unmatched", |d| d.name());
    let title = format!(
        "frame {} · detection {} ({}) · KLD-UD {} · KLD-R {} · {diff}",
        r.frame,
        r.index,
        r.class,
        fmt_kld(&r.kld_ud),
        fmt_kld(&r.kld_r)
    );
    let root = root.margin(12, 0, 0, 0).titled(&title, font(24))?;
    let (info, rest) = root.split_vertically(34);
    info.draw(&Text::new(
        format!(
            "IoU {:.3} · score {:.3} · distance {:.1} m · {} points in the box · total variance {:.4} m² · least-uncertain corner {} · corner nearest the points {}",
            r.iou,
            r.score,
            r.distance,
            r.n_points,
            r.total_variance,
            r.least_uncertain_corner,
            r.nearest_corner.map_or_else(|| "-".into(), |k| k.to_string()),
        ),
        (20, 6),
        font(16),
    ))?;
    let (panels, bar) = rest.split_horizontally(1340);
    let halves = panels.split_evenly((1, 2));
    let var = r.corner_variances;
    let (vlo, vhi) = range_of(var.iter().copied()).unwrap_or((0.0, 1.0));
    let norm = move |v: f64| {
        if vhi > vlo {
            (v - vlo) / (vhi - vlo)
        } else {
            0.5
        }
    };
    let pred = r.box3;
    // Oblique (cabinet) projection in the predicted box's frame: local x to the right, height
    // up, local z receding at 35 degrees with half length.
    let (ca, sa) = (
        35f64.to_radians().cos() * 0.5,
        35f64.to_radians().sin() * 0.5,
    );
    let oblique: Projection = Box::new(move |p: &Vec3| {
        let l = pred.to_local(p);
        (l.x + ca * l.z, -l.y + sa * l.z)
    });
    let bev: Projection = Box::new(|p: &Vec3| (p.x, p.z));
    let views: [(&str, &str, &str, Projection); 2] = [
        (
            "Bird's-eye view (camera x-z; top corners 4-7 above 0-3)",
            "camera x (right), m",
            "camera z (forward), m",
            bev,
        ),
        (
            "Oblique view in the predicted box's frame",
            "along the heading, m (width receding)",
            "height above the bottom face, m",
            oblique,
        ),
    ];
    let pc = pred.corners();
    let gc = view.gt.map(|g| g.corners());
    for (area, (title, xd, yd, proj)) in halves.iter().zip(views) {
        let all: Vec<(f64, f64)> = pc
            .iter()
            .chain(gc.iter().flatten())
            .chain(&view.points)
            .map(&proj)
            .collect();
        let bx = range_of(all.iter().map(|p| p.0)).unwrap_or((0.0, 1.0));
        let by = range_of(all.iter().map(|p| p.1)).unwrap_or((0.0, 1.0));
        let (x0, x1, y0, y1) = equal_aspect((bx.0, bx.1, by.0, by.1), 560.0, 560.0);
        let mut c = ChartBuilder::on(area)
            .caption(title, font(18))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(65)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        c.configure_mesh()
            .x_desc(xd)
            .y_desc(yd)
            .label_style(font(14))
            .axis_desc_style(font(16))
            .light_line_style(RGBColor(238, 238, 238))
            .draw()?;
        c.draw_series(
            view.context
                .iter()
                .map(|p| Circle::new(proj(p), 2, RGBColor(170, 170, 170).filled())),
        )?
        .label("points near the box")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, RGBColor(170, 170, 170).filled()));
        c.draw_series(
            view.points
                .iter()
                .map(|p| Circle::new(proj(p), 2, RGBColor(30, 90, 220).filled())),
        )?
        .label("points in the predicted box")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, RGBColor(30, 90, 220).filled()));
        if let Some(g) = gc {
            c.draw_series(cu_core::box3::BOX_EDGES.iter().map(|(a, b)| {
                PathElement::new(vec![proj(&g[*a]), proj(&g[*b])], BLACK.stroke_width(2))
            }))?
            .label("ground truth")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], BLACK.stroke_width(2)));
            c.draw_series(g.iter().map(|p| Circle::new(proj(p), 3, BLACK.filled())))?;
        }
        let pred_col = RGBColor(40, 110, 255);
        c.draw_series(cu_core::box3::BOX_EDGES.iter().map(|(a, b)| {
            PathElement::new(vec![proj(&pc[*a]), proj(&pc[*b])], pred_col.stroke_width(2))
        }))?
        .label("prediction (corners: variance)")
        .legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 24, y)], pred_col.stroke_width(2))
        });
        // Heading: from the centre to the middle of the front face.
        let front = (pc[0] + pc[1] + pc[4] + pc[5]) / 4.0;
        let mid = pc.iter().sum::<Vec3>() / 8.0;
        c.draw_series(std::iter::once(PathElement::new(
            vec![proj(&mid), proj(&front)],
            pred_col.stroke_width(1),
        )))?;
        // Corners, larger first so that the top corners (drawn after) stay visible in BEV.
        let mut order: Vec<usize> = (0..8).collect();
        order.sort_by_key(|k| *k < 4);
        for k in order {
            let size = if k < 4 { 11 } else { 7 };
            let col = uncertainty_colour(norm(var[k]));
            let (dx, dy) = if k < 4 { (10, -22) } else { (10, 4) };
            c.draw_series(std::iter::once(
                EmptyElement::at(proj(&pc[k]))
                    + Circle::new((0, 0), size, col.filled())
                    + Circle::new((0, 0), size, BLACK.stroke_width(1))
                    + Text::new(k.to_string(), (dx, dy), font(16)),
            ))?;
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .margin(10)
            .label_font(font(14))
            .background_style(WHITE.mix(0.55))
            .border_style(BLACK)
            .draw()?;
    }
    colour_bar(&bar, vlo, vhi, "corner var, m²", uncertainty_colour)?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_scales_run_from_end_to_end() {
        assert_eq!(uncertainty_colour(0.0), RGBColor(0, 0, 140));
        assert_eq!(uncertainty_colour(1.0), RGBColor(130, 0, 0));
        assert_eq!(uncertainty_colour(f64::NAN), RGBColor(0, 0, 140));
        assert_eq!(iou_colour(2.0), RGBColor(253, 231, 37));
        let (a, b, c, d) = equal_aspect((0.0, 4.0, 0.0, 1.0), 100.0, 100.0);
        assert!(((b - a) - (d - c)).abs() < 1e-12);
        assert!(register_font().is_ok());
    }
}
