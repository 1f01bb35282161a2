//! The plant interface: what every exoskeleton (simulated or real) offers the control loop.
//!
//! Conventions: theta is the trunk angle from vertical (rad, flexion positive); torques are in
//! the same joint frame (positive flexes), so assistance against gravity is negative. Time is
//! passed in by the caller (injected clock); a plant never reads a clock itself.

pub(crate) mod board;
pub(crate) mod drive;
pub(crate) mod sim;
pub(crate) mod udp;
pub mod wire;

use serde::{Deserialize, Serialize};

use crate::error::PlantError;
use crate::params::MotorParams;

/// The e-stop input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub enum EStop {
    /// Not pressed.
    #[default]
    Released,
    /// Pressed: torque off now.
    Pressed,
}

/// One reading of the device's sensors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sensors {
    /// Encoder angle.
    pub theta_rad: f64,
    /// Joint speed.
    pub omega_rad_s: f64,
    /// Motor current (signed, positive drives flexion).
    pub current_a: f64,
    /// The hardware e-stop.
    pub estop: EStop,
}

/// What the loop asks the device to do until the next command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// Motor off (no torque).
    Disable,
    /// Joint torque.
    Torque {
        /// Torque, joint frame.
        tau_nm: f64,
    },
    /// Joint position, tracked by the board's own servo.
    Position {
        /// Target angle.
        theta_rad: f64,
        /// Target speed (feed-forward).
        omega_rad_s: f64,
    },
}

impl Command {
    /// The torque if this is a torque command; 0 for `Disable`.
    pub fn torque_nm(&self) -> Option<f64> {
        match *self {
            Command::Disable => Some(0.0),
            Command::Torque { tau_nm } => Some(tau_nm),
            Command::Position { .. } => None,
        }
    }

    /// Whether every value in the command is finite (NaN or infinity is never a command).
    pub fn is_finite(&self) -> bool {
        match *self {
            Command::Disable => true,
            Command::Torque { tau_nm } => tau_nm.is_finite(),
            Command::Position {
                theta_rad,
                omega_rad_s,
            } => theta_rad.is_finite() && omega_rad_s.is_finite(),
        }
    }
}

/// An exoskeleton joint: read the sensors, command torque or position.
pub trait Exoskeleton {
    /// The sensors at `now_s`. A simulated plant advances its physics to `now_s` under the
    /// command last given (zero-order hold).
    fn read(&mut self, now_s: f64) -> Result<Sensors, PlantError>;
    /// Apply `command` from `now_s` on.
    fn command(&mut self, command: Command, now_s: f64) -> Result<(), PlantError>;
}

impl<P: Exoskeleton + ?Sized> Exoskeleton for Box<P> {
    fn read(&mut self, now_s: f64) -> Result<Sensors, PlantError> {
        (**self).read(now_s)
    }
    fn command(&mut self, command: Command, now_s: f64) -> Result<(), PlantError> {
        (**self).command(command, now_s)
    }
}

/// Joint torque from motor current, the device having no torque sensor (SPEC 6):
///
/// ```text
/// tau_motor = k_t N eta i - (tau_c tanh(omega / omega_eps) + b omega)
/// tau_meas  = -tau_motor
/// ```
/// tau_meas is the torque the user exerts on the device: with the device's own inertia
/// neglected, it balances the motor's output torque.
#[derive(Debug, Clone, PartialEq)]
pub struct TorqueEstimator {
    motor: MotorParams,
}

impl TorqueEstimator {
    /// An estimator for one drive.
    pub fn new(motor: MotorParams) -> Self {
        Self { motor }
    }

    /// The motor's output torque at the joint.
    pub fn motor_torque_nm(&self, current_a: f64, omega_rad_s: f64) -> f64 {
        self.motor.nm_per_a() * current_a - self.motor.friction_nm(omega_rad_s)
    }

    /// tau_meas: the user's torque on the device.
    pub fn tau_meas_nm(&self, current_a: f64, omega_rad_s: f64) -> f64 {
        -self.motor_torque_nm(current_a, omega_rad_s)
    }

    /// The current that makes `tau_nm` at the joint before friction (what a board's current
    /// loop is asked for).
    pub fn current_for_a(&self, tau_nm: f64) -> f64 {
        tau_nm / self.motor.nm_per_a()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimated_torque_inverts_the_current_model() {
        let m = MotorParams::default();
        let est = TorqueEstimator::new(m.clone());
        // 0.1 N m/A * 50 * 0.9 = 4.5 N m/A; at rest friction is 0.
        assert!((est.motor_torque_nm(2.0, 0.0) - 9.0).abs() < 1e-12);
        assert!((est.tau_meas_nm(2.0, 0.0) + 9.0).abs() < 1e-12);
        // Moving at 1 rad/s: tanh(20) * 0.6 + 0.3 = 0.9 N m of friction.
        let f = 0.6 * (1.0f64 / 0.05).tanh() + 0.3;
        assert!((est.motor_torque_nm(2.0, 1.0) - (9.0 - f)).abs() < 1e-12);
        assert!((est.current_for_a(9.0) - 2.0).abs() < 1e-12);
    }
}
