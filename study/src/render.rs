//! The report as a plain-text table (for the terminal) or Markdown; the CLI prints either.

use std::fmt::Write;

use crate::analysis::{PairTest, StudyReport};
use crate::answers::Layout;
use crate::describe::Descriptive;
use crate::wilcoxon::{Alternative, Continuity, PMethod, PUsed, ZeroMethod};

/// Output style of [`render`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Space-aligned columns.
    Text,
    /// GitHub-flavoured Markdown tables.
    Markdown,
}

/// The report's tables in the given style.
pub fn render(report: &StudyReport, style: Style) -> String {
    let mut out = String::new();
    let heading = |out: &mut String, title: &str| match style {
        Style::Text => {
            let _ = writeln!(out, "\n{title}");
        }
        Style::Markdown => {
            let _ = writeln!(out, "\n### {title}\n");
        }
    };
    let layout = match report.layout {
        Layout::Long => "long",
        Layout::Wide => "wide",
    };
    let _ = writeln!(
        out,
        "{} subjects, {} conditions ({}), {} items, scale {}..{} ({layout} layout)",
        report.subjects,
        report.conditions.len(),
        report.conditions.join(", "),
        report.descriptives.len(),
        report.scale.min,
        report.scale.max,
    );
    let config = &report.wilcoxon_config;
    let _ = writeln!(
        out,
        "Wilcoxon signed-rank: zero_method {}, method {}, {}, {}; d = second - first",
        match config.zero_method {
            ZeroMethod::Wilcox => "wilcox",
            ZeroMethod::Pratt => "pratt",
            ZeroMethod::Zsplit => "zsplit",
        },
        match config.method {
            PMethod::Auto => "auto",
            PMethod::Exact => "exact",
            PMethod::Approx => "approx",
            PMethod::Permutation => "permutation",
        },
        match config.alternative {
            Alternative::TwoSided => "two-sided",
            Alternative::Less => "alternative less",
            Alternative::Greater => "alternative greater",
        },
        match config.continuity {
            Continuity::Uncorrected => "no continuity correction",
            Continuity::Corrected => "continuity-corrected",
        },
    );

    heading(&mut out, "Descriptives: mean ± SD [min-max]");
    let mut header = vec!["item".to_string()];
    header.extend(report.conditions.iter().cloned());
    let rows = report
        .descriptives
        .iter()
        .map(|d| {
            let mut row = vec![d.item.clone()];
            row.extend(
                d.by_condition
                    .iter()
                    .map(|c| c.as_ref().map_or("-".to_string(), describe)),
            );
            row
        })
        .collect();
    out.push_str(&table(header, rows, style));

    if !report.friedman.is_empty() {
        heading(&mut out, "Friedman test (tie-corrected) and Kendall's W");
        let header = ["item", "conditions", "N", "chi2", "df", "p", "Kendall W"]
            .map(String::from)
            .to_vec();
        let rows = report
            .friedman
            .iter()
            .map(|f| {
                let t = &f.friedman;
                vec![
                    f.item.clone(),
                    f.conditions.join(", "),
                    t.subjects.to_string(),
                    num(t.chi2, 3),
                    t.df.to_string(),
                    p_value(t.p),
                    num(t.kendall_w, 3),
                ]
            })
            .collect();
        out.push_str(&table(header, rows, style));

        heading(
            &mut out,
            "Post-hoc Wilcoxon signed-rank, Holm-corrected within each item",
        );
        let post_hoc: Vec<&PairTest> = report.friedman.iter().flat_map(|f| &f.post_hoc).collect();
        out.push_str(&pair_table(&post_hoc, style));
    }
    if !report.wilcoxon.is_empty() {
        heading(
            &mut out,
            "Wilcoxon signed-rank, Holm-corrected across items",
        );
        let tests: Vec<&PairTest> = report.wilcoxon.iter().collect();
        out.push_str(&pair_table(&tests, style));
    }
    out
}

fn pair_table(tests: &[&PairTest], style: Style) -> String {
    let header = [
        "item", "pair", "n", "zeros", "W", "p", "p (Holm)", "r", "p from",
    ]
    .map(String::from)
    .to_vec();
    let rows = tests
        .iter()
        .map(|t| {
            let w = &t.wilcoxon;
            vec![
                t.item.clone(),
                format!("{} - {}", t.second, t.first),
                w.n.to_string(),
                w.zeros.to_string(),
                num(w.statistic, 1),
                p_value(w.p),
                p_value(t.p_holm),
                num(w.rank_biserial, 3),
                match w.p_method {
                    PUsed::Exact => "exact",
                    PUsed::Approx => "normal",
                    PUsed::Permutation => "permutation",
                }
                .to_string(),
            ]
        })
        .collect();
    table(header, rows, style)
}

/// `2.13 ± 0.83 [1-4]`, the paper's table cell.
fn describe(d: &Descriptive) -> String {
    format!(
        "{} ± {} [{}-{}]",
        num(d.mean, 2),
        num(d.sd, 2),
        short(d.min),
        short(d.max)
    )
}

fn num(value: f64, decimals: usize) -> String {
    if value.is_nan() {
        "n/a".to_string()
    } else {
        format!("{value:.decimals$}")
    }
}

/// Integers as integers (Likert bounds), anything else with two decimals.
fn short(value: f64) -> String {
    if value.fract() == 0.0 {
        format!("{value:.0}")
    } else {
        format!("{value:.2}")
    }
}

/// Four decimals, or scientific notation below 0.0001 so small p-values keep their size.
fn p_value(p: f64) -> String {
    if p.is_nan() {
        "n/a".to_string()
    } else if p != 0.0 && p < 1e-4 {
        format!("{p:.2e}")
    } else {
        format!("{p:.4}")
    }
}

fn table(header: Vec<String>, rows: Vec<Vec<String>>, style: Style) -> String {
    use gazegate_report::table::{TableStyle, render_table};
    let style = match style {
        Style::Text => TableStyle::Text,
        Style::Markdown => TableStyle::Markdown,
    };
    render_table(&header, &rows, style)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Answers, Scale, WilcoxonConfig, analyze};

    fn report() -> StudyReport {
        let csv = "subject,condition,Q1,Q2\n\
                   a,EC1,1,\na,EC2,2,3\na,EC3,4,4\n\
                   b,EC1,2,\nb,EC2,3,2\nb,EC3,4,4\n\
                   c,EC1,1,\nc,EC2,3,1\nc,EC3,3,3\n";
        let answers = Answers::from_reader("t.csv", csv.as_bytes(), Scale::default()).unwrap();
        analyze(&answers, &WilcoxonConfig::default()).unwrap()
    }

    #[test]
    fn the_text_table_shows_the_papers_cells_aligned() {
        let text = render(&report(), Style::Text);
        assert!(
            text.starts_with(
                "3 subjects, 3 conditions (EC1, EC2, EC3), 2 items, scale 1..4 (wide layout)\n"
            ),
            "{text}"
        );
        // Q1 in EC1: scores 1, 2, 1 -> mean 1.33, SD 0.58; Q2 was not asked in EC1.
        assert!(text.contains("\nQ1    1.33 ± 0.58 [1-2]"), "{text}");
        assert!(text.contains("\nQ2    -  "), "{text}");
        assert!(
            text.contains("Friedman test (tie-corrected) and Kendall's W"),
            "{text}"
        );
        assert!(text.contains("\nQ1    EC2 - EC1"), "post-hoc rows: {text}");
        assert!(text.contains("Holm-corrected across items\nitem  pair       n  zeros  W    p       p (Holm)  r      p from\nQ2    EC3 - EC2  3  0      0.0  0.2500  0.2500    1.000  permutation"), "{text}");
    }

    #[test]
    fn markdown_tables_have_a_cell_per_column() {
        let markdown = render(&report(), Style::Markdown);
        assert!(markdown.contains("### Descriptives: mean ± SD [min-max]\n\n| item | EC1 | EC2 | EC3 |\n|---|---|---|---|\n"), "{markdown}");
        // Within each table (a run of `|` lines) every row has as many cells as the header.
        let mut header_pipes = None;
        for line in markdown.lines() {
            if !line.starts_with('|') {
                header_pipes = None;
                continue;
            }
            let pipes = line.matches('|').count();
            assert_eq!(pipes, *header_pipes.get_or_insert(pipes), "{line}");
        }
        assert_eq!(
            markdown.matches("\n| Q2 | EC3 - EC2 |").count(),
            1,
            "{markdown}"
        );
    }

    #[test]
    fn p_values_keep_their_size() {
        assert_eq!(p_value(0.01234567), "0.0123");
        assert_eq!(p_value(4.2533549591100746e-05), "4.25e-5");
        assert_eq!(p_value(f64::NAN), "n/a");
    }
}
