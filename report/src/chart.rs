//! The chart furniture every gazegate figure shares: a captioned x/y panel, a boxed legend and
//! dashed vertical event markers, so each plot only says what it draws.

use std::ops::Range;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// A plotting area of a [`crate::render_png`] canvas (the whole canvas or one of its splits).
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// A chart with `f64` axes on an [`Area`].
pub type Chart<'c, 'a> =
    ChartContext<'c, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// What a drawing step can fail with; `render_png` turns it into [`crate::Error::Draw`].
pub type DrawResult<T = ()> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Caption, axis ranges and axis descriptions of one panel.
#[derive(Debug, Clone)]
pub struct Axes<'t> {
    /// Panel title.
    pub caption: &'t str,
    /// x range.
    pub x: Range<f64>,
    /// y range.
    pub y: Range<f64>,
    /// x axis description.
    pub x_desc: &'t str,
    /// y axis description.
    pub y_desc: &'t str,
}

/// matplotlib's tab10 palette: the look of Ultralytics' and most published plots.
pub const TAB10: [RGBColor; 10] = [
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

/// The label font of every figure.
pub fn label_font() -> (&'static str, u32) {
    (crate::FONT_FAMILY, 18)
}

/// Height of an x label area that keeps the axis description clear of the tick labels, for
/// labels of `font_px`: plotters draws the ticks' text a few pixels below the axis and the
/// description at the area's bottom edge, so the area holds two lines and the gaps.
pub fn x_label_area(font_px: u32) -> u32 {
    2 * font_px + 16
}

/// Width of a y label area for tick labels up to `tick_chars` characters of `font_px` beside a
/// rotated description (a digit is about 0.6 em wide).
pub fn y_label_area(font_px: u32, tick_chars: u32) -> u32 {
    font_px + (tick_chars * font_px * 6).div_ceil(10) + 18
}

/// A panel with caption, margins, mesh and axis descriptions drawn.
pub fn panel<'c, 'a>(area: &'c Area<'a>, axes: &Axes<'_>) -> DrawResult<Chart<'c, 'a>> {
    let font = label_font();
    let mut chart = ChartBuilder::on(area)
        .caption(axes.caption, font)
        .margin(10)
        .x_label_area_size(x_label_area(font.1))
        .y_label_area_size(y_label_area(font.1, 5))
        .build_cartesian_2d(axes.x.clone(), axes.y.clone())?;
    chart
        .configure_mesh()
        .x_desc(axes.x_desc)
        .y_desc(axes.y_desc)
        .label_style(font)
        .draw()?;
    Ok(chart)
}

/// The legend of the labelled series, boxed on a translucent background.
pub fn legend<'c, 'a: 'c>(chart: &mut Chart<'c, 'a>) -> DrawResult {
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .label_font(label_font())
        .draw()?;
    Ok(())
}

/// Dashed vertical lines at `xs` spanning `y`, for events (grasp, release, edges).
pub fn markers<'c, 'a: 'c>(chart: &mut Chart<'c, 'a>, xs: &[f64], y: Range<f64>) -> DrawResult {
    for &x in xs {
        chart.draw_series(DashedLineSeries::new(
            [(x, y.start), (x, y.end)],
            2,
            4,
            RGBColor(90, 90, 90).stroke_width(1),
        ))?;
    }
    Ok(())
}

/// A legend entry sample: a short line in `colour`.
pub fn legend_line(colour: RGBColor) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour)
}

/// A legend entry sample for a dashed series, for `.legend(...)`: two short dashes in the given
/// colour, so a threshold drawn dashed is not shown as a solid line. (A macro: the element's
/// type names the drawing backend.)
#[macro_export]
macro_rules! legend_dashed {
    ($colour:expr) => {{
        let colour = $colour;
        move |(x, y): (i32, i32)| {
            $crate::plotters::element::EmptyElement::at((x, y))
                + $crate::plotters::element::PathElement::new(vec![(0, 0), (7, 0)], colour)
                + $crate::plotters::element::PathElement::new(vec![(13, 0), (20, 0)], colour)
        }
    }};
}

/// Light bands over `spans` (x from, x to) across `y`, behind what is drawn next: intervals of
/// the truth, such as when a carton was held. With `label`, the bands get a legend entry.
pub fn shade_spans<'c, 'a: 'c>(
    chart: &mut Chart<'c, 'a>,
    spans: &[(f64, f64)],
    y: Range<f64>,
    colour: RGBColor,
    label: Option<&str>,
) -> DrawResult {
    let fill = colour.mix(0.18).filled();
    let series = chart.draw_series(
        spans
            .iter()
            .map(|&(a, b)| Rectangle::new([(a, y.start), (b, y.end)], fill)),
    )?;
    if let Some(label) = label {
        series
            .label(label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], fill));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs of consecutive indices in `0..n` for which `ink(i)` holds.
    fn bands(n: u32, ink: impl Fn(u32) -> bool) -> Vec<(u32, u32)> {
        let mut out: Vec<(u32, u32)> = Vec::new();
        for i in 0..n {
            if ink(i) {
                match out.last_mut() {
                    Some(b) if b.1 + 1 == i => b.1 = i,
                    _ => out.push((i, i)),
                }
            }
        }
        out
    }

    /// The replay timeline's (3 panels) and the simulator's (4) layouts at their sizes: below the
    /// plot, the tick labels and the axis title are separate bands of ink (a title drawn over the
    /// ticks makes one band); left of it, the same for the y tick labels and the rotated title.
    #[test]
    fn axis_titles_are_clear_of_the_tick_labels() {
        for (w, h, rows) in [(1200u32, 900u32, 3usize), (1200, 1300, 4)] {
            let dir = tempfile::tempdir().unwrap();
            let dest = dir.path().join("p.png");
            let ranges = std::cell::RefCell::new(Vec::new());
            crate::render_png(&dest, w, h, |root| -> DrawResult {
                root.fill(&WHITE)?;
                for area in root.split_evenly((rows, 1)) {
                    let axes = Axes {
                        caption: "gate",
                        x: 0.0..9.9,
                        y: -0.3..1.3,
                        x_desc: "t [s]",
                        y_desc: "ratio",
                    };
                    let c = panel(&area, &axes)?;
                    ranges
                        .borrow_mut()
                        .push(c.plotting_area().get_pixel_range());
                }
                Ok(())
            })
            .unwrap();
            let img = image::open(&dest).unwrap().to_luma8();
            let dark = |x: u32, y: u32| x < w && y < h && img.get_pixel(x, y)[0] < 128;
            for (xr, yr) in ranges.into_inner() {
                let (x0, x1) = (xr.start.max(0) as u32, xr.end as u32);
                let (y0, y1) = (yr.start.max(0) as u32, yr.end as u32);
                // Below the axis line (2 px) down to the area's end: the x label area.
                let below = y1 + 2;
                let x_bands = bands(x_label_area(label_font().1) - 2, |i| {
                    (x0..x1).any(|x| dark(x, below + i))
                });
                assert!(
                    x_bands.len() >= 2,
                    "{w}x{h}: x tick labels and title overlap: ink rows {x_bands:?}"
                );
                let left = x0.saturating_sub(y_label_area(label_font().1, 5));
                let y_bands = bands(x0.saturating_sub(2) - left, |i| {
                    (y0..y1).any(|y| dark(left + i, y))
                });
                assert!(
                    y_bands.len() >= 2,
                    "{w}x{h}: y tick labels and title overlap: ink columns {y_bands:?}"
                );
            }
        }
    }
}
