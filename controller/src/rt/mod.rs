//! The 1 kHz loop: the runner with its injected clock, the real-time settings (mlockall,
//! SCHED_FIFO, pinning, the hybrid wait) and the loop benchmark.

pub(crate) mod bench;
pub(crate) mod realtime;
pub(crate) mod runner;
