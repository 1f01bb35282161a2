//! Plain-text and Markdown tables: one row of cells per line, columns aligned by width.

use std::fmt::Write as _;

/// How a table is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableStyle {
    /// Columns padded to their widest cell, two spaces apart.
    Text,
    /// A GitHub-flavoured Markdown table.
    Markdown,
}

/// `header` and `rows` (each as long as `header`) as a table in `style`.
pub fn render_table(header: &[String], rows: &[Vec<String>], style: TableStyle) -> String {
    let mut out = String::new();
    match style {
        TableStyle::Text => {
            let widths: Vec<usize> = (0..header.len())
                .map(|c| {
                    std::iter::once(header)
                        .chain(rows.iter().map(Vec::as_slice))
                        .map(|r| r.get(c).map_or(0, |cell| cell.chars().count()))
                        .max()
                        .unwrap_or(0)
                })
                .collect();
            for row in std::iter::once(header).chain(rows.iter().map(Vec::as_slice)) {
                let cells: Vec<String> = row
                    .iter()
                    .zip(&widths)
                    .map(|(cell, w)| format!("{cell:<w$}"))
                    .collect();
                let _ = writeln!(out, "{}", cells.join("  ").trim_end());
            }
        }
        TableStyle::Markdown => {
            let _ = writeln!(out, "| {} |", header.join(" | "));
            let _ = writeln!(out, "|{}", "---|".repeat(header.len()));
            for row in rows {
                let _ = writeln!(out, "| {} |", row.join(" | "));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_columns_line_up_and_markdown_has_a_cell_per_column() {
        let header = vec!["a".to_string(), "bb".to_string()];
        let rows = vec![vec!["long cell".to_string(), "x".to_string()]];
        let text = render_table(&header, &rows, TableStyle::Text);
        assert_eq!(text, "a          bb\nlong cell  x\n");
        let md = render_table(&header, &rows, TableStyle::Markdown);
        assert_eq!(md, "| a | bb |\n|---|---|\n| long cell | x |\n");
    }
}
