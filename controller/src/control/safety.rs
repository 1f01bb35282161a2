//! Safety as a wrapper around any [`Exoskeleton`] (style habit 13, openrr's limiter pattern).
//!
//! [`SafePlant`] sits between the controller and the plant:
//! - **Torque limit**: `|tau| <= max_torque_nm`.
//! - **Torque-rate limit**: `|tau_k - tau_{k-1}| <= max_torque_rate_nm_per_s * min(dt, tick)`
//!   for every torque it sends, the fault ramp-down included: a limit per tick, so a loop that
//!   stalls and resumes moves the torque by one tick's worth, not by the stall's worth.
//! - **Position-step limit**: a position target moves at most `max_position_rate_rad_per_s *
//!   min(dt, tick)` per tick from the last target (from the measured angle when position
//!   control begins), and its speed feed-forward is clamped to the same rate.
//! - **Angle limits**: beyond `[theta_min_rad, theta_max_rad]` a torque that pushes further out
//!   becomes zero (rate-limited); position targets are clamped into the range.
//! - **Sensor faults**: a non-finite or implausible angle, speed or current, a non-finite
//!   command, or a lost link latch a [`Fault`]; from then on the wrapper ignores the
//!   controller and ramps the torque from its last value to zero with smoothstep over
//!   `ramp_down_s` (still rate-limited), then disables the motor.
//! - **E-stop**: the board's e-stop bit or an [`EStopHandle`] press disables the motor at once
//!   (the one deliberate exception to the rate limit).
//! - A single missed reply ([`PlantError::Timeout`]) reuses the last good reading; the
//!   transport declares the link lost after its configured number of misses.
//!
//! Faults stay latched until [`SafePlant::acknowledge`].
//!
//! The gate watchdog ([`crate::GateWatchdog`]) is the other half of the safety story: it
//! cannot live here because only the controller knows which part of the torque is the box
//! term; it removes that term and keeps posture-only assistance.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::Serialize;

use crate::error::PlantError;
use crate::params::SafetyParams;
use crate::plant::{Command, EStop, Exoskeleton, Sensors};
use crate::ramp::smoothstep;

/// A reason the wrapper took over.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Fault {
    /// A sensor value is NaN or infinite.
    SensorNotFinite {
        /// `theta`, `omega` or `current`.
        sensor: &'static str,
    },
    /// A sensor value is outside its plausible range.
    SensorOutOfRange {
        /// `theta`, `omega` or `current`.
        sensor: &'static str,
        /// The value read.
        value: f64,
    },
    /// The controller asked for a non-finite torque or position.
    CommandNotFinite,
    /// The transport lost the board.
    LinkLost,
    /// The e-stop was pressed.
    EStop,
    /// Not a fault: the loop is stopping and ramps the torque out the same way.
    Stopping,
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fault::SensorNotFinite { sensor } => write!(f, "{sensor} reading is not finite"),
            Fault::SensorOutOfRange { sensor, value } => {
                write!(f, "{sensor} reading {value} is out of range")
            }
            Fault::CommandNotFinite => write!(f, "controller command is not finite"),
            Fault::LinkLost => write!(f, "link to the board lost"),
            Fault::EStop => write!(f, "e-stop pressed"),
            Fault::Stopping => write!(f, "stopping"),
        }
    }
}

/// What the wrapper is doing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum SafetyState {
    /// Passing (limited) commands through.
    Normal,
    /// Ramping torque down after a fault.
    RampDown {
        /// Why.
        fault: Fault,
        /// Torque at the fault.
        from_nm: f64,
        /// Since the fault.
        elapsed_s: f64,
    },
    /// Motor disabled after a fault or e-stop.
    Off {
        /// Why.
        fault: Fault,
    },
}

/// A software e-stop button shared with other threads (a UI, a signal handler).
#[derive(Debug, Clone, Default)]
pub struct EStopHandle(Arc<AtomicBool>);

impl EStopHandle {
    /// Press the e-stop.
    pub fn press(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    /// Release it (the fault stays latched until acknowledged).
    pub fn release(&self) {
        self.0.store(false, Ordering::SeqCst);
    }
    /// Whether it is pressed.
    pub fn is_pressed(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// The safety wrapper.
#[derive(Debug)]
pub struct SafePlant<P> {
    inner: P,
    limits: SafetyParams,
    estop: EStopHandle,
    state: SafetyState,
    last_tau_nm: f64,
    last_position_rad: Option<f64>,
    last_command_s: Option<f64>,
    last_good: Option<Sensors>,
    tick_s: f64,
}

/// The loop period the limits assume unless told otherwise: the paper's 1 kHz.
pub const DEFAULT_TICK_S: f64 = 1e-3;

impl<P: Exoskeleton> SafePlant<P> {
    /// Wrap `inner` with `limits`.
    pub fn new(inner: P, limits: SafetyParams) -> Self {
        Self {
            inner,
            limits,
            estop: EStopHandle::default(),
            state: SafetyState::Normal,
            last_tau_nm: 0.0,
            last_position_rad: None,
            last_command_s: None,
            last_good: None,
            tick_s: DEFAULT_TICK_S,
        }
    }

    /// The loop's nominal period (default [`DEFAULT_TICK_S`]): the most time one command may
    /// count for the rate limits, however long ago the previous one was.
    pub fn with_tick_s(mut self, tick_s: f64) -> Self {
        self.tick_s = tick_s;
        self
    }

    /// The software e-stop of this wrapper.
    pub fn estop_handle(&self) -> EStopHandle {
        self.estop.clone()
    }

    /// The wrapped plant.
    pub fn inner(&self) -> &P {
        &self.inner
    }

    /// The wrapped plant, mutably.
    pub fn inner_mut(&mut self) -> &mut P {
        &mut self.inner
    }

    /// What the wrapper is doing.
    pub fn state(&self) -> SafetyState {
        self.state
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<Fault> {
        match self.state {
            SafetyState::Normal => None,
            SafetyState::RampDown { fault, .. } | SafetyState::Off { fault } => Some(fault),
        }
    }

    /// The torque last sent.
    pub fn applied_torque_nm(&self) -> f64 {
        self.last_tau_nm
    }

    /// Clear a latched fault (an operator's decision); refused while the e-stop is pressed.
    pub fn acknowledge(&mut self) -> bool {
        if self.estop.is_pressed() {
            return false;
        }
        self.state = SafetyState::Normal;
        true
    }

    /// Start the smooth ramp to zero torque that ends every run (lifecycle `stop`).
    pub fn begin_stop(&mut self) {
        self.latch(Fault::Stopping);
    }

    fn latch(&mut self, fault: Fault) {
        match (self.state, fault) {
            (
                SafetyState::Off {
                    fault: Fault::EStop,
                },
                _,
            ) => {}
            (_, Fault::EStop) => self.state = SafetyState::Off { fault },
            (SafetyState::Normal, _) => {
                self.state = SafetyState::RampDown {
                    fault,
                    from_nm: self.last_tau_nm,
                    elapsed_s: 0.0,
                }
            }
            _ => {}
        }
    }

    fn check(&self, s: &Sensors) -> Option<Fault> {
        let l = &self.limits;
        let checks = [
            (
                "theta",
                s.theta_rad,
                l.sensor_theta_min_rad,
                l.sensor_theta_max_rad,
            ),
            (
                "omega",
                s.omega_rad_s,
                -l.sensor_max_abs_omega_rad_s,
                l.sensor_max_abs_omega_rad_s,
            ),
            (
                "current",
                s.current_a,
                -l.sensor_max_abs_current_a,
                l.sensor_max_abs_current_a,
            ),
        ];
        for (sensor, value, min, max) in checks {
            if !value.is_finite() {
                return Some(Fault::SensorNotFinite { sensor });
            }
            if value < min || value > max {
                return Some(Fault::SensorOutOfRange { sensor, value });
            }
        }
        None
    }

    fn rate_limited(&self, target_nm: f64, dt_s: f64) -> f64 {
        let step = self.limits.max_torque_rate_nm_per_s * dt_s.min(self.tick_s);
        let max = self.limits.max_torque_nm;
        (self.last_tau_nm + (target_nm - self.last_tau_nm).clamp(-step, step)).clamp(-max, max)
    }

    /// A position target clamped into the angle range and stepped from the last one.
    fn position_limited(&self, theta_rad: f64, omega_rad_s: f64, dt_s: f64) -> Command {
        let l = &self.limits;
        let target = theta_rad.clamp(l.theta_min_rad, l.theta_max_rad);
        let rate = l.max_position_rate_rad_per_s;
        let step = rate * dt_s.min(self.tick_s);
        let from = self
            .last_position_rad
            .or(self.last_good.map(|s| s.theta_rad))
            .unwrap_or(target);
        // The range wins over the step: a target outside it comes back at once.
        let stepped = from + (target - from).clamp(-step, step);
        Command::Position {
            theta_rad: stepped.clamp(l.theta_min_rad, l.theta_max_rad),
            omega_rad_s: omega_rad_s.clamp(-rate, rate),
        }
    }
}

impl<P: Exoskeleton> Exoskeleton for SafePlant<P> {
    /// The reading, checked. After a fault it returns the last good reading so the loop can
    /// go on (the commands are ignored anyway); errors, without latching a fault, only while
    /// there never was a good reading.
    fn read(&mut self, now_s: f64) -> Result<Sensors, PlantError> {
        if self.estop.is_pressed() {
            self.latch(Fault::EStop);
        }
        match self.inner.read(now_s) {
            Ok(s) => {
                if s.estop == EStop::Pressed {
                    self.latch(Fault::EStop);
                }
                match self.check(&s) {
                    Some(fault) => self.latch(fault),
                    None => self.last_good = Some(s),
                }
            }
            Err(PlantError::Timeout { .. }) if self.last_good.is_some() => {}
            // Never connected: no torque was sent, nothing to ramp down; the caller may retry.
            Err(err) if self.last_good.is_none() => return Err(err),
            Err(_) => self.latch(Fault::LinkLost),
        }
        Ok(self.last_good.expect("set above or returned"))
    }

    fn command(&mut self, command: Command, now_s: f64) -> Result<(), PlantError> {
        let dt = self.last_command_s.map_or(0.0, |t| (now_s - t).max(0.0));
        self.last_command_s = Some(now_s);
        if self.estop.is_pressed() {
            self.latch(Fault::EStop);
        }
        if !command.is_finite() {
            self.latch(Fault::CommandNotFinite);
        }
        let out = match self.state {
            SafetyState::Off { .. } => {
                self.last_tau_nm = 0.0;
                Command::Disable
            }
            SafetyState::RampDown {
                fault,
                from_nm,
                elapsed_s,
            } => {
                let elapsed_s = elapsed_s + dt;
                let target = from_nm * (1.0 - smoothstep(elapsed_s / self.limits.ramp_down_s));
                let tau = self.rate_limited(target, dt);
                self.state = if elapsed_s >= self.limits.ramp_down_s && tau == 0.0 {
                    SafetyState::Off { fault }
                } else {
                    SafetyState::RampDown {
                        fault,
                        from_nm,
                        elapsed_s,
                    }
                };
                self.last_tau_nm = tau;
                Command::Torque { tau_nm: tau }
            }
            SafetyState::Normal => match command {
                Command::Disable => {
                    self.last_tau_nm = 0.0;
                    Command::Disable
                }
                Command::Torque { tau_nm } => {
                    let theta = self.last_good.map(|s| s.theta_rad);
                    let outward = match theta {
                        Some(t) if t >= self.limits.theta_max_rad => tau_nm > 0.0,
                        Some(t) if t <= self.limits.theta_min_rad => tau_nm < 0.0,
                        _ => false,
                    };
                    let target = if outward { 0.0 } else { tau_nm };
                    let tau = self.rate_limited(target, dt);
                    self.last_tau_nm = tau;
                    Command::Torque { tau_nm: tau }
                }
                Command::Position {
                    theta_rad,
                    omega_rad_s,
                } => self.position_limited(theta_rad, omega_rad_s, dt),
            },
        };
        self.last_position_rad = match out {
            Command::Position { theta_rad, .. } => Some(theta_rad),
            _ => None,
        };
        self.inner.command(out, now_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test double: returns the readings it is given and records commands.
    #[derive(Default)]
    struct Bench {
        reading: Option<Result<Sensors, ()>>,
        sent: Vec<Command>,
    }

    impl Exoskeleton for Bench {
        fn read(&mut self, _now_s: f64) -> Result<Sensors, PlantError> {
            match self.reading.expect("test sets a reading") {
                Ok(s) => Ok(s),
                Err(()) => Err(PlantError::LinkLost {
                    addr: "bench".into(),
                    missed: 3,
                }),
            }
        }
        fn command(&mut self, command: Command, _now_s: f64) -> Result<(), PlantError> {
            self.sent.push(command);
            Ok(())
        }
    }

    fn ok(theta: f64) -> Sensors {
        Sensors {
            theta_rad: theta,
            omega_rad_s: 0.0,
            current_a: 0.0,
            estop: EStop::Released,
        }
    }

    /// A wrapper already sending `tau` steadily at 1 kHz.
    fn steady(tau: f64) -> (SafePlant<Bench>, f64) {
        let mut p = SafePlant::new(
            Bench {
                reading: Some(Ok(ok(0.5))),
                sent: vec![],
            },
            SafetyParams::default(),
        );
        let mut t = 0.0;
        for _ in 0..1000 {
            p.read(t).unwrap();
            p.command(Command::Torque { tau_nm: tau }, t).unwrap();
            t += 0.001;
        }
        assert!((p.applied_torque_nm() - tau).abs() < 1e-9);
        (p, t)
    }

    fn torque(c: &Command) -> f64 {
        c.torque_nm().expect("torque command")
    }

    #[test]
    fn torque_is_clamped_and_rate_limited() {
        let mut p = SafePlant::new(
            Bench {
                reading: Some(Ok(ok(0.5))),
                sent: vec![],
            },
            SafetyParams::default(),
        );
        p.read(0.0).unwrap();
        p.command(Command::Torque { tau_nm: -500.0 }, 0.0).unwrap();
        p.command(Command::Torque { tau_nm: -500.0 }, 0.001)
            .unwrap();
        // 500 N m/s * 1 ms = 0.5 N m per tick from 0.
        assert_eq!(torque(&p.inner().sent[1]), -0.5);
        for i in 2..1000 {
            p.command(Command::Torque { tau_nm: -500.0 }, i as f64 * 0.001)
                .unwrap();
        }
        assert_eq!(p.applied_torque_nm(), -50.0, "clamped to max_torque_nm");
    }

    #[test]
    fn a_stalled_loop_that_resumes_moves_the_torque_by_one_tick_only() {
        let (mut p, t) = steady(-10.0);
        // 200 ms without a command: the limit is per tick, 500 N m/s * 1 ms = 0.5 N m.
        p.command(Command::Torque { tau_nm: -50.0 }, t + 0.2)
            .unwrap();
        assert_eq!(p.applied_torque_nm(), -10.5);
        // A stalled ramp-down cannot jump to zero either.
        p.inner_mut().reading = Some(Ok(ok(f64::NAN)));
        p.read(t + 0.2).unwrap();
        p.command(Command::Torque { tau_nm: -50.0 }, t + 0.6)
            .unwrap();
        assert!(
            (p.applied_torque_nm() + 10.0).abs() < 1e-9,
            "{}",
            p.applied_torque_nm()
        );
    }

    #[test]
    fn position_targets_step_at_most_one_tick_of_the_position_rate() {
        let mut p = SafePlant::new(
            Bench {
                reading: Some(Ok(ok(0.5))),
                sent: vec![],
            },
            SafetyParams::default(),
        );
        p.read(0.0).unwrap();
        let far = Command::Position {
            theta_rad: 1.5,
            omega_rad_s: 8.0,
        };
        // The first target starts from the measured angle (no time has passed: no step).
        p.command(far, 0.0).unwrap();
        assert_eq!(
            p.inner().sent[0],
            Command::Position {
                theta_rad: 0.5,
                omega_rad_s: 1.0
            }
        );
        // 1 rad/s * 1 ms per tick, also after a 200 ms stall.
        p.command(far, 0.001).unwrap();
        p.command(far, 0.201).unwrap();
        let theta = |c: &Command| match *c {
            Command::Position { theta_rad, .. } => theta_rad,
            _ => panic!("position command expected, got {c:?}"),
        };
        assert!((theta(&p.inner().sent[1]) - 0.501).abs() < 1e-12);
        assert!((theta(&p.inner().sent[2]) - 0.502).abs() < 1e-12);
        // A torque command in between restarts the next position target from the measured angle.
        p.command(Command::Torque { tau_nm: 0.0 }, 0.202).unwrap();
        p.command(far, 0.203).unwrap();
        assert!((theta(&p.inner().sent[4]) - 0.501).abs() < 1e-12);
    }

    macro_rules! sensor_fault {
        ($($name:ident: $s:expr => $fault:pat),* $(,)?) => {$(
            #[test]
            fn $name() {
                let (mut p, mut t) = steady(-20.0);
                p.inner_mut().reading = Some($s);
                p.read(t).unwrap();
                assert!(matches!(p.fault(), Some($fault)), "{:?}", p.fault());
                // The ramp-down ignores the controller, is rate-limited and ends disabled.
                let mut prev = p.applied_torque_nm();
                for _ in 0..1000 {
                    t += 0.001;
                    p.command(Command::Torque { tau_nm: -40.0 }, t).unwrap();
                    let now = p.applied_torque_nm();
                    assert!((now - prev).abs() <= 0.5 + 1e-9 && now.abs() <= prev.abs() + 1e-12);
                    prev = now;
                }
                assert!(matches!(p.state(), SafetyState::Off { .. }));
                assert_eq!(p.inner().sent.last(), Some(&Command::Disable));
            }
        )*};
    }

    sensor_fault! {
        a_nan_angle_ramps_down: Ok(Sensors { theta_rad: f64::NAN, ..ok(0.5) }) => Fault::SensorNotFinite { sensor: "theta" },
        an_infinite_current_ramps_down: Ok(Sensors { current_a: f64::INFINITY, ..ok(0.5) }) => Fault::SensorNotFinite { sensor: "current" },
        an_implausible_angle_ramps_down: Ok(ok(3.0)) => Fault::SensorOutOfRange { sensor: "theta", .. },
        an_implausible_speed_ramps_down: Ok(Sensors { omega_rad_s: 50.0, ..ok(0.5) }) => Fault::SensorOutOfRange { sensor: "omega", .. },
        an_implausible_current_ramps_down: Ok(Sensors { current_a: -100.0, ..ok(0.5) }) => Fault::SensorOutOfRange { sensor: "current", .. },
        a_lost_link_ramps_down: Err(()) => Fault::LinkLost,
    }

    #[test]
    fn a_fault_ramp_down_is_a_smoothstep_over_ramp_down_s() {
        let (mut p, mut t) = steady(-20.0);
        p.inner_mut().reading = Some(Ok(ok(f64::NAN)));
        p.read(t).unwrap();
        for _ in 0..250 {
            t += 0.001;
            p.command(Command::Torque { tau_nm: -20.0 }, t).unwrap();
        }
        // Half of ramp_down_s = 0.5 s: smoothstep(0.5) = 0.5 of the way.
        assert!(
            (p.applied_torque_nm() + 10.0).abs() < 0.1,
            "{}",
            p.applied_torque_nm()
        );
        assert_eq!(p.read(t).unwrap(), ok(0.5), "the last good reading is kept");
    }

    #[test]
    fn a_non_finite_command_ramps_down() {
        let (mut p, t) = steady(-20.0);
        p.command(Command::Torque { tau_nm: f64::NAN }, t + 0.001)
            .unwrap();
        assert_eq!(p.fault(), Some(Fault::CommandNotFinite));
        assert!((p.applied_torque_nm() + 20.0).abs() < 0.5);
    }

    #[test]
    fn the_estop_disables_at_once_and_stays_latched() {
        let (mut p, t) = steady(-20.0);
        let button = p.estop_handle();
        button.press();
        p.command(Command::Torque { tau_nm: -20.0 }, t + 0.001)
            .unwrap();
        assert_eq!(p.inner().sent.last(), Some(&Command::Disable));
        assert_eq!(p.fault(), Some(Fault::EStop));
        assert!(!p.acknowledge(), "no reset while pressed");
        button.release();
        assert!(p.acknowledge());
        assert_eq!(p.fault(), None);
    }

    #[test]
    fn the_board_estop_bit_disables_too() {
        let (mut p, t) = steady(-20.0);
        p.inner_mut().reading = Some(Ok(Sensors {
            estop: EStop::Pressed,
            ..ok(0.5)
        }));
        p.read(t).unwrap();
        p.command(Command::Torque { tau_nm: -20.0 }, t + 0.001)
            .unwrap();
        assert_eq!(p.inner().sent.last(), Some(&Command::Disable));
    }

    #[test]
    fn beyond_the_angle_limits_outward_torque_is_refused_but_inward_passes() {
        let (mut p, mut t) = steady(5.0);
        p.inner_mut().reading = Some(Ok(ok(1.8))); // past theta_max_rad = 1.75
        p.read(t).unwrap();
        for _ in 0..100 {
            t += 0.001;
            p.command(Command::Torque { tau_nm: 5.0 }, t).unwrap();
        }
        assert_eq!(
            p.applied_torque_nm(),
            0.0,
            "flexion torque beyond max flexion is refused"
        );
        for _ in 0..100 {
            t += 0.001;
            p.command(Command::Torque { tau_nm: -5.0 }, t).unwrap();
        }
        assert_eq!(
            p.applied_torque_nm(),
            -5.0,
            "extension back into range passes"
        );
        p.command(
            Command::Position {
                theta_rad: 2.2,
                omega_rad_s: 0.0,
            },
            t,
        )
        .unwrap();
        assert_eq!(
            p.inner().sent.last(),
            Some(&Command::Position {
                theta_rad: 1.75,
                omega_rad_s: 0.0
            })
        );
        assert_eq!(p.fault(), None);
    }
}
