//! The numbers of one simulated run, each able to show the failure it is about: assistance
//! that comes late (lag), that comes too early (premature, and a negative lag), that ends too
//! late (late release), that pushes against the user (opposing torque), what it costs or saves
//! the user (lumbar torque during the lift), how far it pushes the user off their intended
//! movement (tracking error), and how abruptly the device torque changes (largest step per tick).
//!
//! Timing is measured on the torque that reaches the user, never on the FSM's switch:
//! - the **assistance reaching the user** is the support ramp less what the safety layer cut
//!   off the command (limits, rate limit, a fault ramp-down), charged to the assistance;
//!   the **box term's** share of it is the box ramp's part, scaled alike ([`assistance_reaching`]);
//! - a term counts as *on* while it is at least [`ASSISTANCE_THRESHOLD_NM`];
//! - **lag**: grasp to the assistance for the lift: the first instant after the user reached
//!   the bent posture at which the assistance reaching the user has risen by the threshold
//!   above its lowest value since then. Negative when that rise began before the grasp;
//! - **box onset**: grasp to the box term on (negative when already on at the grasp);
//!   **premature**: box term on before the grasp; **late release**: box term on after the
//!   release, so the torque's ramp-out counts, not just the gate's switch.
//! - **opposing torque** ([`opposing_nm`]): while the trunk moves (|theta'| > [`MOVING_RAD_S`]),
//!   the device's torque against the motion beyond the gravity support the law asks for: any
//!   flexion torque during a lift, extension beyond the support during a bend.

use serde::{Deserialize, Serialize};

use crate::controller::Tick;
use crate::fsm::State;
use crate::sim::TaskEvents;

/// A term of the assistance counts as on while it reaches the user with at least this torque.
/// Our choice: above the drive's Coulomb friction (0.6 N m) and a third of the box term upright
/// (gamma tau_box = 3.1 N m at 0.05 rad for the default user), so the threshold sees the box
/// term within the first tenth of its ramp and not the last tenth of its ramp-out.
pub const ASSISTANCE_THRESHOLD_NM: f64 = 1.0;

/// The trunk counts as moving above this speed (3 degrees/s): the opposing torque is measured
/// only then, since a still trunk has no motion to oppose.
pub const MOVING_RAD_S: f64 = 0.05;

/// The bound the controller keeps: assistance opposing the user's motion never exceeds this
/// in any simulated task or sweep point (tests check it).
pub const OPPOSING_BOUND_NM: f64 = 2.0;

/// What one tick contributes to the metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricSample {
    /// Tick time.
    pub t_s: f64,
    /// FSM state after the tick.
    pub state: State,
    /// Measured trunk angle.
    pub theta_rad: f64,
    /// Measured trunk speed.
    pub omega_rad_s: f64,
    /// The angle the user intended.
    pub intended_theta_rad: f64,
    /// The user's lumbar torque (extension positive).
    pub user_nm: f64,
    /// The device's torque on the user (joint frame; assistance is negative).
    pub device_tau_nm: f64,
    /// The assistance (extension magnitude) reaching the user: [`assistance_reaching`].
    pub support_nm: f64,
    /// The box term's share of `support_nm`.
    pub box_nm: f64,
}

/// The assistance of `tick` that reached the user, and the box term's share of it, when the
/// safety layer applied `applied_tau_nm` for its command: what it cut off
/// (`tau_cmd - applied`) is charged to the assistance, the two terms pro rata.
pub fn assistance_reaching(tick: &Tick, applied_tau_nm: f64) -> (f64, f64) {
    let support = tick.support_nm;
    let clipped = tick.tau_cmd_nm - applied_tau_nm;
    let reaching = (support + clipped).clamp(support.min(0.0), support.max(0.0));
    let share = if support.abs() > 1e-12 {
        reaching / support
    } else {
        0.0
    };
    (reaching, tick.box_support_nm * share)
}

/// The device torque `device_tau_nm` against a trunk moving at `omega_rad_s`, beyond the
/// gravity support `support_nm` (extension magnitude) the law asks for; 0 while the trunk is
/// still.
pub fn opposing_nm(omega_rad_s: f64, device_tau_nm: f64, support_nm: f64) -> f64 {
    if omega_rad_s.abs() <= MOVING_RAD_S {
        return 0.0;
    }
    let dir = omega_rad_s.signum();
    // Assistance is extension (negative): it opposes a bend (dir > 0) by up to the support.
    let against = -dir * device_tau_nm;
    let support_against = (dir * support_nm).max(0.0);
    (against - support_against).max(0.0)
}

/// The numbers of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SimMetrics {
    /// From the grasp to the assistance for the lift reaching the user (module docs). Negative
    /// when it rose before the grasp (see `premature_*`); `None` if it never rises.
    pub grasp_to_assistance_lag_s: Option<f64>,
    /// From the grasp to the box term reaching the user; negative when it was already on at the
    /// grasp; `None` if it never comes (EC2, or gamma = 0).
    pub box_onset_lag_s: Option<f64>,
    /// Episodes of the box term reaching the user that began before the grasp.
    pub premature_assistance_count: usize,
    /// Seconds of box term reaching the user before the grasp.
    pub premature_assistance_s: f64,
    /// Seconds of box term still reaching the user after the release (its ramp-out included).
    pub late_release_s: f64,
    /// Total time in state 1 (bend to pick): an FSM figure, not an assistance benefit.
    pub time_in_state1_s: f64,
    /// Largest assistance reaching the user.
    pub peak_assistance_nm: f64,
    /// Mean assistance reaching the user over the task.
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
    /// Largest change of the device torque between two ticks.
    pub max_torque_step_nm: f64,
    /// Largest torque opposing the user's motion ([`opposing_nm`]).
    pub opposing_peak_nm: f64,
    /// Its integral over the task.
    pub opposing_impulse_nm_s: f64,
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in values {
        sum += v * v;
        n += 1;
    }
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

/// Signed lag of the lift's assistance: the first sample from `e.bend_end_s` on whose support
/// has risen by the threshold above the lowest since then.
fn lag_s(samples: &[MetricSample], e: &TaskEvents) -> Option<f64> {
    let mut lowest = f64::INFINITY;
    samples
        .iter()
        .filter(|s| s.t_s >= e.bend_end_s)
        .find(|s| {
            lowest = lowest.min(s.support_nm);
            s.support_nm >= lowest + ASSISTANCE_THRESHOLD_NM
        })
        .map(|s| s.t_s - e.grasp_s)
}

/// Signed box onset: the start of the box episode covering the grasp, or else the first after.
fn box_onset_s(samples: &[MetricSample], grasp_s: f64) -> Option<f64> {
    let mut onset = None;
    for s in samples {
        if s.box_nm < ASSISTANCE_THRESHOLD_NM {
            onset = None;
        } else if onset.is_none() {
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
    let box_on = |s: &MetricSample| s.box_nm >= ASSISTANCE_THRESHOLD_NM;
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
    let opposing = || {
        samples
            .iter()
            .map(|s| opposing_nm(s.omega_rad_s, s.device_tau_nm, s.support_nm))
    };
    SimMetrics {
        grasp_to_assistance_lag_s: lag_s(samples, e),
        box_onset_lag_s: box_onset_s(samples, e.grasp_s),
        premature_assistance_count,
        premature_assistance_s: seconds(&|s| s.t_s < e.grasp_s && box_on(s)),
        late_release_s: seconds(&|s| s.t_s >= e.release_s && box_on(s)),
        time_in_state1_s: seconds(&|s| s.state == State::BendToPick),
        peak_assistance_nm: samples.iter().map(|s| s.support_nm).fold(0.0, f64::max),
        mean_assistance_nm: samples.iter().map(|s| s.support_nm).sum::<f64>()
            / samples.len().max(1) as f64,
        lift_peak_user_nm: lift().map(|s| s.user_nm).fold(0.0, f64::max),
        lift_rms_user_nm: rms(lift().map(|s| s.user_nm)),
        task_rms_user_nm: rms(samples.iter().map(|s| s.user_nm)),
        tracking_rms_rad: rms(error()),
        tracking_max_rad: error().map(f64::abs).fold(0.0, f64::max),
        max_torque_step_nm: samples
            .windows(2)
            .map(|w| (w[1].device_tau_nm - w[0].device_tau_nm).abs())
            .fold(0.0, f64::max),
        opposing_peak_nm: opposing().fold(0.0, f64::max),
        opposing_impulse_nm_s: opposing().sum::<f64>() * dt,
    }
}

/// The column names of [`metric_row`], with units.
pub const METRIC_COLUMNS: [&str; 13] = [
    "condition",
    "lag [s]",
    "box onset [s]",
    "premature [n]",
    "premature [s]",
    "late release [s]",
    "state 1 [s]",
    "lift user peak [N m]",
    "lift user RMS [N m]",
    "opposing peak [N m]",
    "opposing impulse [N m s]",
    "tracking RMS / max [deg]",
    "max torque step [N m]",
];

/// One run's numbers as table cells (in [`METRIC_COLUMNS`] order), rounded to what the model
/// can tell apart: milliseconds, tenths of a newton metre, hundredths of a degree.
pub fn metric_row(condition: &str, m: &SimMetrics) -> Vec<String> {
    let signed = |v: Option<f64>| v.map_or("never".into(), |l| format!("{l:.3}"));
    vec![
        condition.to_string(),
        signed(m.grasp_to_assistance_lag_s),
        signed(m.box_onset_lag_s),
        m.premature_assistance_count.to_string(),
        format!("{:.3}", m.premature_assistance_s),
        format!("{:.3}", m.late_release_s),
        format!("{:.3}", m.time_in_state1_s),
        format!("{:.1}", m.lift_peak_user_nm),
        format!("{:.1}", m.lift_rms_user_nm),
        format!("{:.2}", m.opposing_peak_nm),
        format!("{:.3}", m.opposing_impulse_nm_s),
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
        bend_end_s: 0.6,
        grasp_s: 1.0,
        lift_start_s: 1.2,
        lift_end_s: 1.5,
        release_s: 2.0,
        end_s: 3.0,
    };

    /// 3 s at 10 ms: state 2 and 10 N m of support (4 of them the box term's) over `[on, off)`,
    /// state 1 before, 0 after.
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
                    theta_rad: 0.0,
                    omega_rad_s: 0.0,
                    intended_theta_rad: 0.0,
                    user_nm: 50.0,
                    device_tau_nm: if carrying { -10.0 } else { 0.0 },
                    support_nm: if carrying { 10.0 } else { 0.0 },
                    box_nm: if carrying { 4.0 } else { 0.0 },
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
        assert!((m.box_onset_lag_s.unwrap() - 0.25).abs() < 1e-9, "{m:?}");
        assert_eq!(m.premature_assistance_count, 0);
        assert_eq!(m.premature_assistance_s, 0.0);
        assert_eq!(m.late_release_s, 0.0);
        assert_eq!(m.max_torque_step_nm, 10.0);
        assert_eq!(m.peak_assistance_nm, 10.0);
    }

    #[test]
    fn assistance_before_the_grasp_is_premature_and_a_negative_lag_not_zero() {
        let m = sim_metrics(&run(0.7, 2.0), &EVENTS, 0.01);
        assert!(
            (m.grasp_to_assistance_lag_s.unwrap() + 0.3).abs() < 1e-9,
            "{m:?}"
        );
        assert!((m.box_onset_lag_s.unwrap() + 0.3).abs() < 1e-9, "{m:?}");
        assert_eq!(m.premature_assistance_count, 1);
        assert!((m.premature_assistance_s - 0.3).abs() < 1e-9, "{m:?}");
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
        assert_eq!(m.box_onset_lag_s, None);
        assert_eq!(m.peak_assistance_nm, 0.0);
    }

    #[test]
    fn a_box_term_under_the_threshold_is_not_on() {
        let mut samples = run(0.5, 2.5);
        for s in &mut samples {
            s.box_nm = s.box_nm.min(0.99 * ASSISTANCE_THRESHOLD_NM);
        }
        let m = sim_metrics(&samples, &EVENTS, 0.01);
        assert_eq!(m.box_onset_lag_s, None);
        assert_eq!(m.premature_assistance_s, 0.0);
        assert_eq!(m.late_release_s, 0.0);
    }

    #[test]
    fn flexion_torque_during_a_lift_opposes_but_support_during_a_bend_does_not() {
        // Lifting (theta' < 0): any flexion torque opposes, extension never does.
        assert_eq!(opposing_nm(-1.5, 12.4, 0.0), 12.4);
        assert_eq!(opposing_nm(-1.5, -20.0, 20.0), 0.0);
        // Bending (theta' > 0): extension up to the support is the law's, beyond it brakes.
        assert_eq!(opposing_nm(1.0, -20.0, 20.0), 0.0);
        assert!((opposing_nm(1.0, -23.0, 20.0) - 3.0).abs() < 1e-12);
        assert_eq!(opposing_nm(1.0, 5.0, 20.0), 0.0, "flexion helps a bend");
        // A still trunk has nothing to oppose.
        assert_eq!(opposing_nm(0.01, 30.0, 0.0), 0.0);
        // Peak and impulse over a run: 2 N m against a lift for 0.5 s.
        let mut samples = run(5.0, 6.0);
        for s in samples.iter_mut().filter(|s| s.t_s >= 1.0 && s.t_s < 1.5) {
            s.omega_rad_s = -1.0;
            s.device_tau_nm = 2.0;
        }
        let m = sim_metrics(&samples, &EVENTS, 0.01);
        assert_eq!(m.opposing_peak_nm, 2.0);
        assert!((m.opposing_impulse_nm_s - 1.0).abs() < 1e-9, "{m:?}");
    }

    #[test]
    fn clipped_torque_is_charged_to_the_assistance_pro_rata() {
        let tick = |support: f64, box_support: f64, cmd: f64| Tick {
            t_s: 0.0,
            theta_rad: 0.0,
            omega_rad_s: 0.0,
            current_a: 0.0,
            tau_meas_nm: 0.0,
            gate: crate::fsm::GateView::On,
            state: State::StandWithBox,
            trigger: None,
            alpha_w: 1.0,
            alpha_b: 1.0,
            tau_w_nm: 0.0,
            tau_box_nm: 0.0,
            tau_ref_nm: support,
            support_nm: support,
            box_support_nm: box_support,
            mode: crate::admittance::Mode::Soft,
            k_nm_per_rad: 0.0,
            theta_d_rad: 0.0,
            omega_d_rad_s: 0.0,
            tau_cmd_nm: cmd,
        };
        // Nothing clipped: all of it reaches.
        assert_eq!(
            assistance_reaching(&tick(40.0, 10.0, -40.0), -40.0),
            (40.0, 10.0)
        );
        // 57 asked, 50 applied: 50 reach, the box term keeps its share.
        let (s, b) = assistance_reaching(&tick(57.0, 11.4, -57.0), -50.0);
        assert!(
            (s - 50.0).abs() < 1e-12 && (b - 10.0).abs() < 1e-12,
            "{s} {b}"
        );
        // A disabled motor: none.
        assert_eq!(
            assistance_reaching(&tick(30.0, 6.0, -31.0), 0.0),
            (0.0, 0.0)
        );
    }
}
