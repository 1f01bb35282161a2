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
            ItemDescriptives { item: item.name.clone(), by_condition }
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
                let blocks: Vec<Vec<f64>> =
                    (0..answers.subjects.len()).map(|s| item.scores.iter().map(|c| c[s]).collect()).collect();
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

fn set_holm(family: &mut [PairTest]) {
    let p: Vec<f64> = family.iter().map(|t| t.wilcoxon.p).collect();
    for (test, adjusted) in family.iter_mut().zip(holm(&p)) {
        test.p_holm = adjusted;
    }
}
