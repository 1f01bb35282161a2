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
        return Err(Error::Unpaired { x: x.len(), y: y.len() });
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
        kept.iter().zip(&ranks).filter(|(v, _)| keep(**v)).map(|(_, r)| r).sum()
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
            let flippable: Vec<f64> =
                kept.iter().zip(&ranks).filter(|(v, _)| **v != 0.0).map(|(_, r)| *r).collect();
            let offset = if config.zero_method == ZeroMethod::Zsplit { zero_ranks / 2.0 } else { 0.0 };
            (permutation_p(&flippable, r_plus - offset, config.alternative), None)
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
        if k < 0.0 { 0.0 } else { pmf.iter().take(k as usize + 1).sum() }
    };
    let sf = |k: f64| -> f64 {
        if k < 0.0 { 1.0 } else { pmf.iter().skip(k as usize).sum() }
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
    let doubled: Vec<usize> = flippable.iter().map(|r| (2.0 * r).round() as usize).collect();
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
    let less: f64 = pmf.iter().take(obs + 1).sum();
    let greater: f64 = pmf.iter().skip(obs).sum();
    let p = match alternative {
        Alternative::Less => less,
        Alternative::Greater => greater,
        Alternative::TwoSided => 2.0 * less.min(greater),
    };
    p.clamp(0.0, 1.0)
}
