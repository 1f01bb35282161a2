//! `metadata_props` in Ultralytics' convention: one entry per key, each value Python's `str()` of
//! the value (`exporter.py`: `description, author, date, version, license, docs, stride, task,
//! batch, imgsz, names`; we have no `docs` URL and leave it out, plus `channels` and `end2end` in
//! 8.4), so that Ultralytics' own `AutoBackend` and other consumers of their files (which
//! `ast.literal_eval` the values) read ours. `shared/design/yolov9.md` §8.2.

use super::{Batch, ExportConfig};
use crate::head::STRIDES;
use crate::model::YoloV9;
use crate::weights::describe;

/// The metadata written into an exported file.
#[derive(Debug, Clone, PartialEq)]
pub struct Metadata {
    /// Free text.
    pub description: String,
    /// Who made the file.
    pub author: String,
    /// Export time, ISO 8601 (Python's `datetime.now().isoformat()`).
    pub date: String,
    /// Version of the exporting software.
    pub version: String,
    /// Licence of the exporting software.
    pub license: String,
    /// Largest stride (32).
    pub stride: usize,
    /// `detect`.
    pub task: String,
    /// Batch size (1 for a dynamic batch, as Ultralytics writes the export batch).
    pub batch: usize,
    /// `[height, width]`.
    pub imgsz: [usize; 2],
    /// Class names by index.
    pub names: Vec<String>,
}

impl Metadata {
    pub(crate) fn new(model: &YoloV9, config: &ExportConfig, names: Vec<String>) -> Self {
        let description = config
            .description
            .clone()
            .unwrap_or_else(|| format!("gazegate {}", describe(model.config())));
        Self {
            description,
            author: "gazegate".into(),
            date: chrono::Local::now()
                .format("%Y-%m-%dT%H:%M:%S%.6f")
                .to_string(),
            version: env!("CARGO_PKG_VERSION").into(),
            license: "MIT OR Apache-2.0".into(),
            stride: STRIDES[STRIDES.len() - 1],
            task: "detect".into(),
            batch: match config.batch {
                Batch::Static(n) => n,
                Batch::Dynamic => 1,
            },
            imgsz: config.imgsz,
            names,
        }
    }

    /// The `(key, value)` entries in Ultralytics' order, values as Python literals.
    pub fn entries(&self) -> Vec<(String, String)> {
        let e = |k: &str, v: String| (k.to_string(), v);
        vec![
            e("description", self.description.clone()),
            e("author", self.author.clone()),
            e("date", self.date.clone()),
            e("version", self.version.clone()),
            e("license", self.license.clone()),
            e("stride", self.stride.to_string()),
            e("task", self.task.clone()),
            e("batch", self.batch.to_string()),
            e("imgsz", format!("[{}, {}]", self.imgsz[0], self.imgsz[1])),
            e("names", python_names(&self.names)),
            e("channels", "3".into()),
            e("end2end", "False".into()),
        ]
    }
}

/// `str(dict)` of `{index: name}`: `{0: 'box-grasped', 1: 'box-not-grasped'}`.
pub fn python_names(names: &[String]) -> String {
    let items: Vec<String> = names
        .iter()
        .enumerate()
        .map(|(i, n)| format!("{i}: {}", python_str(n)))
        .collect();
    format!("{{{}}}", items.join(", "))
}

/// Python's `repr(str)`: single quotes unless the text holds a single quote and no double quote;
/// backslashes, the chosen quote and control characters escaped.
fn python_str(s: &str) -> String {
    let quote = if s.contains('\'') && !s.contains('"') {
        '"'
    } else {
        '\''
    };
    let mut out = String::with_capacity(s.len() + 2);
    out.push(quote);
    for c in s.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if c == quote => {
                out.push('\\');
                out.push(c);
            }
            c if (c as u32) < 0x20 || c as u32 == 0x7f => {
                out.push_str(&format!("\\x{:02x}", c as u32))
            }
            c => out.push(c),
        }
    }
    out.push(quote);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_a_python_dict_literal() {
        // Expected strings: what Python prints for str({0: 'box-grasped', 1: 'box-not-grasped'})
        // and for names holding quotes and backslashes.
        let names = vec!["box-grasped".to_string(), "box-not-grasped".to_string()];
        assert_eq!(
            python_names(&names),
            "{0: 'box-grasped', 1: 'box-not-grasped'}"
        );
        assert_eq!(python_str("it's"), "\"it's\"");
        assert_eq!(python_str("a'b\"c"), "'a\\'b\"c'");
        assert_eq!(python_str("back\\slash"), "'back\\\\slash'");
    }
}
