//! The glasses' clock seen from another machine: frames carry their capture time on the
//! glasses' clock (`Frame.timestamp_s`), and both ends of the protocol judge a frame's age from
//! it. The service (its bound on a frame's age when inference starts) and the controller (its
//! watchdog) each map that clock onto their own with an [`OffsetEstimate`].
//!
//! Messages only go one way, so the offset is estimated as the smallest `local arrival -
//! capture` seen (the message that came fastest; the filter NTP and one-way delay measurement
//! use): delays only ever add to a sample, so the smallest is the nearest to the true offset,
//! and the ages it gives undercount by that fastest message's transit only. A queue that builds
//! up behind the glasses makes the samples grow, never the estimate, so its frames read old.
//! The estimate may rise by `drift_ppm` (default 50 ppm, a crystal clock's tolerance) per
//! second since its sample, so a glasses clock that runs slower than ours does not read ever
//! older; a sudden constant extra delay is thereby taken for offset only at that rate (0.1 s
//! in about 33 minutes). A glasses clock that jumps backwards makes every frame read old
//! (the safe side) until the stream starts over in a new session.

/// An estimate of `local - remote` for one remote clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetEstimate {
    drift_per_s: f64,
    /// The best sample and the local time it was taken.
    best: Option<(f64, f64)>,
}

impl Default for OffsetEstimate {
    fn default() -> Self {
        Self::new(DEFAULT_DRIFT_PPM)
    }
}

/// How fast the estimate may rise on its own, parts per million: 50, the tolerance of the
/// crystal clocks of glasses and PCs.
pub const DEFAULT_DRIFT_PPM: f64 = 50.0;

impl OffsetEstimate {
    /// No sample yet; the estimate may rise `drift_ppm` parts per million of the time since its
    /// sample (negative or non-finite counts as 0).
    pub fn new(drift_ppm: f64) -> Self {
        let drift = if drift_ppm.is_finite() {
            drift_ppm.max(0.0)
        } else {
            0.0
        };
        Self {
            drift_per_s: drift * 1e-6,
            best: None,
        }
    }

    /// A message captured at `remote_s` (remote clock) reached us at `local_s` (local clock).
    /// Non-finite times are ignored.
    pub fn observe(&mut self, remote_s: f64, local_s: f64) {
        let sample = local_s - remote_s;
        if !sample.is_finite() {
            return;
        }
        if self.offset_at(local_s).is_none_or(|now| sample <= now) {
            self.best = Some((sample, local_s));
        }
    }

    /// The estimated `local - remote` at local time `local_s`; `None` before the first sample.
    pub fn offset_at(&self, local_s: f64) -> Option<f64> {
        self.best
            .map(|(sample, at)| sample + self.drift_per_s * (local_s - at).max(0.0))
    }

    /// `remote_s` on the local clock, as estimated at `local_s`.
    pub fn local_time(&self, remote_s: f64, local_s: f64) -> Option<f64> {
        self.offset_at(local_s).map(|o| remote_s + o)
    }

    /// The age at local time `local_s` of something captured at `remote_s`.
    pub fn age_at(&self, remote_s: f64, local_s: f64) -> Option<f64> {
        self.local_time(remote_s, local_s).map(|t| local_s - t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fastest_message_sets_the_offset_and_a_growing_queue_reads_old() {
        // Remote clock = local - 100; transits of 30, 10, 50 ms, then a queue adding 0.2 s per
        // frame.
        let mut e = OffsetEstimate::new(0.0);
        assert_eq!(e.offset_at(0.0), None);
        for (capture, transit) in [(0.0, 0.03), (0.04, 0.01), (0.08, 0.05)] {
            e.observe(capture, capture + 100.0 + transit);
        }
        assert!((e.offset_at(101.0).unwrap() - 100.01).abs() < 1e-9);
        for k in 1..=5 {
            let capture = 0.08 + 0.04 * f64::from(k);
            let arrival = capture + 100.0 + 0.2 * f64::from(k);
            e.observe(capture, arrival);
            let age = e.age_at(capture, arrival).unwrap();
            assert!(
                (age - (0.2 * f64::from(k) - 0.01)).abs() < 1e-9,
                "frame {k}: {age}"
            );
        }
    }

    #[test]
    fn the_estimate_rises_only_at_the_drift_allowance() {
        let mut e = OffsetEstimate::new(50.0);
        e.observe(0.0, 5.0);
        // 1000 s later a sample 1 s larger: the estimate has risen by 50 ms only.
        e.observe(1000.0, 1006.0);
        assert!((e.offset_at(1005.0).unwrap() - 5.05).abs() < 1e-9);
        // A smaller sample wins at once.
        e.observe(1001.0, 1005.5);
        assert!((e.offset_at(1000.0).unwrap() - 4.5).abs() < 1e-9);
        let mut bad = OffsetEstimate::new(f64::NAN);
        bad.observe(f64::NAN, 1.0);
        bad.observe(0.0, f64::INFINITY);
        assert_eq!(bad.offset_at(1.0), None, "non-finite samples are ignored");
    }
}
