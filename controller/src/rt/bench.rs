//! Control-loop timing: how long one tick takes and how steady the period is at the loop rate
//! on this machine, without and with the real-time switches (a benchmark, never a test
//! assertion).

use std::time::{Duration, Instant};

use serde::Serialize;

use crate::error::Result;
use crate::experiment::SimSetup;
use crate::gate::GateSource;
use crate::metrics::{assistance_reaching, opposing_nm};
use crate::plant::Exoskeleton;
use crate::realtime::{RealTime, RealTimeReport};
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

/// The timing of one run of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopTiming {
    /// Time of one tick's work: plant read (simulator physics included), gate sample,
    /// controller update, safety-wrapped command.
    pub tick_time: Spread,
    /// |measured period - nominal period|.
    pub period_jitter: Spread,
    /// Periods longer than 1.5 nominal periods.
    pub overruns: usize,
    /// Largest torque against the simulated user's motion ([`crate::opposing_nm`]): what the
    /// loop's timing on this machine did to the wearer.
    pub opposing_peak_nm: f64,
    /// Its integral over the run.
    pub opposing_impulse_nm_s: f64,
}

/// The benchmark's result: the same loop as an ordinary process and with the real-time switches.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopBenchReport {
    /// Loop rate asked for.
    pub rate_hz: f64,
    /// Ticks measured per run.
    pub ticks: usize,
    /// `RealTime::default()`: normal scheduler, sleep then spin the last 150 us.
    pub plain: LoopTiming,
    /// The switches asked for.
    pub realtime_config: RealTime,
    /// What the OS granted of them.
    pub realtime_granted: RealTimeReport,
    /// The same loop with them.
    pub realtime: LoopTiming,
}

/// Run the loop on the simulated plant against the wall clock for `ticks` periods at the
/// default parameters, first as an ordinary process, then with `realtime` applied, each on a
/// thread of its own (allocation happens before the timed loop only).
pub fn bench_control_loop(ticks: usize, realtime: &RealTime) -> Result<LoopBenchReport> {
    let ticks = ticks.max(2);
    let run = |rt: RealTime| {
        std::thread::scope(|s| {
            s.spawn(move || {
                let granted = rt.apply();
                let timing = time_loop(ticks, Duration::from_micros(rt.spin_us.into()));
                granted.unlock_memory();
                timing.map(|t| (t, granted))
            })
            .join()
            .expect("the benchmark thread does not panic")
        })
    };
    let (plain, _) = run(RealTime::default())?;
    let (timed, granted) = run(realtime.clone())?;
    Ok(LoopBenchReport {
        rate_hz: SimSetup::default().params.loop_rate_hz,
        ticks,
        plain,
        realtime_config: realtime.clone(),
        realtime_granted: granted,
        realtime: timed,
    })
}

fn time_loop(ticks: usize, spin: Duration) -> Result<LoopTiming> {
    let setup = SimSetup::default();
    let (mut controller, mut plant) = setup.rig()?;
    let params = &setup.params;
    let mut gate = setup.task.gate();
    let mut clock = MonotonicClock::default().with_spin(spin);
    let period = params.dt_s();
    let mut work = vec![0.0; ticks];
    let mut periods = vec![0.0; ticks - 1];
    let mut next = clock.now_s();
    let mut prev: Option<f64> = None;
    let (mut opposing_peak_nm, mut opposing_impulse_nm_s) = (0.0f64, 0.0);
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
        let applied = plant.applied_torque_nm();
        let (tick, command) = controller.update(now, &sensors, &sample, applied, dt);
        let _ = plant.command(command, now);
        work[i] = started.elapsed().as_secs_f64() * 1e6;
        let (support, _) = assistance_reaching(&tick, plant.applied_torque_nm());
        let opposing = opposing_nm(tick.omega_rad_s, plant.inner().device_torque_nm(), support);
        opposing_peak_nm = opposing_peak_nm.max(opposing);
        opposing_impulse_nm_s += opposing * dt;
        next += period;
        clock.sleep_until(next);
    }
    let overruns = periods.iter().filter(|&&p| p > 1.5 * period).count();
    let mut jitter: Vec<f64> = periods.iter().map(|p| (p - period).abs() * 1e6).collect();
    Ok(LoopTiming {
        tick_time: Spread::of(&mut work),
        period_jitter: Spread::of(&mut jitter),
        overruns,
        opposing_peak_nm,
        opposing_impulse_nm_s,
    })
}

/// `gazegate bench control`'s figures from `runs` (one report per repeat, each of `ticks`
/// ticks): tick time and period jitter percentiles and the overrun share, as a plain process
/// and with the real-time switches, spread over the repeats.
pub fn control_figures(runs: &[LoopBenchReport]) -> Vec<gazegate_report::bench::Measurement> {
    use gazegate_report::bench::{Measurement, Spread, load_averages, params};
    use serde_json::json;
    type Pick = fn(&LoopTiming) -> f64;
    let Some(first) = runs.first() else {
        return Vec::new();
    };
    let periods = first.ticks.saturating_sub(1).max(1) as f64;
    let figures: [(&str, &str, Pick); 6] = [
        ("tick/p50", "us", |t| t.tick_time.p50_us),
        ("tick/p99", "us", |t| t.tick_time.p99_us),
        ("jitter/p50", "us", |t| t.period_jitter.p50_us),
        ("jitter/p99", "us", |t| t.period_jitter.p99_us),
        ("opposing/peak", "N m", |t| t.opposing_peak_nm),
        ("opposing/impulse", "N m s", |t| t.opposing_impulse_nm_s),
    ];
    let load = load_averages();
    let mut out = Vec::new();
    for mode in ["plain", "realtime"] {
        let timing = |r: &LoopBenchReport| if mode == "plain" { r.plain } else { r.realtime };
        let (realtime, granted) = if mode == "plain" {
            (json!(RealTime::default()), json!(null))
        } else {
            (json!(first.realtime_config), json!(first.realtime_granted))
        };
        let p = params(json!({
            "rate_hz": first.rate_hz, "ticks": first.ticks, "plant": "simulator + safety wrapper",
            "overrun": "period > 1.5 x nominal", "load_avg": load,
            "build": if cfg!(debug_assertions) { "dev" } else { "release" },
            "opposing": "device torque against the simulated user's motion beyond the gravity support (metrics::opposing_nm)",
            "realtime": realtime, "granted": granted,
        }));
        let figure = |name: &str, unit: &str, values: Vec<f64>| Measurement {
            name: format!("control/{mode}/{name}"),
            unit: unit.into(),
            spread: Spread::of(&values),
            params: p.clone(),
        };
        for (name, unit, pick) in figures {
            out.push(figure(
                name,
                unit,
                runs.iter().map(|r| pick(&timing(r))).collect(),
            ));
        }
        let overruns = runs
            .iter()
            .map(|r| 100.0 * timing(r).overruns as f64 / periods)
            .collect();
        out.push(figure("overruns", "% of periods", overruns));
    }
    out
}
