//! Errors of the study statistics.

use std::fmt;
use std::path::PathBuf;

/// Shorthand for this crate's results.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong reading answers, testing or writing results.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The answers file could not be opened or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The answers file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The answers file's header names neither layout.
    #[error("{}:1: {message}", path.display())]
    Header {
        /// The answers file.
        path: PathBuf,
        /// What is wrong with the header.
        message: String,
    },
    /// The answers failed validation; every problem found is listed.
    #[error("{}", Problems { path, problems })]
    Invalid {
        /// The answers file.
        path: PathBuf,
        /// Each problem with the line it is on (none for answers that are absent altogether).
        problems: Vec<Located>,
    },
    /// The scale's bounds are not ordered.
    #[error("study: the scale {min}..{max} is empty (its minimum must be below its maximum)")]
    Scale {
        /// Lowest allowed score.
        min: f64,
        /// Highest allowed score.
        max: f64,
    },
    /// Paired samples of different lengths.
    #[error("study: paired samples differ in length ({x} vs {y})")]
    Unpaired {
        /// Length of x.
        x: usize,
        /// Length of y.
        y: usize,
    },
    /// Rows of a subject-by-condition table differ in length.
    #[error("study: a subject has {got} scores where {expected} conditions were expected")]
    Ragged {
        /// Conditions in the first row.
        expected: usize,
        /// Scores in this row.
        got: usize,
    },
    /// A score is NaN or infinite.
    #[error("study: score {value} is not a finite number")]
    NonFinite {
        /// The value.
        value: f64,
    },
    /// A test got fewer conditions than it needs.
    #[error("study: the {test} test needs at least {needed} conditions, got {got}")]
    TooFewConditions {
        /// The test.
        test: &'static str,
        /// Minimum conditions.
        needed: usize,
        /// Conditions given.
        got: usize,
    },
    /// A test got fewer subjects than it needs.
    #[error("study: the {test} test needs at least {needed} subjects, got {got}")]
    TooFewSubjects {
        /// The test.
        test: &'static str,
        /// Minimum subjects.
        needed: usize,
        /// Subjects given.
        got: usize,
    },
    /// Writing a result file or plot failed.
    #[error(transparent)]
    Write(#[from] gazegate_report::Error),
}

/// One validation problem and where it is.
#[derive(Debug, Clone, PartialEq)]
pub struct Located {
    /// 1-based line in the file (the header is line 1); `None` when the answer has no row at all.
    pub line: Option<u64>,
    /// What is wrong.
    pub problem: Problem,
}

/// A validation problem in an answers file.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Problem {
    /// The CSV reader could not read the row (wrong field count, invalid UTF-8, ...).
    Unreadable {
        /// The CSV reader's reason.
        message: String,
    },
    /// A key column (subject, condition, item) is empty.
    EmptyField {
        /// The column.
        column: &'static str,
    },
    /// A score is not a number.
    NotANumber {
        /// The subject.
        subject: String,
        /// The condition.
        condition: String,
        /// The item.
        item: String,
        /// The text found.
        value: String,
    },
    /// A score lies outside the questionnaire's scale.
    OutOfScale {
        /// The subject.
        subject: String,
        /// The condition.
        condition: String,
        /// The item.
        item: String,
        /// The score found.
        score: f64,
        /// Lowest allowed score.
        min: f64,
        /// Highest allowed score.
        max: f64,
    },
    /// The same answer (or, in the wide layout, the same subject-condition row) appears twice.
    Duplicate {
        /// The subject.
        subject: String,
        /// The condition.
        condition: String,
        /// The item (`None` for a repeated wide row).
        item: Option<String>,
        /// Line of the first occurrence.
        first_line: u64,
    },
    /// A subject did not answer an item that the others answered in this condition.
    MissingAnswer {
        /// The subject.
        subject: String,
        /// The condition.
        condition: String,
        /// The item.
        item: String,
    },
    /// The file has a header but no answers.
    NoAnswers,
    /// A subject has no answers at all in some conditions that other subjects took part in.
    Unbalanced {
        /// The subject.
        subject: String,
        /// The conditions this subject lacks (the first 20).
        missing: Vec<String>,
        /// How many more it lacks.
        more: usize,
    },
    /// More missing answers or unbalanced subjects than are listed.
    Unlisted {
        /// How many are not listed.
        count: usize,
    },
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Problem::Unreadable { message } => write!(f, "unreadable row: {message}"),
            Problem::NoAnswers => write!(f, "the file holds no answers"),
            Problem::EmptyField { column } => write!(f, "the {column} column is empty"),
            Problem::NotANumber {
                subject,
                condition,
                item,
                value,
            } => {
                write!(
                    f,
                    "score {value:?} of subject {subject}, condition {condition}, item {item} is not a number"
                )
            }
            Problem::OutOfScale {
                subject,
                condition,
                item,
                score,
                min,
                max,
            } => write!(
                f,
                "score {score} of subject {subject}, condition {condition}, item {item} is outside the scale {min}..{max}"
            ),
            Problem::Duplicate {
                subject,
                condition,
                item: Some(item),
                first_line,
            } => write!(
                f,
                "duplicate answer of subject {subject}, condition {condition}, item {item} (first on line {first_line})"
            ),
            Problem::Duplicate {
                subject,
                condition,
                item: None,
                first_line,
            } => {
                write!(
                    f,
                    "duplicate row for subject {subject}, condition {condition} (first on line {first_line})"
                )
            }
            Problem::MissingAnswer {
                subject,
                condition,
                item,
            } => write!(
                f,
                "missing answer: subject {subject} has no score for item {item} in condition {condition}, which other subjects answered"
            ),
            Problem::Unbalanced {
                subject,
                missing,
                more,
            } => write!(
                f,
                "unbalanced subjects: subject {subject} has no answers in condition(s) {}{} (every subject must take every condition)",
                missing.join(", "),
                if *more > 0 {
                    format!(" and {more} more")
                } else {
                    String::new()
                }
            ),
            Problem::Unlisted { count } => write!(
                f,
                "and {count} more missing answers or unbalanced subjects, not listed"
            ),
        }
    }
}

/// Every problem on its own `file:line: reason` line.
struct Problems<'a> {
    path: &'a PathBuf,
    problems: &'a [Located],
}

impl fmt::Display for Problems<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let count: usize = self
            .problems
            .iter()
            .map(|p| match p.problem {
                Problem::Unlisted { count } => count,
                _ => 1,
            })
            .sum();
        write!(
            f,
            "{}: {count} problem{} in the answers",
            self.path.display(),
            if count == 1 { "" } else { "s" }
        )?;
        for located in self.problems {
            match located.line {
                Some(line) => write!(f, "\n  {}:{line}: {}", self.path.display(), located.problem)?,
                None => write!(f, "\n  {}: {}", self.path.display(), located.problem)?,
            }
        }
        Ok(())
    }
}
