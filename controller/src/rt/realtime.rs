//! What a real-time loop asks of the OS, each a switch ([`RealTime`]): locked memory
//! (`mlockall`, no page fault mid-tick), a `SCHED_FIFO` priority (ordinary threads cannot
//! preempt the loop), a pinned core (`sched_setaffinity`, no migration), a 1 ns timer slack
//! (the default 50 us lets a sleep overshoot) and the spin at the end of each wait.
//!
//! [`RealTime::apply`] acts on the calling thread (the loop's); what the OS refuses is reported
//! in [`RealTimeReport`] for the caller to print, never fatal: the loop still runs, less steadily.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A `SCHED_FIFO` priority, 1 (lowest) to 99.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub struct FifoPriority(u8);

impl FifoPriority {
    /// 80: above the kernel's threaded interrupts (50), as control loops usually run, and
    /// below its own watchdog threads (99).
    pub const DEFAULT: FifoPriority = FifoPriority(80);

    /// The priority.
    pub fn get(self) -> u8 {
        self.0
    }
}

impl TryFrom<u8> for FifoPriority {
    type Error = Error;
    fn try_from(v: u8) -> Result<Self> {
        if (1..=99).contains(&v) {
            Ok(Self(v))
        } else {
            Err(Error::OutOfBounds {
                what: "realtime.fifo_priority",
                value: v as f64,
                min: 1.0,
                max: 99.0,
            })
        }
    }
}

impl From<FifoPriority> for u8 {
    fn from(p: FifoPriority) -> u8 {
        p.0
    }
}

/// The real-time switches. `Default` is an ordinary process (what the loop did before these
/// existed: sleep, then spin the last 150 us); [`RealTime::full`] turns everything on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealTime {
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub lock_memory: bool,
    /// `SCHED_FIFO` at this priority for the loop thread; `None` keeps the normal scheduler.
    pub fifo_priority: Option<FifoPriority>,
    /// Pin the loop thread to this CPU.
    pub pin_cpu: Option<usize>,
    /// Set the thread's timer slack to 1 ns.
    pub tight_timer: bool,
    /// The last stretch of each wait, in microseconds, spent spinning instead of sleeping.
    pub spin_us: u32,
}

impl Default for RealTime {
    fn default() -> Self {
        Self {
            lock_memory: false,
            fifo_priority: None,
            pin_cpu: None,
            tight_timer: false,
            spin_us: 150,
        }
    }
}

impl RealTime {
    /// Every switch on: memory locked, FIFO priority 80, pinned to the last CPU this process
    /// may use (the first ones take most interrupts), 1 ns timer slack, 50 us spin (with FIFO
    /// the wake-up is prompt, so a short spin covers it).
    pub fn full() -> Self {
        Self {
            lock_memory: true,
            fifo_priority: Some(FifoPriority::DEFAULT),
            pin_cpu: os::allowed_cpus().last().copied(),
            tight_timer: true,
            spin_us: 50,
        }
    }

    /// Apply the switches to the calling thread (memory locking to the whole process).
    pub fn apply(&self) -> RealTimeReport {
        let ask = |on: bool, f: &dyn Fn() -> std::result::Result<(), String>| match on {
            false => Outcome::NotAsked,
            true => f().map_or_else(|reason| Outcome::Refused { reason }, |()| Outcome::Applied),
        };
        RealTimeReport {
            lock_memory: ask(self.lock_memory, &os::lock_memory),
            fifo: ask(self.fifo_priority.is_some(), &|| {
                os::fifo(self.fifo_priority.expect("asked").get())
            }),
            pin: ask(self.pin_cpu.is_some(), &|| {
                os::pin(self.pin_cpu.expect("asked"))
            }),
            tight_timer: ask(self.tight_timer, &os::tight_timer),
        }
    }
}

/// What became of one switch.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum Outcome {
    /// The switch was off.
    NotAsked,
    /// The OS granted it.
    Applied,
    /// The OS refused; why, and what to change.
    Refused {
        /// The OS's answer and the remedy.
        reason: String,
    },
}

/// What [`RealTime::apply`] got from the OS.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RealTimeReport {
    /// `mlockall`.
    pub lock_memory: Outcome,
    /// `SCHED_FIFO`.
    pub fifo: Outcome,
    /// CPU pinning.
    pub pin: Outcome,
    /// Timer slack.
    pub tight_timer: Outcome,
}

impl RealTimeReport {
    /// One line per switch that was asked for, e.g. `SCHED_FIFO: refused (...)`.
    pub fn lines(&self) -> Vec<String> {
        let named = [
            ("memory lock", &self.lock_memory),
            ("SCHED_FIFO", &self.fifo),
            ("CPU pinning", &self.pin),
            ("1 ns timer slack", &self.tight_timer),
        ];
        named
            .into_iter()
            .filter_map(|(name, outcome)| match outcome {
                Outcome::NotAsked => None,
                Outcome::Applied => Some(format!("{name}: applied")),
                Outcome::Refused { reason } => Some(format!("{name}: refused ({reason})")),
            })
            .collect()
    }

    /// Undo the process-wide part (the memory lock) when it was applied; thread settings end
    /// with their thread.
    pub fn unlock_memory(&self) {
        if self.lock_memory == Outcome::Applied {
            os::unlock_memory();
        }
    }
}

#[cfg(target_os = "linux")]
mod os {
    //! The Linux calls, each returning the OS's refusal as a sentence with its remedy.

    fn errno() -> std::io::Error {
        std::io::Error::last_os_error()
    }

    pub fn lock_memory() -> Result<(), String> {
        // SAFETY: mlockall takes flags only.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            Ok(())
        } else {
            Err(format!(
                "{}: needs CAP_IPC_LOCK or a large enough `ulimit -l`",
                errno()
            ))
        }
    }

    pub fn unlock_memory() {
        // SAFETY: munlockall takes no arguments.
        unsafe { libc::munlockall() };
    }

    pub fn fifo(priority: u8) -> Result<(), String> {
        let param = libc::sched_param {
            sched_priority: priority.into(),
        };
        // SAFETY: the calling thread and a valid sched_param.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if rc == 0 {
            Ok(())
        } else {
            Err(format!(
                "priority {priority}: {}; needs CAP_SYS_NICE or `ulimit -r` >= {priority} (an rtprio line in /etc/security/limits.conf), and a container allowed real-time time; the loop runs at normal priority",
                std::io::Error::from_raw_os_error(rc)
            ))
        }
    }

    /// The CPUs this process may run on.
    pub fn allowed_cpus() -> Vec<usize> {
        // SAFETY: a zeroed cpu_set_t is an empty set; sched_getaffinity fills it.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        let rc = unsafe { libc::sched_getaffinity(0, std::mem::size_of_val(&set), &mut set) };
        if rc != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &set) })
            .collect()
    }

    pub fn pin(cpu: usize) -> Result<(), String> {
        let allowed = allowed_cpus();
        if !allowed.contains(&cpu) {
            return Err(format!(
                "CPU {cpu} is not one this process may use: {allowed:?}"
            ));
        }
        // SAFETY: as in allowed_cpus; the set holds one CPU below CPU_SETSIZE.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        unsafe { libc::CPU_SET(cpu, &mut set) };
        // pid 0: the calling thread.
        if unsafe { libc::sched_setaffinity(0, std::mem::size_of_val(&set), &set) } == 0 {
            Ok(())
        } else {
            Err(format!("CPU {cpu}: {}", errno()))
        }
    }

    pub fn tight_timer() -> Result<(), String> {
        // SAFETY: PR_SET_TIMERSLACK takes one integer argument.
        if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) } == 0 {
            Ok(())
        } else {
            Err(errno().to_string())
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod os {
    const UNSUPPORTED: &str = "not supported on this OS";
    pub fn lock_memory() -> Result<(), String> {
        Err(UNSUPPORTED.into())
    }
    pub fn unlock_memory() {}
    pub fn fifo(_priority: u8) -> Result<(), String> {
        Err(UNSUPPORTED.into())
    }
    pub fn allowed_cpus() -> Vec<usize> {
        Vec::new()
    }
    pub fn pin(_cpu: usize) -> Result<(), String> {
        Err(UNSUPPORTED.into())
    }
    pub fn tight_timer() -> Result<(), String> {
        Err(UNSUPPORTED.into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn priorities_outside_1_to_99_are_refused_by_name() {
        assert_eq!(FifoPriority::try_from(99).unwrap().get(), 99);
        for bad in [0u8, 100] {
            let err = FifoPriority::try_from(bad).unwrap_err().to_string();
            assert!(err.contains("realtime.fifo_priority"), "{err}");
        }
        let parsed: std::result::Result<RealTime, _> =
            serde_json::from_str(r#"{"fifo_priority": 0}"#);
        assert!(parsed.is_err());
    }

    #[test]
    fn switches_left_off_ask_nothing_of_the_os() {
        let report = RealTime::default().apply();
        assert!(report.lines().is_empty(), "{:?}", report.lines());
        assert_eq!(report.fifo, Outcome::NotAsked);
    }

    // Each runs on a thread of its own: affinity and timer slack end with it.
    #[test]
    fn a_cpu_the_process_may_not_use_is_refused_with_the_allowed_set() {
        let report = std::thread::spawn(|| {
            RealTime {
                pin_cpu: Some(100_000),
                ..RealTime::default()
            }
            .apply()
        })
        .join()
        .unwrap();
        let lines = report.lines();
        assert!(
            lines.len() == 1 && lines[0].starts_with("CPU pinning: refused (CPU 100000"),
            "{lines:?}"
        );
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn pinning_to_an_allowed_cpu_and_the_timer_slack_are_granted() {
        let cpu = *os::allowed_cpus().last().expect("some CPU is allowed");
        let (report, now_allowed) = std::thread::spawn(move || {
            let report = RealTime {
                pin_cpu: Some(cpu),
                tight_timer: true,
                ..RealTime::default()
            }
            .apply();
            (report, os::allowed_cpus())
        })
        .join()
        .unwrap();
        assert_eq!(report.pin, Outcome::Applied);
        assert_eq!(report.tight_timer, Outcome::Applied);
        assert_eq!(now_allowed, vec![cpu], "the thread runs on that CPU only");
    }
}
