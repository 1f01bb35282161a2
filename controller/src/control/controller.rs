//! One control tick: sensors + gate -> FSM -> assistance ramp -> admittance -> torque command.
//!
//! ```text
//! tau_meas = -(k_t N eta i - friction(omega))                    (plant::TorqueEstimator)
//! view     = watchdog(gate sample)                                (On / Off / Unavailable)
//! state    = fsm(theta, view);  (alpha_w, alpha_b) = alphas(state) masked by view
//! tau_ref  = gamma (alpha_w tau_w(theta) + alpha_b tau_box(theta))
//! support  = ramp(tau_ref)      restarted at every transition or change of (alpha_w, alpha_b)
//! tau_ass  = -support                                             (extension)
//! clipped  = tau_cmd[k-1] - tau_applied[k-1]   what the safety layer cut off the last command
//! theta_d  = admittance(tau_meas, tau_ass - clipped)              (anti-windup)
//! tau_cmd  = tau_ass + kp (theta_d - theta) + kd (omega_d - omega)
//! ```
//! - The support ramp is kept as two ramps, the posture term's and the box term's, restarted
//!   together: smoothstep is linear in its start and target, so their sum is the one ramp of
//!   SPEC 6, and the box term's share of the torque ([`Tick::box_support_nm`]) is known exactly.
//! - **Anti-windup**: the admittance is credited only with the assistance that reached the
//!   user. Without it, a torque limit below the assistance (a heavy user: gamma (tau_w +
//!   tau_box) = 57 N m against a 50 N m limit) leaves `tau_meas + tau_ass` a constant the
//!   admittance integrates without end: theta_d drifts from theta and the tracking term asks
//!   for ever more torque. With the clipped share removed, the admittance sees only what the
//!   device did, and theta_d follows the user.
//!
//! [`Controller::update`] does no I/O and allocates nothing.

use serde::Serialize;

use crate::admittance::{Admittance, AdmittanceInput, Mode};
use crate::biomech::Biomechanics;
use crate::budget::AssistanceBudget;
use crate::error::Result;
use crate::fsm::{Activation, Fsm, FsmInput, GateView, State, Trigger};
use crate::gate::{GateSample, GateWatchdog};
use crate::params::ControllerParams;
use crate::plant::{Command, Sensors, TorqueEstimator};
use crate::profile::{Thresholds, UserProfile};
use crate::ramp::Ramp;

/// Everything computed in one tick (one CSV row of the tick log).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tick {
    /// Controller time.
    pub t_s: f64,
    /// Measured trunk angle.
    pub theta_rad: f64,
    /// Measured speed.
    pub omega_rad_s: f64,
    /// Measured motor current.
    pub current_a: f64,
    /// Estimated human-on-device torque.
    pub tau_meas_nm: f64,
    /// Gate as seen after the watchdog.
    pub gate: GateView,
    /// FSM state after this tick.
    pub state: State,
    /// The trigger if a transition happened this tick.
    pub trigger: Option<Trigger>,
    /// alpha_w in force.
    pub alpha_w: f64,
    /// alpha_b in force (after gate masking).
    pub alpha_b: f64,
    /// Upper-body gravity torque.
    pub tau_w_nm: f64,
    /// Box gravity torque.
    pub tau_box_nm: f64,
    /// gamma (alpha_w tau_w + alpha_b tau_box).
    pub tau_ref_nm: f64,
    /// Ramped assistance magnitude (extension, >= 0 in normal use).
    pub support_nm: f64,
    /// The box term's share of `support_nm` (its own ramp, restarted with the posture term's).
    pub box_support_nm: f64,
    /// Admittance mode.
    pub mode: Mode,
    /// Admittance stiffness.
    pub k_nm_per_rad: f64,
    /// Admittance trajectory.
    pub theta_d_rad: f64,
    /// Admittance speed.
    pub omega_d_rad_s: f64,
    /// The torque asked of the plant (before the safety wrapper).
    pub tau_cmd_nm: f64,
}

/// The controller of one user.
#[derive(Debug, Clone)]
pub struct Controller {
    params: ControllerParams,
    biomech: Biomechanics,
    fsm: Fsm,
    /// The posture term's share of the support ramp.
    support_w: Ramp,
    /// The box term's share.
    support_b: Ramp,
    admittance: Admittance,
    watchdog: GateWatchdog,
    estimator: TorqueEstimator,
    activation: Activation,
    /// The torque asked for in the last tick, to tell what the safety layer clipped.
    last_cmd_nm: Option<f64>,
    started: bool,
}

impl Controller {
    /// Configure for a user (lifecycle `configure`) without the checks of [`Self::try_new`]:
    /// `params` and `profile` should be validated, and their assistance fit the limit.
    pub fn new(params: ControllerParams, profile: &UserProfile, thresholds: Thresholds) -> Self {
        Self {
            biomech: Biomechanics::from_profile(profile),
            fsm: Fsm::new(thresholds),
            support_w: Ramp::new(params.assistance.t_tau_s, 0.0),
            support_b: Ramp::new(params.assistance.t_tau_s, 0.0),
            admittance: Admittance::new(params.admittance.clone(), 0.0),
            watchdog: GateWatchdog::new(params.safety.gate_max_age_s),
            estimator: TorqueEstimator::new(params.motor.clone()),
            activation: Activation::default(),
            last_cmd_nm: None,
            started: false,
            params,
        }
    }

    /// Configure for a user after checking everything that must hold at start: the
    /// parameters, the profile and its thresholds, and that the assistance the schedule can
    /// ask for fits the torque limit ([`AssistanceBudget`]: refused, naming the gamma that fits).
    pub fn try_new(
        params: ControllerParams,
        profile: &UserProfile,
        thresholds: Thresholds,
    ) -> Result<Self> {
        params.validate()?;
        profile.validate()?;
        thresholds.validate()?;
        AssistanceBudget::of(&params, profile, thresholds).check()?;
        Ok(Self::new(params, profile, thresholds))
    }

    /// The parameters in use.
    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// The FSM's trunk-angle thresholds.
    pub fn thresholds(&self) -> Thresholds {
        self.fsm.thresholds()
    }

    /// Current FSM state.
    pub fn state(&self) -> State {
        self.fsm.state()
    }

    /// Forget all state (lifecycle `stop`); the next update starts afresh from its reading.
    pub fn reset(&mut self) {
        self.fsm.reset();
        self.support_w.reset(0.0);
        self.support_b.reset(0.0);
        self.admittance.reset(0.0);
        self.activation = Activation::default();
        self.last_cmd_nm = None;
        self.started = false;
    }

    /// One tick at `now_s`, `dt_s` after the previous one (the measured period).
    /// `applied_tau_nm` is the torque the device was given for the previous tick's command
    /// (what the safety layer let through: [`crate::SafePlant::applied_torque_nm`]); the
    /// admittance is credited only with the assistance that reached the user (anti-windup).
    pub fn update(
        &mut self,
        now_s: f64,
        sensors: &Sensors,
        gate: &GateSample,
        applied_tau_nm: f64,
        dt_s: f64,
    ) -> (Tick, Command) {
        let theta = sensors.theta_rad;
        let omega = sensors.omega_rad_s;
        if !self.started {
            // Lifecycle `start`: the admittance begins at rest where the user is, and the
            // assistance ramps in from zero towards state 0's reference.
            self.admittance.reset(theta);
            for ramp in [&mut self.support_w, &mut self.support_b] {
                ramp.reset(0.0);
                ramp.retarget();
            }
            self.last_cmd_nm = None;
            self.started = true;
        }
        let tau_meas = self.estimator.tau_meas_nm(sensors.current_a, omega);
        let view = self.watchdog.view(gate, now_s);
        let transition = self.fsm.update(FsmInput {
            theta_rad: theta,
            gate: view,
        });
        let activation = self.fsm.activation(view);
        if transition.is_some() || activation != self.activation {
            self.support_w.retarget();
            self.support_b.retarget();
            self.activation = activation;
        }
        let g = self.biomech.torques(theta);
        let gamma = self.params.assistance.gamma;
        let box_support = self
            .support_b
            .update(gamma * g.tau_g_nm(0.0, activation.alpha_b), dt_s);
        let support = self
            .support_w
            .update(gamma * g.tau_g_nm(activation.alpha_w, 0.0), dt_s)
            + box_support;
        let tau_ref = gamma * g.tau_g_nm(activation.alpha_w, activation.alpha_b);
        let tau_ass = -support;
        let clipped = self.last_cmd_nm.map_or(0.0, |cmd| cmd - applied_tau_nm);
        let clipped = if clipped.is_finite() { clipped } else { 0.0 };
        let adm = self.admittance.update(
            AdmittanceInput {
                omega_rad_s: omega,
                tau_meas_nm: tau_meas,
                tau_ass_nm: tau_ass - clipped,
            },
            dt_s,
        );
        let t = &self.params.tracking;
        let tau_cmd = tau_ass
            + t.kp_nm_per_rad * (adm.theta_d_rad - theta)
            + t.kd_nm_s_per_rad * (adm.omega_d_rad_s - omega);
        let tick = Tick {
            t_s: now_s,
            theta_rad: theta,
            omega_rad_s: omega,
            current_a: sensors.current_a,
            tau_meas_nm: tau_meas,
            gate: view,
            state: self.fsm.state(),
            trigger: transition.map(|t| t.trigger),
            alpha_w: activation.alpha_w,
            alpha_b: activation.alpha_b,
            tau_w_nm: g.tau_w_nm,
            tau_box_nm: g.tau_box_nm,
            tau_ref_nm: tau_ref,
            support_nm: support,
            box_support_nm: box_support,
            mode: adm.mode,
            k_nm_per_rad: adm.k_nm_per_rad,
            theta_d_rad: adm.theta_d_rad,
            omega_d_rad_s: adm.omega_d_rad_s,
            tau_cmd_nm: tau_cmd,
        };
        self.last_cmd_nm = Some(tau_cmd);
        (tick, Command::Torque { tau_nm: tau_cmd })
    }
}

#[cfg(test)]
mod tests {
    use std::ops::ControlFlow;

    use super::*;
    use crate::runner::{SimClock, run_loop};
    use crate::safety::{SafePlant, SafetyState};
    use crate::sim::{HumanParams, SimPlant, StoopTask};

    /// The heavy user of issue 36: gamma (tau_w + tau_box) = 55.8 N m against a 50 N m limit.
    fn heavy() -> UserProfile {
        UserProfile {
            body_mass_kg: 110.0,
            height_m: 1.90,
            ..UserProfile::default()
        }
    }

    #[test]
    fn a_profile_whose_assistance_cannot_fit_the_limit_is_refused_at_start() {
        let profile = heavy();
        let thresholds = profile.thresholds.unwrap();
        let err = Controller::try_new(ControllerParams::default(), &profile, thresholds)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("max_torque_nm") && err.contains("gamma <="),
            "{err}"
        );
        let ok = UserProfile::default();
        Controller::try_new(ControllerParams::default(), &ok, ok.thresholds.unwrap()).unwrap();
    }

    #[test]
    fn at_the_torque_limit_the_admittance_follows_what_was_applied() {
        // Run the heavy user anyway (bypassing the start check) through a whole task: the
        // safety layer clips every lift at 50 N m.
        let profile = heavy();
        let params = ControllerParams::default();
        let task = StoopTask::default();
        let plant = SimPlant::new(
            &profile,
            params.motor.clone(),
            HumanParams::default(),
            task.clone(),
        );
        let mut plant = SafePlant::new(plant, params.safety.clone());
        let mut controller = Controller::new(params.clone(), &profile, profile.thresholds.unwrap());
        let mut gate = task.gate();
        let limit = params.safety.max_torque_nm;
        let (mut drift, mut worst_cmd, mut at_limit): (f64, f64, usize) = (0.0, 0.0, 0);
        let mut sink = |t: &Tick, applied: f64, _: SafetyState| {
            drift = drift.max((t.theta_d_rad - t.theta_rad).abs());
            worst_cmd = worst_cmd.max(t.tau_cmd_nm.abs());
            at_limit += usize::from(applied.abs() >= limit - 1e-9);
            ControlFlow::Continue(())
        };
        run_loop(
            &mut controller,
            &mut plant,
            &mut gate,
            &mut SimClock::default(),
            task.events().end_s,
            &mut sink,
        )
        .unwrap();
        assert!(at_limit > 100, "the limit was reached ({at_limit} ticks)");
        // Without anti-windup theta_d drifted 0.32 rad and the command reached -150.8 N m.
        assert!(drift < 0.02, "theta_d drifted {drift} rad from theta");
        assert!(
            worst_cmd < limit + 10.0,
            "commanded {worst_cmd} N m against a {limit} N m limit"
        );
    }
}
