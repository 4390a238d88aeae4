//! The reliability diagram, raw against calibrated, from the one report of
//! [`cu_eval::uncertainty::recalibrated`].

use super::{COMPONENT_COLOURS, DrawResult, draw_axes, draw_legend, finish, font, register_font};
use crate::error::Result;
use cu_core::uncertainty_maps::{LEVELS, Scores};
use cu_eval::uncertainty::recalibrated::{QuantityScores, RecalibratedReport};
use plotters::prelude::*;
use std::path::Path;

/// Colours of the box parameters x y z h w l ry.
const PARAM_COLOURS: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(255, 127, 14),
];

/// The reliability diagram, raw against calibrated: observed vs expected coverage of the
/// corner components (Laplace) and of the 7 parameters (Gaussian; raw: the `wls`
/// variances), before (left) and after (right) the bundle's calibration, at the first
/// threshold of `recal` (the highest). Panels without scores (no calibrated values, no
/// threshold) say so.
///
/// # Errors
/// [`crate::RenderError::Plot`] if the PNG cannot be drawn or written.
pub fn reliability(recal: &RecalibratedReport, path: &Path) -> Result<()> {
    register_font()?;
    finish(path, draw_reliability(recal, path))
}

/// One curve of a reliability panel.
#[derive(Debug, Clone, PartialEq)]
struct Curve {
    /// The quantity (a corner axis by its axis alone).
    name: String,
    /// Observed coverage at [`LEVELS`].
    observed: Vec<f64>,
    /// Its ECE.
    ece: f64,
    /// Samples scored.
    n: usize,
}

/// The curves of `items` under the uncertainty `pick` chooses; quantities without scores
/// are left out.
fn curves(items: &[QuantityScores], pick: fn(&QuantityScores) -> Option<&Scores>) -> Vec<Curve> {
    items
        .iter()
        .filter_map(|q| {
            pick(q).map(|s| Curve {
                name: q.name.trim_start_matches("corner ").to_string(),
                observed: s.observed.clone(),
                ece: s.ece,
                n: s.n,
            })
        })
        .collect()
}

fn draw_reliability(recal: &RecalibratedReport, path: &Path) -> DrawResult {
    let root = BitMapBackend::new(path, (1500, 1250)).into_drawing_area();
    root.fill(&WHITE)?;
    let first = recal.thresholds.first();
    let title = match first {
        Some(t) => format!(
            "Reliability, raw against calibrated ({} boxes matched at 3D IoU >= {}): observed vs expected coverage",
            t.all.n_boxes, t.min_iou
        ),
        None => "Reliability, raw against calibrated: no matching threshold in the report".into(),
    };
    let root = root.margin(12, 0, 0, 0).titled(&title, font(24))?;
    let panels = root.split_evenly((2, 2));
    let (corner_raw, param_raw, corner_cal, param_cal) = match first {
        Some(t) => (
            curves(&t.all.corner_axes, |q| q.raw.as_ref()),
            curves(&t.all.params, |q| q.raw.as_ref()),
            curves(&t.all.corner_axes, |q| q.calibrated.as_ref()),
            curves(&t.all.params, |q| q.calibrated.as_ref()),
        ),
        None => Default::default(),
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
        draw_axes(
            &mut c,
            ["Expected coverage (interval level)", "Observed coverage"],
            [15, 17],
            235,
        )?;
        c.draw_series(LineSeries::new(
            [(0.0, 0.0), (1.0, 1.0)],
            RGBColor(120, 120, 120).stroke_width(1),
        ))?
        .label("ideal")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], RGBColor(120, 120, 120)));
        for (i, curve) in items.iter().enumerate() {
            let col = colours[i % colours.len()];
            let pts: Vec<(f64, f64)> = LEVELS
                .iter()
                .copied()
                .zip(curve.observed.iter().copied())
                .collect();
            let ece = if curve.ece.is_finite() {
                format!("{:.3}", curve.ece)
            } else {
                "-".into()
            };
            c.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))?
                .label(format!("{} (ECE {ece}, n {})", curve.name, curve.n))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], col.stroke_width(3))
                });
            c.draw_series(pts.iter().map(|p| Circle::new(*p, 3, col.filled())))?;
        }
        if items.is_empty() {
            c.draw_series(std::iter::once(Text::new(none, (0.05, 0.5), font(18))))?;
        }
        draw_legend(&mut c, SeriesLabelPosition::UpperLeft, 12, 14, 0.9)?;
    }
    root.present()?;
    Ok(())
}
