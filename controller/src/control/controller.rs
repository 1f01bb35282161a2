//! One control tick: sensors + gate -> FSM -> assistance ramp -> admittance -> torque command.
//!
//! ```text
//! tau_meas = -(k_t N eta i - friction(omega))                    (plant::TorqueEstimator)
//! view     = watchdog(gate sample)                                (On / Off / Unavailable)
//! state    = fsm(theta, view);  (alpha_w, alpha_b) = alphas(state) masked by view
//! tau_ref  = gamma (alpha_w tau_w(theta) + alpha_b tau_box(theta))
//! support  = ramp(tau_ref)      restarted at every transition or change of (alpha_w, alpha_b)
//! tau_ass  = -support                                             (extension)
//! theta_d  = admittance(tau_meas, tau_ass)
//! tau_cmd  = tau_ass + kp (theta_d - theta) + kd (omega_d - omega)
//! ```
//! [`Controller::update`] does no I/O and allocates nothing.

use serde::Serialize;

use crate::admittance::{Admittance, AdmittanceInput, Mode};
use crate::biomech::Biomechanics;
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
    support: Ramp,
    admittance: Admittance,
    watchdog: GateWatchdog,
    estimator: TorqueEstimator,
    activation: Activation,
    started: bool,
}

impl Controller {
    /// Configure for a user (lifecycle `configure`). `params` and `profile` should be validated.
    pub fn new(params: ControllerParams, profile: &UserProfile, thresholds: Thresholds) -> Self {
        Self {
            biomech: Biomechanics::from_profile(profile),
            fsm: Fsm::new(thresholds),
            support: Ramp::new(params.assistance.t_tau_s, 0.0),
            admittance: Admittance::new(params.admittance.clone(), 0.0),
            watchdog: GateWatchdog::new(params.safety.gate_max_age_s),
            estimator: TorqueEstimator::new(params.motor.clone()),
            activation: Activation::default(),
            started: false,
            params,
        }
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
        self.support.reset(0.0);
        self.admittance.reset(0.0);
        self.activation = Activation::default();
        self.started = false;
    }

    /// One tick at `now_s`, `dt_s` after the previous one (the measured period).
    pub fn update(
        &mut self,
        now_s: f64,
        sensors: &Sensors,
        gate: &GateSample,
        dt_s: f64,
    ) -> (Tick, Command) {
        let theta = sensors.theta_rad;
        let omega = sensors.omega_rad_s;
        if !self.started {
            // Lifecycle `start`: the admittance begins at rest where the user is, and the
            // assistance ramps in from zero towards state 0's reference.
            self.admittance.reset(theta);
            self.support.reset(0.0);
            self.support.retarget();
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
            self.support.retarget();
            self.activation = activation;
        }
        let g = self.biomech.torques(theta);
        let tau_ref =
            self.params.assistance.gamma * g.tau_g_nm(activation.alpha_w, activation.alpha_b);
        let support = self.support.update(tau_ref, dt_s);
        let tau_ass = -support;
        let adm = self.admittance.update(
            AdmittanceInput {
                omega_rad_s: omega,
                tau_meas_nm: tau_meas,
                tau_ass_nm: tau_ass,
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
            mode: adm.mode,
            k_nm_per_rad: adm.k_nm_per_rad,
            theta_d_rad: adm.theta_d_rad,
            omega_d_rad_s: adm.omega_d_rad_s,
            tau_cmd_nm: tau_cmd,
        };
        (tick, Command::Torque { tau_nm: tau_cmd })
    }
}
