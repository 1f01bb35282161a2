//! `docs/results.md`: every measured benchmark figure in one place, rendered from the JSON files
//! `gazegate bench --json` writes (`{"machine": {..}, "results": [{name, unit, n, min, median,
//! max, params}, ..]}`), so the guides link to figures instead of repeating them.

use crate::bench::Machine;
use crate::table::{TableStyle, render_table};
use serde::Deserialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A setting longer than this is left out of the table (it is still in the JSON).
const MAX_SETTING_CHARS: usize = 40;

/// One figure as read back (NaN was written as `null`).
#[derive(Debug, Deserialize)]
struct Figure {
    name: String,
    unit: String,
    n: usize,
    min: Option<f64>,
    median: Option<f64>,
    max: Option<f64>,
    #[serde(default)]
    params: serde_json::Map<String, serde_json::Value>,
}

#[derive(Debug, Deserialize)]
struct BenchFile {
    machine: Machine,
    results: Vec<Figure>,
}

/// Why the results page could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    /// The folder or a file in it could not be read.
    #[error("{}: {source}", path.display())]
    Read {
        /// The folder or file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A file is not JSON at all.
    #[error("{}: not JSON: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// Where and why parsing failed.
        source: serde_json::Error,
    },
}

fn number(v: Option<f64>) -> String {
    match v {
        Some(x) if x.abs() >= 100.0 => format!("{x:.1}"),
        Some(x) => format!("{x:.3}"),
        None => "-".into(),
    }
}

/// The scalar settings of a figure, `key=value`, in key order.
fn settings(params: &serde_json::Map<String, serde_json::Value>) -> String {
    let mut keys: Vec<&String> = params.keys().collect();
    keys.sort();
    keys.into_iter()
        .filter_map(|k| {
            let v = match &params[k] {
                serde_json::Value::String(s) => s.clone(),
                v @ (serde_json::Value::Number(_) | serde_json::Value::Bool(_)) => v.to_string(),
                _ => return None,
            };
            (v.chars().count() <= MAX_SETTING_CHARS).then(|| format!("{k}={v}"))
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn section(out: &mut String, file: &str, bench: &BenchFile) {
    let _ = writeln!(out, "## [{file}]({file})\n");
    let _ = writeln!(out, "Measured on {}.\n", bench.machine);
    let header: Vec<String> = ["figure", "median", "min", "max", "n", "unit", "settings"]
        .map(String::from)
        .into();
    let rows: Vec<Vec<String>> = bench
        .results
        .iter()
        .map(|f| {
            vec![
                format!("`{}`", f.name),
                number(f.median),
                number(f.min),
                number(f.max),
                f.n.to_string(),
                f.unit.clone(),
                settings(&f.params),
            ]
        })
        .collect();
    out.push_str(&render_table(&header, &rows, TableStyle::Markdown));
    out.push('\n');
}

/// The Markdown page for every `*.json` file in `folder`, in file-name order: a table per file
/// in the benchmark shape, then the files in shapes of their own, their record lists as tables.
pub fn results_markdown(folder: &Path) -> Result<String, ResultsError> {
    let read = |path: &Path, source| ResultsError::Read {
        path: path.to_path_buf(),
        source,
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(folder)
        .map_err(|e| read(folder, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    let mut out = String::from(
        "# Results\n\nEvery benchmark figure, generated from the JSON files in this folder \
         (`gazegate bench ... --json docs/FILE.json`) by `gazegate_report::results::results_markdown`; \
         `GAZEGATE_UPDATE_DOCS=1 cargo test -p gazegate-report results` rewrites it and the \
         same test fails when it is stale. Do not edit by hand. Medians over the repeats; \
         how each benchmark measures is in [benchmarks.md](benchmarks.md).\n\n",
    );
    let mut other = Vec::new();
    for path in &files {
        let text = std::fs::read_to_string(path).map_err(|e| read(path, e))?;
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|source| ResultsError::Json {
                path: path.clone(),
                source,
            })?;
        match BenchFile::deserialize(&value) {
            Ok(bench) => section(&mut out, &name, &bench),
            Err(_) => other.push((name.into_owned(), value)),
        }
    }
    for (name, value) in other {
        own_shape_section(&mut out, &name, &value);
    }
    Ok(out)
}

/// A file in a shape of its own (`cargo bench` of the models crate): a table for each list of
/// records in it, its scalar fields (and those of records inside, as `outer.inner`) as columns.
fn own_shape_section(out: &mut String, file: &str, value: &serde_json::Value) {
    let _ = writeln!(out, "## [{file}]({file})\n");
    // A correction or caveat that travels with the figures (what a run really measured).
    if let Some(note) = value.get("note").and_then(|n| n.as_str()) {
        let _ = writeln!(out, "**Note:** {note}\n");
    }
    let mut tables = Vec::new();
    record_lists(value, "", &mut tables);
    if tables.is_empty() {
        let _ = writeln!(out, "No list of records in it; read it as it is.\n");
    }
    for (path, rows) in tables {
        let mut header: Vec<String> = Vec::new();
        let flat: Vec<Vec<(String, String)>> = rows.iter().map(flatten).collect();
        for (k, _) in flat.iter().flatten() {
            if !header.contains(k) {
                header.push(k.clone());
            }
        }
        let cells: Vec<Vec<String>> = flat
            .iter()
            .map(|r| {
                let get = |k: &String| r.iter().find(|(c, _)| c == k).map(|(_, v)| v.clone());
                header.iter().map(|k| get(k).unwrap_or_default()).collect()
            })
            .collect();
        let _ = writeln!(out, "`{path}`:\n");
        out.push_str(&render_table(&header, &cells, TableStyle::Markdown));
        out.push('\n');
    }
}

/// Every array of objects in `value`, with its JSON path.
fn record_lists<'v>(
    value: &'v serde_json::Value,
    path: &str,
    found: &mut Vec<(String, &'v [serde_json::Value])>,
) {
    match value {
        serde_json::Value::Array(items)
            if !items.is_empty() && items.iter().all(|v| v.is_object()) =>
        {
            found.push((path.trim_start_matches('.').to_string(), items));
        }
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                record_lists(v, &format!("{path}.{k}"), found);
            }
        }
        _ => {}
    }
}

/// A record's scalar fields, and those of the records inside it as `outer.inner`.
fn flatten(record: &serde_json::Value) -> Vec<(String, String)> {
    let scalar = |v: &serde_json::Value| match v {
        serde_json::Value::String(s) => Some(s.clone()),
        serde_json::Value::Number(n) if n.is_f64() => Some(number(n.as_f64())),
        serde_json::Value::Number(n) => Some(n.to_string()),
        serde_json::Value::Bool(b) => Some(b.to_string()),
        _ => None,
    };
    let mut out = Vec::new();
    for (k, v) in record.as_object().into_iter().flatten() {
        match v {
            serde_json::Value::Object(inner) => out.extend(
                inner
                    .iter()
                    .filter_map(|(ik, iv)| scalar(iv).map(|s| (format!("{k}.{ik}"), s))),
            ),
            v => out.extend(scalar(v).map(|s| (k.clone(), s))),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn docs_results_are_current() {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs");
        let page = results_markdown(&docs).unwrap();
        let path = docs.join("results.md");
        if std::env::var_os("GAZEGATE_UPDATE_DOCS").is_some() {
            crate::write_atomic(&path, &page).unwrap();
        }
        let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            on_disk == page,
            "docs/results.md is stale: GAZEGATE_UPDATE_DOCS=1 cargo test -p gazegate-report results"
        );
    }

    #[test]
    fn a_figure_renders_its_median_and_scalar_settings_and_other_shapes_their_record_tables() {
        let dir = tempfile::tempdir().unwrap();
        let bench = r#"{"machine": {"cpu": "Test CPU", "cores": 2, "memory_gib": 4.0, "os": "linux"},
            "results": [{"name": "x/y", "unit": "ms", "n": 3, "min": 1.0, "median": 2.5, "max": null,
                         "params": {"imgsz": 320, "nested": {"a": 1}, "long": "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa"}}]}"#;
        std::fs::write(dir.path().join("a.json"), bench).unwrap();
        std::fs::write(dir.path().join("b.json"), r#"{"rows": []}"#).unwrap();
        let own = r#"{"batch": 8, "note": "measured on one thread", "runs": [{"op": "conv", "ms": 2.0, "case": {"imgsz": 64}, "times": [1, 2]},
                                          {"op": "silu", "ms": 0.25}]}"#;
        std::fs::write(dir.path().join("d.json"), own).unwrap();
        let page = results_markdown(dir.path()).unwrap();
        assert!(
            page.contains("Measured on Test CPU (2 cores, 4 GiB, linux)."),
            "{page}"
        );
        assert!(
            page.contains("| `x/y` | 2.500 | 1.000 | - | 3 | ms | imgsz=320 |"),
            "{page}"
        );
        assert!(
            page.contains("## [b.json](b.json)\n\nNo list of records"),
            "{page}"
        );
        // A record list becomes a table: its scalar and inner fields (in key order), lists left out.
        assert!(page.contains("| case.imgsz | ms | op |"), "{page}");
        assert!(page.contains("| 64 | 2.000 | conv |"), "{page}");
        assert!(page.contains("|  | 0.250 | silu |"), "{page}");
        assert!(!page.contains("times"), "{page}");
        assert!(
            page.contains("## [d.json](d.json)\n\n**Note:** measured on one thread\n"),
            "{page}"
        );
        std::fs::write(dir.path().join("c.json"), "{not json").unwrap();
        let err = results_markdown(dir.path()).unwrap_err().to_string();
        assert!(err.contains("c.json: not JSON"), "{err}");
    }
}
