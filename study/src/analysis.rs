//! The whole questionnaire analysis of the paper: descriptives for every item and condition,
//! Friedman + Kendall's W (with Holm-corrected pairwise Wilcoxon post-hoc tests) for items asked
//! in three or more conditions, and Wilcoxon signed-rank tests, Holm-corrected across items, for
//! items asked in two.

use serde::Serialize;

use crate::answers::{Answers, Layout, Scale};
use crate::describe::Descriptive;
use crate::error::Result;
use crate::friedman::{Friedman, friedman};
use crate::holm::holm;
use crate::wilcoxon::{Wilcoxon, WilcoxonConfig, wilcoxon};

/// Descriptives of one item: one entry per study condition, `None` where it was not asked.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ItemDescriptives {
    /// The item.
    pub item: String,
    /// Aligned with [`StudyReport::conditions`].
    pub by_condition: Vec<Option<Descriptive>>,
}

/// One paired comparison of two conditions on one item.
///
/// The differences are `second − first` (`scipy.stats.wilcoxon(second, first)`), so a positive
/// rank-biserial r means the later condition scored higher.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairTest {
    /// The item.
    pub item: String,
    /// The earlier condition (in the study's condition order).
    pub first: String,
    /// The later condition.
    pub second: String,
    /// The signed-rank test.
    pub wilcoxon: Wilcoxon,
    /// Holm-adjusted p over the comparisons of its family (the item's pairs for post-hoc tests,
    /// all two-condition items otherwise).
    pub p_holm: f64,
}

/// A Friedman test of one item with its post-hoc comparisons.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FriedmanItem {
    /// The item.
    pub item: String,
    /// The conditions compared, in order.
    pub conditions: Vec<String>,
    /// The omnibus test.
    pub friedman: Friedman,
    /// Every pair of conditions, Holm-corrected within the item.
    pub post_hoc: Vec<PairTest>,
}

/// Everything `gazegate study` reports; serialises to the `--json` file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudyReport {
    /// Layout of the answers file.
    pub layout: Layout,
    /// The answer scale.
    pub scale: Scale,
    /// Number of subjects.
    pub subjects: usize,
    /// Conditions, in order.
    pub conditions: Vec<String>,
    /// The Wilcoxon options used for every signed-rank test.
    pub wilcoxon_config: WilcoxonConfig,
    /// Per item and condition: mean ± SD [min–max].
    pub descriptives: Vec<ItemDescriptives>,
    /// Items asked in three or more conditions.
    pub friedman: Vec<FriedmanItem>,
    /// Items asked in exactly two conditions, Holm-corrected together.
    pub wilcoxon: Vec<PairTest>,
}

/// Run the analysis on checked answers.
pub fn analyze(answers: &Answers, config: &WilcoxonConfig) -> Result<StudyReport> {
    let name = |c: usize| answers.conditions[c].clone();
    let descriptives = answers
        .items
        .iter()
        .map(|item| {
            let mut by_condition = vec![None; answers.conditions.len()];
            for (scores, &c) in item.scores.iter().zip(&item.conditions) {
                by_condition[c] = Some(Descriptive::of(scores));
            }
            ItemDescriptives {
                item: item.name.clone(),
                by_condition,
            }
        })
        .collect();

    let pair = |item: &crate::answers::Item, a: usize, b: usize| -> Result<PairTest> {
        Ok(PairTest {
            item: item.name.clone(),
            first: name(item.conditions[a]),
            second: name(item.conditions[b]),
            wilcoxon: wilcoxon(&item.scores[b], &item.scores[a], config)?,
            p_holm: f64::NAN,
        })
    };

    let mut friedman_items = Vec::new();
    let mut two_condition = Vec::new();
    for item in &answers.items {
        match item.conditions.len() {
            0 | 1 => {}
            2 => two_condition.push(pair(item, 0, 1)?),
            k => {
                let blocks: Vec<Vec<f64>> = (0..answers.subjects.len())
                    .map(|s| item.scores.iter().map(|c| c[s]).collect())
                    .collect();
                let mut post_hoc = Vec::new();
                for a in 0..k {
                    for b in a + 1..k {
                        post_hoc.push(pair(item, a, b)?);
                    }
                }
                set_holm(&mut post_hoc);
                friedman_items.push(FriedmanItem {
                    item: item.name.clone(),
                    conditions: item.conditions.iter().map(|&c| name(c)).collect(),
                    friedman: friedman(&blocks)?,
                    post_hoc,
                });
            }
        }
    }
    set_holm(&mut two_condition);
    Ok(StudyReport {
        layout: answers.layout,
        scale: answers.scale,
        subjects: answers.subjects.len(),
        conditions: answers.conditions.clone(),
        wilcoxon_config: *config,
        descriptives,
        friedman: friedman_items,
        wilcoxon: two_condition,
    })
}

impl StudyReport {
    /// Write the report as pretty-printed JSON to `dest`, atomically. Undefined statistics (NaN)
    /// are written as `null`.
    pub fn write_json(&self, dest: impl AsRef<std::path::Path>) -> Result<()> {
        let mut json = serde_json::to_string_pretty(self).expect("the report serialises");
        json.push('\n');
        gazegate_report::write_atomic(dest, json)?;
        Ok(())
    }
}

fn set_holm(family: &mut [PairTest]) {
    let p: Vec<f64> = family.iter().map(|t| t.wilcoxon.p).collect();
    for (test, adjusted) in family.iter_mut().zip(holm(&p)) {
        test.p_holm = adjusted;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Q1 asked in EC1-EC3 (the LIKERT15 Friedman set), Q2 and Q3 in EC2 and EC3 only: the
    /// paper's design, 15 subjects, written in the wide layout.
    fn paper_shaped() -> Answers {
        let q1: [[u8; 3]; 15] = [
            [2, 3, 3],
            [1, 3, 4],
            [2, 2, 3],
            [1, 2, 2],
            [3, 3, 4],
            [2, 3, 3],
            [1, 1, 2],
            [2, 4, 4],
            [3, 2, 3],
            [1, 2, 4],
            [2, 2, 2],
            [1, 3, 3],
            [2, 3, 4],
            [2, 2, 3],
            [1, 2, 3],
        ];
        let q2 = [
            [2, 3, 2, 1, 3, 2, 2, 3, 1, 2, 3, 2, 2, 1, 3],
            [3, 3, 4, 2, 3, 3, 4, 4, 2, 2, 4, 3, 1, 3, 4],
        ];
        let q3 = [
            [3, 3, 1, 2, 2, 2, 1, 1, 2, 3, 2, 2, 3, 3, 2],
            [4, 3, 3, 2, 4, 1, 2, 3, 4, 2, 2, 3, 3, 4, 3],
        ];
        let mut csv = String::from("subject,condition,Q1,Q2,Q3\n");
        for s in 0..15 {
            csv += &format!("s{s},EC1,{},,\n", q1[s][0]);
            csv += &format!("s{s},EC2,{},{},{}\n", q1[s][1], q2[0][s], q3[0][s]);
            csv += &format!("s{s},EC3,{},{},{}\n", q1[s][2], q2[1][s], q3[1][s]);
        }
        Answers::from_reader("paper.csv", csv.as_bytes(), Scale::default()).unwrap()
    }

    const TOL: f64 = 1e-9;

    #[test]
    fn items_asked_everywhere_get_friedman_and_holm_corrected_post_hoc_tests() {
        let report = analyze(&paper_shaped(), &WilcoxonConfig::default()).unwrap();
        assert_eq!(report.friedman.len(), 1);
        let q1 = &report.friedman[0];
        assert_eq!(
            (q1.item.as_str(), q1.conditions.as_slice()),
            ("Q1", ["EC1", "EC2", "EC3"].map(String::from).as_slice())
        );
        // stats.friedmanchisquare(*LIKERT15.T) -> (20.130434782608702, 4.2533549591100746e-05)
        assert!((q1.friedman.chi2 - 20.130434782608702).abs() < TOL);
        // d = second - first: stats.wilcoxon(L[:, b], L[:, a]) for (a, b) in (0,1), (0,2), (1,2):
        //   statistic 4.0, 0.0, 0.0; pvalue 0.012613437305241742, 0.001166712612090172, 0.003892417122778628
        // multipletests(ps, method='holm')[1] -> [0.012613437305241742, 0.003500137836270516,
        // 0.007784834245557256]
        let want = [
            (
                "EC1",
                "EC2",
                4.0,
                0.012613437305241742,
                0.012613437305241742,
            ),
            (
                "EC1",
                "EC3",
                0.0,
                0.001166712612090172,
                0.003500137836270516,
            ),
            (
                "EC2",
                "EC3",
                0.0,
                0.003892417122778628,
                0.007784834245557256,
            ),
        ];
        for (test, (first, second, statistic, p, p_holm)) in q1.post_hoc.iter().zip(want) {
            assert_eq!((test.first.as_str(), test.second.as_str()), (first, second));
            assert!((test.wilcoxon.statistic - statistic).abs() < TOL);
            assert!((test.wilcoxon.p - p).abs() < TOL, "{test:?}");
            assert!((test.p_holm - p_holm).abs() < TOL, "{test:?}");
            assert!(
                test.wilcoxon.rank_biserial > 0.0,
                "the later condition scores higher"
            );
        }
    }

    #[test]
    fn two_condition_items_are_holm_corrected_across_items() {
        let report = analyze(&paper_shaped(), &WilcoxonConfig::default()).unwrap();
        // stats.wilcoxon(EC3, EC2) per item -> (5.0, 0.0050430226038068), (8.0,
        // 0.021504800226331257); multipletests(p, method='holm')[1] -> [0.0100860452076136,
        // 0.021504800226331257]
        let want = [
            ("Q2", 5.0, 0.0050430226038068, 0.0100860452076136),
            ("Q3", 8.0, 0.021504800226331257, 0.021504800226331257),
        ];
        assert_eq!(report.wilcoxon.len(), 2);
        for (test, (item, statistic, p, p_holm)) in report.wilcoxon.iter().zip(want) {
            assert_eq!(
                (
                    test.item.as_str(),
                    test.first.as_str(),
                    test.second.as_str()
                ),
                (item, "EC2", "EC3")
            );
            assert!((test.wilcoxon.statistic - statistic).abs() < TOL);
            assert!((test.wilcoxon.p - p).abs() < TOL);
            assert!((test.p_holm - p_holm).abs() < TOL);
        }
    }

    #[test]
    fn descriptives_leave_conditions_an_item_was_not_asked_in_empty() {
        let report = analyze(&paper_shaped(), &WilcoxonConfig::default()).unwrap();
        let q2 = &report.descriptives[1];
        assert_eq!(q2.item, "Q2");
        assert!(q2.by_condition[0].is_none());
        let ec2 = q2.by_condition[1].unwrap();
        // np.mean([2,3,2,1,3,2,2,3,1,2,3,2,2,1,3]) -> 2.1333333333333333
        assert!((ec2.mean - 2.1333333333333333).abs() < 1e-12);
        assert_eq!((ec2.min, ec2.max, ec2.n), (1.0, 3.0, 15));
    }

    #[test]
    fn the_json_report_round_trips_with_null_for_undefined_statistics() {
        // Every subject gives Q3 the same score in EC2 and EC3: no non-zero difference, r
        // undefined.
        let mut answers = paper_shaped();
        answers.items[2].scores[1] = answers.items[2].scores[0].clone();
        let report = analyze(&answers, &WilcoxonConfig::default()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("report.json");
        report.write_json(&dest).unwrap();
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&dest).unwrap()).unwrap();
        assert_eq!(json["subjects"], 15);
        assert_eq!(json["wilcoxon_config"]["zero_method"], "wilcox");
        assert_eq!(json["friedman"][0]["post_hoc"].as_array().unwrap().len(), 3);
        let q3 = &json["wilcoxon"][1];
        assert_eq!(q3["item"], "Q3");
        assert_eq!(q3["wilcoxon"]["zeros"], 15);
        assert!(q3["wilcoxon"]["rank_biserial"].is_null());
        // stats.wilcoxon(np.zeros(15)) -> pvalue nan: above 13 pairs auto uses the normal
        // approximation, whose sigma is 0 here.
        assert!(q3["wilcoxon"]["p"].is_null());
        assert_eq!(
            json["descriptives"][1]["by_condition"][0],
            serde_json::Value::Null
        );
    }
}
