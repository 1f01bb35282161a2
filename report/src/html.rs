//! A self-contained HTML report: headings, paragraphs, tables, preformatted text and PNG figures
//! embedded as data URIs, so `report/index.html` can be mailed or archived as one file.

use std::path::Path;

use base64::Engine as _;

use crate::{Error, Result, write_atomic};

/// One piece of a section, in reading order.
#[derive(Debug, Clone, PartialEq)]
pub enum Block {
    /// A paragraph of plain text.
    Paragraph(String),
    /// A table: header cells, then rows of cells.
    Table {
        /// Column titles.
        header: Vec<String>,
        /// Body rows.
        rows: Vec<Vec<String>>,
    },
    /// Monospaced text, kept as written.
    Preformatted(String),
    /// A PNG figure with a caption.
    Figure {
        /// Shown under the figure.
        caption: String,
        /// The encoded PNG.
        png: Vec<u8>,
        /// Its size in pixels, from the PNG header (the page states it, so it lays out before
        /// the image decodes).
        size: (u32, u32),
    },
    /// Links to files beside the report (the raw data behind a section), as `(label, href)`.
    Links(Vec<(String, String)>),
}

/// A titled group of blocks.
#[derive(Debug, Clone, PartialEq)]
pub struct Section {
    /// The section heading.
    pub heading: String,
    /// Its content.
    pub blocks: Vec<Block>,
}

impl Section {
    /// Add a paragraph.
    pub fn paragraph(&mut self, text: impl Into<String>) -> &mut Self {
        self.blocks.push(Block::Paragraph(text.into()));
        self
    }

    /// Add a table.
    pub fn table(&mut self, header: &[&str], rows: Vec<Vec<String>>) -> &mut Self {
        let header = header.iter().map(|h| h.to_string()).collect();
        self.blocks.push(Block::Table { header, rows });
        self
    }

    /// Add preformatted text.
    pub fn preformatted(&mut self, text: impl Into<String>) -> &mut Self {
        self.blocks.push(Block::Preformatted(text.into()));
        self
    }

    /// Add a PNG file as a figure (read now, embedded in the page).
    pub fn figure(&mut self, png: &Path, caption: impl Into<String>) -> Result<&mut Self> {
        let bytes = std::fs::read(png).map_err(|source| Error::Io {
            path: png.to_path_buf(),
            source,
        })?;
        let size =
            image::ImageReader::with_format(std::io::Cursor::new(&bytes), image::ImageFormat::Png)
                .into_dimensions()
                .map_err(|e| Error::Draw {
                    path: png.to_path_buf(),
                    message: format!("not a PNG: {e}"),
                })?;
        self.blocks.push(Block::Figure {
            caption: caption.into(),
            png: bytes,
            size,
        });
        Ok(self)
    }

    /// Add links to files (relative `href`s resolve from the report's folder).
    pub fn links(&mut self, links: &[(&str, &str)]) -> &mut Self {
        self.blocks.push(Block::Links(
            links
                .iter()
                .map(|(l, h)| (l.to_string(), h.to_string()))
                .collect(),
        ));
        self
    }
}

/// The whole page.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HtmlReport {
    /// Page title and top heading.
    pub title: String,
    /// Sections in order.
    pub sections: Vec<Section>,
}

impl HtmlReport {
    /// An empty report.
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            sections: Vec::new(),
        }
    }

    /// Start a new section and return it for filling.
    pub fn section(&mut self, heading: impl Into<String>) -> &mut Section {
        self.sections.push(Section {
            heading: heading.into(),
            blocks: Vec::new(),
        });
        self.sections.last_mut().expect("just pushed")
    }

    /// The page as HTML.
    pub fn render(&self) -> String {
        let mut out = String::new();
        let title = escape(&self.title);
        out.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
        out.push_str(&format!(
            "<title>{title}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n"
        ));
        out.push_str(&format!("<h1>{title}</h1>\n"));
        for section in &self.sections {
            out.push_str(&format!(
                "<section>\n<h2>{}</h2>\n",
                escape(&section.heading)
            ));
            for block in &section.blocks {
                render_block(&mut out, block);
            }
            out.push_str("</section>\n");
        }
        out.push_str("</body>\n</html>\n");
        out
    }

    /// Write the page atomically.
    pub fn write(&self, dest: impl AsRef<Path>) -> Result<()> {
        write_atomic(dest, self.render())
    }
}

fn render_block(out: &mut String, block: &Block) {
    match block {
        Block::Paragraph(text) => out.push_str(&format!("<p>{}</p>\n", escape(text))),
        Block::Preformatted(text) => out.push_str(&format!("<pre>{}</pre>\n", escape(text))),
        Block::Table { header, rows } => {
            out.push_str("<table>\n<tr>");
            for cell in header {
                out.push_str(&format!("<th>{}</th>", escape(cell)));
            }
            out.push_str("</tr>\n");
            for row in rows {
                out.push_str("<tr>");
                for cell in row {
                    out.push_str(&format!("<td>{}</td>", escape(cell)));
                }
                out.push_str("</tr>\n");
            }
            out.push_str("</table>\n");
        }
        Block::Figure {
            caption,
            png,
            size: (w, h),
        } => {
            let data = base64::engine::general_purpose::STANDARD.encode(png);
            let caption = escape(caption);
            out.push_str(&format!(
                "<figure><img alt=\"{caption}\" width=\"{w}\" height=\"{h}\" src=\"data:image/png;base64,{data}\"><figcaption>{caption}</figcaption></figure>\n"
            ));
        }
        Block::Links(links) => {
            let items: Vec<String> = links
                .iter()
                .map(|(label, href)| format!("<a href=\"{}\">{}</a>", escape(href), escape(label)))
                .collect();
            out.push_str(&format!(
                "<p class=\"files\">Files: {}</p>\n",
                items.join(", ")
            ));
        }
    }
}

const STYLE: &str = "body{font-family:sans-serif;max-width:1250px;margin:2em auto;padding:0 1em;color:#222}\
table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #bbb;padding:.3em .7em;text-align:right}\
th{background:#eee}td:first-child,th:first-child{text-align:left}img{max-width:100%;height:auto}\
p.files{font-size:.9em;color:#555}\
figure{margin:1em 0}figcaption{color:#555;font-size:.9em}pre{background:#f6f6f6;padding:.7em;overflow-x:auto}";

/// Text as HTML character data or a quoted attribute value.
fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_embeds_its_figures_and_escapes_text() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("f.png");
        crate::render_png(&png, 40, 30, |root| root.fill(&plotters::style::WHITE)).unwrap();
        let mut report = HtmlReport::new("Demo <run>");
        report
            .section("Eval")
            .paragraph("P & R")
            .table(
                &["class", "P"],
                vec![vec!["box-grasped".into(), "0.91".into()]],
            )
            .figure(&png, "PR curve")
            .unwrap();
        let html = report.render();
        assert!(html.contains("<h1>Demo &lt;run&gt;</h1>"));
        assert!(html.contains("<p>P &amp; R</p>"));
        assert!(html.contains("<td>box-grasped</td><td>0.91</td>"));
        assert!(
            html.contains("width=\"40\" height=\"30\""),
            "the figure states its size"
        );
        let b64 = html
            .split("base64,")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap();
        let decoded = base64::engine::general_purpose::STANDARD
            .decode(b64)
            .unwrap();
        assert_eq!(
            decoded,
            std::fs::read(&png).unwrap(),
            "the PNG is embedded byte for byte"
        );
        report.write(dir.path().join("index.html")).unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.path().join("index.html")).unwrap(),
            html
        );
    }

    #[test]
    fn links_are_escaped_anchors() {
        let mut report = HtmlReport::new("x");
        report
            .section("s")
            .links(&[("metrics.json", "../eval/metrics.json"), ("a&b", "x\"y")]);
        let html = report.render();
        assert!(html.contains("<a href=\"../eval/metrics.json\">metrics.json</a>, <a href=\"x&quot;y\">a&amp;b</a>"), "{html}");
    }

    #[test]
    fn a_missing_figure_names_the_file() {
        let mut report = HtmlReport::new("x");
        let err = report
            .section("s")
            .figure(Path::new("/nonexistent/fig.png"), "c")
            .unwrap_err();
        assert!(err.to_string().contains("/nonexistent/fig.png"), "{err}");
    }
}
