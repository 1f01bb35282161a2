//! Fuzzing of the answers reader and the analysis behind `gazegate study analyze`
//! (`Answers::from_reader`, `analyze`, `render`): arbitrary bytes and mutations of valid answer
//! files in both layouts. Every outcome must be a report or an error naming the file, with every
//! line it cites inside the file; a panic fails the property. `GAZEGATE_FUZZ_CASES=10000` for
//! the long run (docs/hardening.md, "Hardening: parsers").

use gazegate_fuzz::{mutated, noise};
use gazegate_study::{
    Answers, Error, Scale, Style, WilcoxonConfig, analyze, example_answers_csv, render,
};
use proptest::prelude::*;

const LONG: &str = "subject,condition,item,score\ns1,EC2,Q1,3\ns1,EC2,Q2,2\ns1,EC3,Q1,4\ns2,EC2,Q1,1\ns2,EC2,Q2,4\ns2,EC3,Q1,2\n";
const WIDE: &str = "# wide layout\nSubject , Condition,Q1,Q2\ns1,EC1,3,2\ns1,EC2,4,\ns1,EC3,1,1\ns2,EC1,1,4\ns2,EC2,2,NA\ns2,EC3,3,3\ns3,EC1,2,2\ns3,EC2,4,\ns3,EC3,4,1\n";

fn answers_hold(bytes: &[u8]) -> Result<(), TestCaseError> {
    let lines = bytes.iter().filter(|&&b| b == b'\n').count() as u64 + 1;
    match Answers::from_reader("answers.csv", bytes, Scale::default()) {
        Ok(answers) => {
            for item in &answers.items {
                prop_assert_eq!(item.scores.len(), item.conditions.len());
                for scores in &item.scores {
                    prop_assert_eq!(scores.len(), answers.subjects.len());
                    prop_assert!(scores.iter().all(|s| (1.0..=4.0).contains(s)), "{scores:?}");
                }
            }
            // The analysis may refuse (too few subjects or conditions), but by name.
            match analyze(&answers, &WilcoxonConfig::default()) {
                Ok(report) => {
                    prop_assert!(!render(&report, Style::Text).is_empty());
                    prop_assert!(!render(&report, Style::Markdown).is_empty());
                }
                Err(e) => prop_assert!(e.to_string().starts_with("study: "), "{e}"),
            }
        }
        Err(Error::Invalid { path, problems }) => {
            prop_assert_eq!(path.to_str(), Some("answers.csv"));
            prop_assert!(!problems.is_empty());
            for p in problems {
                prop_assert!(
                    p.line.is_none_or(|l| (1..=lines).contains(&l)),
                    "line {:?} of {lines}",
                    p.line
                );
            }
        }
        Err(e) => prop_assert!(e.to_string().starts_with("answers.csv"), "{e}"),
    }
    Ok(())
}

proptest! {
    #![proptest_config(gazegate_fuzz::config())]

    #[test]
    fn answers_noise(bytes in noise(2048)) {
        answers_hold(&bytes)?;
    }

    #[test]
    fn answers_mutations(text in prop_oneof![
        mutated(LONG.to_string(), ','),
        mutated(WIDE.to_string(), ','),
        mutated(example_answers_csv(7), ','),
    ]) {
        answers_hold(text.as_bytes())?;
    }
}

#[test]
fn the_valid_answers_analyse_unmutated() {
    for csv in [WIDE.to_string(), example_answers_csv(7)] {
        let answers =
            Answers::from_reader("answers.csv", csv.as_bytes(), Scale::default()).unwrap();
        analyze(&answers, &WilcoxonConfig::default()).unwrap();
    }
    // Two subjects are too few for a test, but they read.
    Answers::from_reader("answers.csv", LONG.as_bytes(), Scale::default()).unwrap();
}
