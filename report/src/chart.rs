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

/// A panel with caption, margins, mesh and axis descriptions drawn.
pub fn panel<'c, 'a>(area: &'c Area<'a>, axes: &Axes<'_>) -> DrawResult<Chart<'c, 'a>> {
    let font = label_font();
    let mut chart = ChartBuilder::on(area)
        .caption(axes.caption, font)
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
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
