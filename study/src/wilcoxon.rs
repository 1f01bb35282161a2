//! Wilcoxon signed-rank test for paired samples and the matched-pairs rank-biserial correlation,
//! following `scipy.stats.wilcoxon` (SciPy ≥ 1.15, `scipy/stats/_wilcoxon.py`) option for option.
//!
//! ```text
//! d_i = x_i − y_i,   r_i = mid-rank of |d_i|
//! R+ = Σ_{d_i > 0} r_i,   R− = Σ_{d_i < 0} r_i
//! normal approximation: z = (R+ − n(n+1)/4) / σ,   σ² = (n(n+1)(2n+1) − ½ Σ (t³ − t)) / 24
//! exact: P(R+ = s) = #{S ⊆ {1..n} : Σ S = s} / 2ⁿ
//! rank-biserial (Kerby 2014): r = (R+ − R−) / (R+ + R−), zeros dropped
//! ```
//! where n counts the pairs kept by the zero rule and t runs over tie groups of |d|.

use serde::Serialize;
use statrs::distribution::{ContinuousCDF, Normal};

use crate::error::{Error, Result};
use crate::rank::{midranks, tie_term};

/// What to do with pairs whose difference is zero (SciPy's `zero_method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ZeroMethod {
    /// Drop zero differences before ranking (Wilcoxon 1945; SciPy's default).
    #[default]
    Wilcox,
    /// Rank zeros with the rest, then leave their ranks out of R+ and R− (Pratt 1959); the normal
    /// approximation's mean and variance are adjusted as in Cureton (1967).
    Pratt,
    /// Rank zeros with the rest and split their rank sum equally between R+ and R−.
    Zsplit,
}

/// How the p-value is computed (SciPy's `method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PMethod {
    /// SciPy ≥ 1.15's choice: more than 50 pairs -> normal approximation; else no ties and no
    /// zeros -> exact; else at most 13 pairs -> sign-flip permutation distribution; else normal.
    #[default]
    Auto,
    /// The exact null distribution of R+ for n untied ranks (counted by dynamic programming).
    /// With ties or zeros R+ may be non-integral and is rounded conservatively (SciPy gh-19872).
    Exact,
    /// Normal approximation with tie correction (SciPy's `'asymptotic'`, formerly `'approx'`).
    Approx,
    /// The exact conditional distribution of R+ over all 2ⁿ sign flips of the observed
    /// differences, ties and zeros included (SciPy's `PermutationMethod()`, which is exhaustive
    /// for n ≤ 13). Counted by dynamic programming, so it stays exact for any n.
    Permutation,
}

/// The p-value computation actually used (what [`PMethod::Auto`] resolved to).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PUsed {
    /// Exact null distribution of untied ranks.
    Exact,
    /// Normal approximation.
    Approx,
    /// Exhaustive sign-flip distribution.
    Permutation,
}

/// The alternative hypothesis about the differences d = x − y.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Alternative {
    /// The distribution of d is not symmetric about zero.
    #[default]
    TwoSided,
    /// d tends to be negative (x below y).
    Less,
    /// d tends to be positive (x above y).
    Greater,
}

/// Whether the normal approximation gets a continuity correction (SciPy's `correction`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Continuity {
    /// No correction (SciPy's default).
    #[default]
    Uncorrected,
    /// Move z half a unit of R+ towards zero: `z −= sign(z) · 0.5 / σ`.
    Corrected,
}

/// Options of [`wilcoxon`]; the defaults are SciPy's (`zero_method='wilcox', correction=False,
/// alternative='two-sided', method='auto'`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct WilcoxonConfig {
    /// Zero-difference handling.
    pub zero_method: ZeroMethod,
    /// p-value computation.
    pub method: PMethod,
    /// Alternative hypothesis.
    pub alternative: Alternative,
    /// Continuity correction of the normal approximation.
    pub continuity: Continuity,
}

/// Result of one signed-rank test.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Wilcoxon {
    /// Number of pairs.
    pub pairs: usize,
    /// Pairs with zero difference.
    pub zeros: usize,
    /// n of the null distribution: the pairs kept by the zero rule.
    pub n: usize,
    /// Sum of ranks of positive differences (zero ranks added per the zero rule).
    pub r_plus: f64,
    /// Sum of ranks of negative differences (zero ranks added per the zero rule).
    pub r_minus: f64,
    /// SciPy's reported statistic: `min(R+, R−)` two-sided, `R+` one-sided.
    pub statistic: f64,
    /// Standardised R+ (continuity-corrected if asked) when the normal approximation was used.
    pub z: Option<f64>,
    /// p-value (NaN when undefined, e.g. the normal approximation with every difference zero).
    pub p: f64,
    /// How `p` was computed.
    pub p_method: PUsed,
    /// Matched-pairs rank-biserial correlation `(R+ − R−) / (R+ + R−)` over the non-zero
    /// differences (zeros dropped whatever the zero rule, as pingouin does); positive when x
    /// tends to exceed y. NaN when every difference is zero.
    pub rank_biserial: f64,
}

/// SciPy switches `method='auto'` to the normal approximation above this many pairs.
const AUTO_EXACT_MAX_PAIRS: usize = 50;
/// SciPy's `method='auto'` uses the (then exhaustive) permutation test up to this many pairs.
const AUTO_PERMUTATION_MAX_PAIRS: usize = 13;

/// Wilcoxon signed-rank test of the paired samples `x` and `y` (d = x − y).
///
/// Errors when the samples differ in length or hold a non-finite value.
pub fn wilcoxon(x: &[f64], y: &[f64], config: &WilcoxonConfig) -> Result<Wilcoxon> {
    if x.len() != y.len() {
        return Err(Error::Unpaired {
            x: x.len(),
            y: y.len(),
        });
    }
    let d: Vec<f64> = x.iter().zip(y).map(|(a, b)| a - b).collect();
    signed_rank(&d, config)
}

/// Wilcoxon signed-rank test of the differences `d` (SciPy's one-sample form `wilcoxon(d)`).
pub fn signed_rank(d: &[f64], config: &WilcoxonConfig) -> Result<Wilcoxon> {
    if let Some(&bad) = d.iter().find(|v| !v.is_finite()) {
        return Err(Error::NonFinite { value: bad });
    }
    let zeros = d.iter().filter(|&&v| v == 0.0).count();
    // Under `wilcox` the zeros leave before ranking; otherwise they take the lowest ranks.
    let kept: Vec<f64> = match config.zero_method {
        ZeroMethod::Wilcox => d.iter().copied().filter(|&v| v != 0.0).collect(),
        ZeroMethod::Pratt | ZeroMethod::Zsplit => d.to_vec(),
    };
    let abs: Vec<f64> = kept.iter().map(|v| v.abs()).collect();
    let (ranks, mut ties) = midranks(&abs);
    let sum_where = |keep: fn(f64) -> bool| -> f64 {
        // fold from +0.0: `Sum for f64` starts at -0.0, which would print an empty R− as "-0".
        kept.iter()
            .zip(&ranks)
            .filter(|(v, _)| keep(**v))
            .fold(0.0, |acc, (_, r)| acc + r)
    };
    let mut r_plus = sum_where(|v| v > 0.0);
    let mut r_minus = sum_where(|v| v < 0.0);
    let zero_ranks = sum_where(|v| v == 0.0);
    if config.zero_method == ZeroMethod::Zsplit {
        r_plus += zero_ranks / 2.0;
        r_minus += zero_ranks / 2.0;
    }
    let has_ties = ties.iter().any(|&t| t > 1);

    let p_method = match config.method {
        PMethod::Exact => PUsed::Exact,
        PMethod::Approx => PUsed::Approx,
        PMethod::Permutation => PUsed::Permutation,
        PMethod::Auto if d.len() > AUTO_EXACT_MAX_PAIRS => PUsed::Approx,
        PMethod::Auto if !has_ties && zeros == 0 => PUsed::Exact,
        PMethod::Auto if d.len() <= AUTO_PERMUTATION_MAX_PAIRS => PUsed::Permutation,
        PMethod::Auto => PUsed::Approx,
    };

    let n = kept.len();
    let (p, z) = match p_method {
        PUsed::Approx => {
            let nf = n as f64;
            let mut mean = nf * (nf + 1.0) / 4.0;
            let mut var24 = nf * (nf + 1.0) * (2.0 * nf + 1.0);
            if config.zero_method == ZeroMethod::Pratt {
                let z0 = zeros as f64;
                mean -= z0 * (z0 + 1.0) / 4.0;
                var24 -= z0 * (z0 + 1.0) * (2.0 * z0 + 1.0);
                // Cureton: the zero group is left out of the tie correction. Zeros have the
                // smallest |d|, so they are the first tie group.
                if zeros > 0 {
                    ties[0] = 0;
                }
            }
            let sigma = ((var24 - tie_term(&ties) / 2.0) / 24.0).sqrt();
            let mut z = (r_plus - mean) / sigma;
            if config.continuity == Continuity::Corrected {
                let sign = match config.alternative {
                    Alternative::TwoSided => signum0(z),
                    Alternative::Greater => 1.0,
                    Alternative::Less => -1.0,
                };
                z -= sign * 0.5 / sigma;
            }
            (normal_p(z, config.alternative), Some(z))
        }
        PUsed::Exact => (exact_p(n, r_plus, config.alternative), None),
        PUsed::Permutation => {
            // Only the signs of non-zero differences flip; zero ranks stay where the rule put them.
            let flippable: Vec<f64> = kept
                .iter()
                .zip(&ranks)
                .filter(|(v, _)| **v != 0.0)
                .map(|(_, r)| *r)
                .collect();
            let offset = if config.zero_method == ZeroMethod::Zsplit {
                zero_ranks / 2.0
            } else {
                0.0
            };
            (
                permutation_p(&flippable, r_plus - offset, config.alternative),
                None,
            )
        }
    };

    let statistic = match config.alternative {
        Alternative::TwoSided => r_plus.min(r_minus),
        Alternative::Less | Alternative::Greater => r_plus,
    };
    Ok(Wilcoxon {
        pairs: d.len(),
        zeros,
        n,
        r_plus,
        r_minus,
        statistic,
        z,
        p,
        p_method,
        rank_biserial: rank_biserial(d),
    })
}

/// Matched-pairs rank-biserial correlation of the differences `d`, zeros dropped (Kerby 2014's
/// simple difference formula; pingouin's `RBC`): `(R+ − R−) / (R+ + R−)`.
pub fn rank_biserial(d: &[f64]) -> f64 {
    let nonzero: Vec<f64> = d.iter().copied().filter(|&v| v != 0.0).collect();
    let abs: Vec<f64> = nonzero.iter().map(|v| v.abs()).collect();
    let (ranks, _) = midranks(&abs);
    let (mut plus, mut minus) = (0.0, 0.0);
    for (v, r) in nonzero.iter().zip(&ranks) {
        if *v > 0.0 { plus += r } else { minus += r }
    }
    (plus - minus) / (plus + minus)
}

/// Sum from +0.0 (an empty tail is a probability of +0, not -0).
fn total<'a>(values: impl Iterator<Item = &'a f64>) -> f64 {
    values.fold(0.0, |acc, v| acc + v)
}

/// `numpy.sign`: zero stays zero (no correction for z = 0).
fn signum0(z: f64) -> f64 {
    if z > 0.0 {
        1.0
    } else if z < 0.0 {
        -1.0
    } else {
        z
    }
}

fn normal_p(z: f64, alternative: Alternative) -> f64 {
    if z.is_nan() {
        // Every difference zero: σ = 0 and z = 0/0, undefined as in SciPy (`f64::min` would
        // otherwise turn the NaN into 1).
        return f64::NAN;
    }
    let normal = Normal::standard();
    match alternative {
        Alternative::TwoSided => (2.0 * normal.cdf(z).min(normal.sf(z))).min(1.0),
        Alternative::Less => normal.cdf(z),
        Alternative::Greater => normal.sf(z),
    }
}

/// Null distribution of R+ for ranks 1..n: `pmf[s] = #{S ⊆ {1..n} : Σ S = s} / 2ⁿ`, counted one
/// rank at a time (each rank is either in the positive set or not, with probability ½).
fn signed_rank_pmf(n: usize) -> Vec<f64> {
    let max = n * (n + 1) / 2;
    let mut pmf = vec![0.0; max + 1];
    pmf[0] = 1.0;
    for rank in 1..=n {
        let top = rank * (rank + 1) / 2;
        for s in (0..=top).rev() {
            let with = if s >= rank { pmf[s - rank] } else { 0.0 };
            pmf[s] = 0.5 * (pmf[s] + with);
        }
    }
    pmf
}

/// Exact p-value as SciPy computes it: `CDF(ceil R+)` / `SF(floor R+)` of the untied null
/// distribution, rounding a non-integral R+ conservatively (gh-19872).
fn exact_p(n: usize, r_plus: f64, alternative: Alternative) -> f64 {
    let pmf = signed_rank_pmf(n);
    let cdf = |k: f64| -> f64 {
        if k < 0.0 {
            0.0
        } else {
            total(pmf.iter().take(k as usize + 1))
        }
    };
    let sf = |k: f64| -> f64 {
        if k < 0.0 {
            1.0
        } else {
            total(pmf.iter().skip(k as usize))
        }
    };
    match alternative {
        Alternative::Less => cdf(r_plus.ceil()),
        Alternative::Greater => sf(r_plus.floor()),
        Alternative::TwoSided => (2.0 * sf(r_plus.floor()).min(cdf(r_plus.ceil()))).clamp(0.0, 1.0),
    }
}

/// p-value of the observed R+ (`observed`, without any constant zero share) over all 2ᵐ sign
/// patterns of the `flippable` ranks. Mid-ranks are multiples of ½, so doubled ranks are integers
/// and the distribution is counted exactly by dynamic programming over doubled sums.
fn permutation_p(flippable: &[f64], observed: f64, alternative: Alternative) -> f64 {
    let doubled: Vec<usize> = flippable
        .iter()
        .map(|r| (2.0 * r).round() as usize)
        .collect();
    let max: usize = doubled.iter().sum();
    let mut pmf = vec![0.0; max + 1];
    pmf[0] = 1.0;
    let mut reach = 0;
    for &r in &doubled {
        reach += r;
        for s in (0..=reach).rev() {
            let with = if s >= r { pmf[s - r] } else { 0.0 };
            pmf[s] = 0.5 * (pmf[s] + with);
        }
    }
    let obs = (2.0 * observed).round() as usize;
    let less = total(pmf.iter().take(obs + 1));
    let greater = total(pmf.iter().skip(obs));
    let p = match alternative {
        Alternative::Less => less,
        Alternative::Greater => greater,
        Alternative::TwoSided => 2.0 * less.min(greater),
    };
    p.clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    // The data sets, as named in the SciPy lines below (`import numpy as np; from scipy import
    // stats`, SciPy 1.17.1). PINGOUIN is pingouin's `wilcoxon` docstring example (one zero, ties);
    // LIKERT15 / LIKERT10 are 4-point answers with ties and zero differences (15 pairs: auto picks
    // the normal approximation; 10: the permutation test); UNTIED has neither (auto: exact); HALF
    // has ties that make R- = 6.5; ZEROS has only zero differences.
    const PINGOUIN_X: &[f64] = &[
        20.0, 22.0, 19.0, 20.0, 22.0, 18.0, 24.0, 20.0, 19.0, 24.0, 26.0, 13.0,
    ];
    const PINGOUIN_Y: &[f64] = &[
        38.0, 37.0, 33.0, 29.0, 14.0, 12.0, 20.0, 22.0, 17.0, 25.0, 26.0, 16.0,
    ];
    const LIKERT15_X: &[f64] = &[
        3.0, 3.0, 4.0, 2.0, 3.0, 3.0, 4.0, 4.0, 2.0, 2.0, 4.0, 3.0, 1.0, 3.0, 4.0,
    ];
    const LIKERT15_Y: &[f64] = &[
        2.0, 3.0, 2.0, 1.0, 3.0, 2.0, 2.0, 3.0, 1.0, 2.0, 3.0, 2.0, 2.0, 1.0, 3.0,
    ];
    const LIKERT10_X: &[f64] = &[4.0, 3.0, 3.0, 2.0, 4.0, 1.0, 2.0, 3.0, 4.0, 2.0];
    const LIKERT10_Y: &[f64] = &[3.0, 3.0, 1.0, 2.0, 2.0, 2.0, 1.0, 1.0, 2.0, 3.0];
    const UNTIED_X: &[f64] = &[1.5, -0.3, 2.7, 4.1, -1.2, 3.3, 0.8, 5.6, -2.2];
    const UNTIED_Y: &[f64] = &[0.0; 9];
    const HALF_X: &[f64] = &[1.0, -1.0, 2.0, 3.0, 3.0, -3.0, 4.0, 5.0];
    const HALF_Y: &[f64] = &[0.0; 8];
    const ZEROS_X: &[f64] = &[2.0; 5];
    const ZEROS_Y: &[f64] = &[2.0; 5];

    /// Agreement required with SciPy: 1e-9 (absolute for p <= 1 and statistics of a few tens).
    const TOL: f64 = 1e-9;

    type Case = (
        &'static [f64],
        &'static [f64],
        ZeroMethod,
        PMethod,
        Alternative,
        Continuity,
        f64,
        f64,
        Option<f64>,
    );

    #[rustfmt::skip]
    const SCIPY: &[Case] = &[
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='wilcox', method='auto',
        // alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Wilcox, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 20.5, 0.2880859375, None),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='wilcox', method='exact',
        // alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 20.5, 0.3203125, None),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='wilcox', method='asymptotic',
        // alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 20.5, 0.2661660677806492, Some(-1.1119350720038137)),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='wilcox', method='asymptotic',
        // alternative='two-sided', correction=True)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::TwoSided, Continuity::Corrected, 20.5, 0.2857652190231508, Some(-1.0674576691236612)),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='pratt', method='auto',
        // alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Pratt, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 24.5, 0.2919921875, None),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='pratt', method='exact',
        // alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Pratt, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 24.5, 0.30126953125, None),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='pratt', method='asymptotic',
        // alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Pratt, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 24.5, 0.2715414171175814, Some(-1.099519766201732)),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='pratt', method='asymptotic',
        // alternative='two-sided', correction=True)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Pratt, PMethod::Approx, Alternative::TwoSided, Continuity::Corrected, 24.5, 0.2890303323787631, Some(-1.0602512031230986)),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='zsplit', method='auto',
        // alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Zsplit, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 25.0, 0.2919921875, None),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='zsplit', method='exact',
        // alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Zsplit, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 25.0, 0.30126953125, None),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='zsplit', method='asymptotic',
        // alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Zsplit, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 25.0, 0.27191072157985785, Some(-1.0986730046081306)),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='zsplit', method='asymptotic',
        // alternative='two-sided', correction=True)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Zsplit, PMethod::Approx, Alternative::TwoSided, Continuity::Corrected, 25.0, 0.28940186128033996, Some(-1.059434683014983)),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='wilcox', method='auto',
        // alternative='two-sided', correction=False)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Wilcox, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 5.0, 0.0050430226038068, None),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='wilcox', method='exact',
        // alternative='two-sided', correction=False)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 5.0, 0.0048828125, None),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='wilcox', method='asymptotic',
        // alternative='two-sided', correction=False)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 5.0, 0.0050430226038068, Some(-2.8042727360638966)),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='wilcox', method='asymptotic',
        // alternative='two-sided', correction=True)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::TwoSided, Continuity::Corrected, 5.0, 0.005726690059161635, Some(-2.7630334311217806)),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='pratt', method='auto',
        // alternative='two-sided', correction=False)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Pratt, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 8.0, 0.004073271852818231, None),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='pratt', method='exact',
        // alternative='two-sided', correction=False)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Pratt, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 8.0, 0.0067138671875, None),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='pratt', method='asymptotic',
        // alternative='two-sided', correction=False)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Pratt, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 8.0, 0.004073271852818231, Some(-2.8724308706266912)),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='pratt', method='asymptotic',
        // alternative='two-sided', correction=True)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Pratt, PMethod::Approx, Alternative::TwoSided, Continuity::Corrected, 8.0, 0.004467419741564609, Some(-2.843120351538664)),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='zsplit', method='auto',
        // alternative='two-sided', correction=False)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Zsplit, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 11.0, 0.00426672482217613, None),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='zsplit', method='exact',
        // alternative='two-sided', correction=False)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Zsplit, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 11.0, 0.00335693359375, None),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='zsplit', method='asymptotic',
        // alternative='two-sided', correction=False)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Zsplit, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 11.0, 0.00426672482217613, Some(-2.857738033247041)),
        // stats.wilcoxon(LIKERT15_X, LIKERT15_Y, zero_method='zsplit', method='asymptotic',
        // alternative='two-sided', correction=True)
        (LIKERT15_X, LIKERT15_Y, ZeroMethod::Zsplit, PMethod::Approx, Alternative::TwoSided, Continuity::Corrected, 11.0, 0.0046755387604389236, Some(-2.828577441071051)),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='wilcox', method='auto',
        // alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Wilcox, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 5.0, 0.0859375, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='wilcox', method='exact',
        // alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 5.0, 0.078125, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='wilcox', method='asymptotic',
        // alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 5.0, 0.061944721613965525, Some(-1.866691212406119)),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='wilcox', method='asymptotic',
        // alternative='two-sided', correction=True)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::TwoSided, Continuity::Corrected, 5.0, 0.07267036753477313, Some(-1.7948953965443453)),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='pratt', method='auto',
        // alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Pratt, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 9.0, 0.1171875, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='pratt', method='exact',
        // alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Pratt, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 9.0, 0.130859375, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='pratt', method='asymptotic',
        // alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Pratt, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 9.0, 0.0771318411853022, Some(-1.7675758326941238)),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='pratt', method='asymptotic',
        // alternative='two-sided', correction=True)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Pratt, PMethod::Approx, Alternative::TwoSided, Continuity::Corrected, 9.0, 0.08623741992548661, Some(-1.71558830820312)),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='zsplit', method='auto',
        // alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Zsplit, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 10.5, 0.1171875, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='zsplit', method='exact',
        // alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Zsplit, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 10.5, 0.10546875, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='zsplit', method='asymptotic',
        // alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Zsplit, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 10.5, 0.07893074314203741, Some(-1.7569241237179263)),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='zsplit', method='asymptotic',
        // alternative='two-sided', correction=True)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Zsplit, PMethod::Approx, Alternative::TwoSided, Continuity::Corrected, 10.5, 0.08814782989570828, Some(-1.7052498847850461)),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='wilcox',
        // method=stats.PermutationMethod(), alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Wilcox, PMethod::Permutation, Alternative::TwoSided, Continuity::Uncorrected, 5.0, 0.0859375, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='wilcox',
        // method=stats.PermutationMethod(), alternative='greater', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Wilcox, PMethod::Permutation, Alternative::Greater, Continuity::Uncorrected, 31.0, 0.04296875, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='wilcox', method='asymptotic',
        // alternative='less', correction=True)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::Less, Continuity::Corrected, 31.0, 0.9737180840560228, Some(1.9384870282678928)),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='wilcox',
        // method=stats.PermutationMethod(), alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Wilcox, PMethod::Permutation, Alternative::TwoSided, Continuity::Uncorrected, 20.5, 0.2880859375, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='pratt',
        // method=stats.PermutationMethod(), alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Pratt, PMethod::Permutation, Alternative::TwoSided, Continuity::Uncorrected, 9.0, 0.1171875, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='pratt',
        // method=stats.PermutationMethod(), alternative='greater', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Pratt, PMethod::Permutation, Alternative::Greater, Continuity::Uncorrected, 43.0, 0.05859375, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='pratt', method='asymptotic',
        // alternative='less', correction=True)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Pratt, PMethod::Approx, Alternative::Less, Continuity::Corrected, 43.0, 0.9655872369276144, Some(1.8195633571851275)),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='pratt',
        // method=stats.PermutationMethod(), alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Pratt, PMethod::Permutation, Alternative::TwoSided, Continuity::Uncorrected, 24.5, 0.2919921875, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='zsplit',
        // method=stats.PermutationMethod(), alternative='two-sided', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Zsplit, PMethod::Permutation, Alternative::TwoSided, Continuity::Uncorrected, 10.5, 0.1171875, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='zsplit',
        // method=stats.PermutationMethod(), alternative='greater', correction=False)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Zsplit, PMethod::Permutation, Alternative::Greater, Continuity::Uncorrected, 44.5, 0.05859375, None),
        // stats.wilcoxon(LIKERT10_X, LIKERT10_Y, zero_method='zsplit', method='asymptotic',
        // alternative='less', correction=True)
        (LIKERT10_X, LIKERT10_Y, ZeroMethod::Zsplit, PMethod::Approx, Alternative::Less, Continuity::Corrected, 44.5, 0.9647432884709594, Some(1.8085983626508064)),
        // stats.wilcoxon(PINGOUIN_X, PINGOUIN_Y, zero_method='zsplit',
        // method=stats.PermutationMethod(), alternative='two-sided', correction=False)
        (PINGOUIN_X, PINGOUIN_Y, ZeroMethod::Zsplit, PMethod::Permutation, Alternative::TwoSided, Continuity::Uncorrected, 25.0, 0.2919921875, None),
        // stats.wilcoxon(UNTIED_X, UNTIED_Y, zero_method='wilcox', method='auto',
        // alternative='two-sided', correction=False)
        (UNTIED_X, UNTIED_Y, ZeroMethod::Wilcox, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 9.0, 0.12890625, None),
        // stats.wilcoxon(UNTIED_X, UNTIED_Y, zero_method='wilcox', method='exact',
        // alternative='two-sided', correction=False)
        (UNTIED_X, UNTIED_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 9.0, 0.12890625, None),
        // stats.wilcoxon(UNTIED_X, UNTIED_Y, zero_method='wilcox', method='asymptotic',
        // alternative='two-sided', correction=False)
        (UNTIED_X, UNTIED_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 9.0, 0.10974463874701328, Some(-1.5993419699495492)),
        // stats.wilcoxon(UNTIED_X, UNTIED_Y, zero_method='wilcox',
        // method=stats.PermutationMethod(), alternative='two-sided', correction=False)
        (UNTIED_X, UNTIED_Y, ZeroMethod::Wilcox, PMethod::Permutation, Alternative::TwoSided, Continuity::Uncorrected, 9.0, 0.12890625, None),
        // stats.wilcoxon(UNTIED_X, UNTIED_Y, zero_method='wilcox', method='exact',
        // alternative='less', correction=False)
        (UNTIED_X, UNTIED_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::Less, Continuity::Uncorrected, 36.0, 0.951171875, None),
        // stats.wilcoxon(UNTIED_X, UNTIED_Y, zero_method='wilcox', method='exact',
        // alternative='greater', correction=False)
        (UNTIED_X, UNTIED_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::Greater, Continuity::Uncorrected, 36.0, 0.064453125, None),
        // stats.wilcoxon(UNTIED_X, UNTIED_Y, zero_method='wilcox', method='asymptotic',
        // alternative='greater', correction=True)
        (UNTIED_X, UNTIED_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::Greater, Continuity::Corrected, 36.0, 0.061767126876284745, Some(1.54010708217364)),
        // stats.wilcoxon(HALF_X, HALF_Y, zero_method='wilcox', method='auto',
        // alternative='two-sided', correction=False)
        (HALF_X, HALF_Y, ZeroMethod::Wilcox, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 6.5, 0.1328125, None),
        // stats.wilcoxon(HALF_X, HALF_Y, zero_method='wilcox', method='exact',
        // alternative='two-sided', correction=False)
        (HALF_X, HALF_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 6.5, 0.1484375, None),
        // stats.wilcoxon(HALF_X, HALF_Y, zero_method='wilcox', method='asymptotic',
        // alternative='two-sided', correction=False)
        (HALF_X, HALF_Y, ZeroMethod::Wilcox, PMethod::Approx, Alternative::TwoSided, Continuity::Uncorrected, 6.5, 0.1051719513086604, Some(-1.620280893455598)),
        // stats.wilcoxon(HALF_X, HALF_Y, zero_method='wilcox', method=stats.PermutationMethod(),
        // alternative='two-sided', correction=False)
        (HALF_X, HALF_Y, ZeroMethod::Wilcox, PMethod::Permutation, Alternative::TwoSided, Continuity::Uncorrected, 6.5, 0.1328125, None),
        // stats.wilcoxon(HALF_X, HALF_Y, zero_method='wilcox', method='exact', alternative='less',
        // correction=False)
        (HALF_X, HALF_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::Less, Continuity::Uncorrected, 29.5, 0.9609375, None),
        // stats.wilcoxon(HALF_X, HALF_Y, zero_method='wilcox', method='exact',
        // alternative='greater', correction=False)
        (HALF_X, HALF_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::Greater, Continuity::Uncorrected, 29.5, 0.07421875, None),
        // stats.wilcoxon(ZEROS_X, ZEROS_Y, zero_method='wilcox', method='auto',
        // alternative='two-sided', correction=False)
        (ZEROS_X, ZEROS_Y, ZeroMethod::Wilcox, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 0.0, 1.0, None),
        // stats.wilcoxon(ZEROS_X, ZEROS_Y, zero_method='pratt', method='auto',
        // alternative='two-sided', correction=False)
        (ZEROS_X, ZEROS_Y, ZeroMethod::Pratt, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 0.0, 1.0, None),
        // stats.wilcoxon(ZEROS_X, ZEROS_Y, zero_method='zsplit', method='auto',
        // alternative='two-sided', correction=False)
        (ZEROS_X, ZEROS_Y, ZeroMethod::Zsplit, PMethod::Auto, Alternative::TwoSided, Continuity::Uncorrected, 7.5, 1.0, None),
        // stats.wilcoxon(ZEROS_X, ZEROS_Y, zero_method='wilcox', method='exact',
        // alternative='two-sided', correction=False)
        (ZEROS_X, ZEROS_Y, ZeroMethod::Wilcox, PMethod::Exact, Alternative::TwoSided, Continuity::Uncorrected, 0.0, 1.0, None),
    ];

    #[test]
    fn every_option_agrees_with_scipy_to_1e_9() {
        for (i, &(x, y, zero_method, method, alternative, continuity, statistic, p, z)) in
            SCIPY.iter().enumerate()
        {
            let config = WilcoxonConfig {
                zero_method,
                method,
                alternative,
                continuity,
            };
            let got = wilcoxon(x, y, &config).unwrap();
            let case = format!("case {i}: {config:?}: got {got:?}");
            assert!(
                (got.statistic - statistic).abs() < TOL,
                "statistic, {case}, want {statistic}"
            );
            assert!((got.p - p).abs() < TOL, "p, {case}, want {p}");
            // SciPy reports -|z| for two-sided tests.
            match (z, got.z, alternative) {
                (Some(want), Some(z), Alternative::TwoSided) => {
                    assert!((z.abs() - want.abs()).abs() < TOL, "z, {case}")
                }
                (Some(want), Some(z), _) => assert!((z - want).abs() < TOL, "z, {case}"),
                (None, _, _) => {}
                (Some(_), None, _) => panic!("no z, {case}"),
            }
        }
    }

    #[test]
    fn auto_picks_scipys_method_from_sample_size_ties_and_zeros() {
        let auto = WilcoxonConfig::default();
        assert_eq!(
            wilcoxon(UNTIED_X, UNTIED_Y, &auto).unwrap().p_method,
            PUsed::Exact
        );
        assert_eq!(
            wilcoxon(LIKERT10_X, LIKERT10_Y, &auto).unwrap().p_method,
            PUsed::Permutation
        );
        assert_eq!(
            wilcoxon(LIKERT15_X, LIKERT15_Y, &auto).unwrap().p_method,
            PUsed::Approx
        );
        let d: Vec<f64> = (1..=51).map(f64::from).collect();
        assert_eq!(
            signed_rank(&d, &auto).unwrap().p_method,
            PUsed::Approx,
            "more than 50 pairs"
        );
    }

    #[test]
    fn all_zero_differences_leave_the_normal_approximation_undefined() {
        // stats.wilcoxon(np.zeros(5), method='asymptotic') -> (statistic=0.0, pvalue=nan)
        let config = WilcoxonConfig {
            method: PMethod::Approx,
            ..Default::default()
        };
        let got = wilcoxon(ZEROS_X, ZEROS_Y, &config).unwrap();
        assert_eq!(got.statistic, 0.0);
        assert!(got.p.is_nan());
    }

    #[test]
    fn an_empty_rank_sum_is_positive_zero() {
        let got = signed_rank(&[1.0, 2.0, 3.0], &WilcoxonConfig::default()).unwrap();
        assert!(
            got.r_minus == 0.0
                && got.r_minus.is_sign_positive()
                && got.statistic.is_sign_positive()
        );
    }

    #[test]
    fn zero_rules_count_and_rank_zeros_as_documented() {
        // LIKERT10: d = [1, 0, 2, 0, 2, -1, 1, 2, 2, -1], two zeros.
        let run = |zero_method| {
            wilcoxon(
                LIKERT10_X,
                LIKERT10_Y,
                &WilcoxonConfig {
                    zero_method,
                    ..Default::default()
                },
            )
            .unwrap()
        };
        let wilcox = run(ZeroMethod::Wilcox);
        assert_eq!((wilcox.pairs, wilcox.zeros, wilcox.n), (10, 2, 8));
        // |d| ranks without zeros: the four 1s share 2.5, the four 2s share 6.5.
        assert_eq!(
            (wilcox.r_plus, wilcox.r_minus),
            (2.0 * 2.5 + 4.0 * 6.5, 2.0 * 2.5)
        );
        let pratt = run(ZeroMethod::Pratt);
        // With zeros ranked 1.5: 1s share 4.5, 2s share 8.5; zero ranks go nowhere.
        assert_eq!(
            (pratt.n, pratt.r_plus, pratt.r_minus),
            (10, 2.0 * 4.5 + 4.0 * 8.5, 2.0 * 4.5)
        );
        let zsplit = run(ZeroMethod::Zsplit);
        assert_eq!(
            (zsplit.r_plus, zsplit.r_minus),
            (pratt.r_plus + 1.5, pratt.r_minus + 1.5)
        );
    }

    #[test]
    fn rank_biserial_matches_pingouin() {
        // pg.wilcoxon(PINGOUIN_X, PINGOUIN_Y)['RBC'] -> -0.37878787878787884 (pingouin 0.7.0)
        // pg.wilcoxon(LIKERT15_X, LIKERT15_Y)['RBC'] -> 0.8717948717948718
        // pg.wilcoxon(LIKERT10_X, LIKERT10_Y)['RBC'] -> 0.7222222222222223
        for (x, y, want) in [
            (PINGOUIN_X, PINGOUIN_Y, -0.37878787878787884),
            (LIKERT15_X, LIKERT15_Y, 0.8717948717948718),
            (LIKERT10_X, LIKERT10_Y, 0.7222222222222223),
        ] {
            for zero_method in [ZeroMethod::Wilcox, ZeroMethod::Pratt, ZeroMethod::Zsplit] {
                let config = WilcoxonConfig {
                    zero_method,
                    ..Default::default()
                };
                let got = wilcoxon(x, y, &config).unwrap().rank_biserial;
                assert!((got - want).abs() < TOL, "{zero_method:?}: {got} vs {want}");
            }
        }
        assert!(
            rank_biserial(&[0.0, 0.0]).is_nan(),
            "no non-zero difference, no direction"
        );
    }

    #[test]
    fn the_exact_null_distribution_counts_subsets() {
        // n = 3: subsets of {1,2,3} by sum 0..6 are 1,1,1,2,1,1,1 of 8.
        let pmf = signed_rank_pmf(3);
        assert_eq!(pmf, [1.0, 1.0, 1.0, 2.0, 1.0, 1.0, 1.0].map(|c| c / 8.0));
        let total: f64 = signed_rank_pmf(30).iter().sum();
        assert!((total - 1.0).abs() < 1e-12);
    }

    #[test]
    fn unpaired_or_non_finite_samples_are_refused() {
        let config = WilcoxonConfig::default();
        assert!(matches!(
            wilcoxon(&[1.0, 2.0], &[1.0], &config),
            Err(Error::Unpaired { x: 2, y: 1 })
        ));
        assert!(matches!(
            signed_rank(&[1.0, f64::NAN], &config),
            Err(Error::NonFinite { .. })
        ));
    }
}
