//! The PNG figures of `cu explain`, drawn with plotters' bitmap backend.
//!
//! Text uses DejaVu Sans embedded in the binary (`crates/cu-explain/assets/`, registered with
//! plotters' `ab_glyph` backend under the family name `sans-serif`), so the figures look the
//! same on any machine and never depend on system fonts.
//!
//! Colours: components x, y, z are blue, green, red everywhere; IoU is shown with a
//! viridis-like scale (dark purple = 0, yellow = 1); corner uncertainty in the sample views
//! goes from dark blue (lowest variance of the box) to dark red (highest), as in the paper.
//!
//! One module per figure family, with the shared drawing helpers here:
//!
//! - [`variance`]: the paper's Fig. 2a and 2b (variance vs distance, vs IoU);
//! - [`kld`]: the KLD-UD / KLD-R scatter plots, coloured by IoU;
//! - [`reliability`](mod@reliability): the reliability diagram, raw against calibrated;
//! - [`sample_view`](mod@sample_view): the per-detection views of the paper's sample figures.

pub mod kld;
pub mod reliability;
pub mod sample_view;
pub mod variance;

pub use kld::{kld_r_vs_kld_ud, kld_ud_vs_distance};
pub use reliability::reliability;
pub use sample_view::sample_view;
pub use variance::{variance_vs_distance, variance_vs_iou};

use crate::error::{RenderError, Result};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;
use std::sync::OnceLock;

/// The embedded font (DejaVu Sans 2.37, see `assets/README.md`).
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

const FAMILY: &str = "sans-serif";
/// Colours of the components x, y, z.
pub const COMPONENT_COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
];

/// What the drawing functions return (plotters' errors are of several types).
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

/// The result of drawing `path`, its error as [`RenderError::Plot`].
fn finish(path: &Path, r: DrawResult) -> Result<()> {
    r.map_err(|e| RenderError::Plot {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })
}

/// The IoU colour scale (viridis), `t` in [0, 1].
pub fn iou_colour(t: f64) -> RGBColor {
    let [r, g, b] = crate::colour::ramp(&crate::colour::VIRIDIS, t);
    RGBColor(r, g, b)
}

/// The corner-uncertainty colour scale, dark blue (0) to dark red (1), `t` in [0, 1].
pub fn uncertainty_colour(t: f64) -> RGBColor {
    let [r, g, b] = crate::colour::ramp(&crate::colour::UNCERTAINTY, t);
    RGBColor(r, g, b)
}

/// Draws a chart's axes: the descriptions `x` and `y`, tick labels of `sizes[0]` and
/// descriptions of `sizes[1]` pt, and a light grid of grey `grid`.
fn draw_axes<DB: DrawingBackend>(
    c: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    [x, y]: [&str; 2],
    sizes: [u32; 2],
    grid: u8,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    c.configure_mesh()
        .x_desc(x)
        .y_desc(y)
        .label_style(font(sizes[0]))
        .axis_desc_style(font(sizes[1]))
        .light_line_style(RGBColor(grid, grid, grid))
        .draw()?;
    Ok(())
}

/// Draws a chart's legend (its series' labels) at `position`: `margin` px inside the plot,
/// labels of `size` pt, on white of opacity `opacity`, framed in black.
fn draw_legend<'a, DB: DrawingBackend + 'a>(
    c: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    position: SeriesLabelPosition,
    margin: u32,
    size: u32,
    opacity: f64,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    c.configure_series_labels()
        .position(position)
        .margin(margin)
        .label_font(font(size))
        .background_style(WHITE.mix(opacity))
        .border_style(BLACK)
        .draw()?;
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_scales_run_from_end_to_end() {
        assert_eq!(uncertainty_colour(0.0), RGBColor(0, 0, 140));
        assert_eq!(uncertainty_colour(1.0), RGBColor(130, 0, 0));
        assert_eq!(uncertainty_colour(f64::NAN), RGBColor(0, 0, 140));
        assert_eq!(iou_colour(2.0), RGBColor(253, 231, 37));
        assert!(register_font().is_ok());
    }
}
