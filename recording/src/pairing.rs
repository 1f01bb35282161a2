//! The frame / gaze pairing rule, shared by the service (`gazegate_server::sync`) and by
//! `dataset extract`: a frame takes the gaze sample nearest to it in time, if one lies within the
//! tolerance; of two equally near, the earlier.

/// The index of the sample nearest to `t_s` within `tolerance_s`, among `len` samples whose
/// times (`time_at(i)`, non-decreasing in `i`) are searched by bisection.
pub fn nearest_index(
    len: usize,
    time_at: impl Fn(usize) -> f64,
    t_s: f64,
    tolerance_s: f64,
) -> Option<usize> {
    // The first sample at or after t_s.
    let (mut lo, mut hi) = (0, len);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if time_at(mid) < t_s {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    let best = match (lo.checked_sub(1), (lo < len).then_some(lo)) {
        (Some(b), Some(a)) => {
            if t_s - time_at(b) <= time_at(a) - t_s {
                b
            } else {
                a
            }
        }
        (Some(i), None) | (None, Some(i)) => i,
        (None, None) => return None,
    };
    ((time_at(best) - t_s).abs() <= tolerance_s).then_some(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nearest_within_the_tolerance_wins_and_a_tie_goes_to_the_earlier() {
        let times = [0.0, 0.02, 0.04, 0.06];
        let at = |t: f64, tol: f64| nearest_index(times.len(), |i| times[i], t, tol);
        assert_eq!(at(0.029, 0.02), Some(1));
        assert_eq!(at(0.031, 0.02), Some(2));
        assert_eq!(at(0.03, 0.02), Some(1), "a tie goes to the earlier sample");
        assert_eq!(at(0.09, 0.02), None, "beyond the tolerance");
        assert_eq!(at(-0.01, 0.02), Some(0));
        assert_eq!(nearest_index(0, |_| 0.0, 0.0, 1.0), None);
    }
}
