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
