//! Benchmark results in one shape for every area (`gazegate bench ...`): what was measured, on
//! which machine, with min / median / max over repeats.

use serde::{Deserialize, Serialize};

pub use crate::stats::{median, percentile};

/// Summary of repeated measurements.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Repeats.
    pub n: usize,
    /// Smallest value.
    pub min: f64,
    /// Median (mean of the middle two for an even count).
    pub median: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    /// Summarize samples (NaNs sort last and so never become the minimum).
    pub fn of(samples: &[f64]) -> Self {
        let mut v = samples.to_vec();
        v.sort_by(f64::total_cmp);
        Self {
            n: v.len(),
            min: v.first().copied().unwrap_or(f64::NAN),
            median: percentile(&v, 0.5),
            max: v.last().copied().unwrap_or(f64::NAN),
        }
    }
}

/// The 1, 5 and 15 minute load averages (Linux `/proc/loadavg`; NaN elsewhere), recorded with
/// each figure: the machine this runs on is often shared.
pub fn load_averages() -> [f64; 3] {
    let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let mut fields = text
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(f64::NAN));
    std::array::from_fn(|_| fields.next().unwrap_or(f64::NAN))
}

/// CPU-bound background threads, each spinning on arithmetic until the load is dropped: what
/// `gazegate bench live` and the real-time tests load the machine with (another build on the
/// same cores, say).
#[derive(Debug)]
pub struct CpuLoad {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl CpuLoad {
    /// Start `threads` spinning threads (0: none).
    pub fn start(threads: usize) -> Self {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let threads = (0..threads)
            .map(|i| {
                let stop = std::sync::Arc::clone(&stop);
                std::thread::Builder::new()
                    .name(format!("gazegate-cpu-load-{i}"))
                    .spawn(move || {
                        let mut x = 1u64 + i as u64;
                        while !stop.load(Ordering::Relaxed) {
                            for _ in 0..10_000 {
                                x = std::hint::black_box(
                                    x.wrapping_mul(6364136223846793005).wrapping_add(1),
                                );
                            }
                        }
                    })
                    .expect("spawning a load thread")
            })
            .collect();
        Self { stop, threads }
    }

    /// Threads spinning.
    pub fn threads(&self) -> usize {
        self.threads.len()
    }
}

impl Drop for CpuLoad {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// CPU time of all this process's threads so far, milliseconds: the sum of the nanosecond
/// run-time counters in `/proc/self/task/*/schedstat` (Linux), NaN elsewhere.
pub fn process_cpu_ms() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return f64::NAN;
    };
    let ns: u64 = tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .sum();
    ns as f64 / 1e6
}

/// The threads of this process now (Linux `/proc/self/task`; 0 elsewhere): what a library's
/// thread pool really started, read back rather than taken from its settings.
pub fn process_threads() -> usize {
    std::fs::read_dir("/proc/self/task").map_or(0, |d| d.count())
}

/// A figure's settings from a `json!({..})` object (anything else gives none).
pub fn params(pairs: serde_json::Value) -> serde_json::Map<String, serde_json::Value> {
    pairs.as_object().cloned().unwrap_or_default()
}

/// One benchmark figure.
#[derive(Debug, Clone, Serialize)]
pub struct Measurement {
    /// What was measured, e.g. `loader/mosaic/640`.
    pub name: String,
    /// Unit of the values, e.g. `images/s` or `ms`.
    pub unit: String,
    /// The spread over repeats.
    #[serde(flatten)]
    pub spread: Spread,
    /// Settings that matter for reading the figure (image size, batch, threads...).
    pub params: serde_json::Map<String, serde_json::Value>,
}

impl std::fmt::Display for Measurement {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.spread;
        write!(
            f,
            "{:<32} median {:>10.2} {}  (min {:.2}, max {:.2}, n = {})",
            self.name, s.median, self.unit, s.min, s.max, s.n
        )
    }
}

/// The machine a figure came from.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Machine {
    /// CPU model name.
    pub cpu: String,
    /// Logical cores available to this process.
    pub cores: usize,
    /// Total memory in GiB.
    pub memory_gib: f64,
    /// Operating system.
    pub os: String,
}

impl Machine {
    /// Read the current machine's description (Linux `/proc`; elsewhere what std knows).
    pub fn detect() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let cpu = cpuinfo
            .lines()
            .find_map(|l| {
                l.strip_prefix("model name")
                    .and_then(|r| r.split(':').nth(1))
                    .map(|s| s.trim().to_string())
            })
            .unwrap_or_else(|| std::env::consts::ARCH.to_string());
        let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
        let memory_gib = meminfo
            .lines()
            .find_map(|l| l.strip_prefix("MemTotal:"))
            .and_then(|r| r.split_whitespace().next()?.parse::<f64>().ok())
            .map(|kib| (kib / 1024.0 / 1024.0 * 10.0).round() / 10.0)
            .unwrap_or(0.0);
        Self {
            cpu,
            cores: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
            memory_gib,
            os: std::env::consts::OS.to_string(),
        }
    }
}

impl std::fmt::Display for Machine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({} cores, {} GiB, {})",
            self.cpu, self.cores, self.memory_gib, self.os
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_takes_the_middle_of_sorted_samples() {
        let s = Spread::of(&[5.0, 1.0, 3.0]);
        assert_eq!((s.n, s.min, s.median, s.max), (3, 1.0, 3.0, 5.0));
        assert_eq!(Spread::of(&[4.0, 1.0, 2.0, 3.0]).median, 2.5);
        assert_eq!(Spread::of(&[f64::NAN, 2.0]).min, 2.0);
    }

    #[test]
    fn a_cpu_load_spins_its_threads_until_dropped() {
        let t0 = std::time::Instant::now();
        let load = CpuLoad::start(2);
        assert_eq!(load.threads(), 2);
        std::thread::sleep(std::time::Duration::from_millis(20));
        drop(load);
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(10),
            "the threads stopped"
        );
        assert_eq!(CpuLoad::start(0).threads(), 0);
    }
}
