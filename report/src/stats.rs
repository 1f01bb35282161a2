//! Order statistics shared by the benchmarks and the controller's calibration.

/// Median of unsorted samples (the mean of the middle two for an even count; NaN when empty).
pub fn median(samples: &[f64]) -> f64 {
    let mut v = samples.to_vec();
    v.sort_by(f64::total_cmp);
    percentile(&v, 0.5)
}

/// The `q`-quantile (`0 <= q <= 1`) of sorted samples, interpolating linearly between the two
/// nearest ranks (NumPy's default, so q = 0.5 is the median); NaN when empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The median, 99th percentile and largest of a set of seconds (a latency's or an age's tail).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Tail {
    /// Median.
    pub p50_s: f64,
    /// 99th percentile.
    pub p99_s: f64,
    /// Largest.
    pub max_s: f64,
}

impl Tail {
    /// The tail of `seconds` (any order); `None` when empty.
    pub fn of(mut seconds: Vec<f64>) -> Option<Self> {
        seconds.sort_by(f64::total_cmp);
        (!seconds.is_empty()).then(|| Self {
            p50_s: percentile(&seconds, 0.5),
            p99_s: percentile(&seconds, 0.99),
            max_s: percentile(&seconds, 1.0),
        })
    }
}

#[cfg(test)]
mod tail_tests {
    use super::*;

    #[test]
    fn a_tail_is_the_median_the_99th_percentile_and_the_largest() {
        assert_eq!(Tail::of(vec![]), None);
        let t = Tail::of((1..=101).rev().map(f64::from).collect()).unwrap();
        assert_eq!((t.p50_s, t.p99_s, t.max_s), (51.0, 100.0, 101.0));
    }
}
