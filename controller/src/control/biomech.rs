//! Gravitational torques about the hip (SPEC 6):
//!
//! ```text
//! tau_w   = m_w g l_w sin(theta)
//! tau_box = m_b g (l_int sin(theta) + l_b)
//! tau_g   = alpha_w tau_w + alpha_b tau_box     (the load the current FSM state compensates)
//! tau_ref = gamma tau_g
//! ```
//! theta is the trunk angle from vertical, flexion positive; the torques are the magnitudes of
//! the flexing gravity load, so the assistance that balances them acts in extension.

use crate::profile::UserProfile;

/// Standard gravity.
pub const G_M_PER_S2: f64 = 9.80665;

/// The two gravity loads at one trunk angle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GravityTorques {
    /// Upper body: `m_w g l_w sin(theta)`.
    pub tau_w_nm: f64,
    /// Held box: `m_b g (l_int sin(theta) + l_b)`.
    pub tau_box_nm: f64,
}

impl GravityTorques {
    /// `tau_g = alpha_w tau_w + alpha_b tau_box`.
    pub fn tau_g_nm(&self, alpha_w: f64, alpha_b: f64) -> f64 {
        alpha_w * self.tau_w_nm + alpha_b * self.tau_box_nm
    }
}

/// The biomechanical model of one user (stateless: the torques depend on theta only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biomechanics {
    /// Upper-body mass.
    pub m_w_kg: f64,
    /// Hip to upper-body centre of mass (sternum).
    pub l_w_m: f64,
    /// Box mass.
    pub m_b_kg: f64,
    /// Device adjustment lever.
    pub l_int_m: f64,
    /// Box offset in front of the trunk.
    pub l_b_m: f64,
}

impl Biomechanics {
    /// The model for a profile (see [`UserProfile`] for the anthropometric rule).
    pub fn from_profile(p: &UserProfile) -> Self {
        Self {
            m_w_kg: p.m_w_kg(),
            l_w_m: p.l_w_m(),
            m_b_kg: p.box_mass_kg,
            l_int_m: p.l_int_m,
            l_b_m: p.l_b_m,
        }
    }

    /// Both gravity torques at `theta_rad`.
    pub fn torques(&self, theta_rad: f64) -> GravityTorques {
        let s = theta_rad.sin();
        GravityTorques {
            tau_w_nm: self.m_w_kg * G_M_PER_S2 * self.l_w_m * s,
            tau_box_nm: self.m_b_kg * G_M_PER_S2 * (self.l_int_m * s + self.l_b_m),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torques_match_the_spec_formulas() {
        let b = Biomechanics::from_profile(&UserProfile::default());
        let t = b.torques(std::f64::consts::FRAC_PI_2);
        // 41.25 kg * 9.80665 * 0.3325 m = 134.5025... N m (hand computation)
        assert!((t.tau_w_nm - 41.25 * 9.80665 * 0.3325).abs() < 1e-9);
        // 4 kg * 9.80665 * (0.45 + 0.30) = 29.41995 N m
        assert!((t.tau_box_nm - 29.41995).abs() < 1e-9);
        let upright = b.torques(0.0);
        assert_eq!(upright.tau_w_nm, 0.0);
        assert!((upright.tau_box_nm - 4.0 * 9.80665 * 0.30).abs() < 1e-12);
        assert!((t.tau_g_nm(0.0, 1.0) - t.tau_box_nm).abs() < 1e-12);
        assert!((t.tau_g_nm(1.0, 1.0) - t.tau_w_nm - t.tau_box_nm).abs() < 1e-12);
    }
}
