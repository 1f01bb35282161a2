//! `gazegate calibrate`: posture thresholds from an encoder log, stored in the user profile.

use std::path::PathBuf;
use std::process::ExitCode;

use gazegate_controller::{CalibrationRule, UserProfile, calibrate_log};

/// Arguments of `gazegate calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Encoder log of a few slow bend/stand cycles: CSV with columns `t_s` and `theta_rad`.
    #[arg(long)]
    pub log: PathBuf,
    /// User profile JSON to update (body mass and height must be set; thresholds are replaced).
    #[arg(long)]
    pub profile: PathBuf,
}

/// Calibrate and write the thresholds into the profile atomically.
pub fn run(args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    let mut profile = UserProfile::load(&args.profile)?;
    let calibration = calibrate_log(&args.log, &CalibrationRule::default())?;
    profile.thresholds = Some(calibration.thresholds);
    profile.validate()?;
    profile.save(&args.profile)?;
    println!(
        "standing plateau {:.3} rad ({} dwells), bent plateau {:.3} rad ({} dwells)",
        calibration.stand_plateau_rad,
        calibration.stand_plateaus,
        calibration.bend_plateau_rad,
        calibration.bend_plateaus
    );
    println!(
        "theta_stand = {:.3} rad, theta_bend = {:.3} rad written to {}",
        calibration.thresholds.theta_stand_rad,
        calibration.thresholds.theta_bend_rad,
        args.profile.display()
    );
    Ok(ExitCode::SUCCESS)
}
