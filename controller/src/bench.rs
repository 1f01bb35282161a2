//! Control-loop timing: how long one tick takes and how steady the period is at the loop rate
//! on this machine (a benchmark, never a test assertion).

use std::time::Instant;

use serde::Serialize;

use crate::error::Result;
use crate::experiment::SimSetup;
use crate::gate::GateSource;
use crate::plant::Exoskeleton;
use crate::runner::{Clock, MonotonicClock};

/// p50 / p99 / max of a set of durations, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
}

impl Spread {
    fn of(v: &mut [f64]) -> Self {
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Self {
            p50_us: at(0.5),
            p99_us: at(0.99),
            max_us: at(1.0),
        }
    }
}

/// The benchmark's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopBenchReport {
    /// Loop rate asked for.
    pub rate_hz: f64,
    /// Ticks measured.
    pub ticks: usize,
    /// Time of one tick's work: plant read (simulator physics included), gate sample,
    /// controller update, safety-wrapped command.
    pub tick_time: Spread,
    /// |measured period - nominal period|.
    pub period_jitter: Spread,
    /// Periods longer than 1.5 nominal periods.
    pub overruns: usize,
}

/// Run the loop on the simulated plant against the wall clock for `ticks` periods at the
/// default parameters and measure (allocation happens before the timed loop only).
pub fn bench_control_loop(ticks: usize) -> Result<LoopBenchReport> {
    let setup = SimSetup::default();
    let (mut controller, mut plant) = setup.rig()?;
    let params = &setup.params;
    let mut gate = setup.task.gate();
    let mut clock = MonotonicClock::default();
    let period = params.dt_s();
    let ticks = ticks.max(2);
    let mut work = vec![0.0; ticks];
    let mut periods = vec![0.0; ticks - 1];
    let mut next = clock.now_s();
    let mut prev: Option<f64> = None;
    for i in 0..ticks {
        let now = clock.now_s();
        if let Some(p) = prev {
            periods[i - 1] = now - p;
        }
        let dt = prev.map_or(period, |p| now - p);
        prev = Some(now);
        let started = Instant::now();
        // The simulated task runs on the same timeline, wrapped so long runs keep moving.
        let t = now % setup.task.events().end_s;
        let sensors = plant.read(now)?;
        let sample = gate.sample(t);
        let (_tick, command) = controller.update(now, &sensors, &sample, dt);
        let _ = plant.command(command, now);
        work[i] = started.elapsed().as_secs_f64() * 1e6;
        next += period;
        clock.sleep_until(next);
    }
    let overruns = periods.iter().filter(|&&p| p > 1.5 * period).count();
    let mut jitter: Vec<f64> = periods.iter().map(|p| (p - period).abs() * 1e6).collect();
    Ok(LoopBenchReport {
        rate_hz: params.loop_rate_hz,
        ticks,
        tick_time: Spread::of(&mut work),
        period_jitter: Spread::of(&mut jitter),
        overruns,
    })
}
