//! Whether a user's assistance fits the device's torque limit (SPEC 6 "Safety"): the largest
//! reference the FSM's schedule can ask for, against `safety.max_torque_nm`.
//!
//! ```text
//! state 2 (alpha 1, 1): gamma (tau_w + tau_box)(theta)   up to theta_bend (2 -> 3 fires there)
//! state 0 (alpha 1, 0): gamma tau_w(theta)               up to theta_max (entered bent by 3 -> 0 on gate = 0)
//! state 3 (alpha 0, 1): gamma tau_box(theta)             up to theta_max
//! peak = the largest of the three, sin(theta) capped at theta = pi/2
//! ```
//! The smoothstep ramp moves between references, so it never exceeds the largest of them.
//! A profile whose peak exceeds the limit is refused at start ([`crate::Controller::try_new`]),
//! and `gazegate calibrate` warns when it writes one: the device would sit at its limit
//! through every lift and give the user less than gamma of their load, silently. The refusal
//! names the term, the angle, both torques and the largest gamma that fits.

use std::f64::consts::FRAC_PI_2;

use serde::Serialize;

use crate::biomech::Biomechanics;
use crate::error::{Error, Result};
use crate::params::ControllerParams;
use crate::profile::{Thresholds, UserProfile};

/// The largest assistance a user's schedule asks for, and the device's limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AssistanceBudget {
    /// The schedule's largest reference, gamma times `load_nm`.
    pub peak_nm: f64,
    /// The gravity load behind it.
    pub load_nm: f64,
    /// Which term: `tau_w + tau_box` (state 2), `tau_w` (state 0) or `tau_box` (state 3).
    pub term: &'static str,
    /// The trunk angle at which it is reached.
    pub theta_rad: f64,
    /// `safety.max_torque_nm`.
    pub limit_nm: f64,
    /// gamma in use.
    pub gamma: f64,
}

impl AssistanceBudget {
    /// The budget of `profile` with `thresholds` under `params`.
    pub fn of(params: &ControllerParams, profile: &UserProfile, thresholds: Thresholds) -> Self {
        let body = Biomechanics::from_profile(profile);
        let capped = |theta: f64| theta.min(FRAC_PI_2);
        let bend = capped(thresholds.theta_bend_rad);
        let deepest = capped(params.safety.theta_max_rad);
        let candidates = [
            (
                "tau_w + tau_box",
                bend,
                body.torques(bend).tau_g_nm(1.0, 1.0),
            ),
            ("tau_w", deepest, body.torques(deepest).tau_w_nm),
            ("tau_box", deepest, body.torques(deepest).tau_box_nm),
        ];
        let (term, theta_rad, load_nm) = candidates
            .into_iter()
            .fold(candidates[0], |a, b| if b.2 > a.2 { b } else { a });
        let gamma = params.assistance.gamma;
        Self {
            peak_nm: gamma * load_nm,
            load_nm,
            term,
            theta_rad,
            limit_nm: params.safety.max_torque_nm,
            gamma,
        }
    }

    /// Whether the peak fits the limit.
    pub fn fits(&self) -> bool {
        self.peak_nm <= self.limit_nm
    }

    /// The largest gamma (in thousandths) whose peak fits the limit.
    pub fn gamma_that_fits(&self) -> f64 {
        if self.load_nm > 0.0 {
            ((self.limit_nm / self.load_nm * 1000.0).floor() / 1000.0).min(1.0)
        } else {
            1.0
        }
    }

    /// What is wrong, in one sentence naming the term, the angle, the torques and the remedy.
    pub fn message(&self) -> String {
        format!(
            "gamma ({}) = {:.3} x {:.1} = {:.1} N m at theta = {:.3} rad exceeds safety.max_torque_nm = {:.1} N m; assistance.gamma <= {:.3} fits",
            self.term,
            self.gamma,
            self.load_nm,
            self.peak_nm,
            self.theta_rad,
            self.limit_nm,
            self.gamma_that_fits()
        )
    }

    /// `Ok` when it fits, else [`Error::AssistanceOverLimit`].
    pub fn check(&self) -> Result<()> {
        if self.fits() {
            Ok(())
        } else {
            Err(Error::AssistanceOverLimit {
                message: self.message(),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The issue's heavy user: 110 kg, 1.90 m, thresholds of the scripted task.
    pub(crate) fn heavy() -> UserProfile {
        UserProfile {
            body_mass_kg: 110.0,
            height_m: 1.90,
            ..UserProfile::default()
        }
    }

    #[test]
    fn the_default_user_fits_with_room_to_spare() {
        let p = UserProfile::default();
        let b = AssistanceBudget::of(&ControllerParams::default(), &p, p.thresholds.unwrap());
        // 0.25 (134.5 + 17.65) sin(1.148) + 0.25 x 11.77 = 37.6 N m (by hand), state 2.
        assert_eq!(b.term, "tau_w + tau_box");
        assert!((b.peak_nm - 37.6).abs() < 0.1, "{b:?}");
        assert!(b.fits());
        b.check().unwrap();
    }

    #[test]
    fn the_heavy_users_assistance_does_not_fit_and_the_refusal_says_what_would() {
        let p = heavy();
        let params = ControllerParams::default();
        let b = AssistanceBudget::of(&params, &p, p.thresholds.unwrap());
        // m_w g l_w = 60.5 x 9.807 x 0.361 = 214.2 N m; + box at 1.148 rad: 223.2; x 0.25 = 55.8.
        assert!((b.peak_nm - 55.8).abs() < 0.1, "{b:?}");
        assert!(!b.fits());
        let err = b.check().unwrap_err().to_string();
        for part in [
            "tau_w + tau_box",
            "55.8",
            "1.148",
            "max_torque_nm = 50.0",
            "<= 0.224",
        ] {
            assert!(err.contains(part), "{part} missing: {err}");
        }
        // And the gamma it names does fit.
        let mut lower = params;
        lower.assistance.gamma = b.gamma_that_fits();
        assert!(AssistanceBudget::of(&lower, &p, p.thresholds.unwrap()).fits());
    }
}
