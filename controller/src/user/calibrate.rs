//! Posture thresholds from an encoder log of a few slow bend/stand cycles (SPEC 6).
//!
//! The rule ([`CalibrationRule`], defaults in brackets):
//! 1. Speed by a central difference over +-`window_s` [0.1 s] (robust to encoder steps and sway).
//! 2. Dwell samples: |speed| < `dwell_speed_rad_s` [0.15 rad/s].
//! 3. Split the range at the midpoint of the 5th and 95th percentiles of all angles; runs of
//!    dwell samples on one side lasting at least `min_dwell_s` [0.3 s] are plateaus, standing
//!    below the midpoint and bent above it.
//! 4. At least `min_cycles` [2] plateaus of each kind are required.
//! 5. theta_s = median of the standing plateaus' medians; theta_b likewise for bent ones;
//!    the range R = theta_b - theta_s must be at least `min_range_rad` [0.3 rad].
//! 6. The paper's thresholds: theta_stand is the upright angle and theta_bend the angle at the
//!    end of the bend, each moved inwards by a small crossing margin `margin_deg` [3 deg]:
//!    `theta_stand = theta_s + margin`, `theta_bend = theta_b - margin`. Without the margin a
//!    user who stands (or bends) exactly as far as during calibration would cross the
//!    threshold only half the time; 3 deg covers the sway of quiet standing (about 1-2 deg).
//!
//! Medians of plateau medians make one long or noisy cycle, or a stray spike, count no more
//! than any other.

use std::path::Path;

use gazegate_report::stats::{median, percentile};
use serde::{Deserialize, Serialize};

use crate::csv_file;
use crate::error::{Error, Result};
use crate::profile::Thresholds;

/// The calibration rule's parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationRule {
    /// Half-width of the speed estimate.
    pub window_s: f64,
    /// Below this speed a sample is a dwell.
    pub dwell_speed_rad_s: f64,
    /// Shortest dwell that counts as a plateau.
    pub min_dwell_s: f64,
    /// Plateaus of each kind needed.
    pub min_cycles: usize,
    /// Smallest acceptable bend range.
    pub min_range_rad: f64,
    /// Crossing margin: theta_stand this far above the standing plateau, theta_bend this far
    /// below the bent one (degrees).
    pub margin_deg: f64,
}

impl Default for CalibrationRule {
    fn default() -> Self {
        Self {
            window_s: 0.1,
            dwell_speed_rad_s: 0.15,
            min_dwell_s: 0.3,
            min_cycles: 2,
            min_range_rad: 0.3,
            margin_deg: 3.0,
        }
    }
}

/// What calibration found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Calibration {
    /// The thresholds to store.
    pub thresholds: Thresholds,
    /// theta_s: the standing plateau.
    pub stand_plateau_rad: f64,
    /// theta_b: the bent plateau.
    pub bend_plateau_rad: f64,
    /// Standing plateaus found.
    pub stand_plateaus: usize,
    /// Bent plateaus found.
    pub bend_plateaus: usize,
}

/// Calibrate from samples `(t_s, theta_rad)` with increasing times; `source` names the input
/// in errors.
pub fn calibrate(
    samples: &[(f64, f64)],
    rule: &CalibrationRule,
    source: &Path,
) -> Result<Calibration> {
    let fail = |message: String| Error::Calibration {
        path: source.into(),
        message,
    };
    if samples.len() < 10 {
        return Err(fail(format!(
            "{} samples; a few bend/stand cycles are needed",
            samples.len()
        )));
    }
    let n = samples.len();
    // 1. speed
    let mut speed = vec![0.0; n];
    let (mut lo, mut hi) = (0usize, 0usize);
    for i in 0..n {
        let t = samples[i].0;
        while samples[lo].0 < t - rule.window_s {
            lo += 1;
        }
        while hi + 1 < n && samples[hi + 1].0 <= t + rule.window_s {
            hi += 1;
        }
        let dt = samples[hi].0 - samples[lo].0;
        speed[i] = if dt > 0.0 {
            (samples[hi].1 - samples[lo].1) / dt
        } else {
            0.0
        };
    }
    // 3. split
    let mut sorted: Vec<f64> = samples.iter().map(|s| s.1).collect();
    sorted.sort_by(f64::total_cmp);
    let mid = 0.5 * (percentile(&sorted, 0.05) + percentile(&sorted, 0.95));
    // 2 + 3. plateaus
    let mut stand = Vec::new();
    let mut bend = Vec::new();
    let mut run: Vec<f64> = Vec::new();
    let mut run_start = 0.0;
    let mut run_side = false;
    let mut close = |run: &mut Vec<f64>, start: f64, end: f64, side: bool| {
        if !run.is_empty() && end - start >= rule.min_dwell_s {
            let m = median(run);
            if side { bend.push(m) } else { stand.push(m) }
        }
        run.clear();
    };
    for i in 0..n {
        let (t, theta) = samples[i];
        let dwell = speed[i].abs() < rule.dwell_speed_rad_s;
        let side = theta > mid;
        if dwell && (run.is_empty() || side == run_side) {
            if run.is_empty() {
                run_start = t;
                run_side = side;
            }
            run.push(theta);
        } else {
            let end = samples[i.saturating_sub(1)].0;
            close(&mut run, run_start, end, run_side);
            if dwell {
                run_start = t;
                run_side = side;
                run.push(theta);
            }
        }
    }
    close(&mut run, run_start, samples[n - 1].0, run_side);
    // 4.
    if stand.len() < rule.min_cycles || bend.len() < rule.min_cycles {
        return Err(fail(format!(
            "found {} standing and {} bent dwell plateaus (at least {} of each, {} s still, are needed); \
             record slow bend/stand cycles with a pause at both ends",
            stand.len(),
            bend.len(),
            rule.min_cycles,
            rule.min_dwell_s
        )));
    }
    // 5.
    let (n_stand, n_bend) = (stand.len(), bend.len());
    let theta_s = median(&stand);
    let theta_b = median(&bend);
    let range = theta_b - theta_s;
    if range < rule.min_range_rad {
        return Err(fail(format!(
            "bend range {range:.3} rad (stand {theta_s:.3}, bent {theta_b:.3}) is below {} rad",
            rule.min_range_rad
        )));
    }
    let margin = rule.margin_deg.to_radians();
    let thresholds = Thresholds {
        theta_stand_rad: theta_s + margin,
        theta_bend_rad: theta_b - margin,
    };
    thresholds.validate()?;
    Ok(Calibration {
        thresholds,
        stand_plateau_rad: theta_s,
        bend_plateau_rad: theta_b,
        stand_plateaus: n_stand,
        bend_plateaus: n_bend,
    })
}

/// Read an encoder log (CSV with header columns `t_s` and `theta_rad`; other columns are
/// ignored) and calibrate. Errors name the file and line.
pub fn calibrate_log(path: &Path, rule: &CalibrationRule) -> Result<Calibration> {
    let (columns, mut reader) = csv_file::open(path, &["t_s", "theta_rad"])?;
    let mut samples = Vec::new();
    for record in reader.records() {
        let (line, record) = columns.row(record)?;
        let (t, theta) = (
            columns.number(&record, line, 0)?,
            columns.number(&record, line, 1)?,
        );
        if let Some(&(prev, _)) = samples.last()
            && t <= prev
        {
            return Err(columns.error(
                line,
                format!("t_s = {t} does not increase (previous {prev})"),
            ));
        }
        samples.push((t, theta));
    }
    calibrate(&samples, rule, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `cycles` slow bend/stand cycles: 1.5 s still upright at `stand`, 2 s down, 1.5 s still
    /// at `bent`, 2 s up, sampled at 100 Hz with a deterministic +-0.01 rad wobble.
    fn cycles(n: usize, stand: f64, bent: f64) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        let period = 7.0;
        let mut t: f64 = 0.0;
        while t < n as f64 * period + 1.5 {
            let p = t % period;
            let s = |u: f64| crate::ramp::smoothstep(u);
            let theta = if p < 1.5 {
                stand
            } else if p < 3.5 {
                stand + (bent - stand) * s((p - 1.5) / 2.0)
            } else if p < 5.0 {
                bent
            } else {
                bent - (bent - stand) * s((p - 5.0) / 2.0)
            };
            out.push((t, theta + 0.01 * (t * 37.0).sin()));
            t += 0.01;
        }
        out
    }

    #[test]
    fn thresholds_sit_a_small_margin_inside_the_plateaus() {
        let c = calibrate(
            &cycles(3, 0.05, 1.2),
            &CalibrationRule::default(),
            Path::new("test"),
        )
        .unwrap();
        assert!((c.stand_plateau_rad - 0.05).abs() < 0.01, "{c:?}");
        assert!((c.bend_plateau_rad - 1.2).abs() < 0.01, "{c:?}");
        // 0.05 + 3 deg = 0.102; 1.2 - 3 deg = 1.148 (the default profile's values).
        assert!((c.thresholds.theta_stand_rad - 0.102).abs() < 0.01, "{c:?}");
        assert!((c.thresholds.theta_bend_rad - 1.148).abs() < 0.01, "{c:?}");
        assert!(c.stand_plateaus >= 3 && c.bend_plateaus >= 3);
    }

    #[test]
    fn a_spike_does_not_move_the_thresholds() {
        let mut s = cycles(3, 0.05, 1.2);
        s[300].1 = 2.4;
        let c = calibrate(&s, &CalibrationRule::default(), Path::new("test")).unwrap();
        assert!((c.thresholds.theta_bend_rad - 1.148).abs() < 0.01, "{c:?}");
    }

    #[test]
    fn too_few_cycles_or_too_little_bend_are_refused() {
        let err = calibrate(
            &cycles(1, 0.05, 1.2)[..500],
            &CalibrationRule::default(),
            Path::new("log.csv"),
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("log.csv") && err.to_string().contains("plateaus"),
            "{err}"
        );
        let err = calibrate(
            &cycles(3, 0.05, 0.2),
            &CalibrationRule::default(),
            Path::new("log.csv"),
        )
        .unwrap_err();
        assert!(err.to_string().contains("range"), "{err}");
    }

    #[test]
    fn a_bad_row_is_reported_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("enc.csv");
        std::fs::write(&path, "t_s,theta_rad\n0.0,0.1\n0.01,abc\n").unwrap();
        let err = calibrate_log(&path, &CalibrationRule::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("enc.csv:3") && err.contains("abc"), "{err}");
        std::fs::write(&path, "time,theta_rad\n0.0,0.1\n").unwrap();
        let err = calibrate_log(&path, &CalibrationRule::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("enc.csv:1") && err.contains("t_s"), "{err}");
    }
}
