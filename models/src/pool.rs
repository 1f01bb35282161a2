//! Keeping rayon's pool awake through a stretch of short parallel loops.
//!
//! Why: rayon parks an idle worker after about 33 rounds of `sched_yield` (tens of
//! microseconds), and on a virtual machine whose idle vCPU halts at once (`cpuidle haltpoll`
//! with `guest_halt_poll_ns=0`, as here) waking it again takes 30-50 µs (p50, `futex` wake to
//! run). A training step is hundreds of parallel loops with serial graph work between them, so on
//! 2 cores one of the two pool threads ran alone in 29 % of a 320 px epoch's 1 ms slots
//! (`perf`). OpenMP, which PyTorch runs on, spins before it sleeps (`OMP_WAIT_POLICY=active`
//! behaviour); [`KeepAwake`] gives our pool the same for the span it is held.
//!
//! `GAZEGATE_WAIT_POLICY=passive` turns it off (for a machine shared with other jobs, where a
//! spinning thread takes a core from them).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use rayon::Yield;

/// How long a spinning worker goes without finding work before it hands itself back to the
/// pool: the worst extra wait when it was picked up inside a nested join (see [`spin`]).
const IDLE_SPAN: Duration = Duration::from_micros(200);

/// Spinners running right now, over all pools (for tests and diagnostics).
static SPINNING: AtomicUsize = AtomicUsize::new(0);

/// What idle pool workers do while a [`KeepAwake`] is held: `Active` (the default) polls for
/// work, `Passive` parks them as rayon does. Named as OpenMP's `OMP_WAIT_POLICY` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WaitPolicy {
    /// Idle workers poll for work and yield the CPU between polls.
    #[default]
    Active,
    /// Idle workers park (rayon's own behaviour).
    Passive,
}

/// The environment variable [`WaitPolicy::from_env`] reads.
pub const WAIT_POLICY_VAR: &str = "GAZEGATE_WAIT_POLICY";

/// A wait policy name other than `active` or `passive`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0:?} is not a wait policy (expected active or passive)")]
pub struct UnknownWaitPolicy(pub String);

impl std::str::FromStr for WaitPolicy {
    type Err = UnknownWaitPolicy;

    /// `active` or `passive`, in any case.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.eq_ignore_ascii_case("active") {
            Ok(Self::Active)
        } else if s.eq_ignore_ascii_case("passive") {
            Ok(Self::Passive)
        } else {
            Err(UnknownWaitPolicy(s.to_string()))
        }
    }
}

impl WaitPolicy {
    /// The policy [`WAIT_POLICY_VAR`] names; `Active` when it is unset or empty.
    pub fn from_env() -> Result<Self, UnknownWaitPolicy> {
        match std::env::var(WAIT_POLICY_VAR) {
            Ok(v) if !v.is_empty() => v.parse(),
            Ok(_) | Err(std::env::VarError::NotPresent) => Ok(Self::default()),
            Err(std::env::VarError::NotUnicode(v)) => {
                Err(UnknownWaitPolicy(v.to_string_lossy().into_owned()))
            }
        }
    }
}

/// While alive, every other worker of the current rayon pool polls for work instead of
/// parking. Dropping it lets them park again.
#[derive(Debug)]
pub struct KeepAwake {
    stop: Arc<AtomicBool>,
}

impl KeepAwake {
    /// Starts `threads − 1` spinners on the current pool. `None` under `Passive`, when the
    /// caller is not on a pool worker, or when the pool has one thread.
    pub fn with_policy(policy: WaitPolicy) -> Option<Self> {
        if policy == WaitPolicy::Passive {
            return None;
        }
        let owner = rayon::current_thread_index()?;
        let others = rayon::current_num_threads().saturating_sub(1);
        if others == 0 {
            return None;
        }
        let stop = Arc::new(AtomicBool::new(false));
        for _ in 0..others {
            let stop = stop.clone();
            rayon::spawn(move || spin(owner, stop));
        }
        Some(Self { stop })
    }

    /// How many spinners are polling right now, in all pools.
    pub fn spinning() -> usize {
        SPINNING.load(Ordering::Acquire)
    }
}

impl Drop for KeepAwake {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
    }
}

/// One spinner: runs whatever work the pool has and yields the CPU between polls, until
/// stopped. On the owner's thread (which picks jobs up only while it waits) it hands itself back
/// at once. A spinner picked up by a worker waiting inside a join would hide that join's end
/// from it, so after [`IDLE_SPAN`] without work it returns, and re-queues itself.
fn spin(owner: usize, stop: Arc<AtomicBool>) {
    if rayon::current_thread_index() != Some(owner) {
        SPINNING.fetch_add(1, Ordering::AcqRel);
        let mut idle_since = None;
        while !stop.load(Ordering::Acquire) {
            match rayon::yield_now() {
                Some(Yield::Executed) => idle_since = None,
                _ => {
                    let since = *idle_since.get_or_insert_with(Instant::now);
                    if since.elapsed() > IDLE_SPAN {
                        break;
                    }
                    std::thread::yield_now();
                }
            }
        }
        SPINNING.fetch_sub(1, Ordering::AcqRel);
    }
    if !stop.load(Ordering::Acquire) {
        rayon::spawn(move || spin(owner, stop));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
    }

    /// Waits up to 5 s for `f` to hold.
    fn eventually(f: impl Fn() -> bool) -> bool {
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            if f() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        f()
    }

    // One test, so no other test's spinners move the process-wide count in between.
    #[test]
    fn spinners_start_do_the_work_and_stop() {
        assert!(
            KeepAwake::with_policy(WaitPolicy::Active).is_none(),
            "not on a pool"
        );
        let pool2 = pool(2);
        pool2.install(|| {
            assert!(KeepAwake::with_policy(WaitPolicy::Passive).is_none());
            let awake = KeepAwake::with_policy(WaitPolicy::Active).expect("on a pool");
            assert!(
                eventually(|| KeepAwake::spinning() == 1),
                "one spinner on 2 threads"
            );
            // Nested parallel loops while the other worker spins: every item done, no hang.
            let sums: Vec<u64> = (0..64u64)
                .into_par_iter()
                .map(|i| (0..200u64).into_par_iter().map(|j| i * j).sum())
                .collect();
            assert_eq!(sums[63], 63 * 199 * 200 / 2);
            drop(awake);
        });
        assert!(
            eventually(|| KeepAwake::spinning() == 0),
            "stopped after drop"
        );
        assert!(
            pool(1)
                .install(|| KeepAwake::with_policy(WaitPolicy::Active))
                .is_none()
        );
    }

    #[test]
    fn wait_policy_names_parse_and_others_are_named_in_the_error() {
        assert_eq!("active".parse(), Ok(WaitPolicy::Active));
        assert_eq!("PASSIVE".parse(), Ok(WaitPolicy::Passive));
        let err = "spin".parse::<WaitPolicy>().unwrap_err();
        assert_eq!(err, UnknownWaitPolicy("spin".into()));
        assert!(err.to_string().contains("\"spin\" is not a wait policy"));
    }
}
