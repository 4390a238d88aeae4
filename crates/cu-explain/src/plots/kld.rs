//! The KLD scatter plots of the paper's uncertainty analysis, coloured by IoU: KLD-UD
//! against distance, KLD-R against KLD-UD.

use super::{
    DrawResult, colour_bar, draw_axes, draw_legend, finish, font, iou_colour, register_font, upper,
};
use crate::error::Result;
use cu_eval::uncertainty::stats::{DetectionRecord, KLD_UD_HIGH};
use plotters::prelude::*;
use std::path::Path;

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
    draw_axes(&mut c, [x_desc, y_desc], [16, 19], 235)?;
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
    draw_legend(&mut c, SeriesLabelPosition::UpperLeft, 15, 17, 0.9)?;
    colour_bar(&bar, 0.0, 1.0, "3D IoU", iou_colour)?;
    root.present()?;
    Ok(())
}

/// Fig. KLDUDvsD: KLD-UD vs detection distance, coloured by IoU, with the 0.05 line.
///
/// # Errors
/// [`crate::RenderError::Plot`] if the PNG cannot be drawn or written.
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
/// [`crate::RenderError::Plot`] if the PNG cannot be drawn or written.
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
