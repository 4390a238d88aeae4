//! The sample views: one detection in a bird's-eye and an oblique view, its corners
//! coloured by variance.

use super::{
    DrawResult, colour_bar, draw_axes, draw_legend, finish, font, range_of, register_font,
    uncertainty_colour,
};
use crate::error::Result;
use cu_core::Vec3;
use cu_eval::uncertainty::SampleView;
use plotters::prelude::*;
use std::path::Path;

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
/// [`crate::RenderError::Plot`] if the PNG cannot be drawn or written.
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
        draw_axes(&mut c, [xd, yd], [14, 16], 238)?;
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
        draw_legend(&mut c, SeriesLabelPosition::LowerRight, 10, 14, 0.55)?;
    }
    colour_bar(&bar, vlo, vhi, "corner var, m²", uncertainty_colour)?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_aspect_gives_both_axes_the_same_scale() {
        let (a, b, c, d) = equal_aspect((0.0, 4.0, 0.0, 1.0), 100.0, 100.0);
        assert!(((b - a) - (d - c)).abs() < 1e-12);
    }
}
