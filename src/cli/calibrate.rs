//! `gazegate calibrate`: posture thresholds from an encoder log, stored in the user profile.

use std::path::PathBuf;
use std::process::ExitCode;

use gazegate_controller::{
    AssistanceBudget, CalibrationRule, ControllerParams, UserProfile, calibrate_log,
};

/// Arguments of `gazegate calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Encoder log of a few slow bend/stand cycles: CSV with columns `t_s` and `theta_rad`.
    #[arg(long)]
    pub log: PathBuf,
    /// User profile JSON to update (body mass and height must be set; thresholds are replaced).
    #[arg(long)]
    pub profile: PathBuf,
    /// Controller parameters JSON the profile will run with (gamma, the torque limit), to check
    /// that its assistance fits (default: the paper's parameters).
    #[arg(long)]
    pub params: Option<PathBuf>,
}

/// Calibrate and write the thresholds into the profile atomically.
pub fn run(args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    let params = match &args.params {
        Some(p) => ControllerParams::load(p)?,
        None => ControllerParams::default(),
    };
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
    // The thresholds are a measurement and are kept; a profile that cannot be assisted within
    // the limit is refused when the controller starts, so say so now.
    let budget = AssistanceBudget::of(&params, &profile, calibration.thresholds);
    if budget.fits() {
        println!(
            "largest assistance {:.1} N m ({} at {:.3} rad) fits the {:.1} N m torque limit",
            budget.peak_nm, budget.term, budget.theta_rad, budget.limit_nm
        );
    } else {
        eprintln!(
            "warning: {}; `gazegate control` and `gazegate sim` will refuse this profile until it fits",
            budget.message()
        );
    }
    Ok(ExitCode::SUCCESS)
}
