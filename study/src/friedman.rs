//! Friedman test for k related samples with Kendall's coefficient of concordance W.
//!
//! ```text
//! χ²_F = [12 / (N k (k+1)) · Σ_j R_j² − 3 N (k+1)] / C,   C = 1 − Σ_i Σ_t (t³ − t) / (N k (k² − 1))
//! p = P(χ²_{k−1} ≥ χ²_F),   W = χ²_F / (N (k − 1))
//! ```
//! R_j is the sum over subjects of condition j's within-subject mid-rank, t the size of each tie
//! group within a subject. Same as `scipy.stats.friedmanchisquare` and pingouin's `friedman`
//! (whose W formula is algebraically this one).

use serde::Serialize;
use statrs::distribution::{ChiSquared, ContinuousCDF};

use crate::error::{Error, Result};
use crate::rank::{midranks, tie_term};

/// Result of one Friedman test.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Friedman {
    /// Subjects (blocks), N.
    pub subjects: usize,
    /// Conditions (treatments), k.
    pub conditions: usize,
    /// Tie-corrected χ²_F (NaN when every subject gave all conditions the same score, C = 0).
    pub chi2: f64,
    /// Degrees of freedom, k − 1.
    pub df: usize,
    /// Asymptotic p-value, the χ²_{k−1} survival function at χ²_F.
    pub p: f64,
    /// Kendall's W = χ²_F / (N (k − 1)), 0 (no agreement) to 1 (all subjects rank alike).
    pub kendall_w: f64,
    /// Rank sum R_j of each condition.
    pub rank_sums: Vec<f64>,
}

/// Friedman test of `scores[subject][condition]` (every row holds k ≥ 3 finite scores).
pub fn friedman(scores: &[Vec<f64>]) -> Result<Friedman> {
    let n = scores.len();
    let k = scores.first().map_or(0, Vec::len);
    if k < 3 {
        return Err(Error::TooFewConditions { test: "Friedman", needed: 3, got: k });
    }
    if n == 0 {
        return Err(Error::TooFewSubjects { test: "Friedman", needed: 1, got: 0 });
    }
    let mut rank_sums = vec![0.0; k];
    let mut ties = 0.0;
    for row in scores {
        if row.len() != k {
            return Err(Error::Ragged { expected: k, got: row.len() });
        }
        if let Some(&bad) = row.iter().find(|v| !v.is_finite()) {
            return Err(Error::NonFinite { value: bad });
        }
        let (ranks, groups) = midranks(row);
        for (sum, r) in rank_sums.iter_mut().zip(ranks) {
            *sum += r;
        }
        ties += tie_term(&groups);
    }
    let (nf, kf) = (n as f64, k as f64);
    let c = 1.0 - ties / (kf * (kf * kf - 1.0) * nf);
    let ssbn: f64 = rank_sums.iter().map(|r| r * r).sum();
    let chi2 = (12.0 / (kf * nf * (kf + 1.0)) * ssbn - 3.0 * nf * (kf + 1.0)) / c;
    let df = k - 1;
    let p = if chi2.is_nan() {
        f64::NAN
    } else {
        ChiSquared::new(df as f64).expect("k - 1 >= 2 degrees of freedom").sf(chi2)
    };
    Ok(Friedman { subjects: n, conditions: k, chi2, df, p, kendall_w: chi2 / (nf * (kf - 1.0)), rank_sums })
}
