//! CSV files with a header row, read by column name, every bad field reported at its file:line.

use std::path::{Path, PathBuf};

use gazegate_report::bounded::{self, Bounded, FileBound};

use crate::error::{Error, Result, parse};

/// A CSV table's bound: 1 GiB, the decompressed bound of a Tobii `gazedata.gz`, and lines of
/// 64 KiB, so one record cannot grow without end (a `gaze.csv` linked to `/dev/zero` used to
/// grow one until a 4 GiB allocation aborted).
pub(crate) const CSV_BOUND: FileBound = FileBound::lines(1 << 30, 64 << 10);

/// An open CSV file and its header.
pub(crate) struct Table {
    path: PathBuf,
    headers: csv::StringRecord,
    reader: csv::Reader<Bounded<std::fs::File>>,
}

impl Table {
    /// Open `path` and read its header row.
    pub(crate) fn open(path: &Path) -> Result<Self> {
        let file = bounded::open(path, CSV_BOUND).map_err(crate::error::io(path))?;
        // Flexible: a short row is reported by field, with its line, not as a CSV error.
        let mut reader = csv::ReaderBuilder::new().flexible(true).from_reader(file);
        let headers = reader
            .headers()
            .map_err(|e| parse(path, 1, format!("bad header: {e}")))?
            .clone();
        let headers = headers.iter().map(str::trim).collect();
        Ok(Self {
            path: path.to_path_buf(),
            headers,
            reader,
        })
    }

    /// Whether the header has `name`.
    pub(crate) fn has(&self, name: &str) -> bool {
        self.find(name).is_some()
    }

    fn find(&self, name: &str) -> Option<usize> {
        self.headers.iter().position(|h| h == name)
    }

    /// The index of column `name`, or an error at line 1 listing the columns there are.
    pub(crate) fn column(&self, name: &str) -> Result<usize> {
        self.find(name).ok_or_else(|| {
            let have: Vec<&str> = self.headers.iter().collect();
            parse(
                &self.path,
                1,
                format!("no `{name}` column (the header has: {})", have.join(", ")),
            )
        })
    }

    /// The index of column `name`, if there is one.
    pub(crate) fn optional_column(&self, name: &str) -> Option<usize> {
        self.find(name)
    }

    /// Every data row, with its line number.
    pub(crate) fn rows(self) -> impl Iterator<Item = Result<Row>> {
        let Self {
            path,
            headers,
            reader,
        } = self;
        let names: Vec<String> = headers.iter().map(str::to_string).collect();
        reader.into_records().map(move |r| {
            let record = r.map_err(|e| {
                let line = e.position().map_or(0, |p| p.line() as usize);
                parse(&path, line, format!("bad CSV row: {e}"))
            })?;
            let line = record.position().map_or(0, |p| p.line() as usize);
            Ok(Row {
                path: path.clone(),
                line,
                record,
                names: names.clone(),
            })
        })
    }
}

/// One data row.
pub(crate) struct Row {
    path: PathBuf,
    line: usize,
    record: csv::StringRecord,
    names: Vec<String>,
}

impl Row {
    /// An error at this row's line.
    pub(crate) fn error(&self, message: impl Into<String>) -> Error {
        parse(&self.path, self.line, message)
    }

    /// This row's line.
    pub(crate) fn line(&self) -> usize {
        self.line
    }

    /// Field `c`, trimmed ("" when the row is short).
    pub(crate) fn str(&self, c: usize) -> &str {
        self.record.get(c).unwrap_or("").trim()
    }

    fn name(&self, c: usize) -> &str {
        self.names.get(c).map_or("?", String::as_str)
    }

    /// Field `c` as a finite number; empty or non-numeric is an error.
    pub(crate) fn f64(&self, c: usize) -> Result<f64> {
        self.opt_f64(c)?
            .ok_or_else(|| self.error(format!("`{}` is empty", self.name(c))))
    }

    /// Field `c` as a number, `None` when empty or NaN (a lost sample); text or infinity is an
    /// error.
    pub(crate) fn opt_f64(&self, c: usize) -> Result<Option<f64>> {
        match self.str(c) {
            "" => Ok(None),
            t => match t.parse::<f64>() {
                Ok(v) if v.is_nan() => Ok(None),
                Ok(v) if v.is_finite() => Ok(Some(v)),
                _ => Err(self.error(format!("`{}` {t:?} is not a finite number", self.name(c)))),
            },
        }
    }

    /// Field `c` as an integer (Pupil Labs' nanosecond timestamps need all 64 bits).
    pub(crate) fn i64(&self, c: usize) -> Result<i64> {
        let t = self.str(c);
        t.parse::<i64>()
            .map_err(|_| self.error(format!("`{}` {t:?} is not an integer", self.name(c))))
    }
}
