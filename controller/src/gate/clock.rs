//! The glasses' clock on the controller's: a decision is about a frame captured at
//! `timestamp_s` on the glasses' clock, and the watchdog judges its age from that capture
//! (SPEC section 6), so the client maps the capture onto the control loop's clock.
//!
//! Two ways ([`GlassesClock`]):
//! - [`GlassesClock::Estimated`] (the default): from the decision stream itself. A decision
//!   reaches the controller `transit in + time on the server + transit out` after its capture;
//!   the server reports its time (`latency_ms`, arrival to answer), so each decision gives the
//!   sample `arrival - latency - capture` = offset + the two transits, and the offset is the
//!   smallest sample seen ([`gazegate_api::clock::OffsetEstimate`], with its drift allowance).
//!   Ages are then short by the fastest decision's two transits (sub-millisecond on loopback)
//!   and a backlog anywhere on the way (the glasses' uploads, the service, the link) shows as
//!   age. The estimate lives as long as the session does: a new session starts it afresh.
//! - [`GlassesClock::Shared`]: the two clocks agree up to a known offset (`controller =
//!   glasses + offset_s`): glasses and controller disciplined by one time server, or
//!   `gazegate demo`, whose recording and control loop share the recording's origin (offset
//!   0). Exact, and a slow start cannot bias it.

use gazegate_api::clock::{DEFAULT_DRIFT_PPM, OffsetEstimate};
use serde::{Deserialize, Serialize};

/// How the controller maps the glasses' clock onto its own.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum GlassesClock {
    /// The offset estimated from the decisions (the smallest arrival less server time less
    /// capture); the estimate may rise `drift_ppm` parts per million of the time since its
    /// sample (default 50), for glasses whose clock runs slow.
    Estimated {
        /// Drift allowance, parts per million.
        drift_ppm: f64,
    },
    /// `controller time = capture time + offset_s`, known in advance.
    Shared {
        /// The offset, seconds.
        offset_s: f64,
    },
}

impl Default for GlassesClock {
    fn default() -> Self {
        Self::Estimated {
            drift_ppm: DEFAULT_DRIFT_PPM,
        }
    }
}

/// A [`GlassesClock`] at work: the client's running map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ClockMap {
    how: GlassesClock,
    estimate: OffsetEstimate,
}

impl ClockMap {
    pub(crate) fn new(how: GlassesClock) -> Self {
        let drift = match how {
            GlassesClock::Estimated { drift_ppm } => drift_ppm,
            GlassesClock::Shared { .. } => 0.0,
        };
        Self {
            how,
            estimate: OffsetEstimate::new(drift),
        }
    }

    /// A decision about a frame captured at `capture_s` (glasses) arrived at `arrival_s`
    /// (controller) after `server_s` on the server.
    pub(crate) fn observe(&mut self, capture_s: f64, arrival_s: f64, server_s: f64) {
        let server_s = if server_s.is_finite() {
            server_s.max(0.0)
        } else {
            0.0
        };
        self.estimate.observe(capture_s, arrival_s - server_s);
    }

    /// `capture_s` on the controller's clock, as known at `now_s`; `None` before the estimate
    /// has a sample (or for a non-finite capture time).
    pub(crate) fn local_time(&self, capture_s: f64, now_s: f64) -> Option<f64> {
        let t = match self.how {
            GlassesClock::Shared { offset_s } => Some(capture_s + offset_s),
            GlassesClock::Estimated { .. } => self.estimate.local_time(capture_s, now_s),
        };
        t.filter(|t| t.is_finite())
    }

    /// Forget the estimate (the client follows a new session, perhaps other glasses).
    pub(crate) fn restart(&mut self) {
        *self = Self::new(self.how);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_takes_out_the_server_time_and_keeps_the_fastest_transit() {
        // Glasses clock = controller clock - 50 s. Decisions spend 20-60 ms on the server and
        // 1-4 ms in transit; then one is 0.8 s late (a backlog before the server).
        let mut m = ClockMap::new(GlassesClock::Estimated { drift_ppm: 0.0 });
        assert_eq!(m.local_time(1.0, 51.0), None, "nothing heard yet");
        for (capture, server, transit) in
            [(1.0, 0.02, 0.004), (1.04, 0.06, 0.001), (1.08, 0.03, 0.002)]
        {
            m.observe(capture, capture + 50.0 + server + transit, server);
        }
        let at = m.local_time(1.08, 51.2).unwrap();
        assert!((at - (51.08 + 0.001)).abs() < 1e-9, "{at}");
        m.observe(1.12, 1.12 + 50.0 + 0.8 + 0.03, 0.03);
        let late = m.local_time(1.12, 51.95).unwrap();
        assert!(
            (51.95 - late - 0.829).abs() < 1e-9,
            "the late one reads 0.83 s old: {late}"
        );
        m.restart();
        assert_eq!(
            m.local_time(1.12, 52.0),
            None,
            "a new session starts afresh"
        );
    }

    #[test]
    fn a_shared_clock_is_exact_from_the_start() {
        let mut m = ClockMap::new(GlassesClock::Shared { offset_s: 0.0 });
        assert_eq!(m.local_time(3.5, 0.0), Some(3.5));
        m.observe(3.5, 9.0, 0.0); // a late decision does not move it
        assert_eq!(m.local_time(3.5, 9.0), Some(3.5));
        assert_eq!(m.local_time(f64::NAN, 9.0), None);
        let json = serde_json::to_string(&GlassesClock::default()).unwrap();
        assert_eq!(json, r#"{"estimated":{"drift_ppm":50.0}}"#);
    }
}
