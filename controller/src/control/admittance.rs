//! Variable admittance (SPEC 6, the paper's rule), about a reference that travels with the user:
//!
//! ```text
//! M (theta_d'' - alpha_ref) + C(t) (theta_d' - omega_ref) + K(t) (theta_d - theta_ref) = tau_meas + tau_ass
//! Soft: K = 0,      C = C_soft                 the user idle or moving slowly (backdrivable)
//! Hard: K = K_hard, C = 2 zeta sqrt(M K_hard)  the user starts a faster motion
//! C(t) = max(C_soft, 2 zeta sqrt(M K(t)))      through the ramp
//! omega_ref = theta'   while the reference leads (|theta'| > omega_th), else 0
//! alpha_ref = theta''  the user's acceleration (low-passed over T_acc, within +-a_max)
//! ```
//! - **Mode rule**: |theta'| > omega_th (0.2 rad/s) switches Soft -> Hard in that tick. Hard
//!   -> Soft needs the user slow for a whole T_hold, so a pause mid-lift or a reversal through
//!   zero speed does not drop the stiffness and bring it straight back.
//! - **Ramps**: K moves to its new value with smoothstep over T_K from its value at the
//!   switch; C follows K through the damping-ratio rule, floored at C_soft, so the damping
//!   ratio is zeta whenever the spring dominates and the device never feels lighter than in
//!   Soft mode (a linear C blend would give zeta > 1 early in the ramp and no physical ratio).
//! - **Lead step**: while |theta'| > omega_th the reference sits one step delta_theta (0.07
//!   rad) *ahead* of theta_d in the direction of motion. A new step is taken at the end of the
//!   tick in which theta_d catches up with theta_ref (or the motion reverses), measured from
//!   theta_d, so the lead stays within (0, delta_theta] and the spring torque
//!   `K (theta_ref - theta_d)` always has the sign of the motion: one step per delta_theta
//!   travelled, at most one per tick. When slow, theta_ref follows theta_d (the spring rests).
//! - **What M and C act on** (issue 36: the device pushed against the lift). The damping-ratio
//!   rule makes M, C and K one second-order system of ratio zeta: the system of the admittance
//!   *about its reference*. While the reference leads it travels with the user (one step per
//!   delta_theta travelled, so on average at theta'), so C acts on theta_d' - theta'. A damper
//!   to ground instead braked every lift by C theta' (8 N m s/rad x 1.5 rad/s = 12 N m), which
//!   the lead spring (at most K delta_theta = 2.8 N m, and nothing while K ramps in over T_K,
//!   just when the lift accelerates) could not outweigh. Likewise M acts on the acceleration
//!   relative to the user's: an inertia to ground is felt as M theta'' against every
//!   acceleration (2.3 N m at this task's 4.6 rad/s^2, 9 N m in a 0.6 s bend). What remains
//!   to ground is the Soft feel, C_soft on theta_d' while the user is slow, and the damping
//!   while Hard holds through a pause: at most C omega_th (1.0 and 1.6 N m).
//! - **Integration**: backward (implicit) Euler on the damping and spring terms,
//!   `omega' = (omega + dt/M (F + M alpha_ref + C omega_ref - K (theta - theta_ref))) / (1 + dt C/M + dt^2 K/M)`,
//!   `theta' = theta + dt omega'`, which is stable for every dt > 0, M > 0, C, K >= 0.

use serde::{Deserialize, Serialize};

use crate::params::AdmittanceParams;
use crate::ramp::Ramp;

/// Admittance mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Mode {
    /// K = 0, C = C_soft: the user is idle or slow and the device is backdrivable.
    Soft,
    /// K = K_hard, C = 2 zeta sqrt(M K): the user moves fast and the leading spring helps.
    Hard,
}

/// One tick's input, torques in the joint frame (flexion positive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdmittanceInput {
    /// Measured trunk speed (selects the mode and the lead steps).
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
    /// How long |theta'| has stayed at or below omega_th (the Hard -> Soft hold).
    slow_for_s: f64,
    k: Ramp,
    /// The last speed reading, for the user's acceleration.
    last_omega: Option<f64>,
    /// alpha_ref: the user's acceleration, low-passed.
    alpha_ref: f64,
}

impl Admittance {
    /// Soft mode at rest at `theta_rad` (lifecycle `start`).
    pub fn new(p: AdmittanceParams, theta_rad: f64) -> Self {
        Self {
            theta_d: theta_rad,
            omega_d: 0.0,
            theta_ref: theta_rad,
            mode: Mode::Soft,
            slow_for_s: 0.0,
            k: Ramp::new(p.t_k_s, 0.0),
            last_omega: None,
            alpha_ref: 0.0,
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
        let moving = input.omega_rad_s.abs() > self.p.omega_step_rad_s;
        self.switch_mode(moving, dt_s);
        let k_target = match self.mode {
            Mode::Soft => 0.0,
            Mode::Hard => self.p.k_hard_nm_per_rad,
        };
        let k = self.k.update(k_target, dt_s).max(0.0);
        let c = self.p.damping_nm_s_per_rad(k);

        let m = self.p.m_kg_m2;
        let force = input.tau_meas_nm + input.tau_ass_nm;
        let force = if force.is_finite() { force } else { 0.0 };
        let spring = k * (self.theta_d - self.theta_ref);
        // The reference travels with the user (see the module docs).
        let omega_ref = if moving && input.omega_rad_s.is_finite() {
            input.omega_rad_s
        } else {
            0.0
        };
        let alpha_ref = self.user_acceleration(input.omega_rad_s, dt_s);
        self.omega_d = (self.omega_d + dt_s / m * (force + m * alpha_ref + c * omega_ref - spring))
            / (1.0 + dt_s * c / m + dt_s * dt_s * k / m);
        self.theta_d += dt_s * self.omega_d;
        // After the step, so the next tick's spring sees a reference strictly ahead.
        self.lead(moving, input.omega_rad_s);
        AdmittanceOutput {
            theta_d_rad: self.theta_d,
            omega_d_rad_s: self.omega_d,
            mode: self.mode,
            k_nm_per_rad: k,
            c_nm_s_per_rad: c,
            theta_ref_rad: self.theta_ref,
        }
    }

    /// alpha_ref: the user's acceleration from successive speed readings, low-passed over
    /// `accel_filter_s` and bounded, so a glitch in one reading cannot throw the admittance.
    fn user_acceleration(&mut self, omega_rad_s: f64, dt_s: f64) -> f64 {
        let raw = match self.last_omega {
            Some(w) if omega_rad_s.is_finite() && dt_s > 0.0 => (omega_rad_s - w) / dt_s,
            _ => 0.0,
        };
        self.last_omega = omega_rad_s.is_finite().then_some(omega_rad_s);
        let max = self.p.max_ref_accel_rad_s2;
        let raw = raw.clamp(-max, max);
        self.alpha_ref += (raw - self.alpha_ref) * dt_s / (self.p.accel_filter_s + dt_s);
        self.alpha_ref
    }

    /// Soft -> Hard at once on a fast motion; Hard -> Soft after T_hold of slow motion.
    fn switch_mode(&mut self, moving: bool, dt_s: f64) {
        self.slow_for_s = if moving { 0.0 } else { self.slow_for_s + dt_s };
        let next = match self.mode {
            Mode::Soft if moving => Some(Mode::Hard),
            Mode::Hard if !moving && self.slow_for_s >= self.p.t_hold_s => Some(Mode::Soft),
            _ => None,
        };
        if let Some(mode) = next {
            self.mode = mode;
            self.k.retarget();
        }
    }

    /// The lead update step: theta_ref one step ahead of theta_d while moving, with it when
    /// slow.
    fn lead(&mut self, moving: bool, omega: f64) {
        if !moving {
            self.theta_ref = self.theta_d;
            return;
        }
        let dir = omega.signum();
        if (self.theta_ref - self.theta_d) * dir <= 0.0 {
            self.theta_ref = self.theta_d + dir * self.p.delta_theta_ref_rad;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ramp::smoothstep;

    const DT: f64 = 0.001;

    fn tick(adm: &mut Admittance, omega: f64, force: f64) -> AdmittanceOutput {
        adm.update(
            AdmittanceInput {
                omega_rad_s: omega,
                tau_meas_nm: force,
                tau_ass_nm: 0.0,
            },
            DT,
        )
    }

    fn run(adm: &mut Admittance, omega: f64, force: f64, ticks: usize) -> AdmittanceOutput {
        let mut out = None;
        for _ in 0..ticks {
            out = Some(tick(adm, omega, force));
        }
        out.unwrap()
    }

    #[test]
    fn an_idle_or_slow_user_stays_soft_a_pure_damper_reaching_force_over_c() {
        let p = AdmittanceParams::default();
        let mut adm = Admittance::new(p.clone(), 0.0);
        // Slow (0.15 rad/s < 0.2) for 3 s: soft all the way. Terminal speed of M w' + C w = F is
        // F / C = 10 / 5 = 2 rad/s.
        for _ in 0..3000 {
            let out = tick(&mut adm, 0.15, 10.0);
            assert_eq!(out.mode, Mode::Soft);
            assert_eq!(out.k_nm_per_rad, 0.0);
            assert_eq!(out.c_nm_s_per_rad, p.c_soft_nm_s_per_rad);
            assert_eq!(
                out.theta_ref_rad, out.theta_d_rad,
                "the spring rests when slow"
            );
        }
        assert!((adm.omega_d - 2.0).abs() < 1e-3, "{}", adm.omega_d);
    }

    #[test]
    fn a_fast_start_goes_hard_within_one_tick() {
        let mut adm = Admittance::new(AdmittanceParams::default(), 0.0);
        run(&mut adm, 0.0, 0.0, 100);
        assert_eq!(adm.mode(), Mode::Soft);
        let out = tick(&mut adm, 0.21, 0.0);
        assert_eq!(out.mode, Mode::Hard, "the first fast tick switches");
    }

    #[test]
    fn hard_holds_for_t_hold_after_the_motion_slows_then_returns_to_soft() {
        let p = AdmittanceParams::default();
        let mut adm = Admittance::new(p.clone(), 0.0);
        run(&mut adm, 0.5, 0.0, 50);
        assert_eq!(adm.mode(), Mode::Hard);
        let hold_ticks = (p.t_hold_s / DT).round() as usize;
        // A short pause (half of T_hold) and fast again: never soft.
        for _ in 0..hold_ticks / 2 {
            assert_eq!(tick(&mut adm, 0.0, 0.0).mode, Mode::Hard);
        }
        run(&mut adm, -0.5, 0.0, 10);
        // Slow: Hard for T_hold less one tick, Soft from the tick that completes it.
        for _ in 0..hold_ticks - 1 {
            assert_eq!(tick(&mut adm, 0.1, 0.0).mode, Mode::Hard);
        }
        assert_eq!(tick(&mut adm, 0.1, 0.0).mode, Mode::Soft);
    }

    #[test]
    fn k_follows_the_smoothstep_over_t_k_and_c_the_damping_ratio_rule_through_the_ramp() {
        let p = AdmittanceParams::default();
        let mut adm = Admittance::new(p.clone(), 0.0);
        let ramp_ticks = (p.t_k_s / DT).round() as usize;
        let mut worst_k: f64 = 0.0;
        let mut worst_c: f64 = 0.0;
        for i in 1..=ramp_ticks + 100 {
            let out = tick(&mut adm, 0.5, 0.0);
            let k = p.k_hard_nm_per_rad * smoothstep(i as f64 * DT / p.t_k_s);
            let c = (2.0 * p.zeta_hard * (p.m_kg_m2 * k).sqrt()).max(p.c_soft_nm_s_per_rad);
            worst_k = worst_k.max((out.k_nm_per_rad - k).abs());
            worst_c = worst_c.max((out.c_nm_s_per_rad - c).abs());
        }
        assert!(
            worst_k < 1e-9 && worst_c < 1e-9,
            "K off by {worst_k}, C off by {worst_c}"
        );
        assert_eq!(adm.k.output(), p.k_hard_nm_per_rad);
        // The floor matters early in the ramp (2 zeta sqrt(M K) < C_soft below K = 15.4) and
        // not at K_hard (C_hard = 8.05 > C_soft).
        assert_eq!(p.damping_nm_s_per_rad(1.0), p.c_soft_nm_s_per_rad);
        assert!((p.c_hard_nm_s_per_rad() - 1.8 * 20f64.sqrt()).abs() < 1e-12);
        // And back down: Soft after T_hold, then K falls along the same smoothstep.
        let hold_ticks = (p.t_hold_s / DT).round() as usize;
        run(&mut adm, 0.0, 0.0, hold_ticks);
        assert_eq!(adm.mode(), Mode::Soft);
        let half = run(&mut adm, 0.0, 0.0, ramp_ticks / 2);
        assert!(
            (half.k_nm_per_rad - 0.5 * p.k_hard_nm_per_rad).abs() < 0.2,
            "{half:?}"
        );
    }

    #[test]
    fn during_a_steady_bend_the_reference_leads_and_the_spring_pushes_with_the_motion() {
        let p = AdmittanceParams::default();
        for dir in [1.0, -1.0] {
            let mut adm = Admittance::new(p.clone(), 0.5);
            // The user drives the device at a steady 0.6 rad/s with a constant push.
            let mut steps = 0;
            let mut last_ref = adm.theta_ref;
            for i in 0..1500 {
                let out = tick(&mut adm, 0.6 * dir, 6.0 * dir);
                let lead = (out.theta_ref_rad - out.theta_d_rad) * dir;
                assert!(
                    lead > 0.0 && lead <= p.delta_theta_ref_rad + 1e-12,
                    "tick {i}: lead {lead}"
                );
                let spring = out.k_nm_per_rad * (out.theta_ref_rad - out.theta_d_rad);
                assert!(
                    spring * dir >= 0.0,
                    "tick {i}: spring {spring} against the motion"
                );
                if out.theta_ref_rad != last_ref {
                    steps += 1;
                    last_ref = out.theta_ref_rad;
                }
            }
            assert!(
                adm.theta_d * dir > 0.5 * dir + 0.5,
                "the device moved: {}",
                adm.theta_d
            );
            // One step per delta_theta travelled, not one per tick.
            let travelled = (adm.theta_d - 0.5).abs();
            assert!(
                (steps as f64 - travelled / p.delta_theta_ref_rad).abs() <= 2.0,
                "{steps} steps over {travelled} rad"
            );
        }
    }

    #[test]
    fn a_reversal_moves_the_lead_to_the_new_direction_in_one_tick() {
        let mut adm = Admittance::new(AdmittanceParams::default(), 0.0);
        run(&mut adm, 0.5, 5.0, 300);
        assert!(adm.theta_ref > adm.theta_d);
        let out = tick(&mut adm, -0.5, -5.0);
        assert!(out.theta_ref_rad < out.theta_d_rad, "{out:?}");
    }

    /// The device's torque on a user following `motion(t) = (theta, omega)` from t = 0,
    /// tracking the admittance through the controller's PD (kp 300, kd 20) with no
    /// assistance: the user feels `kp (theta_d - theta) + kd (omega_d - omega)` and the
    /// admittance feels its reaction. Returns (omega, felt torque) per tick.
    fn felt(motion: impl Fn(f64) -> (f64, f64), seconds: f64) -> Vec<(f64, f64)> {
        let (kp, kd) = (300.0, 20.0);
        let mut adm = Admittance::new(AdmittanceParams::default(), motion(0.0).0);
        let mut felt = 0.0;
        (1..=(seconds / DT) as usize)
            .map(|i| {
                let (theta, omega) = motion(i as f64 * DT);
                let out = adm.update(
                    AdmittanceInput {
                        omega_rad_s: omega,
                        tau_meas_nm: -felt,
                        tau_ass_nm: 0.0,
                    },
                    DT,
                );
                felt = kp * (out.theta_d_rad - theta) + kd * (out.omega_d_rad_s - omega);
                (omega, felt)
            })
            .collect()
    }

    #[test]
    fn a_steady_fast_motion_is_helped_by_the_lead_not_braked_by_the_damper() {
        for omega in [1.5, -1.5] {
            let felt = felt(|t| (0.3 + omega * t, omega), 1.0);
            // After the K ramp (0.4 s) and a settling time: never against the motion, and
            // the lead spring pushes with it on average. A damper to ground braked here by
            // about C_hard x 1.5 = 12 N m.
            let settled = &felt[600..];
            let worst = settled
                .iter()
                .map(|(_, f)| f * omega.signum())
                .fold(f64::INFINITY, f64::min);
            let mean = settled.iter().map(|(_, f)| f).sum::<f64>() / settled.len() as f64;
            assert!(
                worst > -0.05,
                "omega {omega}: {worst} N m against the motion"
            );
            assert!(
                mean * omega.signum() > 0.3,
                "omega {omega}: the lead helps by {mean} N m on average"
            );
        }
    }

    #[test]
    fn a_fast_bend_does_not_feel_the_virtual_mass() {
        // A minimum-jerk bend of 1.15 rad in 0.6 s: 18 rad/s^2 at its peak, where an inertia
        // to ground would push back with M x 18 = 9 N m.
        let (d, t_move) = (1.15, 0.6);
        let bend = |t: f64| {
            let u = (t / t_move).clamp(0.0, 1.0);
            let p = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
            let v = 30.0 * u * u * (1.0 - u) * (1.0 - u) / t_move;
            (0.05 + d * p, d * v)
        };
        let p = AdmittanceParams::default();
        let bound = p.c_hard_nm_s_per_rad() * p.omega_step_rad_s;
        let worst = felt(bend, 1.2)
            .iter()
            .map(|&(omega, f)| {
                if omega.abs() > 0.05 {
                    -f * omega.signum()
                } else {
                    0.0
                }
            })
            .fold(0.0, f64::max);
        assert!(
            worst < bound,
            "{worst} N m against the bend (bound {bound})"
        );
    }

    #[test]
    fn one_glitched_speed_reading_moves_the_admittance_by_a_bounded_amount() {
        let p = AdmittanceParams::default();
        let mut adm = Admittance::new(p.clone(), 0.5);
        run(&mut adm, 0.0, 0.0, 100);
        // 9 rad/s for one tick (plausible to the sensor check, impossible for a trunk).
        let out = tick(&mut adm, 9.0, 0.0);
        tick(&mut adm, 0.0, 0.0);
        // The damper follows the reading (C_soft x 9 / M in one tick), the inertia term only
        // the bounded, low-passed acceleration (a_max, not the reading's 9000 rad/s^2, which
        // would kick theta_d' by 1.5 rad/s).
        let kick = DT * (p.max_ref_accel_rad_s2 + p.c_soft_nm_s_per_rad * 9.0 / p.m_kg_m2);
        assert!(out.omega_d_rad_s.abs() <= kick, "{out:?}");
    }

    #[test]
    fn implicit_integration_stays_bounded_even_at_a_huge_step() {
        let p = AdmittanceParams {
            k_hard_nm_per_rad: 1e4,
            ..AdmittanceParams::default()
        };
        let mut adm = Admittance::new(p, 0.0);
        let input = AdmittanceInput {
            omega_rad_s: 0.5,
            tau_meas_nm: 1.0,
            tau_ass_nm: 0.0,
        };
        let mut out = adm.update(input, 0.5);
        for _ in 0..100 {
            out = adm.update(input, 0.5);
        }
        assert!(out.theta_d_rad.is_finite(), "{out:?}");
        assert!(out.omega_d_rad_s.abs() < 10.0, "{out:?}");
    }
}
