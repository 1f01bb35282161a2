//! Descriptive statistics of one item in one condition, as in the paper's table: mean ± SD
//! [min–max].

use serde::Serialize;

/// Mean, sample standard deviation and range of a set of scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Descriptive {
    /// Number of scores.
    pub n: usize,
    /// Arithmetic mean.
    pub mean: f64,
    /// Sample standard deviation (ddof = 1, NaN for a single score), like `numpy.std(ddof=1)`.
    pub sd: f64,
    /// Smallest score.
    pub min: f64,
    /// Largest score.
    pub max: f64,
}

impl Descriptive {
    /// Describe `scores` (at least one, all finite).
    pub fn of(scores: &[f64]) -> Self {
        let n = scores.len();
        let mean = scores.iter().sum::<f64>() / n as f64;
        let ss: f64 = scores.iter().map(|s| (s - mean).powi(2)).sum();
        let sd = if n > 1 {
            (ss / (n - 1) as f64).sqrt()
        } else {
            f64::NAN
        };
        let min = scores.iter().copied().fold(f64::INFINITY, f64::min);
        let max = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Self {
            n,
            mean,
            sd,
            min,
            max,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_sample_sd_and_range_match_numpy() {
        // x = [3,3,4,2,3,3,4,4,2,2,4,3,1,3,4]; np.mean(x), np.std(x, ddof=1) -> 3.0
        // 0.9258200997725514
        let x = [
            3.0, 3.0, 4.0, 2.0, 3.0, 3.0, 4.0, 4.0, 2.0, 2.0, 4.0, 3.0, 1.0, 3.0, 4.0,
        ];
        let d = Descriptive::of(&x);
        assert_eq!((d.n, d.min, d.max), (15, 1.0, 4.0));
        assert!((d.mean - 3.0).abs() < 1e-12);
        assert!((d.sd - 0.9258200997725514).abs() < 1e-12);
    }

    #[test]
    fn one_score_has_no_sample_sd() {
        assert!(Descriptive::of(&[2.0]).sd.is_nan());
    }
}
