//! The user profile: who wears the device and how it is adjusted, stored as JSON.
//!
//! Anthropometric rule (Drillis & Contini 1966 segment fractions of body height H, as tabulated
//! in Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed., fig. 4.1): the hip
//! joint (greater trochanter) lies at 0.530 H and the chest (nipple line, mid-sternum) at
//! 0.720 H above the floor. SPEC 6 places the upper-body centre of mass at the sternum, so its
//! distance from the hip is `l_w = (0.720 - 0.530) H = 0.190 H` (0.33 m for 1.75 m) unless the
//! profile sets `l_w_m` from a measurement. The upper-body mass is `m_w = 0.55 m_body` (SPEC 6).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::params::check;

/// Drillis-Contini height fraction of the chest / mid-sternum level.
pub const STERNUM_HEIGHT_FRACTION: f64 = 0.720;
/// Drillis-Contini height fraction of the hip joint (greater trochanter).
pub const HIP_HEIGHT_FRACTION: f64 = 0.530;
/// Upper-body share of body mass (SPEC 6: m_w = 55 %).
pub const UPPER_BODY_MASS_FRACTION: f64 = 0.55;

/// Per-user data: body, device adjustment, load, and the calibrated posture thresholds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UserProfile {
    /// Body mass.
    pub body_mass_kg: f64,
    /// Body height.
    pub height_m: f64,
    /// l_int: hip joint to the shoulders along the trunk, set by the device adjustment
    /// (the lever of the box weight, `tau_box = m_b g (l_int sin theta + l_b)`).
    #[serde(default = "default_l_int_m")]
    pub l_int_m: f64,
    /// Box mass (SPEC 6: 4 kg).
    #[serde(default = "default_box_mass_kg")]
    pub box_mass_kg: f64,
    /// l_b: horizontal distance of the held box in front of the trunk.
    #[serde(default = "default_l_b_m")]
    pub l_b_m: f64,
    /// Measured hip-to-sternum distance; when absent, `0.190 height_m` (module docs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub l_w_m: Option<f64>,
    /// Posture thresholds from `gazegate calibrate`; absent until calibrated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thresholds: Option<Thresholds>,
}

fn default_l_int_m() -> f64 {
    0.45
}
fn default_box_mass_kg() -> f64 {
    4.0
}
fn default_l_b_m() -> f64 {
    0.30
}

/// The FSM's trunk-angle thresholds (rad from vertical, flexion positive).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thresholds {
    /// Below this the user counts as standing (transitions 1 -> 2 and 3 -> 0).
    pub theta_stand_rad: f64,
    /// Above this the user counts as bent (transitions 0 -> 1 and 2 -> 3).
    pub theta_bend_rad: f64,
}

impl Thresholds {
    /// Check `theta_stand < theta_bend`, both within a plausible trunk range.
    pub fn validate(&self) -> Result<()> {
        check(
            "thresholds.theta_stand_rad",
            self.theta_stand_rad,
            -0.5,
            1.5,
        )?;
        check("thresholds.theta_bend_rad", self.theta_bend_rad, -0.5, 2.0)?;
        if self.theta_stand_rad >= self.theta_bend_rad {
            return Err(Error::Inconsistent {
                what: "thresholds",
                message: format!(
                    "theta_stand_rad ({}) must be below theta_bend_rad ({})",
                    self.theta_stand_rad, self.theta_bend_rad
                ),
            });
        }
        Ok(())
    }
}

impl Default for UserProfile {
    /// A 75 kg, 1.75 m user with default device adjustment and thresholds that the calibration
    /// rule gives for the simulator's stooping task (stand 0.05 rad, bend 1.2 rad).
    fn default() -> Self {
        Self {
            body_mass_kg: 75.0,
            height_m: 1.75,
            l_int_m: default_l_int_m(),
            box_mass_kg: default_box_mass_kg(),
            l_b_m: default_l_b_m(),
            l_w_m: None,
            thresholds: Some(Thresholds {
                theta_stand_rad: 0.102,
                theta_bend_rad: 1.148,
            }),
        }
    }
}

impl UserProfile {
    /// m_w = 0.55 body mass.
    pub fn m_w_kg(&self) -> f64 {
        UPPER_BODY_MASS_FRACTION * self.body_mass_kg
    }

    /// l_w: the measured value, or `(0.720 - 0.530) height`.
    pub fn l_w_m(&self) -> f64 {
        self.l_w_m
            .unwrap_or((STERNUM_HEIGHT_FRACTION - HIP_HEIGHT_FRACTION) * self.height_m)
    }

    /// Check every field.
    pub fn validate(&self) -> Result<()> {
        check("profile.body_mass_kg", self.body_mass_kg, 20.0, 250.0)?;
        check("profile.height_m", self.height_m, 1.0, 2.5)?;
        check("profile.l_int_m", self.l_int_m, 0.05, 1.0)?;
        check("profile.box_mass_kg", self.box_mass_kg, 0.0, 50.0)?;
        check("profile.l_b_m", self.l_b_m, 0.0, 1.0)?;
        if let Some(l) = self.l_w_m {
            check("profile.l_w_m", l, 0.05, 1.0)?;
        }
        if let Some(t) = &self.thresholds {
            t.validate()?;
        }
        Ok(())
    }

    /// The thresholds, or an error telling the user to calibrate.
    pub fn require_thresholds(&self, path: &Path) -> Result<Thresholds> {
        self.thresholds.ok_or_else(|| Error::Profile {
            path: path.into(),
            message:
                "no thresholds (theta_stand_rad / theta_bend_rad); run `gazegate calibrate` first"
                    .into(),
        })
    }

    /// Read and validate a profile.
    pub fn load(path: &Path) -> Result<Self> {
        let profile: Self = crate::json_file::read(path)?;
        profile.validate()?;
        Ok(profile)
    }

    /// Write the profile atomically (pretty JSON).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut text = serde_json::to_string_pretty(self).expect("a profile always serializes");
        text.push('\n');
        gazegate_report::write_atomic(path, text)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upper_body_lever_follows_the_drillis_contini_fractions() {
        let p = UserProfile::default();
        // (0.720 - 0.530) * 1.75 = 0.3325 m; 0.55 * 75 = 41.25 kg.
        assert!((p.l_w_m() - 0.3325).abs() < 1e-12);
        assert!((p.m_w_kg() - 41.25).abs() < 1e-12);
        let measured = UserProfile {
            l_w_m: Some(0.4),
            ..p
        };
        assert_eq!(measured.l_w_m(), 0.4);
    }

    #[test]
    fn profile_round_trips_and_takes_defaults_for_optional_fields() {
        let p: UserProfile =
            serde_json::from_str(r#"{"body_mass_kg": 80, "height_m": 1.8}"#).unwrap();
        assert_eq!(p.box_mass_kg, 4.0);
        assert!(p.thresholds.is_none());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("u.json");
        p.save(&path).unwrap();
        assert_eq!(UserProfile::load(&path).unwrap(), p);
        assert!(
            p.require_thresholds(&path)
                .unwrap_err()
                .to_string()
                .contains("gazegate calibrate")
        );
    }

    #[test]
    fn bad_profiles_are_rejected_with_the_field_name() {
        assert!(
            serde_json::from_str::<UserProfile>(
                r#"{"body_mass_kg": 80, "height_m": 1.8, "weight": 3}"#
            )
            .is_err()
        );
        let p = UserProfile {
            height_m: 0.3,
            ..UserProfile::default()
        };
        assert!(
            p.validate()
                .unwrap_err()
                .to_string()
                .contains("profile.height_m")
        );
        let t = Thresholds {
            theta_stand_rad: 0.6,
            theta_bend_rad: 0.5,
        };
        assert!(t.validate().is_err());
    }
}
