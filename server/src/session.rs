//! Gate sessions: one per wearer, each with its gate, gaze buffer and decision broadcast.
//!
//! The table is bounded ([`SessionLimits::max_sessions`]) and sessions idle for longer than
//! [`SessionLimits::idle_s`] are expired by [`Sessions::expire`] (the server calls it
//! periodically), like Triton's `max_sequence_idle_microseconds`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tokio::sync::broadcast;

use crate::error::{Error, Result};
use crate::gate::{Detection, Edge, Gate, GateConfig, GateLevel, GateStep, GazeStatus};
use crate::pacing::{FramePolicy, Pacing};
use crate::sync::GazeBuffer;

/// Session-table limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SessionLimits {
    /// Live sessions at most. Default 64.
    pub max_sessions: usize,
    /// Idle time after which a session is removed, seconds. Default 120.
    pub idle_s: f64,
    /// `SubscribeDecisions` streams per session at most (the controller needs one, a logger
    /// or a dashboard another). Default 8.
    pub max_subscribers: usize,
    /// Gaze samples per request at most (a 200 Hz tracker sends 10,000 in 50 s). Default 10000.
    pub max_gaze_per_request: usize,
    /// The frame policy of sessions that do not ask for one. Default `latest` (live glasses);
    /// `every_frame` for a service that only analyses recordings offline.
    pub frame_policy: FramePolicy,
    /// How far a frame's or gaze sample's time may lie from the session's clock, seconds: at
    /// most this much before the newest time the session accepted, or after it plus the time
    /// since it came (a recording played faster than real time steps by a frame at a time).
    /// Further is refused (`timestamp_out_of_window`): one sample at t = 1e300 would push
    /// every real one out of the gaze buffer. A whole gaze batch is judged against the clock
    /// as it was before the batch. Default 60 (a 200 Hz tracker's 10,000-sample batch spans
    /// 50 s). 0.001..=86400.
    pub max_clock_jump_s: f64,
    /// How old a session's evidence (the capture of its last decision's frame) may be for a
    /// read of its gate (`GET`, `GetSession`, keep-alives) to state its level, seconds; older,
    /// the gate reads `stale`, never on. Default 1 (the controller's own bound,
    /// `gate_max_age_s`, is 0.3 s). 0.001..=3600.
    pub stale_after_s: f64,
}

impl Default for SessionLimits {
    fn default() -> Self {
        Self {
            max_sessions: 64,
            idle_s: 120.0,
            max_subscribers: 8,
            max_gaze_per_request: 10_000,
            frame_policy: FramePolicy::Latest,
            max_clock_jump_s: 60.0,
            stale_after_s: 1.0,
        }
    }
}

/// A session's view of the glasses' clock: the newest time it accepted and when.
#[derive(Debug, Clone, Copy)]
struct Newest {
    t_s: f64,
    at: Instant,
}

/// One frame's decision, as broadcast to subscribers and answered to the sender.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameOutcome {
    /// Session id.
    pub session_id: String,
    /// 0-based place among the session's frames evaluated or dropped.
    pub frame_index: u64,
    /// Capture time on the glasses' clock, seconds.
    pub timestamp_s: f64,
    /// Detections.
    pub detections: Vec<Detection>,
    /// The gate step.
    pub step: GateStep,
    /// What became of the gaze.
    pub gaze_status: GazeStatus,
    /// Gaze used, frame pixels.
    pub gaze_px: Option<(f64, f64)>,
    /// Arrival to answer, milliseconds.
    pub latency_ms: f64,
    /// Frames of the session dropped so far.
    pub frames_dropped: u64,
    /// From the frame's capture to this decision, seconds (the server's estimate).
    pub evidence_age_s: f64,
}

/// The mutable part of a session (behind an async lock: a session's frames pass the gate one at
/// a time, in arrival order).
#[derive(Debug)]
pub struct SessionState {
    /// The gate.
    pub gate: Gate,
    /// Buffered gaze.
    pub gaze: GazeBuffer,
}

/// A session's last decision as its keep-alives restate it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Restated {
    /// The level.
    pub level: GateLevel,
    /// The capture time of its frame, glasses' clock.
    pub capture_s: f64,
    /// Time since that capture, on the server's estimate of the glasses' clock.
    pub age: Duration,
}

impl Restated {
    /// Whether the evidence is older than `stale_after`: then no level may be read from it.
    pub fn is_stale(&self, stale_after: Duration) -> bool {
        self.age > stale_after
    }
}

/// The level of a session's last decision and when its frame was captured: what the decision
/// subscriptions' keep-alives restate, so a subscriber judges the age of the evidence rather
/// than of the link. Shared apart from the session, which a subscription must not keep alive.
#[derive(Debug, Default)]
pub struct LastDecision(Mutex<Option<(GateLevel, f64, Instant)>>);

impl LastDecision {
    fn record(&self, level: GateLevel, capture_s: f64, captured_at: Instant) {
        *self.0.lock().unwrap_or_else(|p| p.into_inner()) = Some((level, capture_s, captured_at));
    }

    /// The last decision restated at `now`; `None` before the first decision.
    pub fn at(&self, now: Instant) -> Option<Restated> {
        let last = *self.0.lock().unwrap_or_else(|p| p.into_inner());
        last.map(|(level, capture_s, captured_at)| Restated {
            level,
            capture_s,
            age: now.saturating_duration_since(captured_at),
        })
    }
}

/// A live session.
#[derive(Debug)]
pub struct Session {
    /// Id.
    pub id: String,
    /// Created at.
    pub created: Instant,
    /// Gate and gaze.
    pub state: tokio::sync::Mutex<SessionState>,
    /// The order of its frames, and which are dropped.
    pub pacing: Arc<Pacing>,
    last_used: Mutex<Instant>,
    decisions: broadcast::Sender<Arc<FrameOutcome>>,
    last_decision: Arc<LastDecision>,
    /// Held while counting and adding a subscriber, so concurrent subscribers cannot pass the cap.
    subscribing: Mutex<()>,
    /// The newest frame or gaze time accepted (none before the first).
    clock: Mutex<Option<Newest>>,
    /// `sessions.max_clock_jump_s`.
    max_clock_jump_s: f64,
    /// `sessions.stale_after_s`.
    pub stale_after: Duration,
}

/// The furthest from 0 a frame or gaze time may be, s (some 317 years): Unix time in seconds
/// (Pupil Labs) and time since a recording's start (Tobii) fit; 1e300 does not.
pub const MAX_TIMESTAMP_S: f64 = 1e10;

impl Session {
    /// Mark as used now.
    pub fn touch(&self) {
        *self.last_used.lock().unwrap_or_else(|p| p.into_inner()) = Instant::now();
    }

    fn idle_for(&self, now: Instant) -> Duration {
        now.saturating_duration_since(*self.last_used.lock().unwrap_or_else(|p| p.into_inner()))
    }

    /// Admit times `first..=last` (a frame's, or a gaze batch's span) arriving at `now` if they
    /// lie within the clock window, and move the clock on to `last`; the first times a session
    /// sees set its clock. `what` names the field in the error.
    pub fn clock_admits(
        &self,
        what: &'static str,
        first: f64,
        last: f64,
        now: Instant,
    ) -> Result<()> {
        if let Some(t) = [first, last]
            .into_iter()
            .find(|t| t.abs() > MAX_TIMESTAMP_S)
        {
            return Err(Error::TimestampOutOfRange {
                what,
                t,
                max: MAX_TIMESTAMP_S,
            });
        }
        let mut clock = self.clock.lock().unwrap_or_else(|p| p.into_inner());
        let window = self.max_clock_jump_s;
        if let Some(newest) = *clock {
            let since = now.saturating_duration_since(newest.at).as_secs_f64();
            let (low, high) = (newest.t_s - window, newest.t_s + since + window);
            if let Some(t) = [first, last]
                .into_iter()
                .find(|t| !(low..=high).contains(t))
            {
                return Err(Error::TimestampOutOfWindow {
                    what,
                    t,
                    low,
                    high,
                    newest: newest.t_s,
                    window,
                });
            }
            if last <= newest.t_s {
                return Ok(());
            }
        } else if last - first > window {
            // A first batch spanning more than the window: judge it from its first time.
            return Err(Error::TimestampOutOfWindow {
                what,
                t: last,
                low: first - window,
                high: first + window,
                newest: first,
                window,
            });
        }
        *clock = Some(Newest { t_s: last, at: now });
        Ok(())
    }

    /// Subscribe to this session's decisions (ends when the session is removed), unless it
    /// already has `max` subscribers. A subscriber counts until its receiver is dropped.
    pub fn subscribe(&self, max: usize) -> Result<broadcast::Receiver<Arc<FrameOutcome>>> {
        let _one_at_a_time = self.subscribing.lock().unwrap_or_else(|p| p.into_inner());
        if self.decisions.receiver_count() >= max {
            return Err(Error::TooManySubscribers {
                session: self.id.clone(),
                max,
            });
        }
        Ok(self.decisions.subscribe())
    }

    /// The record of the last decision, for keep-alives (holding it keeps nothing else alive).
    pub fn last_decision(&self) -> Arc<LastDecision> {
        Arc::clone(&self.last_decision)
    }

    /// Publish a decision about a frame captured at `captured_at` (server clock) to
    /// subscribers (none listening is fine). It is recorded first, so a keep-alive never
    /// restates an older decision than one already sent.
    pub fn publish(&self, outcome: Arc<FrameOutcome>, captured_at: Instant) {
        self.last_decision
            .record(outcome.step.level, outcome.timestamp_s, captured_at);
        let _ = self.decisions.send(outcome);
    }
}

/// A snapshot of a session for `GET`.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionSnapshot {
    /// Id.
    pub id: String,
    /// Effective parameters.
    pub config: GateConfig,
    /// Its frame policy.
    pub policy: FramePolicy,
    /// Gate level etc.
    pub level: crate::gate::GateLevel,
    /// Frames the gate evaluated.
    pub frames: u64,
    /// Frames dropped unanswered.
    pub frames_dropped: u64,
    /// Rising, falling edges.
    pub edges: (u64, u64),
    /// r_on, r_off.
    pub ratios: (f64, f64),
    /// The last decision's evidence now (none before the first decision).
    pub evidence: Option<Restated>,
    /// Whether that evidence is older than `sessions.stale_after_s`: the gate reads stale.
    pub stale: bool,
}

impl SessionSnapshot {
    /// Snapshot of `session`, whose state `s` is locked, read now.
    pub fn of(session: &Session, s: &SessionState) -> Self {
        let evidence = session.last_decision.at(Instant::now());
        Self {
            evidence,
            stale: evidence.is_some_and(|e| e.is_stale(session.stale_after)),
            id: session.id.clone(),
            config: s.gate.config().clone(),
            policy: session.pacing.policy(),
            level: s.gate.level(),
            frames: s.gate.frames(),
            frames_dropped: session.pacing.dropped(),
            edges: s.gate.edges(),
            ratios: s.gate.ratios(),
        }
    }
}

/// The session table.
#[derive(Debug)]
pub struct Sessions {
    table: Mutex<HashMap<String, Arc<Session>>>,
    limits: SessionLimits,
    /// What every id starts with: the replica's name and `-`, or nothing.
    prefix: String,
}

impl Sessions {
    /// An empty table.
    pub fn new(limits: SessionLimits) -> Self {
        Self::of_replica(limits, None)
    }

    /// A table whose ids start with `replica` and a `-` (`a-3f9c...`), so that a balancer in
    /// front of several services routes each session to the replica that holds it.
    pub fn of_replica(limits: SessionLimits, replica: Option<&str>) -> Self {
        Self {
            table: Mutex::new(HashMap::new()),
            limits,
            prefix: replica.map_or_else(String::new, |r| format!("{r}-")),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<Session>>> {
        self.table.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Live sessions.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Create a session with `config` (validated) and frame `policy`.
    pub fn create(&self, config: GateConfig, policy: FramePolicy) -> Result<Arc<Session>> {
        let gate = Gate::new(config)?;
        let mut table = self.lock();
        if table.len() >= self.limits.max_sessions {
            return Err(Error::TooManySessions {
                max: self.limits.max_sessions,
            });
        }
        // 128 random bits from the OS-seeded CSPRNG: an id is a capability, so it must not be
        // guessable from another (no counter). A collision is as likely as guessing one.
        let id = loop {
            let id = format!("{}{:032x}", self.prefix, rand::random::<u128>());
            if !table.contains_key(&id) {
                break id;
            }
        };
        let (decisions, _) = broadcast::channel(64);
        let session = Arc::new(Session {
            id: id.clone(),
            created: Instant::now(),
            state: tokio::sync::Mutex::new(SessionState {
                gate,
                gaze: GazeBuffer::default(),
            }),
            pacing: Pacing::new(policy),
            last_used: Mutex::new(Instant::now()),
            decisions,
            last_decision: Arc::default(),
            subscribing: Mutex::new(()),
            clock: Mutex::new(None),
            max_clock_jump_s: self.limits.max_clock_jump_s,
            stale_after: Duration::from_secs_f64(self.limits.stale_after_s),
        });
        table.insert(id, Arc::clone(&session));
        Ok(session)
    }

    /// Look a session up. Reading does not mark it used (only accepted frames do, through
    /// [`Session::touch`]): polling a session must not keep it from expiring.
    pub fn get(&self, id: &str) -> Result<Arc<Session>> {
        self.lock()
            .get(id)
            .cloned()
            .ok_or_else(|| Error::UnknownSession(id.to_string()))
    }

    /// Remove a session (its subscribers' streams end).
    pub fn remove(&self, id: &str) -> Result<()> {
        self.lock()
            .remove(id)
            .map(|_| ())
            .ok_or_else(|| Error::UnknownSession(id.to_string()))
    }

    /// Remove sessions idle longer than the limit; returns how many.
    pub fn expire(&self, now: Instant) -> usize {
        let idle = Duration::from_secs_f64(self.limits.idle_s);
        let mut table = self.lock();
        let before = table.len();
        table.retain(|_, s| s.idle_for(now) <= idle);
        before - table.len()
    }

    /// Remove every session.
    pub fn clear(&self) {
        self.lock().clear();
    }
}

/// Count an edge in the metrics.
pub(crate) fn edge_label(edge: Edge) -> &'static str {
    match edge {
        Edge::Rising => "rising",
        Edge::Falling => "falling",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A session of the default gate and frame policy.
    fn latest(s: &Sessions) -> Result<Arc<Session>> {
        s.create(GateConfig::default(), FramePolicy::Latest)
    }

    #[test]
    fn the_table_is_bounded_and_ids_are_unique() {
        let s = Sessions::new(SessionLimits {
            max_sessions: 2,
            idle_s: 60.0,
            ..Default::default()
        });
        let a = latest(&s).unwrap();
        let b = latest(&s).unwrap();
        assert_ne!(a.id, b.id);
        assert!(matches!(latest(&s), Err(Error::TooManySessions { max: 2 })));
        s.remove(&a.id).unwrap();
        assert!(latest(&s).is_ok(), "room again after a delete");
        assert!(matches!(s.get("nope"), Err(Error::UnknownSession(_))));
        assert!(matches!(s.remove(&a.id), Err(Error::UnknownSession(_))));
    }

    #[test]
    fn idle_sessions_expire_and_used_ones_stay() {
        let s = Sessions::new(SessionLimits {
            max_sessions: 8,
            idle_s: 10.0,
            ..Default::default()
        });
        let a = latest(&s).unwrap();
        let b = latest(&s).unwrap();
        let later = Instant::now() + Duration::from_secs(11);
        *b.last_used.lock().unwrap() = later; // b was used just now, at `later`
        assert_eq!(s.expire(later), 1);
        assert!(s.get(&a.id).is_err(), "a expired");
        assert!(s.get(&b.id).is_ok());
    }

    #[test]
    fn reading_a_session_does_not_extend_its_life_and_ids_are_128_random_bits() {
        let s = Sessions::new(SessionLimits {
            max_sessions: 8,
            idle_s: 10.0,
            ..Default::default()
        });
        let a = latest(&s).unwrap();
        let b = latest(&s).unwrap();
        let later = Instant::now() + Duration::from_secs(11);
        for _ in 0..3 {
            s.get(&a.id).unwrap(); // a GET, a subscription, a stream opened without frames
        }
        *b.last_used.lock().unwrap() = later; // b was fed a frame at `later`
        assert_eq!(s.expire(later), 1);
        assert!(s.get(&a.id).is_err(), "only read, so a expired");
        for id in [&a.id, &b.id] {
            assert!(
                id.len() == 32 && id.chars().all(|c| c.is_ascii_hexdigit()),
                "{id}"
            );
        }
        // No shared prefix or counter: ids of consecutive sessions differ in about half their bits.
        let bits = |id: &str| u128::from_str_radix(id, 16).unwrap();
        let differing = (bits(&a.id) ^ bits(&b.id)).count_ones();
        assert!(
            (24..=104).contains(&differing),
            "{} and {} differ in {differing} bits",
            a.id,
            b.id
        );
    }

    #[test]
    fn a_replica_names_its_sessions() {
        let s = Sessions::of_replica(SessionLimits::default(), Some("b2"));
        let id = latest(&s).unwrap().id.clone();
        let (replica, rest) = id.split_once('-').unwrap();
        assert_eq!((replica, rest.len()), ("b2", 32), "{id}");
        assert!(s.get(&id).is_ok());
    }

    #[test]
    fn an_invalid_config_creates_nothing() {
        let s = Sessions::new(SessionLimits::default());
        assert!(
            s.create(
                GateConfig {
                    n_on: 0,
                    ..GateConfig::default()
                },
                FramePolicy::Latest
            )
            .is_err()
        );
        assert!(s.is_empty());
    }

    #[test]
    fn the_last_decision_is_recorded_with_its_level_and_ages() {
        let s = Sessions::new(SessionLimits::default());
        let a = latest(&s).unwrap();
        let last = a.last_decision();
        assert_eq!(last.at(Instant::now()), None, "no frame yet");
        let mut state = a.state.try_lock().unwrap();
        let step = state.gate.step(crate::gate::Hits::NONE);
        drop(state);
        let outcome = FrameOutcome {
            session_id: a.id.clone(),
            frame_index: 0,
            timestamp_s: 0.0,
            detections: vec![],
            step: GateStep {
                level: GateLevel::On,
                ..step
            },
            gaze_status: GazeStatus::Missing,
            gaze_px: None,
            latency_ms: 0.0,
            frames_dropped: 0,
            evidence_age_s: 0.0,
        };
        // Captured half a second before it was published.
        let captured_at = Instant::now() - Duration::from_millis(500);
        a.publish(
            Arc::new(FrameOutcome {
                timestamp_s: 7.5,
                ..outcome
            }),
            captured_at,
        );
        let r = last.at(captured_at + Duration::from_secs(3)).unwrap();
        assert_eq!((r.level, r.capture_s), (GateLevel::On, 7.5));
        assert_eq!(r.age, Duration::from_secs(3), "counted from the capture");
    }

    #[test]
    fn a_removed_session_ends_its_subscriptions() {
        let s = Sessions::new(SessionLimits::default());
        let a = latest(&s).unwrap();
        let mut rx = a.subscribe(1).unwrap();
        s.remove(&a.id).unwrap();
        drop(a);
        assert!(matches!(
            rx.try_recv(),
            Err(broadcast::error::TryRecvError::Closed)
        ));
    }

    #[test]
    fn subscribers_are_capped_per_session_and_a_dropped_one_frees_its_place() {
        let s = Sessions::new(SessionLimits::default());
        let a = latest(&s).unwrap();
        let held: Vec<_> = (0..3).map(|_| a.subscribe(3).unwrap()).collect();
        let e = a.subscribe(3).unwrap_err();
        assert!(
            matches!(&e, Error::TooManySubscribers { max: 3, .. }),
            "{e}"
        );
        assert!(e.to_string().contains(&a.id), "{e}");
        drop(held.into_iter().next());
        assert!(
            a.subscribe(3).is_ok(),
            "room again once a subscriber is gone"
        );
    }
}
