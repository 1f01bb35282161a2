//! Data files read as CSV by column name (the encoder log of `calibrate`, a gate timeline of
//! `gazegate replay`): fields trimmed, other columns ignored, every error naming the file and
//! its line.

use gazegate_report::bounded::{Bounded, FileBound};
use std::fs::File;
use std::path::Path;

use crate::error::{Error, Result};

/// Where a file's named columns are, and how to report its errors.
pub(crate) struct Columns<'a> {
    path: &'a Path,
    names: &'a [&'a str],
    index: Vec<usize>,
}

/// Open `path` and find each of `names` in its header: the columns, and the reader for its rows.
pub(crate) fn open<'a>(
    path: &'a Path,
    names: &'a [&'a str],
) -> Result<(Columns<'a>, csv::Reader<Bounded<File>>)> {
    // 1 GiB at most, lines of 64 KiB: a regular file, bounded from its size and as read.
    let file = gazegate_report::bounded::open(path, FileBound::lines(1 << 30, 64 << 10)).map_err(
        |source| Error::Io {
            path: path.into(),
            source,
        },
    )?;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(file);
    let mut columns = Columns {
        path,
        names,
        index: Vec::new(),
    };
    let headers = reader
        .headers()
        .map_err(|e| columns.error(1, e.to_string()))?
        .clone();
    for name in names {
        let at = headers.iter().position(|h| h == *name).ok_or_else(|| {
            let all = headers.iter().collect::<Vec<_>>().join(", ");
            columns.error(1, format!("no `{name}` column (columns: {all})"))
        })?;
        columns.index.push(at);
    }
    Ok((columns, reader))
}

impl Columns<'_> {
    /// A data error at `line` of the file.
    pub(crate) fn error(&self, line: u64, message: String) -> Error {
        Error::Data {
            path: self.path.into(),
            line,
            message,
        }
    }

    /// A row as the reader gave it, with its line number (a malformed row is an error there).
    pub(crate) fn row(
        &self,
        record: csv::Result<csv::StringRecord>,
    ) -> Result<(u64, csv::StringRecord)> {
        let line = |p: Option<&csv::Position>| p.map_or(0, |p| p.line());
        match record {
            Ok(r) => Ok((line(r.position()), r)),
            Err(e) => Err(self.error(line(e.position()), e.to_string())),
        }
    }

    /// The text of named column `k` in `record`.
    pub(crate) fn field<'r>(&self, record: &'r csv::StringRecord, k: usize) -> &'r str {
        record.get(self.index[k]).unwrap_or("")
    }

    /// Named column `k` of `record` (at `line`) as a finite number.
    pub(crate) fn number(&self, record: &csv::StringRecord, line: u64, k: usize) -> Result<f64> {
        let text = self.field(record, k);
        text.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                let name = self.names[k];
                self.error(line, format!("{name} = {text:?} is not a finite number"))
            })
    }
}
