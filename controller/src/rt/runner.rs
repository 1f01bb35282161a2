//! The loop around the pure controller: clock, plant (through the safety wrapper), gate
//! source, and a sink that receives every tick (the CLI logs and displays; the library never
//! prints).
//!
//! Lifecycle: `start` (first tick resets the controller to the reading), `step` once per
//! period, `stop` (a smooth ramp-down through the safety wrapper, then disable).
//!
//! Overruns: a tick that starts more than one period after its slot skips the missed slots
//! (the loop realigns to the schedule instead of running them back to back), and a command
//! whose reading is more than one period old when it is ready is not applied: the device keeps
//! the previous command for that tick and the next tick computes from fresh sensors. Both are
//! counted in [`RunSummary`]. (The safety wrapper's fault ramp-down ignores the controller's
//! command, so it is always sent.)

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
/// steadier period (a sleep wakes late by the timer slack and the scheduler's latency).
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
    spin: Duration,
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::from_origin(Instant::now())
    }
}

impl MonotonicClock {
    /// A clock whose zero is `origin`, so other parts of a run (a replay sending frames at their
    /// recording times) can share its timeline.
    pub fn from_origin(origin: Instant) -> Self {
        Self {
            origin,
            spin: Duration::from_micros(DEFAULT_SPIN_US),
        }
    }

    /// Spin the last `spin` of each wait instead of sleeping (0: sleep only).
    pub fn with_spin(mut self, spin: Duration) -> Self {
        self.spin = spin;
        self
    }
}

/// The stretch of each wait spent spinning by default (`RealTime::default().spin_us`).
pub const DEFAULT_SPIN_US: u64 = 150;

impl Clock for MonotonicClock {
    fn now_s(&mut self) -> f64 {
        self.origin.elapsed().as_secs_f64()
    }
    fn sleep_until(&mut self, t_s: f64) {
        let deadline = self.origin + Duration::from_secs_f64(t_s.max(0.0));
        let now = Instant::now();
        if deadline > now + self.spin {
            std::thread::sleep(deadline - now - self.spin);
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
    /// Ticks that started more than one period after their slot.
    pub overruns: u64,
    /// Slots skipped by those late ticks (never run back to back to catch up).
    pub skipped_ticks: u64,
    /// Commands not applied because their reading was over one period old when they were ready.
    pub stale_commands: u64,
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
        overruns: 0,
        skipped_ticks: 0,
        stale_commands: 0,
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
        if now - next > period {
            let missed = ((now - next) / period).floor();
            next += missed * period;
            summary.overruns += 1;
            summary.skipped_ticks += missed as u64;
        }
        let dt = prev.map_or(period, |p| now - p);
        prev = Some(now);
        summary.max_period_s = summary.max_period_s.max(dt);
        let sensors = plant.read(now)?;
        let gate_sample = gate.sample(now);
        let applied = plant.applied_torque_nm();
        let (tick, command) = controller.update(now, &sensors, &gate_sample, applied, dt);
        let stale = clock.now_s() - now > period && plant.state() == SafetyState::Normal;
        if stale {
            summary.stale_commands += 1;
        } else if plant.command(command, now).is_err() {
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

#[cfg(test)]
mod tests {
    use std::cell::{Cell, RefCell};
    use std::rc::Rc;

    use super::*;
    use crate::error::PlantError;
    use crate::params::ControllerParams;
    use crate::plant::Sensors;
    use crate::profile::UserProfile;
    use crate::sim::{HumanParams, SimPlant, StoopTask};

    /// Simulated time shared with the plant, so the plant can make it jump.
    #[derive(Clone, Default)]
    struct SharedClock(Rc<Cell<f64>>);

    impl Clock for SharedClock {
        fn now_s(&mut self) -> f64 {
            self.0.get()
        }
        fn sleep_until(&mut self, t_s: f64) {
            self.0.set(self.0.get().max(t_s));
        }
    }

    /// The simulator, stalled for `stall_s` inside one read (a preempted thread, a page fault),
    /// recording for every command how old its reading was.
    struct Stalling {
        sim: SimPlant,
        clock: SharedClock,
        stall_at_s: f64,
        stall_s: f64,
        read_at_s: f64,
        commands: Rc<RefCell<Vec<(f64, Command)>>>,
    }

    impl Exoskeleton for Stalling {
        fn read(&mut self, now_s: f64) -> std::result::Result<Sensors, PlantError> {
            let s = self.sim.read(now_s);
            self.read_at_s = self.clock.0.get();
            if now_s >= self.stall_at_s && self.stall_s > 0.0 {
                self.clock.0.set(self.read_at_s + self.stall_s);
                self.stall_s = 0.0;
            }
            s
        }
        fn command(&mut self, command: Command, now_s: f64) -> std::result::Result<(), PlantError> {
            let age = self.clock.0.get() - self.read_at_s;
            self.commands.borrow_mut().push((age, command));
            self.sim.command(command, now_s)
        }
    }

    #[test]
    fn an_overrun_skips_the_missed_ticks_and_never_applies_a_stale_torque() {
        let params = ControllerParams::default();
        let profile = UserProfile::default();
        let task = StoopTask::default();
        let clock = SharedClock::default();
        let commands = Rc::new(RefCell::new(Vec::new()));
        let sim = SimPlant::new(
            &profile,
            params.motor.clone(),
            HumanParams::default(),
            task.clone(),
        );
        let stalling = Stalling {
            sim,
            clock: clock.clone(),
            // During the lift, when the assistance is changing.
            stall_at_s: task.events().grasp_s + 0.2,
            stall_s: 0.05,
            read_at_s: 0.0,
            commands: commands.clone(),
        };
        let mut plant = SafePlant::new(stalling, params.safety.clone()).with_tick_s(params.dt_s());
        let mut controller = Controller::new(params.clone(), &profile, profile.thresholds.unwrap());
        let mut gate = task.gate();
        let mut applied = Vec::new();
        let mut sink = |_: &Tick, tau: f64, _: SafetyState| {
            applied.push(tau);
            ControlFlow::Continue(())
        };
        let duration = task.events().grasp_s + 0.5;
        let summary = run_loop(
            &mut controller,
            &mut plant,
            &mut gate,
            &mut clock.clone(),
            duration,
            &mut sink,
        )
        .unwrap();
        assert_eq!(summary.stale_commands, 1, "{summary:?}");
        assert_eq!(summary.overruns, 1, "{summary:?}");
        // 50 ms stalled at 1 kHz: the tick after the stall starts 49 slots late (float slack).
        assert!((48..=50).contains(&summary.skipped_ticks), "{summary:?}");
        let dt = params.dt_s();
        for (age, command) in commands.borrow().iter() {
            assert!(
                *age <= dt + 1e-12,
                "{command:?} applied {age} s after its reading"
            );
        }
        // And the torque the wrapper sent never jumped over the stall.
        let step = params.safety.max_torque_rate_nm_per_s * dt;
        for w in applied.windows(2) {
            assert!((w[1] - w[0]).abs() <= step + 1e-9, "{} -> {}", w[0], w[1]);
        }
        assert!(
            applied.iter().any(|t| t.abs() > 1.0),
            "the run assisted at all"
        );
    }
}
