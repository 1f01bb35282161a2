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
        return Err(Error::TooFewConditions {
            test: "Friedman",
            needed: 3,
            got: k,
        });
    }
    if n == 0 {
        return Err(Error::TooFewSubjects {
            test: "Friedman",
            needed: 1,
            got: 0,
        });
    }
    let mut rank_sums = vec![0.0; k];
    let mut ties = 0.0;
    for row in scores {
        if row.len() != k {
            return Err(Error::Ragged {
                expected: k,
                got: row.len(),
            });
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
        ChiSquared::new(df as f64)
            .expect("k - 1 >= 2 degrees of freedom")
            .sf(chi2)
    };
    Ok(Friedman {
        subjects: n,
        conditions: k,
        chi2,
        df,
        p,
        kendall_w: chi2 / (nf * (kf - 1.0)),
        rank_sums,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    // scores[subject][condition]. DOC: the crate example; LIKERT15: 15 subjects x 3 conditions of
    // 4-point answers with many ties; UNTIED8X4: no ties; TIEDROWS: two subjects with all
    // conditions tied.
    const DOC: &[&[f64]] = &[&[1.0, 2.0, 4.0], &[2.0, 3.0, 4.0], &[1.0, 3.0, 3.0]];
    const LIKERT15: &[&[f64]] = &[
        &[2.0, 3.0, 3.0],
        &[1.0, 3.0, 4.0],
        &[2.0, 2.0, 3.0],
        &[1.0, 2.0, 2.0],
        &[3.0, 3.0, 4.0],
        &[2.0, 3.0, 3.0],
        &[1.0, 1.0, 2.0],
        &[2.0, 4.0, 4.0],
        &[3.0, 2.0, 3.0],
        &[1.0, 2.0, 4.0],
        &[2.0, 2.0, 2.0],
        &[1.0, 3.0, 3.0],
        &[2.0, 3.0, 4.0],
        &[2.0, 2.0, 3.0],
        &[1.0, 2.0, 3.0],
    ];
    const UNTIED8X4: &[&[f64]] = &[
        &[1.2, 3.4, 2.2, 5.1],
        &[0.5, 2.8, 3.9, 4.4],
        &[2.1, 1.9, 3.3, 4.0],
        &[1.7, 2.6, 2.4, 3.8],
        &[0.9, 3.1, 2.7, 2.9],
        &[1.4, 2.2, 3.6, 3.0],
        &[2.6, 2.5, 2.9, 4.6],
        &[0.3, 1.8, 2.0, 3.5],
    ];
    const TIEDROWS: &[&[f64]] = &[
        &[2.0, 2.0, 2.0],
        &[1.0, 3.0, 2.0],
        &[4.0, 4.0, 4.0],
        &[1.0, 2.0, 2.0],
        &[3.0, 3.0, 1.0],
        &[2.0, 2.0, 2.0],
    ];

    /// Agreement required: 1e-9.
    const TOL: f64 = 1e-9;

    #[test]
    fn chi2_p_and_w_agree_with_scipy_and_pingouin() {
        // chi2 and p: SciPy 1.17.1; W: pingouin 0.7.0 (computed from its own formula, not from
        // chi2).
        #[rustfmt::skip]
        let cases: [(&[&[f64]], f64, f64, f64); 4] = [
            // stats.friedmanchisquare(*np.array(DOC).T) -> (5.636363636363634,
            // 0.05971441573218535); pg.friedman(long DOC, dv, within, subject)['W'] ->
            // 0.9393939393939394
            (DOC, 5.636363636363634, 0.05971441573218535, 0.9393939393939394),
            // stats.friedmanchisquare(*np.array(LIKERT15).T) -> (20.130434782608702,
            // 4.2533549591100746e-05); pg.friedman(long LIKERT15, dv, within, subject)['W'] ->
            // 0.6710144927536232
            (LIKERT15, 20.130434782608702, 4.2533549591100746e-05, 0.6710144927536232),
            // stats.friedmanchisquare(*np.array(UNTIED8X4).T) -> (15.599999999999994,
            // 0.001369489922868725); pg.friedman(long UNTIED8X4, dv, within, subject)['W'] -> 0.65
            (UNTIED8X4, 15.599999999999994, 0.001369489922868725, 0.65),
            // stats.friedmanchisquare(*np.array(TIEDROWS).T) -> (2.599999999999989,
            // 0.2725317930340141); pg.friedman(long TIEDROWS, dv, within, subject)['W'] ->
            // 0.21666666666666667
            (TIEDROWS, 2.599999999999989, 0.2725317930340141, 0.21666666666666667),
        ];
        for (scores, chi2, p, w) in cases {
            let rows: Vec<Vec<f64>> = scores.iter().map(|r| r.to_vec()).collect();
            let got = friedman(&rows).unwrap();
            assert_eq!(
                (got.subjects, got.conditions, got.df),
                (rows.len(), rows[0].len(), rows[0].len() - 1)
            );
            assert!((got.chi2 - chi2).abs() < TOL, "chi2 {} vs {chi2}", got.chi2);
            assert!((got.p - p).abs() < TOL, "p {} vs {p}", got.p);
            assert!(
                (got.kendall_w - w).abs() < TOL,
                "W {} vs {w}",
                got.kendall_w
            );
        }
    }

    #[test]
    fn all_tied_subjects_leave_the_statistic_undefined() {
        // stats.friedmanchisquare([1, 2], [1, 2], [1, 2]) -> (nan, nan): the tie correction C is 0.
        let got = friedman(&[vec![1.0; 3], vec![2.0; 3]]).unwrap();
        assert!(got.chi2.is_nan() && got.p.is_nan() && got.kendall_w.is_nan());
    }

    #[test]
    fn fewer_than_three_conditions_or_ragged_rows_are_refused() {
        assert!(matches!(
            friedman(&[vec![1.0, 2.0]]),
            Err(Error::TooFewConditions { got: 2, .. })
        ));
        assert!(matches!(
            friedman(&[vec![1.0, 2.0, 3.0], vec![1.0]]),
            Err(Error::Ragged {
                expected: 3,
                got: 1
            })
        ));
    }
}
