//! Latest frame wins: the order in which a session's frames take their turn at the detector and
//! the gate, and which of them are dropped because the session can no longer answer them in
//! time (issue 35).
//!
//! Every frame a session accepts draws a [`Ticket`] as it arrives, on whichever route it came
//! (HTTP, WebSocket, gRPC), so a session's frames take their turns in arrival order, one at a
//! time. Under [`FramePolicy::Latest`] (the default) a frame whose turn comes after a newer
//! frame has arrived is dropped ([`DropReason::Overtaken`]): when inference is slower than the
//! frame rate the session works on the newest frame instead of a queue that grows for the whole
//! recording. A frame is also dropped when it would start inference older than
//! `max_frame_age_ms` ([`DropReason::TooOld`]), its age counted from its capture on the glasses'
//! clock mapped onto the server's by [`OffsetEstimate`]. Under [`FramePolicy::EveryFrame`]
//! (offline analysis) every frame waits its turn. The gate's dwell windows count the frames it
//! evaluated, so with drops a window spans more time.
//!
//! A ticket given up before its turn (a client that hung up) is skipped, so it never holds the
//! session up.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use gazegate_api::clock::OffsetEstimate;
pub use gazegate_api::json::FramePolicy;
use tokio::sync::watch;

/// A stream's frames (WebSocket, `StreamFrames`) running or waiting for their answer at once, at
/// most: each waits for its turn in the session, where all but the newest are dropped, so more
/// would only hold images. A stream with this many is not read until one is answered.
pub const STREAM_IN_FLIGHT: usize = 8;

/// Why a frame was dropped unanswered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DropReason {
    /// A newer frame of the session arrived before this one's turn came.
    Overtaken,
    /// It was `age_ms` old when inference would have started, over `max_ms`.
    TooOld {
        /// Its age then, milliseconds since capture.
        age_ms: f64,
        /// `max_frame_age_ms`.
        max_ms: f64,
    },
}

impl DropReason {
    /// The `/metrics` label: `overtaken` or `too_old`.
    pub fn label(self) -> &'static str {
        match self {
            DropReason::Overtaken => "overtaken",
            DropReason::TooOld { .. } => "too_old",
        }
    }
}

impl std::fmt::Display for DropReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DropReason::Overtaken => {
                write!(
                    f,
                    "a newer frame of the session arrived before its turn came"
                )
            }
            DropReason::TooOld { age_ms, max_ms } => write!(
                f,
                "it was {age_ms:.0} ms old when inference would start, over max_frame_age_ms = {max_ms}"
            ),
        }
    }
}

/// Whose turn it is, and the tickets given up before theirs.
#[derive(Debug, Default)]
struct Turns {
    drawn: u64,
    abandoned: BTreeSet<u64>,
}

/// One session's frame order, drops and view of the glasses' clock.
#[derive(Debug)]
pub struct Pacing {
    policy: FramePolicy,
    turns: Mutex<Turns>,
    /// The number of the ticket whose turn it is.
    current: watch::Sender<u64>,
    /// Frames evaluated or dropped: the next one's `frame_index`.
    taken: AtomicU64,
    dropped: AtomicU64,
    clock: Mutex<OffsetEstimate>,
    origin: Instant,
}

impl Pacing {
    /// A session's pacing under `policy`.
    pub fn new(policy: FramePolicy) -> Arc<Self> {
        Arc::new(Self {
            policy,
            turns: Mutex::default(),
            current: watch::Sender::new(0),
            taken: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            clock: Mutex::default(),
            origin: Instant::now(),
        })
    }

    /// The policy.
    pub fn policy(&self) -> FramePolicy {
        self.policy
    }

    /// Frames dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Acquire)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Turns> {
        self.turns.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A frame captured at `capture_s` (glasses' clock) arrived at `now`: its ticket.
    pub fn arrive(self: &Arc<Self>, capture_s: f64, now: Instant) -> Ticket {
        let local_s = now.saturating_duration_since(self.origin).as_secs_f64();
        let age = {
            let mut clock = self.clock.lock().unwrap_or_else(|p| p.into_inner());
            clock.observe(capture_s, local_s);
            clock.age_at(capture_s, local_s).unwrap_or(0.0)
        };
        let number = {
            let mut turns = self.lock();
            turns.drawn += 1;
            turns.drawn - 1
        };
        Ticket {
            pacing: Arc::clone(self),
            number,
            captured_at: now
                .checked_sub(Duration::from_secs_f64(age.clamp(0.0, 1e9)))
                .unwrap_or(now),
        }
    }

    /// Ticket `number` is done (run, dropped or given up): pass the turn on, past any ticket
    /// given up before its turn.
    fn finish(&self, number: u64) {
        let mut turns = self.lock();
        let current = *self.current.borrow();
        if number != current {
            turns.abandoned.insert(number);
            return;
        }
        let mut next = current + 1;
        while turns.abandoned.remove(&next) {
            next += 1;
        }
        self.current.send_replace(next);
    }
}

/// A frame's place in its session's order; dropping it passes the turn on.
#[derive(Debug)]
pub struct Ticket {
    pacing: Arc<Pacing>,
    number: u64,
    captured_at: Instant,
}

impl Ticket {
    /// When the frame was captured, on the server's clock (estimated at its arrival).
    pub fn captured_at(&self) -> Instant {
        self.captured_at
    }

    /// Wait for this frame's turn: its `frame_index`, or why it is dropped (a newer frame came
    /// meanwhile, under [`FramePolicy::Latest`]). Hold the ticket while the frame runs.
    pub async fn turn(&self) -> Result<u64, DropReason> {
        let mut current = self.pacing.current.subscribe();
        // The turn cannot pass this ticket while it lives, so the wait ends at its turn.
        let _ = current.wait_for(|&c| c >= self.number).await;
        let overtaken = self.pacing.lock().drawn > self.number + 1;
        if self.pacing.policy == FramePolicy::Latest && overtaken {
            return Err(DropReason::Overtaken);
        }
        Ok(self.place())
    }

    /// The frame's `frame_index` during its turn: the session's frames evaluated or dropped
    /// before it.
    pub fn place(&self) -> u64 {
        self.pacing.taken.load(Ordering::Acquire)
    }

    /// The latest instant inference may start under `max_age` (none under
    /// [`FramePolicy::EveryFrame`] or without a bound).
    pub fn start_by(&self, max_age: Option<Duration>) -> Option<StartBy> {
        match self.pacing.policy {
            FramePolicy::Latest => max_age.map(|max_age| StartBy {
                by: self.captured_at + max_age,
                max_age,
            }),
            FramePolicy::EveryFrame => None,
        }
    }

    /// The frame was evaluated (`dropped` false) or dropped, during its turn.
    pub fn taken(&self, dropped: bool) {
        self.pacing.taken.fetch_add(1, Ordering::AcqRel);
        if dropped {
            self.pacing.dropped.fetch_add(1, Ordering::AcqRel);
        }
    }
}

impl Drop for Ticket {
    fn drop(&mut self) {
        self.pacing.finish(self.number);
    }
}

/// When a frame must start inference at the latest: its capture plus `max_frame_age_ms`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartBy {
    /// The instant, on the server's clock.
    pub by: Instant,
    /// The bound it comes from.
    pub max_age: Duration,
}

impl StartBy {
    /// Why a frame starting at `now` is dropped, if it is too old.
    pub fn check(&self, now: Instant) -> Option<DropReason> {
        (now > self.by).then(|| DropReason::TooOld {
            age_ms: (self.max_age + (now - self.by)).as_secs_f64() * 1e3,
            max_ms: self.max_age.as_secs_f64() * 1e3,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rt() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
    }

    #[test]
    fn turns_follow_arrival_and_an_overtaken_frame_is_dropped() {
        rt().block_on(async {
            let p = Pacing::new(FramePolicy::Latest);
            let now = Instant::now();
            let a = p.arrive(0.0, now);
            assert_eq!(a.turn().await, Ok(0), "alone: its turn at once");
            let b = p.arrive(0.04, now);
            let c = p.arrive(0.08, now);
            a.taken(false);
            drop(a);
            assert_eq!(
                b.turn().await,
                Err(DropReason::Overtaken),
                "c came meanwhile"
            );
            b.taken(true);
            drop(b);
            assert_eq!(c.turn().await, Ok(2), "the newest runs, at its place");
            assert_eq!(p.dropped(), 1);
        });
    }

    #[test]
    fn every_frame_waits_its_turn_and_a_ticket_given_up_holds_nothing_up() {
        rt().block_on(async {
            let p = Pacing::new(FramePolicy::EveryFrame);
            let now = Instant::now();
            let a = p.arrive(0.0, now);
            let b = p.arrive(0.04, now);
            let c = p.arrive(0.08, now);
            drop(b); // its client hung up before its turn
            let waiting = tokio::spawn(async move { c.turn().await.map(|i| (i, c)) });
            tokio::task::yield_now().await;
            assert!(!waiting.is_finished(), "c waits for a");
            assert_eq!(a.turn().await, Ok(0));
            a.taken(false);
            drop(a);
            let (index, _c) = tokio::time::timeout(Duration::from_secs(5), waiting)
                .await
                .expect("c's turn came")
                .unwrap()
                .unwrap();
            assert_eq!((index, p.dropped()), (1, 0), "nothing dropped");
        });
    }

    #[test]
    fn a_frame_is_too_old_when_it_starts_past_its_capture_plus_the_bound() {
        let p = Pacing::new(FramePolicy::Latest);
        let t0 = Instant::now();
        let max = Some(Duration::from_millis(100));
        // The first frame sets the clock; the next arrives 300 ms later than its capture says.
        let first = p.arrive(10.0, t0).start_by(max).unwrap();
        assert_eq!(first.by, t0 + Duration::from_millis(100));
        assert_eq!(first.check(t0), None);
        let late = p.arrive(10.04, t0 + Duration::from_millis(340));
        let by = late.start_by(max).unwrap();
        let want = t0 + Duration::from_millis(140);
        // Give or take the clock's 50 ppm drift allowance over the 340 ms.
        assert!(
            by.by.max(want) - by.by.min(want) < Duration::from_micros(50),
            "captured 40 ms in"
        );
        match by.check(t0 + Duration::from_millis(340)) {
            Some(DropReason::TooOld { age_ms, max_ms }) => {
                assert!((age_ms - 300.0).abs() < 0.1 && max_ms == 100.0, "{age_ms}")
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(p.arrive(10.08, t0).start_by(None), None, "no bound");
        let offline = Pacing::new(FramePolicy::EveryFrame).arrive(0.0, t0);
        assert_eq!(offline.start_by(max), None, "offline frames have no bound");
    }
}
