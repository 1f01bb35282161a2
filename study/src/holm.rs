//! Holm's step-down correction for multiple comparisons (Holm 1979).
//!
//! ```text
//! sort p ascending: p_(1) ≤ … ≤ p_(m);   p̃_(i) = min(1, max_{j ≤ i} (m − j + 1) · p_(j))
//! ```
//! then back to the input order. NaN p-values are left out of m and stay NaN (pingouin's `holm`).

/// Holm-adjusted p-values, in the order of `p`.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..p.len()).filter(|&i| !p[i].is_nan()).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let m = order.len();
    let mut adjusted = vec![f64::NAN; p.len()];
    let mut running = 0.0f64;
    for (j, &i) in order.iter().enumerate() {
        running = running.max((m - j) as f64 * p[i]);
        adjusted[i] = running.min(1.0);
    }
    adjusted
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adjusted_p_values_agree_with_statsmodels() {
        // from statsmodels.stats.multitest import multipletests (statsmodels 0.15.0):
        // multipletests([0.5, 0.003, 0.32, 0.054, 0.0003], method='holm')[1] -> [0.64, 0.012, 0.64,
        // 0.162, 0.0014999999999999998] multipletests([0.01, 0.04, 0.03, 0.005, 0.04, 0.2, 0.9],
        // method='holm')[1] -> [0.06, 0.16, 0.15, 0.035, 0.16, 0.4, 0.9] multipletests([0.3],
        // method='holm')[1] -> [0.3]
        let cases: [(&[f64], &[f64]); 3] = [
            (
                &[0.5, 0.003, 0.32, 0.054, 0.0003],
                &[0.64, 0.012, 0.64, 0.162, 0.0014999999999999998],
            ),
            (
                &[0.01, 0.04, 0.03, 0.005, 0.04, 0.2, 0.9],
                &[0.06, 0.16, 0.15, 0.035, 0.16, 0.4, 0.9],
            ),
            (&[0.3], &[0.3]),
        ];
        for (p, want) in cases {
            let got = holm(p);
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-12, "{got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn nan_p_values_stay_nan_and_do_not_count() {
        let got = holm(&[0.01, f64::NAN, 0.04]);
        assert_eq!(got[0], 0.02);
        assert!(got[1].is_nan());
        assert_eq!(got[2], 0.04);
    }
}
