//! The motor driver's own limits, the second layer under the host's [`crate::SafePlant`]: the
//! board enforces them whatever the host sends, so a host bug, a corrupted-but-valid packet or
//! a foreign controller that passed the link checks cannot drive the motor beyond them.
//!
//! ```text
//! target  = clamp(tau_cmd, +-max_torque)                  Torque
//!         = clamp(kp (theta* - theta) + kd (omega* - omega), +-max_torque)   Position (the board's servo)
//! applied = applied + clamp(target - applied, +-max_rate dt)    every update, dt since the last
//! no command for command_timeout -> Off (zero torque at once, like Disable and the e-stop)
//! ```
//! The rate limit runs on the board's clock between packets too, so one packet asking for a
//! 50 N m step moves the torque by `max_rate dt` per update, not at once.

use serde::{Deserialize, Serialize};

use crate::plant::Command;

/// The board's limits and its position servo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveLimits {
    /// Largest |torque| the board applies (above the host's 50 N m, so it acts only when the
    /// host fails; well under the drive's 30 A, about 135 N m).
    pub max_torque_nm: f64,
    /// Largest |d torque / dt| the board applies (twice the host's 500 N m/s, likewise).
    pub max_torque_rate_nm_per_s: f64,
    /// No accepted command for this long: zero torque (motor off) until the next command.
    pub command_timeout_ms: u64,
    /// Position servo stiffness (position commands).
    pub position_kp_nm_per_rad: f64,
    /// Position servo damping.
    pub position_kd_nm_s_per_rad: f64,
}

impl Default for DriveLimits {
    fn default() -> Self {
        Self {
            max_torque_nm: 60.0,
            max_torque_rate_nm_per_s: 1000.0,
            command_timeout_ms: 100,
            position_kp_nm_per_rad: 300.0,
            position_kd_nm_s_per_rad: 20.0,
        }
    }
}

impl DriveLimits {
    /// A message naming the first value that is not usable.
    pub fn problem(&self) -> Option<String> {
        let positive = [
            ("max_torque_nm", self.max_torque_nm),
            ("max_torque_rate_nm_per_s", self.max_torque_rate_nm_per_s),
        ];
        let gains = [
            ("position_kp_nm_per_rad", self.position_kp_nm_per_rad),
            ("position_kd_nm_s_per_rad", self.position_kd_nm_s_per_rad),
        ];
        positive
            .iter()
            .find(|(_, v)| !(v.is_finite() && *v > 0.0))
            .or_else(|| gains.iter().find(|(_, v)| !(v.is_finite() && *v >= 0.0)))
            .map(|(name, v)| format!("{name} = {v} must be finite and positive"))
            .or_else(|| {
                (self.command_timeout_ms == 0).then(|| "command_timeout_ms must be positive".into())
            })
    }
}

/// What the board was last told.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Target {
    Off,
    Torque(f64),
    Position { theta_rad: f64, omega_rad_s: f64 },
}

/// The driver's state: the last command, the torque it applies, and the command expiry.
#[derive(Debug, Clone)]
pub struct Drive {
    limits: DriveLimits,
    target: Target,
    applied_nm: f64,
    last_command_s: Option<f64>,
    last_update_s: Option<f64>,
    expired: bool,
}

impl Drive {
    /// Motor off, no command yet.
    pub fn new(limits: DriveLimits) -> Self {
        Self {
            limits,
            target: Target::Off,
            applied_nm: 0.0,
            last_command_s: None,
            last_update_s: None,
            expired: false,
        }
    }

    /// A command accepted at `now_s` (finite: the link refuses the others).
    pub fn accept(&mut self, command: Command, now_s: f64) {
        self.target = match command {
            Command::Disable => Target::Off,
            Command::Torque { tau_nm } => Target::Torque(tau_nm),
            Command::Position {
                theta_rad,
                omega_rad_s,
            } => Target::Position {
                theta_rad,
                omega_rad_s,
            },
        };
        self.last_command_s = Some(now_s);
        self.expired = false;
    }

    /// Whether the last command expired (reported to the host in every State).
    pub fn expired(&self) -> bool {
        self.expired
    }

    /// The torque applied now.
    pub fn applied_nm(&self) -> f64 {
        self.applied_nm
    }

    /// Advance to `now_s` with the joint at `theta_rad`, `omega_rad_s`: the command for the
    /// motor, and whether the last command expired in this update.
    pub fn update(&mut self, now_s: f64, theta_rad: f64, omega_rad_s: f64) -> (Command, bool) {
        let timeout_s = self.limits.command_timeout_ms as f64 / 1000.0;
        let newly_expired = match self.last_command_s {
            Some(at) if !self.expired && now_s - at > timeout_s => {
                self.expired = true;
                self.target = Target::Off;
                true
            }
            _ => false,
        };
        let dt = self
            .last_update_s
            .map_or(0.0, |t| (now_s - t).clamp(0.0, timeout_s));
        self.last_update_s = Some(now_s);
        let l = &self.limits;
        let wanted = match self.target {
            Target::Off => {
                self.applied_nm = 0.0;
                return (Command::Disable, newly_expired);
            }
            Target::Torque(tau) => tau,
            Target::Position {
                theta_rad: goal,
                omega_rad_s: speed,
            } => {
                l.position_kp_nm_per_rad * (goal - theta_rad)
                    + l.position_kd_nm_s_per_rad * (speed - omega_rad_s)
            }
        };
        let target = if wanted.is_finite() { wanted } else { 0.0 };
        let target = target.clamp(-l.max_torque_nm, l.max_torque_nm);
        let step = l.max_torque_rate_nm_per_s * dt;
        self.applied_nm += (target - self.applied_nm).clamp(-step, step);
        (
            Command::Torque {
                tau_nm: self.applied_nm,
            },
            newly_expired,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn torque(c: Command) -> f64 {
        c.torque_nm().expect("a torque or disable")
    }

    /// Equal to a micro-newton-metre (the steps sum in floating point).
    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-6
    }

    /// A drive of the default limits, updated at 0 and given `command` then.
    fn started(command: Command) -> Drive {
        let mut drive = Drive::new(DriveLimits::default());
        drive.update(0.0, 0.0, 0.0);
        drive.accept(command, 0.0);
        drive
    }

    /// Updates every millisecond from `from_s` for `ms` ms; the last output.
    fn run(drive: &mut Drive, from_s: f64, ms: usize) -> f64 {
        let mut out = 0.0;
        for i in 1..=ms {
            out = torque(drive.update(from_s + i as f64 * 1e-3, 0.0, 0.0).0);
        }
        out
    }

    #[test]
    fn a_torque_beyond_the_boards_limit_is_clamped() {
        let mut drive = started(Command::Torque { tau_nm: 1000.0 });
        assert_eq!(run(&mut drive, 0.0, 90), 60.0);
        drive.accept(Command::Torque { tau_nm: -1000.0 }, 0.09);
        let tau = run(&mut drive, 0.09, 95);
        assert!(close(tau, -35.0), "1 N m per ms from +60: {tau}");
    }

    #[test]
    fn a_step_in_one_packet_moves_the_torque_at_the_rate_limit() {
        let mut drive = started(Command::Torque { tau_nm: -50.0 });
        let mut prev = 0.0;
        for i in 1..=60 {
            let tau = torque(drive.update(i as f64 * 1e-3, 0.0, 0.0).0);
            assert!((tau - prev).abs() <= 1.0 + 1e-9, "{prev} -> {tau} in 1 ms");
            prev = tau;
        }
        assert!(
            close(prev, -50.0),
            "reached after 50 ms at 1000 N m/s: {prev}"
        );
        // Updates 5 ms apart move it by 5 ms' worth.
        drive.accept(Command::Torque { tau_nm: 50.0 }, 0.06);
        let tau = torque(drive.update(0.065, 0.0, 0.0).0);
        assert!(close(tau, -45.0), "{tau}");
    }

    #[test]
    fn no_command_for_the_timeout_means_zero_torque_until_the_next() {
        let mut drive = started(Command::Torque { tau_nm: -20.0 });
        assert_eq!(run(&mut drive, 0.0, 100), -20.0);
        assert!(!drive.expired(), "exactly 100 ms is not over the timeout");
        let (out, newly) = drive.update(0.1005, 0.0, 0.0);
        assert_eq!(out, Command::Disable);
        assert!(newly && drive.expired());
        assert_eq!(drive.applied_nm(), 0.0);
        let (_, again) = drive.update(0.2, 0.0, 0.0);
        assert!(!again, "an expiry is counted once");
        // The next command re-arms it and ramps from zero.
        drive.accept(Command::Torque { tau_nm: -20.0 }, 0.2);
        assert!(!drive.expired());
        let tau = run(&mut drive, 0.2, 5);
        assert!(close(tau, -5.0), "{tau}");
    }

    #[test]
    fn the_position_servo_is_held_to_the_same_limits() {
        // 300 N m/rad x 1 rad asks for 300 N m: clamped to 60, reached at the rate limit.
        let goal = Command::Position {
            theta_rad: 1.0,
            omega_rad_s: 0.0,
        };
        let mut drive = started(goal);
        assert!(close(torque(drive.update(0.001, 0.0, 0.0).0), 1.0));
        assert!(close(run(&mut drive, 0.001, 80), 60.0));
        // Near the goal the servo's own torque passes (rate permitting).
        drive.accept(goal, 0.15);
        assert!(close(torque(drive.update(0.2, 0.99, 0.0).0), 3.0));
    }

    #[test]
    fn unusable_limits_are_named() {
        assert_eq!(DriveLimits::default().problem(), None);
        let bad = DriveLimits {
            max_torque_rate_nm_per_s: f64::NAN,
            ..DriveLimits::default()
        };
        assert!(bad.problem().unwrap().contains("max_torque_rate_nm_per_s"));
    }
}
