//! The means-with-SD bar plot of the paper's questionnaire figure: items along x, one bar per
//! condition, error bars of ± one sample SD.

use std::path::Path;

use gazegate_report::plotters::prelude::*;
use gazegate_report::plotters::style::text_anchor::{HPos, Pos, VPos};
use gazegate_report::{FONT_FAMILY, render_png};

use crate::analysis::StudyReport;
use crate::error::Result;

/// Condition colours in order (matplotlib's tab10, the look of most published bar plots).
const COLOURS: [RGBColor; 10] = gazegate_report::chart::TAB10;

/// Fraction of each item's slot taken by its bars.
const GROUP_WIDTH: f64 = 0.8;

/// Draw the report's means ± SD as a grouped bar chart and write it to `dest` as PNG.
pub fn plot_means(report: &StudyReport, dest: impl AsRef<Path>) -> Result<()> {
    let items = &report.descriptives;
    let k = report.conditions.len().max(1);
    let width = (160 + 70 * items.len() as u32).clamp(640, 1600);
    let top = items
        .iter()
        .flat_map(|d| d.by_condition.iter().flatten())
        .map(|d| d.mean + if d.sd.is_nan() { 0.0 } else { d.sd })
        .fold(report.scale.max, f64::max);
    let bottom = report.scale.min.min(0.0);
    render_png(dest, width, 480, |root| {
        root.fill(&WHITE)?;
        let x_range = -0.5..items.len() as f64 - 0.5;
        let mut chart = ChartBuilder::on(root)
            .caption("Questionnaire answers: mean ± SD", (FONT_FAMILY, 20))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(gazegate_report::chart::y_label_area(14, 4))
            .build_cartesian_2d(x_range, bottom..top + 0.15 * (top - bottom))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            // Item names are drawn below each group (plotters picks "nice" float ticks itself).
            .x_labels(0)
            .y_desc("score")
            .label_style((FONT_FAMILY, 14))
            .draw()?;
        let bar = GROUP_WIDTH / k as f64;
        for (c, condition) in report.conditions.iter().enumerate() {
            let colour = COLOURS[c % COLOURS.len()];
            let offset = -GROUP_WIDTH / 2.0 + bar * c as f64;
            let bars: Vec<(f64, f64)> = items
                .iter()
                .enumerate()
                .filter_map(|(i, d)| d.by_condition[c].map(|d| (i as f64 + offset, d.mean)))
                .collect();
            chart
                .draw_series(bars.iter().map(|&(x0, mean)| {
                    Rectangle::new(
                        [(x0 + 0.05 * bar, 0.0), (x0 + 0.95 * bar, mean)],
                        colour.filled(),
                    )
                }))?
                .label(condition.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 14, y + 6)], colour.filled())
                });
            let errors: Vec<(f64, f64, f64)> = items
                .iter()
                .enumerate()
                .filter_map(|(i, d)| {
                    d.by_condition[c]
                        .filter(|d| !d.sd.is_nan())
                        .map(|d| (i as f64 + offset + bar / 2.0, d.mean, d.sd))
                })
                .collect();
            chart.draw_series(errors.iter().map(|&(x, mean, sd)| {
                ErrorBar::new_vertical(x, mean - sd, mean, mean + sd, BLACK.stroke_width(1), 6)
            }))?;
        }
        let label_style = TextStyle::from((FONT_FAMILY, 14)).pos(Pos::new(HPos::Center, VPos::Top));
        for (i, d) in items.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(i as f64, bottom));
            root.draw(&Text::new(d.item.clone(), (x, y + 6), label_style.clone()))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font((FONT_FAMILY, 14))
            .draw()?;
        Ok::<_, Box<dyn std::error::Error>>(())
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Answers, Scale, WilcoxonConfig, analyze, example_answers_csv};

    #[test]
    fn the_paper_shaped_example_plots_one_bar_colour_per_condition() {
        let answers = Answers::from_reader(
            "example.csv",
            example_answers_csv(1).as_bytes(),
            Scale::default(),
        )
        .unwrap();
        let report = analyze(&answers, &WilcoxonConfig::default()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("means.png");
        plot_means(&report, &dest).unwrap();
        let image = image::open(&dest).unwrap().to_rgb8();
        assert_eq!(image.height(), 480);
        let count = |colour: RGBColor| {
            image
                .pixels()
                .filter(|p| p.0 == [colour.0, colour.1, colour.2])
                .count()
        };
        // EC1 has one bar (Q1), EC2 and EC3 thirteen each.
        let (ec1, ec2, ec3) = (count(COLOURS[0]), count(COLOURS[1]), count(COLOURS[2]));
        assert!(ec1 > 500, "EC1 bar drawn: {ec1} px");
        assert!(
            ec2 > 8 * ec1 && ec3 > 8 * ec1,
            "EC2 {ec2} and EC3 {ec3} px vs EC1 {ec1}"
        );
    }
}
