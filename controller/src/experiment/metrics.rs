//! The numbers of one simulated run, each able to show the failure it is about: assistance
//! that comes late (lag), that comes too early (premature, and a negative lag), that ends too
//! late (late release), what it costs or saves the user (lumbar torque during the lift), how
//! far it pushes the user off their intended movement (tracking error), and how abruptly the
//! device torque changes (largest step per tick).

use serde::{Deserialize, Serialize};

use crate::fsm::State;
use crate::sim::TaskEvents;

/// What one tick contributes to the metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricSample {
    /// Tick time.
    pub t_s: f64,
    /// FSM state after the tick.
    pub state: State,
    /// alpha_b in force: the box term of the assistance is on.
    pub alpha_b: f64,
    /// Torque applied by the device (joint frame; assistance is negative).
    pub applied_tau_nm: f64,
    /// The user's lumbar torque (extension positive).
    pub user_nm: f64,
    /// Measured trunk angle.
    pub theta_rad: f64,
    /// The angle the user intended.
    pub intended_theta_rad: f64,
}

/// The numbers of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SimMetrics {
    /// From the grasp to the FSM entering state 2 (lift assistance ramps in). Negative when the
    /// FSM was already in state 2 or 3 at the grasp (assistance came early, see `premature_*`);
    /// `None` if it never enters state 2.
    pub grasp_to_assistance_lag_s: Option<f64>,
    /// Episodes of the box term (alpha_b) switching on before the grasp.
    pub premature_assistance_count: usize,
    /// Seconds of box term on before the grasp.
    pub premature_assistance_s: f64,
    /// Seconds of box term still on after the release.
    pub late_release_s: f64,
    /// Total time in state 1 (bend to pick).
    pub time_in_state1_s: f64,
    /// Largest applied assistance (extension).
    pub peak_assistance_nm: f64,
    /// Mean applied assistance over the task.
    pub mean_assistance_nm: f64,
    /// Peak user lumbar torque from the grasp to upright (the lift).
    pub lift_peak_user_nm: f64,
    /// RMS user lumbar torque during the lift.
    pub lift_rms_user_nm: f64,
    /// RMS user lumbar torque over the whole task.
    pub task_rms_user_nm: f64,
    /// RMS of theta minus the intended angle over the task.
    pub tracking_rms_rad: f64,
    /// Largest |theta - intended|.
    pub tracking_max_rad: f64,
    /// Largest change of the applied torque between two ticks.
    pub max_torque_step_nm: f64,
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in values {
        sum += v * v;
        n += 1;
    }
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

/// Signed lag: the entry into state 2 of the carrying episode that covers the grasp, or else
/// the first entry after it.
fn lag_s(samples: &[MetricSample], grasp_s: f64) -> Option<f64> {
    let carrying = |s: &MetricSample| matches!(s.state, State::StandWithBox | State::BendToPlace);
    let mut onset = None;
    for s in samples {
        if !carrying(s) {
            onset = None;
            if s.t_s >= grasp_s {
                continue;
            }
        } else if onset.is_none() && s.state == State::StandWithBox {
            onset = Some(s.t_s);
        }
        if s.t_s >= grasp_s && onset.is_some() {
            return onset.map(|t| t - grasp_s);
        }
    }
    None
}

/// The metrics of a run sampled every `dt` seconds.
pub fn sim_metrics(samples: &[MetricSample], e: &TaskEvents, dt: f64) -> SimMetrics {
    let box_on = |s: &MetricSample| s.alpha_b > 0.0;
    let before: Vec<&MetricSample> = samples.iter().filter(|s| s.t_s < e.grasp_s).collect();
    let premature_assistance_count = before
        .iter()
        .enumerate()
        .filter(|(i, s)| box_on(s) && (*i == 0 || !box_on(before[i - 1])))
        .count();
    let seconds =
        |f: &dyn Fn(&MetricSample) -> bool| samples.iter().filter(|s| f(s)).count() as f64 * dt;
    let lift = || {
        samples
            .iter()
            .filter(|s| s.t_s >= e.grasp_s && s.t_s < e.lift_end_s)
    };
    let error = || samples.iter().map(|s| s.theta_rad - s.intended_theta_rad);
    let assistance = || samples.iter().map(|s| -s.applied_tau_nm);
    SimMetrics {
        grasp_to_assistance_lag_s: lag_s(samples, e.grasp_s),
        premature_assistance_count,
        premature_assistance_s: seconds(&|s| s.t_s < e.grasp_s && box_on(s)),
        late_release_s: seconds(&|s| s.t_s >= e.release_s && box_on(s)),
        time_in_state1_s: seconds(&|s| s.state == State::BendToPick),
        peak_assistance_nm: assistance().fold(0.0, f64::max),
        mean_assistance_nm: assistance().sum::<f64>() / samples.len().max(1) as f64,
        lift_peak_user_nm: lift().map(|s| s.user_nm).fold(0.0, f64::max),
        lift_rms_user_nm: rms(lift().map(|s| s.user_nm)),
        task_rms_user_nm: rms(samples.iter().map(|s| s.user_nm)),
        tracking_rms_rad: rms(error()),
        tracking_max_rad: error().map(f64::abs).fold(0.0, f64::max),
        max_torque_step_nm: samples
            .windows(2)
            .map(|w| (w[1].applied_tau_nm - w[0].applied_tau_nm).abs())
            .fold(0.0, f64::max),
    }
}

/// The column names of [`metric_row`], with units.
pub const METRIC_COLUMNS: [&str; 10] = [
    "condition",
    "lag [s]",
    "premature [n]",
    "premature [s]",
    "late release [s]",
    "state 1 [s]",
    "lift user peak [N m]",
    "lift user RMS [N m]",
    "tracking RMS / max [deg]",
    "max torque step [N m]",
];

/// One run's numbers as table cells (in [`METRIC_COLUMNS`] order), rounded to what the model
/// can tell apart: milliseconds, tenths of a newton metre, hundredths of a degree.
pub fn metric_row(condition: &str, m: &SimMetrics) -> Vec<String> {
    vec![
        condition.to_string(),
        m.grasp_to_assistance_lag_s
            .map_or("never".into(), |l| format!("{l:.3}")),
        m.premature_assistance_count.to_string(),
        format!("{:.3}", m.premature_assistance_s),
        format!("{:.3}", m.late_release_s),
        format!("{:.3}", m.time_in_state1_s),
        format!("{:.1}", m.lift_peak_user_nm),
        format!("{:.1}", m.lift_rms_user_nm),
        format!(
            "{:.2} / {:.2}",
            m.tracking_rms_rad.to_degrees(),
            m.tracking_max_rad.to_degrees()
        ),
        format!("{:.2}", m.max_torque_step_nm),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    const EVENTS: TaskEvents = TaskEvents {
        grasp_s: 1.0,
        lift_start_s: 1.2,
        lift_end_s: 1.5,
        release_s: 2.0,
        end_s: 3.0,
    };

    /// 3 s at 10 ms: state 2 and the box term on over `[on, off)`, state 1 before, 0 after.
    fn run(on: f64, off: f64) -> Vec<MetricSample> {
        (0..300)
            .map(|i| {
                let t = i as f64 * 0.01;
                let carrying = t >= on && t < off;
                MetricSample {
                    t_s: t,
                    state: if carrying {
                        State::StandWithBox
                    } else if t < on {
                        State::BendToPick
                    } else {
                        State::StandNoBox
                    },
                    alpha_b: if carrying { 1.0 } else { 0.0 },
                    applied_tau_nm: if carrying { -10.0 } else { 0.0 },
                    user_nm: 50.0,
                    theta_rad: 0.0,
                    intended_theta_rad: 0.0,
                }
            })
            .collect()
    }

    #[test]
    fn assistance_after_the_grasp_is_a_positive_lag_and_nothing_premature() {
        let m = sim_metrics(&run(1.25, 2.0), &EVENTS, 0.01);
        assert!(
            (m.grasp_to_assistance_lag_s.unwrap() - 0.25).abs() < 1e-9,
            "{m:?}"
        );
        assert_eq!(m.premature_assistance_count, 0);
        assert_eq!(m.premature_assistance_s, 0.0);
        assert_eq!(m.late_release_s, 0.0);
        assert_eq!(m.max_torque_step_nm, 10.0);
    }

    #[test]
    fn assistance_before_the_grasp_is_premature_and_a_negative_lag_not_zero() {
        let m = sim_metrics(&run(0.6, 2.0), &EVENTS, 0.01);
        assert!(
            (m.grasp_to_assistance_lag_s.unwrap() + 0.4).abs() < 1e-9,
            "{m:?}"
        );
        assert_eq!(m.premature_assistance_count, 1);
        assert!((m.premature_assistance_s - 0.4).abs() < 1e-9, "{m:?}");
    }

    #[test]
    fn a_box_term_that_outlives_the_release_is_a_late_release() {
        let m = sim_metrics(&run(1.1, 2.45), &EVENTS, 0.01);
        assert!((m.late_release_s - 0.45).abs() < 1e-9, "{m:?}");
    }

    #[test]
    fn no_assistance_at_all_has_no_lag() {
        let m = sim_metrics(&run(5.0, 6.0), &EVENTS, 0.01);
        assert_eq!(m.grasp_to_assistance_lag_s, None);
    }
}
