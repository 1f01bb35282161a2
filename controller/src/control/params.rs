//! Every controller parameter in one serde struct whose defaults are the paper's numbers
//! (SPEC section 6). Units are in the field names; [`ControllerParams::validate`] checks bounds,
//! and unknown keys are rejected so a typo never silently falls back to a default.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// All parameters of the control loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerParams {
    /// Loop rate (SPEC 6: 1 kHz default; domain.md 3.4: low-level loops run at 500 Hz to 1 kHz).
    pub loop_rate_hz: f64,
    /// Assistance scheduling (FSM output scaling and torque ramp).
    pub assistance: AssistanceParams,
    /// Variable admittance law.
    pub admittance: AdmittanceParams,
    /// Inner tracking of the admittance trajectory by motor torque.
    pub tracking: TrackingParams,
    /// Motor and transmission, for estimating joint torque from current.
    pub motor: MotorParams,
    /// Safety limits, ramp-down and watchdog.
    pub safety: SafetyParams,
}

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            loop_rate_hz: 1000.0,
            assistance: AssistanceParams::default(),
            admittance: AdmittanceParams::default(),
            tracking: TrackingParams::default(),
            motor: MotorParams::default(),
            safety: SafetyParams::default(),
        }
    }
}

/// `tau_ref = gamma (alpha_w tau_w + alpha_b tau_box)` and its smoothstep ramp.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AssistanceParams {
    /// gamma: fraction of the gravitational torque the device supplies (SPEC 6: 0.25).
    pub gamma: f64,
    /// T_tau: smoothstep duration of every torque transition (SPEC 6: 0.8 s).
    pub t_tau_s: f64,
}

impl Default for AssistanceParams {
    fn default() -> Self {
        Self {
            gamma: 0.25,
            t_tau_s: 0.8,
        }
    }
}

/// `M theta'' + C theta' + K (theta - theta_ref) = tau_meas + tau_ass` (SPEC 6), about a
/// reference that travels with the user (`admittance` module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdmittanceParams {
    /// M: virtual inertia (SPEC 6: 0.5 kg m^2).
    pub m_kg_m2: f64,
    /// C_soft: damping in soft mode, where K = 0 (SPEC 6: 5 N m s/rad).
    pub c_soft_nm_s_per_rad: f64,
    /// K in hard mode (SPEC 6: K = 40 N m/rad; the issue asks K >= K_min, this is that K).
    pub k_hard_nm_per_rad: f64,
    /// zeta: hard-mode damping ratio, C_hard = 2 zeta sqrt(M K) (SPEC 6: 0.9).
    pub zeta_hard: f64,
    /// T_K: smoothstep duration of the K (and C) change between modes (SPEC 6: 0.4 s).
    pub t_k_s: f64,
    /// T_hold: how long the user must stay slow before Hard returns to Soft. The paper names it
    /// without a value; 0.5 s is our choice (longer than T_K so a ramp always completes).
    pub t_hold_s: f64,
    /// delta_theta: the lead update step, theta_ref ahead of theta_d in the direction of
    /// motion (SPEC 6: 0.07 rad).
    pub delta_theta_ref_rad: f64,
    /// omega_th: above this speed the user counts as moving fast: Soft -> Hard, and the
    /// reference leads (SPEC 6: 0.2 rad/s).
    pub omega_step_rad_s: f64,
    /// T_a: low-pass time constant of the user's acceleration (alpha_ref, what M acts
    /// against), estimated from successive speed readings. Ours: 5 ms smooths an encoder's
    /// speed steps and lags a 1.2 s bend by a few milliseconds.
    pub accel_filter_s: f64,
    /// a_max: bound on that estimate, so one glitched speed reading cannot throw the
    /// admittance. Ours: 50 rad/s^2, about 3x the largest trunk acceleration of a 0.6 s bend.
    pub max_ref_accel_rad_s2: f64,
}

impl Default for AdmittanceParams {
    fn default() -> Self {
        Self {
            m_kg_m2: 0.5,
            c_soft_nm_s_per_rad: 5.0,
            k_hard_nm_per_rad: 40.0,
            zeta_hard: 0.9,
            t_k_s: 0.4,
            t_hold_s: 0.5,
            delta_theta_ref_rad: 0.07,
            omega_step_rad_s: 0.2,
            accel_filter_s: 0.005,
            max_ref_accel_rad_s2: 50.0,
        }
    }
}

impl AdmittanceParams {
    /// C_hard = 2 zeta sqrt(M K_hard) (the ros2_controllers damping-ratio rule, domain.md 3.1).
    pub fn c_hard_nm_s_per_rad(&self) -> f64 {
        self.damping_nm_s_per_rad(self.k_hard_nm_per_rad)
    }

    /// C(K) = max(C_soft, 2 zeta sqrt(M K)): the damping at stiffness K, during a ramp too.
    pub fn damping_nm_s_per_rad(&self, k_nm_per_rad: f64) -> f64 {
        let critical = 2.0 * self.zeta_hard * (self.m_kg_m2 * k_nm_per_rad.max(0.0)).sqrt();
        critical.max(self.c_soft_nm_s_per_rad)
    }
}

/// The motor follows the admittance trajectory with a PD on top of the assistance feed-forward:
/// `tau_cmd = tau_ass + kp (theta_d - theta) + kd (omega_d - omega)`. Not a paper number: the
/// paper's device tracks the admittance output with its own low-level loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingParams {
    /// Proportional gain.
    pub kp_nm_per_rad: f64,
    /// Derivative gain.
    pub kd_nm_s_per_rad: f64,
}

impl Default for TrackingParams {
    fn default() -> Self {
        Self {
            kp_nm_per_rad: 300.0,
            kd_nm_s_per_rad: 20.0,
        }
    }
}

/// The drive: joint torque from motor current, `tau = k_t N eta i - friction(omega)`, with
/// `friction(omega) = tau_c tanh(omega / omega_eps) + b omega` (Coulomb smoothed + viscous).
/// Defaults describe a typical 100 W BLDC with a 50:1 harmonic drive; replace per device.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotorParams {
    /// k_t: motor torque constant.
    pub torque_constant_nm_per_a: f64,
    /// N: gear ratio (motor turns per joint turn).
    pub gear_ratio: f64,
    /// eta: transmission efficiency.
    pub efficiency: f64,
    /// tau_c: Coulomb friction at the joint.
    pub coulomb_friction_nm: f64,
    /// b: viscous friction at the joint.
    pub viscous_friction_nm_s_per_rad: f64,
    /// omega_eps: speed over which the Coulomb term changes sign (tanh smoothing).
    pub friction_smoothing_rad_s: f64,
}

impl Default for MotorParams {
    fn default() -> Self {
        Self {
            torque_constant_nm_per_a: 0.1,
            gear_ratio: 50.0,
            efficiency: 0.9,
            coulomb_friction_nm: 0.6,
            viscous_friction_nm_s_per_rad: 0.3,
            friction_smoothing_rad_s: 0.05,
        }
    }
}

impl MotorParams {
    /// Joint torque per ampere of motor current (k_t N eta).
    pub fn nm_per_a(&self) -> f64 {
        self.torque_constant_nm_per_a * self.gear_ratio * self.efficiency
    }

    /// Friction torque opposing motion at joint speed `omega_rad_s`.
    pub fn friction_nm(&self, omega_rad_s: f64) -> f64 {
        self.coulomb_friction_nm * (omega_rad_s / self.friction_smoothing_rad_s).tanh()
            + self.viscous_friction_nm_s_per_rad * omega_rad_s
    }
}

/// Limits, ramp-down and the gate watchdog (SPEC 6 "Safety"; domain.md 3.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyParams {
    /// Largest |torque| ever commanded.
    pub max_torque_nm: f64,
    /// Largest |d torque / dt| ever commanded (a faulted ramp-down obeys it too; only the
    /// e-stop cuts torque at once), applied per tick: a stalled loop does not earn a bigger step.
    pub max_torque_rate_nm_per_s: f64,
    /// Largest speed of a position target (and its feed-forward), applied per tick likewise.
    pub max_position_rate_rad_per_s: f64,
    /// Operating range of the trunk angle: beyond it, torque that pushes further out is refused.
    pub theta_min_rad: f64,
    /// See `theta_min_rad`.
    pub theta_max_rad: f64,
    /// Plausible encoder range: a reading outside it is a sensor fault (ramp-down).
    pub sensor_theta_min_rad: f64,
    /// See `sensor_theta_min_rad`.
    pub sensor_theta_max_rad: f64,
    /// Plausible |speed|; above it the reading is a sensor fault.
    pub sensor_max_abs_omega_rad_s: f64,
    /// Plausible |current|; above it the reading is a sensor fault.
    pub sensor_max_abs_current_a: f64,
    /// Duration of the smoothstep ramp to zero torque after a fault.
    pub ramp_down_s: f64,
    /// A gate decision whose evidence (its frame) is older than this is stale: posture-only
    /// (EC2). Keep-alives do not refresh it.
    pub gate_max_age_s: f64,
}

impl Default for SafetyParams {
    fn default() -> Self {
        Self {
            max_torque_nm: 50.0,
            max_torque_rate_nm_per_s: 500.0,
            // Our choice: position control is for slow positioning (1 mrad per tick at 1 kHz),
            // well under the trunk speeds of a lift.
            max_position_rate_rad_per_s: 1.0,
            theta_min_rad: -0.35,
            theta_max_rad: 1.75,
            sensor_theta_min_rad: -1.0,
            sensor_theta_max_rad: 2.5,
            sensor_max_abs_omega_rad_s: 10.0,
            sensor_max_abs_current_a: 40.0,
            ramp_down_s: 0.5,
            gate_max_age_s: 0.3,
        }
    }
}

impl SafetyParams {
    /// The longest time from the last fresh gate decision until the box term is fully gone:
    /// the staleness limit plus one torque ramp.
    pub fn box_term_fallback_s(&self, assistance: &AssistanceParams) -> f64 {
        self.gate_max_age_s + assistance.t_tau_s
    }
}

/// `min <= value <= max` and finite, or an error naming the field.
pub(crate) fn check(what: &'static str, value: f64, min: f64, max: f64) -> Result<()> {
    if value.is_finite() && value >= min && value <= max {
        Ok(())
    } else {
        Err(Error::OutOfBounds {
            what,
            value,
            min,
            max,
        })
    }
}

impl ControllerParams {
    /// Check every field against its bounds (call after loading; the defaults pass).
    pub fn validate(&self) -> Result<()> {
        check("loop_rate_hz", self.loop_rate_hz, 50.0, 10_000.0)?;
        let a = &self.assistance;
        check("assistance.gamma", a.gamma, 0.0, 1.0)?;
        check("assistance.t_tau_s", a.t_tau_s, 0.01, 10.0)?;
        let m = &self.admittance;
        check("admittance.m_kg_m2", m.m_kg_m2, 1e-3, 100.0)?;
        check(
            "admittance.c_soft_nm_s_per_rad",
            m.c_soft_nm_s_per_rad,
            0.0,
            1e3,
        )?;
        check(
            "admittance.k_hard_nm_per_rad",
            m.k_hard_nm_per_rad,
            0.0,
            1e4,
        )?;
        check("admittance.zeta_hard", m.zeta_hard, 0.0, 10.0)?;
        check("admittance.t_k_s", m.t_k_s, 0.001, 10.0)?;
        check("admittance.t_hold_s", m.t_hold_s, 0.0, 60.0)?;
        check(
            "admittance.delta_theta_ref_rad",
            m.delta_theta_ref_rad,
            1e-4,
            1.0,
        )?;
        check("admittance.omega_step_rad_s", m.omega_step_rad_s, 0.0, 10.0)?;
        check("admittance.accel_filter_s", m.accel_filter_s, 0.0, 1.0)?;
        check(
            "admittance.max_ref_accel_rad_s2",
            m.max_ref_accel_rad_s2,
            0.0,
            1e4,
        )?;
        let t = &self.tracking;
        check("tracking.kp_nm_per_rad", t.kp_nm_per_rad, 0.0, 1e5)?;
        check("tracking.kd_nm_s_per_rad", t.kd_nm_s_per_rad, 0.0, 1e4)?;
        let d = &self.motor;
        check(
            "motor.torque_constant_nm_per_a",
            d.torque_constant_nm_per_a,
            1e-4,
            10.0,
        )?;
        check("motor.gear_ratio", d.gear_ratio, 1.0, 1e4)?;
        check("motor.efficiency", d.efficiency, 0.05, 1.0)?;
        check(
            "motor.coulomb_friction_nm",
            d.coulomb_friction_nm,
            0.0,
            100.0,
        )?;
        check(
            "motor.viscous_friction_nm_s_per_rad",
            d.viscous_friction_nm_s_per_rad,
            0.0,
            100.0,
        )?;
        check(
            "motor.friction_smoothing_rad_s",
            d.friction_smoothing_rad_s,
            1e-4,
            10.0,
        )?;
        let s = &self.safety;
        check("safety.max_torque_nm", s.max_torque_nm, 0.0, 500.0)?;
        check(
            "safety.max_torque_rate_nm_per_s",
            s.max_torque_rate_nm_per_s,
            1.0,
            1e6,
        )?;
        check(
            "safety.max_position_rate_rad_per_s",
            s.max_position_rate_rad_per_s,
            1e-3,
            100.0,
        )?;
        check("safety.theta_min_rad", s.theta_min_rad, -3.2, 3.2)?;
        check("safety.theta_max_rad", s.theta_max_rad, -3.2, 3.2)?;
        check(
            "safety.sensor_theta_min_rad",
            s.sensor_theta_min_rad,
            -3.2,
            3.2,
        )?;
        check(
            "safety.sensor_theta_max_rad",
            s.sensor_theta_max_rad,
            -3.2,
            3.2,
        )?;
        check(
            "safety.sensor_max_abs_omega_rad_s",
            s.sensor_max_abs_omega_rad_s,
            0.1,
            1e3,
        )?;
        check(
            "safety.sensor_max_abs_current_a",
            s.sensor_max_abs_current_a,
            0.1,
            1e3,
        )?;
        check("safety.ramp_down_s", s.ramp_down_s, 0.01, 10.0)?;
        check("safety.gate_max_age_s", s.gate_max_age_s, 0.001, 60.0)?;
        if !(s.sensor_theta_min_rad <= s.theta_min_rad
            && s.theta_min_rad < s.theta_max_rad
            && s.theta_max_rad <= s.sensor_theta_max_rad)
        {
            return Err(Error::Inconsistent {
                what: "safety.*theta*",
                message: "need sensor_theta_min_rad <= theta_min_rad < theta_max_rad <= sensor_theta_max_rad"
                    .into(),
            });
        }
        Ok(())
    }

    /// The nominal loop period.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.loop_rate_hz
    }

    /// Read parameters from JSON (missing keys take the defaults) and validate them.
    pub fn load(path: &Path) -> Result<Self> {
        let params: Self = crate::json_file::read(path)?;
        params.validate()?;
        Ok(params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_numbers_and_valid() {
        let p = ControllerParams::default();
        p.validate().unwrap();
        assert_eq!(p.assistance.gamma, 0.25);
        assert_eq!(p.assistance.t_tau_s, 0.8);
        assert_eq!(p.admittance.m_kg_m2, 0.5);
        assert_eq!(p.admittance.c_soft_nm_s_per_rad, 5.0);
        assert_eq!(p.admittance.k_hard_nm_per_rad, 40.0);
        assert_eq!(p.admittance.t_k_s, 0.4);
        assert_eq!(p.admittance.delta_theta_ref_rad, 0.07);
        assert_eq!(p.loop_rate_hz, 1000.0);
        // 2 * 0.9 * sqrt(0.5 * 40) = 8.0498... (hand computation)
        assert!((p.admittance.c_hard_nm_s_per_rad() - 8.049844718999243).abs() < 1e-12);
    }

    #[test]
    fn an_unknown_key_is_rejected() {
        let err = serde_json::from_str::<ControllerParams>(r#"{"assistance": {"gama": 0.3}}"#)
            .unwrap_err();
        assert!(err.to_string().contains("gama"), "{err}");
    }

    #[test]
    fn an_out_of_range_value_names_its_field() {
        let mut p = ControllerParams::default();
        p.assistance.gamma = 1.5;
        let err = p.validate().unwrap_err().to_string();
        assert!(
            err.contains("assistance.gamma") && err.contains("1.5"),
            "{err}"
        );
        let mut p = ControllerParams::default();
        p.safety.theta_max_rad = 3.0;
        assert!(
            p.validate()
                .unwrap_err()
                .to_string()
                .contains("sensor_theta_max_rad")
        );
    }
}
