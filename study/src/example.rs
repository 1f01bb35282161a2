//! A generated answers file shaped like the paper's study, for trying the analysis out.
//!
//! 15 subjects (`S01`..`S15`), conditions EC1 (no exoskeleton), EC2 (posture-only control) and
//! EC3 (vision-gated control), 13 items on a 4-point Likert scale: Q1 asked in all three
//! conditions, Q2-Q13 only in EC2 and EC3 (the exoskeleton conditions). Scores are made up: a
//! per-item, per-condition location (EC3 rated a little above EC2 on most items, as the paper
//! reports), a per-subject leniency, and uniform noise, rounded and clamped to 1..4. The same seed
//! gives the same file.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The example's conditions, in order.
pub const EXAMPLE_CONDITIONS: [&str; 3] = ["EC1", "EC2", "EC3"];

/// Number of subjects in the example (the paper's 15).
pub const EXAMPLE_SUBJECTS: usize = 15;

/// Per item: location in EC1, EC2, EC3 (`None` = not asked). Made up, paper-shaped.
#[rustfmt::skip]
const LOCATIONS: [(&str, [Option<f64>; 3]); 13] = [
    ("Q1",  [Some(2.0), Some(2.7), Some(3.3)]),
    ("Q2",  [None, Some(2.6), Some(3.3)]),
    ("Q3",  [None, Some(2.9), Some(3.1)]),
    ("Q4",  [None, Some(2.4), Some(3.2)]),
    ("Q5",  [None, Some(3.0), Some(3.0)]),
    ("Q6",  [None, Some(2.2), Some(2.9)]),
    ("Q7",  [None, Some(2.8), Some(3.4)]),
    ("Q8",  [None, Some(2.5), Some(2.7)]),
    ("Q9",  [None, Some(1.9), Some(1.6)]),
    ("Q10", [None, Some(2.7), Some(3.5)]),
    ("Q11", [None, Some(3.1), Some(3.2)]),
    ("Q12", [None, Some(2.3), Some(3.0)]),
    ("Q13", [None, Some(2.6), Some(3.1)]),
];

/// The example answers as a long-layout CSV (`subject,condition,item,score`).
pub fn example_answers_csv(seed: u64) -> String {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(["subject", "condition", "item", "score"])
        .expect("writing to memory");
    for s in 1..=EXAMPLE_SUBJECTS {
        let subject = format!("S{s:02}");
        let leniency: f64 = rng.random_range(-0.5..0.5);
        for (c, condition) in EXAMPLE_CONDITIONS.iter().enumerate() {
            for (item, locations) in LOCATIONS {
                let Some(location) = locations[c] else {
                    continue;
                };
                let latent = location + leniency + rng.random_range(-0.75..0.75);
                let score = latent.round().clamp(1.0, 4.0) as u8;
                csv.write_record([subject.as_str(), condition, item, &score.to_string()])
                    .expect("writing to memory");
            }
        }
    }
    String::from_utf8(csv.into_inner().expect("writing to memory")).expect("CSV of ASCII text")
}

/// Write [`example_answers_csv`] to `dest` atomically.
pub fn write_example(dest: impl AsRef<std::path::Path>, seed: u64) -> crate::Result<()> {
    gazegate_report::write_atomic(dest, example_answers_csv(seed))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Answers, Scale};

    #[test]
    fn the_example_has_the_papers_shape() {
        let answers = Answers::from_reader(
            "example.csv",
            example_answers_csv(7).as_bytes(),
            Scale::default(),
        )
        .unwrap();
        assert_eq!(answers.subjects.len(), 15);
        assert_eq!(answers.conditions, EXAMPLE_CONDITIONS);
        assert_eq!(answers.items.len(), 13);
        assert_eq!(
            answers.items[0].conditions,
            [0, 1, 2],
            "Q1 in every condition"
        );
        for item in &answers.items[1..] {
            assert_eq!(item.conditions, [1, 2], "{} only in EC2 and EC3", item.name);
        }
    }

    #[test]
    fn the_same_seed_writes_the_same_file() {
        assert_eq!(example_answers_csv(3), example_answers_csv(3));
        assert_ne!(example_answers_csv(3), example_answers_csv(4));
    }
}
