//! Reading questionnaire answers from CSV, in either layout, and checking them.
//!
//! - **long**: header `subject,condition,item,score` (any order, any case), one answer per row.
//! - **wide**: header `subject,condition,<item>,<item>,...`, one row per subject and condition,
//!   one column per item; a blank cell means the item was not asked in that condition when no
//!   subject answered it there, and a missing answer otherwise.
//!
//! The layout is detected from the header. Blank and `NA` scores count as no answer. Lines
//! starting with `#` are comments. Every problem is collected and reported with its line.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Located, Problem, Result};

/// The answer scale of the questionnaire (inclusive bounds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Scale {
    /// Lowest allowed score.
    pub min: f64,
    /// Highest allowed score.
    pub max: f64,
}

impl Default for Scale {
    /// The paper's 4-point Likert scale, 1..4.
    fn default() -> Self {
        Self { min: 1.0, max: 4.0 }
    }
}

impl Scale {
    /// A scale from `min` to `max`; errors unless `min < max` (both finite).
    pub fn new(min: f64, max: f64) -> Result<Self> {
        if min.is_finite() && max.is_finite() && min < max {
            Ok(Self { min, max })
        } else {
            Err(Error::Scale { min, max })
        }
    }

    fn contains(&self, score: f64) -> bool {
        (self.min..=self.max).contains(&score)
    }
}

/// How the answers file was laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `subject,condition,item,score`, one answer per row.
    Long,
    /// One row per subject and condition, one column per item.
    Wide,
}

/// One questionnaire item: the conditions it was asked in and every subject's scores there.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    /// The item's name (header or `item` column).
    pub name: String,
    /// Indices into [`Answers::conditions`] of the conditions it was asked in, ascending.
    pub conditions: Vec<usize>,
    /// `scores[i][s]`: subject `s`'s score in the item's `i`-th condition.
    pub scores: Vec<Vec<f64>>,
}

/// Checked, balanced answers: every subject answered every item in every condition it was asked.
#[derive(Debug, Clone, PartialEq)]
pub struct Answers {
    /// The layout the file used.
    pub layout: Layout,
    /// The scale the scores were checked against.
    pub scale: Scale,
    /// Subject ids, in order of first appearance.
    pub subjects: Vec<String>,
    /// Conditions, in order of first appearance.
    pub conditions: Vec<String>,
    /// Items, in order of first appearance (column order in the wide layout).
    pub items: Vec<Item>,
}

impl Answers {
    /// Read and check the answers in the CSV file at `path`.
    pub fn read(path: impl AsRef<Path>, scale: Scale) -> Result<Self> {
        let path = path.as_ref();
        // 1 GiB, lines of 1 MiB (a wide file has a column per item).
        let bound = gazegate_report::bounded::FileBound::lines(1 << 30, 1 << 20);
        let file = gazegate_report::bounded::open(path, bound).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_reader(path, file, scale)
    }

    /// Read and check CSV answers from `reader`; `path` names the input in errors.
    pub fn from_reader(
        path: impl Into<PathBuf>,
        mut reader: impl Read,
        scale: Scale,
    ) -> Result<Self> {
        let path = path.into();
        // Questionnaire files are small; holding the bytes lets line numbers come from byte
        // offsets (the CSV reader's own line count leaves out comment lines).
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        let lines = Lines::new(&bytes);
        let line_of = |position: &csv::Position| lines.line_at(position.byte() as usize);
        let mut csv = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .comment(Some(b'#'))
            .from_reader(bytes.as_slice());
        let header_err = |message: String| Error::Header {
            path: path.clone(),
            message,
        };
        let header = csv
            .headers()
            .map_err(|e| header_err(e.to_string()))?
            .clone();
        let columns = Columns::detect(&header).map_err(header_err)?;
        let mut builder = Builder::new(columns.layout(), scale);
        for record in csv.records() {
            let record = match record {
                Ok(record) => record,
                Err(err) => {
                    // Reading from memory, so these are format errors (field count, UTF-8).
                    let line = err.position().map(line_of);
                    builder.problem(
                        line,
                        Problem::Unreadable {
                            message: err.to_string(),
                        },
                    );
                    continue;
                }
            };
            let line = record.position().map_or(0, line_of);
            builder.row(&columns, line, &record);
        }
        builder.finish(path)
    }
}

/// Line numbers of byte offsets, from the offsets of every newline, found once (counting the
/// newlines before each record instead made a file of n lines cost n^2 / 2 steps).
struct Lines<'a> {
    bytes: &'a [u8],
    newlines: Vec<usize>,
}

impl<'a> Lines<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        let newlines = bytes
            .iter()
            .enumerate()
            .filter(|&(_, &b)| b == b'\n')
            .map(|(i, _)| i)
            .collect();
        Self { bytes, newlines }
    }

    /// 1-based line of the record that starts at or after `byte`: the reader's record position
    /// points before any comment or blank lines it skipped on the way to the record.
    fn line_at(&self, mut byte: usize) -> u64 {
        let bytes = self.bytes;
        while byte < bytes.len() && matches!(bytes[byte], b'#' | b'\n' | b'\r') {
            match bytes[byte..].iter().position(|&b| b == b'\n') {
                Some(newline) => byte += newline + 1,
                None => break,
            }
        }
        1 + self.newlines.partition_point(|&n| n < byte) as u64
    }
}

/// Where the columns are, per layout.
enum Columns {
    Long {
        subject: usize,
        condition: usize,
        item: usize,
        score: usize,
    },
    Wide {
        subject: usize,
        condition: usize,
        items: Vec<(usize, String)>,
    },
}

impl Columns {
    fn detect(header: &csv::StringRecord) -> std::result::Result<Self, String> {
        let names: Vec<String> = header.iter().map(|h| h.trim().to_lowercase()).collect();
        let find = |name: &str| names.iter().position(|n| n == name);
        let (Some(subject), Some(condition)) = (find("subject"), find("condition")) else {
            return Err(format!(
                "the header must name `subject` and `condition` columns, then either `item,score` (long layout) \
                 or one column per item (wide layout); found `{}`",
                header.iter().collect::<Vec<_>>().join(",")
            ));
        };
        match (find("item"), find("score")) {
            (Some(item), Some(score)) => {
                let extra: Vec<&str> = (0..header.len())
                    .filter(|i| ![subject, condition, item, score].contains(i))
                    .map(|i| &header[i])
                    .collect();
                if !extra.is_empty() {
                    return Err(format!(
                        "the long layout takes exactly subject,condition,item,score; extra column(s) `{}`",
                        extra.join(",")
                    ));
                }
                Ok(Columns::Long { subject, condition, item, score })
            }
            (Some(_), None) | (None, Some(_)) => Err(
                "the header has only one of `item` and `score`: the long layout needs both, the wide layout neither"
                    .to_string(),
            ),
            (None, None) => {
                let items: Vec<(usize, String)> = (0..header.len())
                    .filter(|&i| i != subject && i != condition)
                    .map(|i| (i, header[i].trim().to_string()))
                    .collect();
                if items.is_empty() {
                    return Err("the wide layout needs at least one item column after subject,condition".to_string());
                }
                if let Some((i, _)) = items.iter().find(|(_, name)| name.is_empty()) {
                    return Err(format!("column {} has no name", i + 1));
                }
                let mut seen = std::collections::HashSet::new();
                if let Some((_, name)) = items.iter().find(|(_, name)| !seen.insert(name)) {
                    return Err(format!("item column `{name}` appears twice"));
                }
                Ok(Columns::Wide { subject, condition, items })
            }
        }
    }

    fn layout(&self) -> Layout {
        match self {
            Columns::Long { .. } => Layout::Long,
            Columns::Wide { .. } => Layout::Wide,
        }
    }
}

/// A cell's content after parsing; problems with it are already reported.
#[derive(Clone, Copy)]
enum Value {
    Score(f64),
    Blank,
    Invalid,
}

/// Interned names in order of first appearance.
#[derive(Default)]
struct Names {
    names: Vec<String>,
    index: HashMap<String, usize>,
}

impl Names {
    fn intern(&mut self, name: &str) -> usize {
        if let Some(&i) = self.index.get(name) {
            return i;
        }
        self.names.push(name.to_string());
        self.index.insert(name.to_string(), self.names.len() - 1);
        self.names.len() - 1
    }
}

/// The most missing-answer and unbalanced-subject problems listed; more are counted.
const LISTED: usize = 1000;
/// The most conditions an unbalanced-subject problem names; more are counted.
const NAMED: usize = 20;

struct Builder {
    layout: Layout,
    scale: Scale,
    subjects: Names,
    conditions: Names,
    items: Names,
    /// (subject, condition) -> first line: the subject took part in the condition.
    rows: HashMap<(usize, usize), u64>,
    /// (subject, condition, item) -> (line, value).
    cells: HashMap<(usize, usize, usize), (u64, Value)>,
    problems: Vec<Located>,
}

impl Builder {
    fn new(layout: Layout, scale: Scale) -> Self {
        Self {
            layout,
            scale,
            subjects: Names::default(),
            conditions: Names::default(),
            items: Names::default(),
            rows: HashMap::new(),
            cells: HashMap::new(),
            problems: Vec::new(),
        }
    }

    fn problem(&mut self, line: Option<u64>, problem: Problem) {
        self.problems.push(Located { line, problem });
    }

    /// The subject and condition of a row, or `None` (reported) when either is empty.
    fn keys(&mut self, line: u64, subject: &str, condition: &str) -> Option<(usize, usize)> {
        for (column, value) in [("subject", subject), ("condition", condition)] {
            if value.is_empty() {
                self.problem(Some(line), Problem::EmptyField { column });
                return None;
            }
        }
        Some((
            self.subjects.intern(subject),
            self.conditions.intern(condition),
        ))
    }

    fn row(&mut self, columns: &Columns, line: u64, record: &csv::StringRecord) {
        match columns {
            Columns::Long {
                subject,
                condition,
                item,
                score,
            } => {
                let item_name = &record[*item];
                if item_name.is_empty() {
                    self.problem(Some(line), Problem::EmptyField { column: "item" });
                    return;
                }
                let Some((s, c)) = self.keys(line, &record[*subject], &record[*condition]) else {
                    return;
                };
                self.rows.entry((s, c)).or_insert(line);
                let i = self.items.intern(item_name);
                if let Some(&(first_line, _)) = self.cells.get(&(s, c, i)) {
                    let problem = Problem::Duplicate {
                        subject: self.subjects.names[s].clone(),
                        condition: self.conditions.names[c].clone(),
                        item: Some(item_name.to_string()),
                        first_line,
                    };
                    self.problem(Some(line), problem);
                    return;
                }
                let value = self.parse(line, s, c, i, &record[*score]);
                self.cells.insert((s, c, i), (line, value));
            }
            Columns::Wide {
                subject,
                condition,
                items,
            } => {
                let Some((s, c)) = self.keys(line, &record[*subject], &record[*condition]) else {
                    return;
                };
                if let Some(&first_line) = self.rows.get(&(s, c)) {
                    let problem = Problem::Duplicate {
                        subject: self.subjects.names[s].clone(),
                        condition: self.conditions.names[c].clone(),
                        item: None,
                        first_line,
                    };
                    self.problem(Some(line), problem);
                    return;
                }
                self.rows.insert((s, c), line);
                for (column, name) in items {
                    let i = self.items.intern(name);
                    let value = self.parse(line, s, c, i, &record[*column]);
                    self.cells.insert((s, c, i), (line, value));
                }
            }
        }
    }

    fn parse(&mut self, line: u64, s: usize, c: usize, i: usize, text: &str) -> Value {
        if text.is_empty() || text.eq_ignore_ascii_case("na") {
            return Value::Blank;
        }
        let names = |b: &Self| {
            (
                b.subjects.names[s].clone(),
                b.conditions.names[c].clone(),
                b.items.names[i].clone(),
            )
        };
        match text.parse::<f64>() {
            Ok(score) if score.is_finite() => {
                if self.scale.contains(score) {
                    Value::Score(score)
                } else {
                    let (subject, condition, item) = names(self);
                    let (min, max) = (self.scale.min, self.scale.max);
                    self.problem(
                        Some(line),
                        Problem::OutOfScale {
                            subject,
                            condition,
                            item,
                            score,
                            min,
                            max,
                        },
                    );
                    Value::Invalid
                }
            }
            _ => {
                let (subject, condition, item) = names(self);
                self.problem(
                    Some(line),
                    Problem::NotANumber {
                        subject,
                        condition,
                        item,
                        value: text.to_string(),
                    },
                );
                Value::Invalid
            }
        }
    }

    fn finish(mut self, path: PathBuf) -> Result<Answers> {
        let n_items = self.items.names.len();
        // Per condition, the items asked there (anyone answered, even with a bad score). Lists,
        // not a conditions x items table: a file of n rows can name n of each.
        let mut asked = vec![Vec::new(); self.conditions.names.len()];
        for (&(_, c, i), &(_, value)) in &self.cells {
            if !matches!(value, Value::Blank) {
                asked[c].push(i);
            }
        }
        for items in &mut asked {
            items.sort_unstable();
            items.dedup();
        }
        let balance = self.balance(&asked);
        self.problems.extend(balance);
        if self.subjects.names.is_empty() && self.problems.is_empty() {
            self.problems.push(Located {
                line: None,
                problem: Problem::NoAnswers,
            });
        }
        if !self.problems.is_empty() {
            // Line order, answers without a row last (stable within each).
            self.problems.sort_by_key(|p| p.line.unwrap_or(u64::MAX));
            return Err(Error::Invalid {
                path,
                problems: self.problems,
            });
        }
        let mut conditions_of = vec![Vec::new(); n_items];
        for (c, items) in asked.iter().enumerate() {
            for &i in items {
                conditions_of[i].push(c);
            }
        }
        let items = conditions_of
            .into_iter()
            .enumerate()
            // A wide column nobody answered is not part of the questionnaire.
            .filter(|(_, conditions)| !conditions.is_empty())
            .map(|(i, conditions)| {
                let scores = conditions
                    .iter()
                    .map(|&c| {
                        (0..self.subjects.names.len())
                            .map(|s| match self.cells[&(s, c, i)].1 {
                                Value::Score(score) => score,
                                Value::Blank | Value::Invalid => unreachable!("checked above"),
                            })
                            .collect()
                    })
                    .collect();
                Item {
                    name: self.items.names[i].clone(),
                    conditions,
                    scores,
                }
            })
            .collect();
        Ok(Answers {
            layout: self.layout,
            scale: self.scale,
            subjects: self.subjects.names,
            conditions: self.conditions.names,
            items,
        })
    }

    /// Subjects lacking whole conditions, and answers missing where others answered. A file can
    /// lack far more answers than it holds (n subjects x n items from n rows), so at most
    /// [`LISTED`] problems are listed and the rest counted, each found in time linear in the file.
    fn balance(&self, asked: &[Vec<usize>]) -> Vec<Located> {
        let n_subjects = self.subjects.names.len();
        let n_conditions = self.conditions.names.len();
        let mut present = vec![0usize; n_subjects];
        for &(s, _) in self.rows.keys() {
            present[s] += 1;
        }
        let mut answered = vec![0usize; n_subjects];
        for (&(s, _, _), &(_, value)) in &self.cells {
            if !matches!(value, Value::Blank) {
                answered[s] += 1;
            }
        }
        let total_asked: usize = asked.iter().map(Vec::len).sum();
        let (mut listed, mut unlisted) = (Vec::new(), 0usize);
        for s in 0..n_subjects {
            let subject = || self.subjects.names[s].clone();
            if present[s] < n_conditions {
                if listed.len() == LISTED {
                    unlisted += 1;
                    continue;
                }
                // Stops after NAMED: the walk passes at most that many plus the subject's rows.
                let lacking = (0..n_conditions).filter(|&c| !self.rows.contains_key(&(s, c)));
                let missing = lacking
                    .take(NAMED)
                    .map(|c| self.conditions.names[c].clone())
                    .collect();
                let more = (n_conditions - present[s]).saturating_sub(NAMED);
                listed.push(Located {
                    line: None,
                    problem: Problem::Unbalanced {
                        subject: subject(),
                        missing,
                        more,
                    },
                });
                continue;
            }
            let room = LISTED - listed.len();
            let missing = total_asked - answered[s];
            unlisted += missing.saturating_sub(room);
            // Likewise: the walk passes the subject's answers and at most `room` gaps.
            let gaps = asked
                .iter()
                .enumerate()
                .flat_map(|(c, items)| items.iter().map(move |&i| (c, i)))
                .filter_map(|(c, i)| match self.cells.get(&(s, c, i)) {
                    Some((_, Value::Score(_) | Value::Invalid)) => None,
                    Some(&(line, Value::Blank)) => Some((Some(line), c, i)),
                    None => Some((None, c, i)),
                });
            for (line, c, i) in gaps.take(missing.min(room)) {
                let problem = Problem::MissingAnswer {
                    subject: subject(),
                    condition: self.conditions.names[c].clone(),
                    item: self.items.names[i].clone(),
                };
                listed.push(Located { line, problem });
            }
        }
        if unlisted > 0 {
            listed.push(Located {
                line: None,
                problem: Problem::Unlisted { count: unlisted },
            });
        }
        listed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(csv: &str) -> Result<Answers> {
        Answers::from_reader("answers.csv", csv.as_bytes(), Scale::default())
    }

    /// The problems of an invalid file as (line, problem).
    fn problems(csv: &str) -> Vec<(Option<u64>, Problem)> {
        match read(csv) {
            Err(Error::Invalid { path, problems }) => {
                assert_eq!(path, PathBuf::from("answers.csv"));
                problems.into_iter().map(|p| (p.line, p.problem)).collect()
            }
            other => panic!("expected invalid answers, got {other:?}"),
        }
    }

    fn header_error(csv: &str) -> String {
        match read(csv) {
            Err(Error::Header { message, .. }) => message,
            other => panic!("expected a header error, got {other:?}"),
        }
    }

    const LONG: &str = "\
subject,condition,item,score
s1,EC2,Q1,3
s1,EC2,Q2,2
s1,EC3,Q1,4
s2,EC2,Q1,1
s2,EC2,Q2,4
s2,EC3,Q1,2
";
    // The same answers, wide; Q2 is not asked in EC3 (blank for everyone there).
    const WIDE: &str = "\
Subject , Condition,Q1,Q2
s1,EC2,3,2
s1,EC3,4,
s2,EC2,1,4
s2,EC3,2,NA
";

    #[test]
    fn both_layouts_are_detected_and_read_alike() {
        let long = read(LONG).unwrap();
        let wide = read(WIDE).unwrap();
        assert_eq!((long.layout, wide.layout), (Layout::Long, Layout::Wide));
        assert_eq!(long.subjects, ["s1", "s2"]);
        assert_eq!(long.conditions, ["EC2", "EC3"]);
        assert_eq!(
            long.items[0],
            Item {
                name: "Q1".into(),
                conditions: vec![0, 1],
                scores: vec![vec![3.0, 1.0], vec![4.0, 2.0]]
            }
        );
        assert_eq!(
            long.items[1],
            Item {
                name: "Q2".into(),
                conditions: vec![0],
                scores: vec![vec![2.0, 4.0]]
            }
        );
        assert_eq!(
            Answers {
                layout: Layout::Long,
                ..wide
            },
            long
        );
    }

    #[test]
    fn a_score_that_is_not_a_number_is_reported_with_its_line() {
        let csv = LONG.replace("s2,EC2,Q2,4", "s2,EC2,Q2,four");
        let found = problems(&csv);
        assert_eq!(found.len(), 1);
        assert_eq!(found[0].0, Some(6));
        assert!(
            matches!(&found[0].1, Problem::NotANumber { subject, item, value, .. } if subject == "s2" && item == "Q2" && value == "four")
        );
    }

    #[test]
    fn a_score_outside_the_scale_is_reported_with_its_line() {
        let csv = LONG
            .replace("s1,EC3,Q1,4", "s1,EC3,Q1,5")
            .replace("s2,EC2,Q1,1", "s2,EC2,Q1,0");
        let found = problems(&csv);
        assert_eq!(
            found.iter().map(|p| p.0).collect::<Vec<_>>(),
            [Some(4), Some(5)]
        );
        assert!(matches!(
            found[0].1,
            Problem::OutOfScale {
                score: 5.0,
                min: 1.0,
                max: 4.0,
                ..
            }
        ));
        // A 7-point scale accepts the 5.
        let seven = Answers::from_reader(
            "a.csv",
            LONG.replace("s1,EC3,Q1,4", "s1,EC3,Q1,5").as_bytes(),
            Scale::new(1.0, 7.0).unwrap(),
        );
        assert!(seven.is_ok());
    }

    #[test]
    fn a_duplicate_answer_names_both_lines() {
        let csv = format!("{LONG}s1,EC2,Q2,3\n");
        assert_eq!(
            problems(&csv),
            [(
                Some(8),
                Problem::Duplicate {
                    subject: "s1".into(),
                    condition: "EC2".into(),
                    item: Some("Q2".into()),
                    first_line: 3
                }
            )]
        );
        let wide = format!("{WIDE}s1,EC3,4,\n");
        assert_eq!(
            problems(&wide),
            [(
                Some(6),
                Problem::Duplicate {
                    subject: "s1".into(),
                    condition: "EC3".into(),
                    item: None,
                    first_line: 3
                }
            )]
        );
    }

    #[test]
    fn a_missing_answer_is_reported_at_its_blank_cell_or_without_a_line_when_the_row_is_absent() {
        let missing = |subject: &str, condition: &str, item: &str| Problem::MissingAnswer {
            subject: subject.into(),
            condition: condition.into(),
            item: item.into(),
        };
        // Long, row absent.
        let csv = LONG.replace("s2,EC2,Q2,4\n", "");
        assert_eq!(problems(&csv), [(None, missing("s2", "EC2", "Q2"))]);
        // Long, score blank.
        let csv = LONG.replace("s2,EC2,Q2,4", "s2,EC2,Q2,");
        assert_eq!(problems(&csv), [(Some(6), missing("s2", "EC2", "Q2"))]);
        // Wide, blank cell where the other subject answered.
        let csv = WIDE.replace("s2,EC2,1,4", "s2,EC2,1,");
        assert_eq!(problems(&csv), [(Some(4), missing("s2", "EC2", "Q2"))]);
    }

    #[test]
    fn a_subject_missing_a_whole_condition_makes_the_subjects_unbalanced() {
        let csv = LONG.replace("s2,EC3,Q1,2\n", "");
        assert_eq!(
            problems(&csv),
            [(
                None,
                Problem::Unbalanced {
                    subject: "s2".into(),
                    missing: vec!["EC3".into()],
                    more: 0
                }
            )]
        );
    }

    #[test]
    fn empty_keys_and_unreadable_rows_are_reported_with_their_lines() {
        let csv = LONG
            .replace("s1,EC2,Q2,2", ",EC2,Q2,2")
            .replace("s2,EC2,Q2,4", "s2,EC2,Q2,4,9");
        let found = problems(&csv);
        assert_eq!(
            found[0],
            (Some(3), Problem::EmptyField { column: "subject" })
        );
        assert_eq!(found[1].0, Some(6));
        assert!(matches!(found[1].1, Problem::Unreadable { .. }));
    }

    #[test]
    fn a_byte_order_mark_before_the_header_is_ignored() {
        let answers = read(&format!("\u{feff}{LONG}")).unwrap();
        assert_eq!(answers.layout, Layout::Long);
    }

    #[test]
    fn comment_lines_keep_line_numbers_true() {
        let csv = LONG.replace(
            "s2,EC2,Q1,1",
            "# second subject\n\n# (blank line above)\ns2,EC2,Q1,9",
        );
        assert_eq!(problems(&csv)[0].0, Some(8));
    }

    #[test]
    fn a_header_without_answers_is_invalid() {
        assert_eq!(
            problems("subject,condition,item,score\n"),
            [(None, Problem::NoAnswers)]
        );
    }

    #[test]
    fn headers_that_name_neither_layout_are_refused() {
        assert!(header_error("participant,condition,Q1\n").contains("`subject` and `condition`"));
        assert!(
            header_error("subject,condition,item,score,notes\n")
                .contains("extra column(s) `notes`")
        );
        assert!(
            header_error("subject,condition,item,Q1\n").contains("only one of `item` and `score`")
        );
        assert!(header_error("subject,condition,Q1,Q1\n").contains("`Q1` appears twice"));
        assert!(header_error("subject,condition\n").contains("at least one item column"));
    }

    #[test]
    fn the_error_message_lists_every_problem_as_file_line() {
        let csv = LONG
            .replace("s1,EC3,Q1,4", "s1,EC3,Q1,5")
            .replace("s2,EC2,Q2,4\n", "");
        let message = read(&csv).unwrap_err().to_string();
        assert!(
            message.starts_with("answers.csv: 2 problems in the answers"),
            "{message}"
        );
        assert!(message.contains("\n  answers.csv:4: score 5 of subject s1, condition EC3, item Q1 is outside the scale 1..4"), "{message}");
        assert!(message.contains("\n  answers.csv: missing answer: subject s2 has no score for item Q2 in condition EC2"), "{message}");
    }

    // The next four tests are large enough that the quadratic paths they guard against took
    // minutes or exhausted memory; each checks the answer, not the time.

    #[test]
    fn line_numbers_of_a_long_file_come_from_one_pass() {
        let mut csv = String::from("subject,condition,item,score\n");
        for k in 0..25_000 {
            csv.push_str(&format!("s{k},A,Q1,3\ns{k},B,Q1,2\n"));
        }
        csv.push_str("s0,C,Q1,x\n");
        let found = problems(&csv);
        assert_eq!(found[0].0, Some(50_002));
        assert!(matches!(&found[0].1, Problem::NotANumber { value, .. } if value == "x"));
    }

    #[test]
    fn unbalanced_subjects_past_the_listing_limit_are_counted() {
        // Every row a new subject, condition and item: 20 000 x 20 000 pairs to fill.
        let mut csv = String::from("subject,condition,item,score\n");
        for k in 0..20_000 {
            csv.push_str(&format!("s{k},C{k},Q{k},3\n"));
        }
        let found = problems(&csv);
        assert_eq!(found.len(), LISTED + 1);
        assert!(
            matches!(&found[0].1, Problem::Unbalanced { subject, missing, more } if subject == "s0" && missing.len() == NAMED && missing[0] == "C1" && *more == 19_999 - NAMED)
        );
        assert_eq!(found[LISTED], (None, Problem::Unlisted { count: 19_000 }));
        let message = read(&csv).unwrap_err().to_string();
        assert!(
            message.starts_with("answers.csv: 20000 problems in the answers"),
            "{}",
            &message[..80]
        );
    }

    #[test]
    fn missing_answers_past_the_listing_limit_are_counted() {
        let mut csv = String::from("subject,condition,item,score\ns2,A,Q0,1\n");
        for k in 0..100_000 {
            csv.push_str(&format!("s1,A,Q{k},3\n"));
        }
        let found = problems(&csv);
        assert_eq!(found.len(), LISTED + 1);
        assert!(
            matches!(&found[0].1, Problem::MissingAnswer { subject, item, .. } if subject == "s2" && item == "Q1")
        );
        assert_eq!(
            found[LISTED],
            (
                None,
                Problem::Unlisted {
                    count: 99_999 - LISTED
                }
            )
        );
    }

    #[test]
    fn a_repeated_column_among_many_is_found_in_one_pass() {
        let columns: Vec<String> = (0..50_000).map(|k| format!("Q{k}")).collect();
        let csv = format!("subject,condition,{},Q0\n", columns.join(","));
        assert!(header_error(&csv).contains("item column `Q0` appears twice"));
    }

    #[test]
    fn an_empty_scale_is_refused() {
        assert!(matches!(Scale::new(4.0, 1.0), Err(Error::Scale { .. })));
        assert!(Scale::new(1.0, f64::NAN).is_err());
    }

    #[test]
    fn a_missing_file_names_the_path() {
        let err = Answers::read("/nonexistent/answers.csv", Scale::default()).unwrap_err();
        assert!(
            err.to_string().starts_with("/nonexistent/answers.csv: "),
            "{err}"
        );
    }
}
