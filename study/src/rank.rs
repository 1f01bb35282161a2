//! Mid-ranks (average ranks for ties), the ranking every test here uses.

/// Ranks of `values` (1-based, ties get the mean of the ranks they span) and the size of every tie
/// group, in ascending order of value. Matches `scipy.stats.rankdata(method="average")`.
///
/// Values are ordered with `f64::total_cmp`; callers pass finite numbers (the answers are checked
/// on reading).
pub(crate) fn midranks(values: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut ranks = vec![0.0; values.len()];
    let mut ties = Vec::new();
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && values[order[end]] == values[order[start]] {
            end += 1;
        }
        // Positions start..end hold ranks start+1 ..= end; their mean is (start + 1 + end) / 2.
        let rank = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = rank;
        }
        ties.push(end - start);
        start = end;
    }
    (ranks, ties)
}

/// `Σ (t³ − t)` over tie groups: the tie term of the Friedman and Wilcoxon variances.
pub(crate) fn tie_term(ties: &[usize]) -> f64 {
    ties.iter().map(|&t| (t * t * t - t) as f64).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ties_share_the_mean_of_their_ranks() {
        // scipy.stats.rankdata([3, 1, 4, 1, 5, 9, 2, 6, 5]) -> [4, 1.5, 5, 1.5, 6.5, 9, 3, 8, 6.5]
        let (ranks, ties) = midranks(&[3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0, 5.0]);
        assert_eq!(ranks, [4.0, 1.5, 5.0, 1.5, 6.5, 9.0, 3.0, 8.0, 6.5]);
        assert_eq!(ties, [2, 1, 1, 1, 2, 1, 1]);
        assert_eq!(tie_term(&ties), 12.0);
    }

    #[test]
    fn an_empty_sample_has_no_ranks() {
        assert_eq!(midranks(&[]), (vec![], vec![]));
    }
}
