//! An audit of a run against the served gate, from outside the watchdog: what the client heard
//! ([`Heard`]), judged on a clock known to be right (the recording's origin in `gazegate demo`
//! and `gazegate bench live`), against what the loop did with the box term each tick.
//!
//! Its headline, [`EvidenceAudit::stale_box_s`], is the time the box term (alpha_b > 0) was in
//! force while the newest evidence the client had heard was older than the watchdog's bound by
//! that clock (or when nothing had been heard at all). It must be 0; a client that dated
//! decisions by their arrival, or a clock map that took a backlog for offset, shows here. The
//! tick and the message it read may race by one tick, so it is exact to a tick.

use gazegate_report::stats::Tail;
use serde::Serialize;

use super::clock::{ClockMap, GlassesClock};
use crate::fsm::GateView;
use crate::gate::GateLevel;

/// One decision or keep-alive the client heard and published.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Heard {
    /// Arrival, controller clock, seconds.
    pub arrival_s: f64,
    /// Capture time of the frame it is about, glasses' clock (NaN: a keep-alive without one).
    pub capture_s: f64,
    /// Its level.
    pub level: GateLevel,
    /// A decision (false: a keep-alive restating the last one).
    pub decision: bool,
    /// Frames the session had dropped, as the last decision said.
    pub frames_dropped: u64,
    /// The decision's time on the server, arrival to answer, seconds (0 for a keep-alive).
    pub server_s: f64,
    /// The evidence time the client published, controller clock (what the watchdog judged).
    pub dated_s: f64,
}

/// One tick as the audit reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AuditTick {
    /// Controller clock, seconds.
    pub t_s: f64,
    /// The box term's weight in force.
    pub alpha_b: f64,
    /// What the FSM saw of the gate.
    pub gate: GateView,
}

/// What the audit found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvidenceAudit {
    /// Decisions heard.
    pub decisions: usize,
    /// Frames the session dropped, as the last decision heard said.
    pub frames_dropped: u64,
    /// Decision age at arrival (arrival - capture on the true clock); `None` without decisions.
    pub age_at_arrival: Option<Tail>,
    /// Seconds the box term was in force on evidence older than the bound (must be 0).
    pub stale_box_s: f64,
    /// Seconds, from the first decision on, the FSM saw no usable gate (posture-only
    /// assistance, EC2's): a late stream shows here instead.
    pub posture_only_s: f64,
    /// The most the client's dates ran ahead of the true capture times (what it took for
    /// younger than it was), seconds; `None` without decisions.
    pub dated_ahead_max_s: Option<f64>,
    /// What the clock estimated from the stream ([`GlassesClock::Estimated`]) would have made of
    /// the same decisions: its final offset less the true one, seconds (the fastest decision's
    /// two transits: ages it would undercount by); `None` without decisions.
    pub estimate_error_s: Option<f64>,
}

/// Audit `ticks` (in time order, `dt_s` apart) against what was `heard`, with `offset_s` the
/// true `controller - glasses` clock offset and `max_age_s` the watchdog's bound.
pub fn audit_evidence(
    ticks: &[AuditTick],
    heard: &[Heard],
    offset_s: f64,
    max_age_s: f64,
    dt_s: f64,
) -> EvidenceAudit {
    let decisions: Vec<&Heard> = heard.iter().filter(|h| h.decision).collect();
    let first_decision = decisions.first().map_or(f64::INFINITY, |d| d.arrival_s);
    let truth = |h: &Heard| h.capture_s + offset_s;
    let (mut stale_box_s, mut posture_only_s) = (0.0, 0.0);
    let mut newest: Option<&Heard> = None;
    let mut next = heard.iter().peekable();
    for tick in ticks {
        while let Some(h) = next.next_if(|h| h.arrival_s <= tick.t_s) {
            newest = Some(h);
        }
        let fresh = newest.is_some_and(|h| tick.t_s - truth(h) <= max_age_s);
        if tick.alpha_b > 0.0 && !fresh {
            stale_box_s += dt_s;
        }
        if tick.gate == GateView::Unavailable && tick.t_s >= first_decision {
            posture_only_s += dt_s;
        }
    }
    let mut estimate = ClockMap::new(GlassesClock::default());
    for d in &decisions {
        estimate.observe(d.capture_s, d.arrival_s, d.server_s);
    }
    let last = decisions.last().map(|d| (d.capture_s, d.arrival_s));
    EvidenceAudit {
        estimate_error_s: last.and_then(|(c, at)| Some(estimate.local_time(c, at)? - c - offset_s)),
        decisions: decisions.len(),
        frames_dropped: decisions.last().map_or(0, |d| d.frames_dropped),
        age_at_arrival: Tail::of(decisions.iter().map(|d| d.arrival_s - truth(d)).collect()),
        stale_box_s,
        posture_only_s,
        dated_ahead_max_s: decisions
            .iter()
            .map(|d| d.dated_s - truth(d))
            .reduce(f64::max),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn heard(arrival_s: f64, capture_s: f64, dated_s: f64) -> Heard {
        Heard {
            arrival_s,
            capture_s,
            level: GateLevel::On,
            decision: true,
            frames_dropped: 0,
            server_s: 0.04,
            dated_s,
        }
    }

    /// Ticks of 10 ms over [0, 2) with the box term on over [on, off).
    fn ticks(on: f64, off: f64, gate: GateView) -> Vec<AuditTick> {
        (0..200)
            .map(|k| {
                let t_s = f64::from(k) * 0.01;
                AuditTick {
                    t_s,
                    alpha_b: if t_s >= on && t_s < off { 1.0 } else { 0.0 },
                    gate,
                }
            })
            .collect()
    }

    #[test]
    fn fresh_decisions_hold_the_box_term_and_a_late_stream_shows_as_stale() {
        // Frames every 40 ms, answered 50 ms later: the box term on over [0.5, 1.5) is fresh.
        let prompt: Vec<Heard> = (0..50)
            .map(|k| {
                let c = f64::from(k) * 0.04;
                heard(c + 0.05, c, c)
            })
            .collect();
        let a = audit_evidence(&ticks(0.5, 1.5, GateView::On), &prompt, 0.0, 0.3, 0.01);
        assert_eq!(a.stale_box_s, 0.0);
        assert_eq!(a.decisions, 50);
        let ages = a.age_at_arrival.unwrap();
        assert!((ages.p50_s - 0.05).abs() < 1e-9 && (ages.max_s - 0.05).abs() < 1e-9);
        assert!(a.dated_ahead_max_s.unwrap().abs() < 1e-12);
        // The stream estimate: 50 ms from capture to arrival, 40 of them on the server (give or
        // take its 50 ppm drift allowance).
        let error = a.estimate_error_s.unwrap();
        assert!((error - 0.01).abs() < 1e-5, "{error}");
        // The same decisions 1.5 s behind, dated by arrival (the old client): the box term ran
        // on stale evidence the whole time it was on, and the dates ran 1.5 s ahead.
        let behind: Vec<Heard> = prompt
            .iter()
            .map(|h| heard(h.arrival_s + 1.5, h.capture_s, h.arrival_s + 1.5))
            .collect();
        let a = audit_evidence(&ticks(0.5, 1.5, GateView::On), &behind, 0.0, 0.3, 0.01);
        assert!((a.stale_box_s - 1.0).abs() < 1e-9, "{}", a.stale_box_s);
        assert!((a.dated_ahead_max_s.unwrap() - 1.55).abs() < 1e-9);
        assert!((a.age_at_arrival.unwrap().p50_s - 1.55).abs() < 1e-9);
    }

    #[test]
    fn a_box_term_with_nothing_heard_is_stale_and_posture_only_time_counts_from_the_first_decision()
    {
        let a = audit_evidence(&ticks(0.0, 0.1, GateView::Unavailable), &[], 0.0, 0.3, 0.01);
        assert!((a.stale_box_s - 0.1).abs() < 1e-9);
        assert_eq!((a.decisions, a.posture_only_s), (0, 0.0));
        let one = [heard(1.0, 0.9, 0.9)];
        let a = audit_evidence(
            &ticks(2.0, 2.0, GateView::Unavailable),
            &one,
            0.0,
            0.3,
            0.01,
        );
        assert!(
            (a.posture_only_s - 1.0).abs() < 1e-9,
            "{}",
            a.posture_only_s
        );
    }
}
