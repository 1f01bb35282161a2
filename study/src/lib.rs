//! Questionnaire statistics of the user study (SPEC section 7).
//!
//! The paper analyses a 13-item 4-point Likert questionnaire answered by 15 subjects in conditions
//! EC1-EC3 with a Friedman test and Kendall's W (item asked in all conditions), paired Wilcoxon
//! signed-rank tests with Holm correction and the matched-pairs rank-biserial correlation. This
//! crate does the same on anyone's answers, agreeing with SciPy (`scipy.stats.friedmanchisquare`,
//! `scipy.stats.wilcoxon`) to 1e-9.
//!
//! - [`Answers`] reads a long (`subject,condition,item,score`) or wide (one row per subject and
//!   condition) CSV, detected from the header, and reports every problem with its `file:line`.
//! - [`analyze`] builds a [`StudyReport`]: [`Descriptive`]s, [`friedman`] per item asked in three
//!   or more conditions (with Holm-corrected pairwise post-hoc tests), [`wilcoxon`] per item asked
//!   in two, Holm-corrected across items ([`holm`]).
//! - [`render`] formats the report as text or Markdown, [`plot_means`] draws the means ± SD.
//! - [`example_answers_csv`] generates a paper-shaped answers file.
//!
//! ```
//! use gazegate_study::{Answers, Scale, WilcoxonConfig, analyze};
//! let csv = "subject,condition,Q1\ns1,A,1\ns1,B,2\ns1,C,4\ns2,A,2\ns2,B,3\ns2,C,4\ns3,A,1\ns3,B,3\ns3,C,3\n";
//! let answers = Answers::from_reader("answers.csv", csv.as_bytes(), Scale::default())?;
//! let report = analyze(&answers, &WilcoxonConfig::default())?;
//! // Rank sums 3, 6.5, 8.5 and one tie (s3): chi2 = 62/11 (SciPy: 5.636363636363634).
//! assert!((report.friedman[0].friedman.chi2 - 62.0 / 11.0).abs() < 1e-12);
//! # Ok::<(), gazegate_study::Error>(())
//! ```
#![deny(missing_docs)]

mod analysis;
mod answers;
mod describe;
mod error;
mod example;
mod friedman;
mod holm;
mod plot;
mod rank;
mod render;
mod wilcoxon;

pub use analysis::{FriedmanItem, ItemDescriptives, PairTest, StudyReport, analyze};
pub use answers::{Answers, Item, Layout, Scale};
pub use describe::Descriptive;
pub use error::{Error, Located, Problem, Result};
pub use example::{EXAMPLE_CONDITIONS, EXAMPLE_SUBJECTS, example_answers_csv, write_example};
pub use friedman::{Friedman, friedman};
pub use holm::holm;
pub use plot::plot_means;
pub use render::{Style, render};
pub use wilcoxon::{
    Alternative, Continuity, PMethod, PUsed, Wilcoxon, WilcoxonConfig, ZeroMethod, rank_biserial,
    signed_rank, wilcoxon,
};
