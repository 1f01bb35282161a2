//! Variable admittance (SPEC 6):
//!
//! ```text
//! M theta_d'' + C theta_d' + K (theta_d - theta_ref) = tau_meas + tau_ass
//! soft: K = 0,      C = C_soft
//! hard: K = K_hard, C = 2 zeta sqrt(M K_hard)
//! ```
//! - **Mode rule** (the SPEC names the modes, ramps and hold but not the switching condition;
//!   this is ours): the user standing or bending still (|theta'| <= omega_step) gets the hard
//!   mode, which holds the posture; moving faster than omega_step returns to soft, but only
//!   after T_hold in hard mode, so a short pause or a reversal does not chatter.
//! - **Ramps**: K moves to its new value with smoothstep over T_K from its value at the switch;
//!   C follows K linearly, `C = C_soft + (K / K_hard) (C_hard - C_soft)`, so both arrive
//!   together and C is C_soft at K = 0 and C_hard at K = K_hard.
//! - **Reference**: theta_ref is set to theta_d on entering hard mode; while |theta'| >
//!   omega_step it steps by delta_theta in the direction of motion whenever theta_d has got a
//!   whole step ahead of it, so the spring never pulls back by more than K delta_theta.
//! - **Integration**: backward (implicit) Euler on the damping and spring terms,
//!   `omega' = (omega + dt/M (F - K (theta - theta_ref))) / (1 + dt C/M + dt^2 K/M)`,
//!   `theta' = theta + dt omega'`, which is stable for every dt > 0, M > 0, C, K >= 0.

use serde::{Deserialize, Serialize};

use crate::params::AdmittanceParams;
use crate::ramp::Ramp;

/// Admittance mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Mode {
    /// K = 0, light damping: the device follows the user.
    Soft,
    /// K = K_hard, critical-ish damping: the device holds theta_ref.
    Hard,
}

/// One tick's input, torques in the joint frame (flexion positive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdmittanceInput {
    /// Measured trunk speed (selects the mode and the reference steps).
    pub omega_rad_s: f64,
    /// Human-on-device torque estimated from motor current.
    pub tau_meas_nm: f64,
    /// Assistance torque (negative: extension).
    pub tau_ass_nm: f64,
}

/// One tick's output: the trajectory the device should follow.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AdmittanceOutput {
    /// theta_d.
    pub theta_d_rad: f64,
    /// theta_d'.
    pub omega_d_rad_s: f64,
    /// Current mode.
    pub mode: Mode,
    /// Current stiffness.
    pub k_nm_per_rad: f64,
    /// Current damping.
    pub c_nm_s_per_rad: f64,
    /// Current spring reference.
    pub theta_ref_rad: f64,
}

/// The admittance state.
#[derive(Debug, Clone, PartialEq)]
pub struct Admittance {
    p: AdmittanceParams,
    theta_d: f64,
    omega_d: f64,
    theta_ref: f64,
    mode: Mode,
    time_in_mode_s: f64,
    k: Ramp,
}

impl Admittance {
    /// Soft mode at rest at `theta_rad` (lifecycle `start`).
    pub fn new(p: AdmittanceParams, theta_rad: f64) -> Self {
        Self {
            theta_d: theta_rad,
            omega_d: 0.0,
            theta_ref: theta_rad,
            mode: Mode::Soft,
            time_in_mode_s: 0.0,
            k: Ramp::new(p.t_k_s, 0.0),
            p,
        }
    }

    /// Back to soft and at rest at `theta_rad` (lifecycle `stop`/`start`).
    pub fn reset(&mut self, theta_rad: f64) {
        *self = Self::new(self.p.clone(), theta_rad);
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Advance one tick of `dt_s`.
    pub fn update(&mut self, input: AdmittanceInput, dt_s: f64) -> AdmittanceOutput {
        let p = &self.p;
        let moving = input.omega_rad_s.abs() > p.omega_step_rad_s;
        self.time_in_mode_s += dt_s;
        let next = match self.mode {
            Mode::Soft if !moving => Some(Mode::Hard),
            Mode::Hard if moving && self.time_in_mode_s >= p.t_hold_s => Some(Mode::Soft),
            _ => None,
        };
        if let Some(mode) = next {
            self.mode = mode;
            self.time_in_mode_s = 0.0;
            self.k.retarget();
            if mode == Mode::Hard {
                self.theta_ref = self.theta_d;
            }
        }
        let k_target = match self.mode {
            Mode::Soft => 0.0,
            Mode::Hard => p.k_hard_nm_per_rad,
        };
        let k = self.k.update(k_target, dt_s).max(0.0);
        let c_hard = p.c_hard_nm_s_per_rad();
        let share = if p.k_hard_nm_per_rad > 0.0 {
            k / p.k_hard_nm_per_rad
        } else {
            0.0
        };
        let c = p.c_soft_nm_s_per_rad + share * (c_hard - p.c_soft_nm_s_per_rad);

        if moving {
            let dir = input.omega_rad_s.signum();
            if (self.theta_d - self.theta_ref) * dir >= p.delta_theta_ref_rad {
                self.theta_ref += dir * p.delta_theta_ref_rad;
            }
        }
        if self.mode == Mode::Soft && self.k.is_settled() {
            // K = 0: the reference has no effect; keep it with theta_d so hard mode starts
            // without a pull.
            self.theta_ref = self.theta_d;
        }

        let m = p.m_kg_m2;
        let force = input.tau_meas_nm + input.tau_ass_nm;
        let force = if force.is_finite() { force } else { 0.0 };
        let spring = k * (self.theta_d - self.theta_ref);
        self.omega_d = (self.omega_d + dt_s / m * (force - spring))
            / (1.0 + dt_s * c / m + dt_s * dt_s * k / m);
        self.theta_d += dt_s * self.omega_d;
        AdmittanceOutput {
            theta_d_rad: self.theta_d,
            omega_d_rad_s: self.omega_d,
            mode: self.mode,
            k_nm_per_rad: k,
            c_nm_s_per_rad: c,
            theta_ref_rad: self.theta_ref,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(adm: &mut Admittance, omega: f64, force: f64, ticks: usize) -> AdmittanceOutput {
        let mut out = None;
        for _ in 0..ticks {
            out = Some(adm.update(
                AdmittanceInput {
                    omega_rad_s: omega,
                    tau_meas_nm: force,
                    tau_ass_nm: 0.0,
                },
                0.001,
            ));
        }
        out.unwrap()
    }

    #[test]
    fn soft_mode_is_a_damper_reaching_force_over_c() {
        let p = AdmittanceParams::default();
        let mut adm = Admittance::new(p, 0.0);
        // Moving: stays soft. Terminal speed of M w' + C w = F is F / C = 10 / 5 = 2 rad/s.
        let out = run(&mut adm, 1.0, 10.0, 3000);
        assert_eq!(out.mode, Mode::Soft);
        assert_eq!(out.k_nm_per_rad, 0.0);
        assert!((out.omega_d_rad_s - 2.0).abs() < 1e-3, "{out:?}");
    }

    #[test]
    fn hard_mode_ramps_k_over_t_k_and_settles_at_force_over_k() {
        let p = AdmittanceParams::default();
        let mut adm = Admittance::new(p.clone(), 0.0);
        let half = run(&mut adm, 0.0, 4.0, 200);
        assert_eq!(half.mode, Mode::Hard);
        // smoothstep(0.5) = 0.5 of K_hard at T_K / 2.
        assert!((half.k_nm_per_rad - 20.0).abs() < 0.3, "{half:?}");
        let out = run(&mut adm, 0.0, 4.0, 5000);
        assert!((out.k_nm_per_rad - 40.0).abs() < 1e-12);
        assert!((out.c_nm_s_per_rad - p.c_hard_nm_s_per_rad()).abs() < 1e-12);
        // Static deflection F / K = 4 / 40 = 0.1 rad from the reference.
        assert!(
            (out.theta_d_rad - out.theta_ref_rad - 0.1).abs() < 1e-6,
            "{out:?}"
        );
    }

    #[test]
    fn hold_time_keeps_hard_mode_and_the_reference_steps_with_the_motion() {
        let p = AdmittanceParams::default();
        let mut adm = Admittance::new(p.clone(), 0.0);
        run(&mut adm, 0.0, 0.0, 10);
        assert_eq!(adm.mode(), Mode::Hard);
        // Push while moving, for less than T_hold: still hard, and theta_ref ratchets along.
        let out = run(&mut adm, 0.5, 30.0, 400);
        assert_eq!(out.mode, Mode::Hard);
        assert!(out.theta_d_rad > 0.2, "{out:?}");
        let lag = out.theta_d_rad - out.theta_ref_rad;
        assert!(
            (0.0..p.delta_theta_ref_rad + 1e-9).contains(&lag),
            "spring stretch {lag}"
        );
        let steps = out.theta_ref_rad / p.delta_theta_ref_rad;
        assert!(
            (steps - steps.round()).abs() < 1e-9,
            "theta_ref moves in whole steps: {steps}"
        );
        let out = run(&mut adm, 0.5, 30.0, 200);
        assert_eq!(out.mode, Mode::Soft, "after T_hold, motion returns to soft");
    }

    #[test]
    fn implicit_integration_stays_bounded_even_at_a_huge_step() {
        let p = AdmittanceParams {
            k_hard_nm_per_rad: 1e4,
            ..AdmittanceParams::default()
        };
        let mut adm = Admittance::new(p, 0.0);
        let mut out = adm.update(
            AdmittanceInput {
                omega_rad_s: 0.0,
                tau_meas_nm: 1.0,
                tau_ass_nm: 0.0,
            },
            0.5,
        );
        for _ in 0..100 {
            out = adm.update(
                AdmittanceInput {
                    omega_rad_s: 0.0,
                    tau_meas_nm: 1.0,
                    tau_ass_nm: 0.0,
                },
                0.5,
            );
        }
        assert!(
            out.theta_d_rad.is_finite() && out.theta_d_rad.abs() < 1.0,
            "{out:?}"
        );
    }
}
