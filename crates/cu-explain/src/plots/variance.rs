//! The paper's Fig. 2: the overall corner variance per component against distance (2a) and
//! the total variance against IoU (2b).

use super::{
    COMPONENT_COLOURS, DrawResult, draw_axes, draw_legend, finish, font, register_font, upper,
};
use crate::error::Result;
use cu_eval::uncertainty::stats::{Correlation, DetectionRecord, DistanceBin};
use plotters::prelude::*;
use std::path::Path;

/// Fig. 2a: the mean overall variance of each component per distance bin, with +-1 standard
/// deviation error bars (as the paper); the number of boxes per bin is printed above.
///
/// # Errors
/// [`crate::RenderError::Plot`] if the PNG cannot be drawn or written.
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
    draw_axes(
        &mut c,
        [
            "Detection distance (ground range of the predicted box), m",
            "Sum of the 8 corners' variances 2b², m²",
        ],
        [16, 19],
        235,
    )?;
    for (j, name) in cu_eval::uncertainty::stats::COMPONENTS.iter().enumerate() {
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
    draw_legend(&mut c, SeriesLabelPosition::Coordinate(15, 40), 10, 17, 0.9)?;
    root.present()?;
    Ok(())
}

/// Fig. 2b: total variance vs IoU (every detection, its best IoU), with the least-squares line
/// and Pearson's r.
///
/// # Errors
/// [`crate::RenderError::Plot`] if the PNG cannot be drawn or written.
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
    draw_axes(
        &mut c,
        [
            "3D IoU with the best-overlapping ground-truth box",
            "Total variance (24 components), m²",
        ],
        [16, 19],
        235,
    )?;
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
    draw_legend(&mut c, SeriesLabelPosition::UpperRight, 15, 17, 0.9)?;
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
