//! The loop around the pure controller: clock, plant (through the safety wrapper), gate
//! source, and a sink that receives every tick (the CLI logs and displays; the library never
//! prints).
//!
//! Lifecycle: `start` (first tick resets the controller to the reading), `step` once per
//! period, `stop` (a smooth ramp-down through the safety wrapper, then disable).

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::controller::{Controller, Tick};
use crate::error::{PlantError, Result};
use crate::gate::GateSource;
use crate::plant::{Command, Exoskeleton};
use crate::safety::{SafePlant, SafetyState};

/// A source of time for the loop (injected, so simulations run faster than real time).
pub trait Clock {
    /// Seconds since the clock's origin.
    fn now_s(&mut self) -> f64;
    /// Wait until `t_s` (a simulated clock just jumps there).
    fn sleep_until(&mut self, t_s: f64);
}

/// Simulated time: starts at 0, jumps on `sleep_until`.
#[derive(Debug, Clone, Copy, Default)]
pub struct SimClock {
    t_s: f64,
}

impl Clock for SimClock {
    fn now_s(&mut self) -> f64 {
        self.t_s
    }
    fn sleep_until(&mut self, t_s: f64) {
        self.t_s = self.t_s.max(t_s);
    }
}

/// Wall-clock time from `std::time::Instant`; sleeps, then spins the last stretch for a
/// steadier period.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self {
            origin: Instant::now(),
        }
    }
}

impl MonotonicClock {
    /// A clock whose zero is `origin`, so other parts of a run (a replay sending frames at their
    /// recording times) can share its timeline.
    pub fn from_origin(origin: Instant) -> Self {
        Self { origin }
    }
}

/// The stretch of each wait spent spinning instead of sleeping.
const SPIN: Duration = Duration::from_micros(150);

impl Clock for MonotonicClock {
    fn now_s(&mut self) -> f64 {
        self.origin.elapsed().as_secs_f64()
    }
    fn sleep_until(&mut self, t_s: f64) {
        let deadline = self.origin + Duration::from_secs_f64(t_s.max(0.0));
        let now = Instant::now();
        if deadline > now + SPIN {
            std::thread::sleep(deadline - now - SPIN);
        }
        while Instant::now() < deadline {
            std::hint::spin_loop();
        }
    }
}

/// Receives every tick. Return `ControlFlow::Break` to stop the loop early.
pub trait TickSink {
    /// One tick, with the torque the safety wrapper actually sent and its state.
    fn tick(&mut self, tick: &Tick, applied_tau_nm: f64, safety: SafetyState) -> ControlFlow<()>;
}

impl<F: FnMut(&Tick, f64, SafetyState) -> ControlFlow<()>> TickSink for F {
    fn tick(&mut self, tick: &Tick, applied_tau_nm: f64, safety: SafetyState) -> ControlFlow<()> {
        self(tick, applied_tau_nm, safety)
    }
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RunSummary {
    /// Ticks executed.
    pub ticks: u64,
    /// Commands the plant failed to accept (the next read decides whether the link is lost).
    pub command_errors: u64,
    /// Largest measured period.
    pub max_period_s: f64,
    /// Safety state at the end of the run (before the stop ramp).
    pub final_safety: SafetyState,
}

/// How long the loop waits for the device's first reading.
pub const START_TIMEOUT_S: f64 = 2.0;

/// Run `controller` on `plant` for `duration_s` at the controller's loop rate, then ramp the
/// torque down and disable the motor. It first waits up to [`START_TIMEOUT_S`] for the
/// device to answer.
pub fn run_loop<P: Exoskeleton>(
    controller: &mut Controller,
    plant: &mut SafePlant<P>,
    gate: &mut dyn GateSource,
    clock: &mut dyn Clock,
    duration_s: f64,
    sink: &mut dyn TickSink,
) -> Result<RunSummary> {
    let period = controller.params().dt_s();
    let t0 = clock.now_s();
    let mut prev: Option<f64> = None;
    let mut summary = RunSummary {
        ticks: 0,
        command_errors: 0,
        max_period_s: 0.0,
        final_safety: plant.state(),
    };
    controller.reset();
    // Lifecycle `start`: wait (bounded) for the device's first reading.
    loop {
        match plant.read(clock.now_s()) {
            Ok(_) => break,
            Err(
                PlantError::Timeout { .. } | PlantError::LinkLost { .. } | PlantError::Io { .. },
            ) if clock.now_s() - t0 < START_TIMEOUT_S => {
                let now = clock.now_s();
                clock.sleep_until(now + period);
            }
            Err(err) => return Err(err.into()),
        }
    }
    let t0 = clock.now_s();
    let mut next = t0;
    loop {
        let now = clock.now_s();
        if now - t0 >= duration_s - 1e-9 {
            break;
        }
        let dt = prev.map_or(period, |p| now - p);
        prev = Some(now);
        summary.max_period_s = summary.max_period_s.max(dt);
        let sensors = plant.read(now)?;
        let gate_sample = gate.sample(now);
        let (tick, command) = controller.update(now, &sensors, &gate_sample, dt);
        if plant.command(command, now).is_err() {
            summary.command_errors += 1;
        }
        summary.ticks += 1;
        if sink
            .tick(&tick, plant.applied_torque_nm(), plant.state())
            .is_break()
        {
            break;
        }
        next += period;
        clock.sleep_until(next);
    }
    summary.final_safety = plant.state();
    stop(plant, clock, period);
    Ok(summary)
}

/// Lifecycle `stop`: the safety wrapper's smooth ramp-down, then disable.
fn stop<P: Exoskeleton>(plant: &mut SafePlant<P>, clock: &mut dyn Clock, period: f64) {
    plant.begin_stop();
    let mut next = clock.now_s();
    for _ in 0..100_000 {
        let now = clock.now_s();
        let _ = plant.read(now);
        let _ = plant.command(Command::Disable, now);
        if matches!(plant.state(), SafetyState::Off { .. }) {
            break;
        }
        next += period;
        clock.sleep_until(next);
    }
}
