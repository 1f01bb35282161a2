//! The seam between the gaze-gate service and the control loop.
//!
//! A [`GateSource`] answers, at any tick, "what is the latest gate decision, how old is its
//! evidence (the frame it was made from), and is the link up?" ([`GateSample`]). The
//! [`GateWatchdog`] turns that into what the FSM sees ([`GateView`]): the decision while its
//! evidence is younger than `safety.gate_max_age_s` (SPEC section 6: the age of the last
//! decision, not of the link), otherwise `Unavailable`, which means posture-only assistance (the
//! paper's EC2) and no box term.
//!
//! Implementations:
//! - [`ScriptedGate`]: decisions from a timeline (the simulator's synthetic gaze/gate timing),
//!   with optional outages for tests.
//! - [`NoVision`]: no gate at all (EC2).
//! - [`SharedGate`] + [`GatePublisher`]: a thread-safe slot. A network client (the gRPC
//!   `SubscribeDecisions` stream, [`crate::GateClient`]) owns the publisher on its own thread
//!   or task and calls [`GatePublisher::connected`] when a stream starts (link up, no decision
//!   yet), [`GatePublisher::decision`] for every decision and for every keep-alive that
//!   restates the last one with its age, and [`GatePublisher::link_down`] when the stream ends
//!   or errors. A dropped stream is "link down" at once and forgets its decision, so a
//!   reconnect cannot revive it; frames that stop while the stream stays open go stale
//!   `gate_max_age_s` after the last one, however many keep-alives arrive. The loop reads the
//!   slot without blocking.
//!
//! Times are seconds on the controller's clock: a network client dates a decision by the
//! capture of its frame on the glasses' clock, mapped onto the controller's ([`GlassesClock`]:
//! estimated from the stream, or a shared clock), never by its arrival, and a keep-alive's
//! restated decision by the same capture. With the wall clock, give the client a copy of the
//! loop's [`crate::MonotonicClock`] (it is `Copy` and shares its origin).
//! [`audit_evidence`] checks a run from outside: how long the box term ran on evidence older
//! than the bound (it must be none).

pub(crate) mod audit;
pub(crate) mod client;
pub(crate) mod clock;

use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use crate::fsm::GateView;

pub use audit::{AuditTick, EvidenceAudit, Heard, audit_evidence};
pub use clock::GlassesClock;

/// A gate decision's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum GateLevel {
    /// The user holds a box.
    On,
    /// The user does not hold a box.
    Off,
}

/// Whether the connection to the gate service is up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum LinkState {
    /// Connected (frames may still stop: see [`GateDecision::at_s`]).
    Up,
    /// Disconnected, never connected, or no vision in this condition.
    Down,
}

/// One decision and the time of its evidence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GateDecision {
    /// The decision.
    pub level: GateLevel,
    /// When the gate made it (from its last frame), on the controller clock: what the
    /// watchdog judges.
    pub at_s: f64,
}

/// What a [`GateSource`] knows at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GateSample {
    /// Link state.
    pub link: LinkState,
    /// The latest decision of the current link, if any.
    pub latest: Option<GateDecision>,
}

impl GateSample {
    /// No link, no decision.
    pub const DOWN: Self = Self {
        link: LinkState::Down,
        latest: None,
    };
}

/// Where the control loop gets gate decisions from.
pub trait GateSource {
    /// The state of the gate at `now_s`. Called once per tick: must not block or allocate.
    fn sample(&mut self, now_s: f64) -> GateSample;
}

/// No vision (EC2): the link is always down.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoVision;

impl GateSource for NoVision {
    fn sample(&mut self, _now_s: f64) -> GateSample {
        GateSample::DOWN
    }
}

/// How a scripted link fails.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Outage {
    /// From `at_s` the link stays up but nothing more arrives.
    Silent {
        /// Start of the outage.
        at_s: f64,
    },
    /// From `at_s` the link is down.
    Dropped {
        /// Start of the outage.
        at_s: f64,
    },
}

/// A gate that is on during given intervals (already including the gate's latency), with
/// decisions refreshed every `period_s` (the service's frame rate).
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptedGate {
    on_intervals: Vec<(f64, f64)>,
    period_s: f64,
    outage: Option<Outage>,
}

impl ScriptedGate {
    /// On during each `[start, end)` interval, refreshed every `period_s`.
    pub fn new(on_intervals: Vec<(f64, f64)>, period_s: f64) -> Self {
        Self {
            on_intervals,
            period_s,
            outage: None,
        }
    }

    /// The same gate, failing from some time on.
    pub fn with_outage(mut self, outage: Outage) -> Self {
        self.outage = Some(outage);
        self
    }

    fn level_at(&self, t: f64) -> GateLevel {
        if self.on_intervals.iter().any(|&(a, b)| t >= a && t < b) {
            GateLevel::On
        } else {
            GateLevel::Off
        }
    }
}

impl GateSource for ScriptedGate {
    fn sample(&mut self, now_s: f64) -> GateSample {
        let (link, frames_until) = match self.outage {
            Some(Outage::Dropped { at_s }) if now_s >= at_s => {
                return GateSample {
                    link: LinkState::Down,
                    ..self.sample(at_s - 1e-9)
                };
            }
            Some(Outage::Silent { at_s }) if now_s >= at_s => (LinkState::Up, at_s - 1e-9),
            _ => (LinkState::Up, now_s),
        };
        if frames_until < 0.0 {
            return GateSample { link, latest: None };
        }
        // The latest decision is the one of the last frame at or before `frames_until`.
        let at_s = (frames_until / self.period_s).floor() * self.period_s;
        GateSample {
            link,
            latest: Some(GateDecision {
                level: self.level_at(at_s),
                at_s,
            }),
        }
    }
}

/// The writing end of a [`SharedGate`], for a network client on another thread.
#[derive(Debug, Clone)]
pub struct GatePublisher {
    slot: Arc<Mutex<GateSample>>,
}

impl GatePublisher {
    fn with(&self, f: impl FnOnce(&mut GateSample)) {
        // A poisoned slot still holds plain data; keep publishing.
        let mut guard = self.slot.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut guard);
    }

    /// A stream started: the link is up, with no decision until this stream brings one.
    pub fn connected(&self) {
        self.with(|s| {
            *s = GateSample {
                link: LinkState::Up,
                latest: None,
            }
        });
    }

    /// The session's latest decision, made at `at_s` (its evidence time): the link is up. A
    /// keep-alive that restates an older one passes its older time, never the arrival.
    pub fn decision(&self, level: GateLevel, at_s: f64) {
        self.with(|s| {
            *s = GateSample {
                link: LinkState::Up,
                latest: Some(GateDecision { level, at_s }),
            };
        });
    }

    /// The stream ended or failed: link down, and its decision is forgotten, so that a
    /// reconnect starts from what the new stream says.
    pub fn link_down(&self) {
        self.with(|s| *s = GateSample::DOWN);
    }
}

/// The reading end: a [`GateSource`] over a slot written by a [`GatePublisher`].
#[derive(Debug, Clone)]
pub struct SharedGate {
    slot: Arc<Mutex<GateSample>>,
    last: GateSample,
}

impl SharedGate {
    /// A new slot (link down) and its publisher.
    pub fn new() -> (GatePublisher, SharedGate) {
        let slot = Arc::new(Mutex::new(GateSample::DOWN));
        (
            GatePublisher {
                slot: Arc::clone(&slot),
            },
            SharedGate {
                slot,
                last: GateSample::DOWN,
            },
        )
    }
}

impl GateSource for SharedGate {
    fn sample(&mut self, _now_s: f64) -> GateSample {
        // Never block the control loop on the publisher: if it holds the lock right now, the
        // previous sample is at most one tick old.
        match self.slot.try_lock() {
            Ok(guard) => self.last = *guard,
            Err(std::sync::TryLockError::Poisoned(p)) => self.last = *p.into_inner(),
            Err(std::sync::TryLockError::WouldBlock) => {}
        }
        self.last
    }
}

/// Turns a [`GateSample`] into a [`GateView`]: stale evidence or a down link means
/// `Unavailable`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateWatchdog {
    max_age_s: f64,
}

impl GateWatchdog {
    /// Decisions whose evidence is older than `max_age_s` are stale.
    pub fn new(max_age_s: f64) -> Self {
        Self { max_age_s }
    }

    /// The view at `now_s`: only the decision's own time counts, never the link's traffic.
    pub fn view(&self, sample: &GateSample, now_s: f64) -> GateView {
        match (sample.link, sample.latest) {
            (LinkState::Up, Some(d)) if now_s - d.at_s <= self.max_age_s => match d.level {
                GateLevel::On => GateView::On,
                GateLevel::Off => GateView::Off,
            },
            _ => GateView::Unavailable,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_at(at_s: f64) -> GateSample {
        GateSample {
            link: LinkState::Up,
            latest: Some(GateDecision {
                level: GateLevel::On,
                at_s,
            }),
        }
    }

    #[test]
    fn the_watchdog_passes_fresh_decisions_and_drops_stale_or_down_ones() {
        // Binary fractions, so "exactly max_age old" is exact in floating point.
        let w = GateWatchdog::new(0.25);
        let on = on_at(1.0);
        assert_eq!(w.view(&on, 1.125), GateView::On);
        assert_eq!(
            w.view(&on, 1.25),
            GateView::On,
            "exactly max_age old is still fresh"
        );
        assert_eq!(w.view(&on, 1.26), GateView::Unavailable, "stale");
        assert_eq!(
            w.view(
                &GateSample {
                    link: LinkState::Down,
                    ..on
                },
                1.0
            ),
            GateView::Unavailable,
            "down"
        );
        assert_eq!(w.view(&GateSample::DOWN, 0.0), GateView::Unavailable);
    }

    #[test]
    fn a_reconnect_does_not_revive_a_stale_on() {
        let (publisher, mut gate) = SharedGate::new();
        let w = GateWatchdog::new(0.3);
        publisher.decision(GateLevel::On, 1.0);
        publisher.link_down();
        publisher.connected();
        let s = gate.sample(1.1);
        assert_eq!(s.link, LinkState::Up);
        assert_eq!(s.latest, None, "the old stream's decision is forgotten");
        assert_eq!(w.view(&s, 1.1), GateView::Unavailable);
        // The new stream's first keep-alive restates that On, 4 s old: still stale.
        publisher.decision(GateLevel::On, 5.0 - 4.0);
        assert_eq!(w.view(&gate.sample(5.0), 5.0), GateView::Unavailable);
        // A fresh frame's decision counts again.
        publisher.decision(GateLevel::On, 5.1);
        assert_eq!(w.view(&gate.sample(5.2), 5.2), GateView::On);
    }

    #[test]
    fn a_scripted_gate_follows_its_intervals_and_fails_as_told() {
        let mut g = ScriptedGate::new(vec![(1.0, 2.0)], 0.04);
        let w = GateWatchdog::new(0.3);
        assert_eq!(w.view(&g.sample(0.5), 0.5), GateView::Off);
        assert_eq!(w.view(&g.sample(1.5), 1.5), GateView::On);
        assert_eq!(w.view(&g.sample(2.5), 2.5), GateView::Off);
        let mut silent = g.clone().with_outage(Outage::Silent { at_s: 1.2 });
        assert_eq!(w.view(&silent.sample(1.4), 1.4), GateView::On);
        assert_eq!(w.view(&silent.sample(1.6), 1.6), GateView::Unavailable);
        let mut dropped = g.with_outage(Outage::Dropped { at_s: 1.2 });
        assert_eq!(dropped.sample(1.21).link, LinkState::Down);
    }

    #[test]
    fn a_shared_gate_sees_what_another_thread_publishes_and_a_dropped_stream() {
        let (publisher, mut gate) = SharedGate::new();
        let w = GateWatchdog::new(0.3);
        assert_eq!(w.view(&gate.sample(0.0), 0.0), GateView::Unavailable);
        let p = publisher.clone();
        std::thread::spawn(move || p.decision(GateLevel::On, 1.0))
            .join()
            .unwrap();
        let s = gate.sample(1.1);
        assert_eq!(s.latest.map(|d| d.level), Some(GateLevel::On));
        assert_eq!(w.view(&s, 1.1), GateView::On);
        std::thread::spawn(move || publisher.link_down())
            .join()
            .unwrap();
        assert_eq!(
            w.view(&gate.sample(1.1), 1.1),
            GateView::Unavailable,
            "link down wins over a fresh decision"
        );
    }
}
