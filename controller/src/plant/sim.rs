//! A simulated user wearing the device: a rigid trunk about the hip with its own dynamics,
//! driven by a torque-limited, delayed controller that tracks an intended stooping movement
//! (SPEC 6: bend, grasp, lift, stand, bend, place, release, stand), plus synthetic gate timing.
//!
//! ```text
//! J theta'' = tau_w(theta) + h tau_box(theta) - P(theta, theta') - tau_m + tau_device
//! J         = 1.25 m_w l_w^2 + h m_b (l_int^2 + l_b^2)       (h = 1 while the box is held)
//! P         = k_p (exp(r_p (theta - theta_slack)) - 1)^+ + b_p theta'   (passive tissue)
//! tau_device = k_t N eta i - friction(theta')                 (the same drive model as the estimator)
//! tau_m     = sat[-F_flex, F_ext]( ff(t) + kp_h e + kd_h e' + (kp_h / T_a) int e )
//! ff(t)     = tau_w(theta_s) + h tau_box(theta_s) - P(theta_s, theta_s') - J theta_s''
//! e         = theta(t - d) - theta_s(t - d)                   (what the user senses, d late)
//! ```
//! theta_s(t) is the intended movement (minimum-jerk moves between postures). The user's
//! feed-forward knows their own body and the box they hold, but not the device: assistance
//! (or resistance) first shows up as a tracking error that the delayed feedback corrects and
//! the integral term learns away over T_a. So the device's torque, its timing and its
//! stiffness all change the motion, the posture crossings the FSM sees and the muscle torque
//! tau_m (the user's lumbar effort, extension positive). Parameters and their sources are on
//! [`HumanParams`].
//!
//! The board's current loop is ideal: `i = tau_cmd / (k_t N eta)`, saturated at
//! `max_current_a`; a position command is tracked by a board-side PD.

use serde::{Deserialize, Serialize};

use crate::biomech::Biomechanics;
use crate::error::PlantError;
use crate::gate::ScriptedGate;
use crate::params::MotorParams;
use crate::plant::{Command, EStop, Exoskeleton, Sensors};
use crate::profile::UserProfile;

/// The scripted task and its event timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoopTask {
    /// Upright posture.
    pub theta_stand_rad: f64,
    /// Bent posture at the box.
    pub theta_bent_rad: f64,
    /// Standing still at the start.
    pub stand_start_s: f64,
    /// Duration of each bend or rise.
    pub move_s: f64,
    /// Time bent at the box (pick and place alike).
    pub dwell_s: f64,
    /// Grasp (and release) instant after reaching the bent posture.
    pub grasp_after_s: f64,
    /// Standing with the box between lift and placing bend.
    pub carry_s: f64,
    /// Standing still at the end.
    pub stand_end_s: f64,
    /// Gaze gate latency from grasp to gate on (dwell window + inference); negative: the gate
    /// rises early.
    pub gate_on_latency_s: f64,
    /// Gate latency from release to gate off; negative: it falls early.
    pub gate_off_latency_s: f64,
    /// Gate decision period (one per scene frame, 25 fps).
    pub gate_period_s: f64,
}

impl Default for StoopTask {
    fn default() -> Self {
        Self {
            theta_stand_rad: 0.05,
            theta_bent_rad: 1.2,
            stand_start_s: 1.0,
            move_s: 1.2,
            dwell_s: 0.8,
            grasp_after_s: 0.4,
            carry_s: 1.5,
            stand_end_s: 1.0,
            gate_on_latency_s: 0.25,
            gate_off_latency_s: 0.25,
            gate_period_s: 0.04,
        }
    }
}

/// Instants of the task.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TaskEvents {
    /// The user reaches the bent posture at the box (the pick's dwell begins).
    pub bend_end_s: f64,
    /// Hands close on the box.
    pub grasp_s: f64,
    /// The lift starts.
    pub lift_start_s: f64,
    /// Upright with the box.
    pub lift_end_s: f64,
    /// Hands open.
    pub release_s: f64,
    /// End of the task.
    pub end_s: f64,
}

impl StoopTask {
    /// Check the timing and postures.
    pub fn validate(&self) -> crate::error::Result<()> {
        use crate::params::check;
        check("task.theta_stand_rad", self.theta_stand_rad, -0.3, 1.0)?;
        check(
            "task.theta_bent_rad",
            self.theta_bent_rad,
            self.theta_stand_rad + 0.1,
            1.7,
        )?;
        check("task.stand_start_s", self.stand_start_s, 0.0, 600.0)?;
        check("task.move_s", self.move_s, 0.1, 60.0)?;
        check("task.dwell_s", self.dwell_s, 0.0, 60.0)?;
        check("task.grasp_after_s", self.grasp_after_s, 0.0, self.dwell_s)?;
        check("task.carry_s", self.carry_s, 0.0, 600.0)?;
        check("task.stand_end_s", self.stand_end_s, 0.0, 600.0)?;
        // A negative latency is an early edge (the gate error model's): it may reach back to
        // the task's start, never before it.
        let e = self.events();
        check(
            "task.gate_on_latency_s",
            self.gate_on_latency_s,
            -e.grasp_s,
            10.0,
        )?;
        check(
            "task.gate_off_latency_s",
            self.gate_off_latency_s,
            -e.release_s,
            10.0,
        )?;
        check("task.gate_period_s", self.gate_period_s, 1e-3, 1.0)?;
        Ok(())
    }

    /// Knots (time, angle) of the piecewise minimum-jerk script.
    fn knots(&self) -> [(f64, f64); 9] {
        let (up, down) = (self.theta_stand_rad, self.theta_bent_rad);
        let mut t = 0.0;
        let mut out = [(0.0, up); 9];
        let steps = [
            (self.stand_start_s, up),
            (self.move_s, down),
            (self.dwell_s, down),
            (self.move_s, up),
            (self.carry_s, up),
            (self.move_s, down),
            (self.dwell_s, down),
            (self.move_s, up),
        ];
        for (i, (d, theta)) in steps.into_iter().enumerate() {
            t += d;
            out[i + 1] = (t, theta);
        }
        out
    }

    /// Event instants.
    pub fn events(&self) -> TaskEvents {
        let k = self.knots();
        TaskEvents {
            bend_end_s: k[2].0,
            grasp_s: k[2].0 + self.grasp_after_s,
            lift_start_s: k[3].0,
            lift_end_s: k[4].0,
            release_s: k[6].0 + self.grasp_after_s,
            end_s: k[8].0 + self.stand_end_s,
        }
    }

    /// Whether the box is in the hands at `t_s`.
    pub fn holding(&self, t_s: f64) -> bool {
        let e = self.events();
        t_s >= e.grasp_s && t_s < e.release_s
    }

    /// Script angle, speed and acceleration at `t_s`.
    pub fn script(&self, t_s: f64) -> (f64, f64, f64) {
        let k = self.knots();
        for w in k.windows(2) {
            let ((t0, a), (t1, b)) = (w[0], w[1]);
            if t_s < t1 && t1 > t0 {
                let d = t1 - t0;
                let u = ((t_s - t0) / d).clamp(0.0, 1.0);
                // Minimum jerk: 10u^3 - 15u^4 + 6u^5 and its derivatives.
                let p = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
                let v = 30.0 * u * u * (1.0 - u) * (1.0 - u) / d;
                let acc = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (d * d);
                return (a + (b - a) * p, (b - a) * v, (b - a) * acc);
            }
        }
        (k[8].1, 0.0, 0.0)
    }

    /// The gaze gate of this task (EC3): on from grasp + latency to release + latency.
    pub fn gate(&self) -> ScriptedGate {
        let e = self.events();
        ScriptedGate::new(
            vec![(
                e.grasp_s + self.gate_on_latency_s,
                e.release_s + self.gate_off_latency_s,
            )],
            self.gate_period_s,
        )
    }
}

/// The simulated user's body and motor control. Not paper numbers (the paper measures real
/// users); each is a round value of the order the literature reports, chosen so that the
/// unassisted user tracks the task within a few degrees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanParams {
    /// kp_h: stiffness of the user's tracking (co-contraction and reflexes; intrinsic plus
    /// reflexive trunk stiffness is of the order of hundreds of N m/rad, e.g. Cholewicki et al.
    /// 2000, J. Biomech. 33(11)).
    pub kp_nm_per_rad: f64,
    /// kd_h: damping of the user's tracking.
    pub kd_nm_s_per_rad: f64,
    /// d: sensory-motor delay of the feedback (long-latency trunk reflexes answer in about
    /// 40-60 ms, e.g. Radebold et al. 2000, Spine 25(8)).
    pub feedback_delay_s: f64,
    /// T_a: time constant with which the user learns away a persistent error (e.g. the
    /// device's help) by adapting their own torque.
    pub adapt_s: f64,
    /// F_ext: largest extension torque of the trunk muscles (isometric trunk extension
    /// strength of healthy adults is roughly 200-300 N m).
    pub max_extension_nm: f64,
    /// F_flex: largest flexion torque (trunk flexion strength is roughly half of extension).
    pub max_flexion_nm: f64,
    /// k_p: scale of the passive tissue's extension torque (ligaments, fascia, discs).
    pub passive_nm: f64,
    /// r_p: its exponential rate per radian of flexion beyond the slack angle.
    pub passive_rate_per_rad: f64,
    /// theta_slack: flexion at which the passive tissue starts to carry load. With k_p = 2,
    /// r_p = 2.5 and 0.2 rad, P reaches 22 N m at 1.2 rad, the tens of N m passive lumbar
    /// moment measured near full flexion (Adams & Dolan 1991, J. Biomech. 24(2)).
    pub passive_slack_rad: f64,
    /// b_p: passive tissue damping at the hip.
    pub passive_damping_nm_s_per_rad: f64,
    /// Board current limit.
    pub max_current_a: f64,
    /// Board position servo stiffness (position commands).
    pub board_kp_nm_per_rad: f64,
    /// Board position servo damping.
    pub board_kd_nm_s_per_rad: f64,
}

impl Default for HumanParams {
    fn default() -> Self {
        Self {
            kp_nm_per_rad: 600.0,
            kd_nm_s_per_rad: 60.0,
            feedback_delay_s: 0.04,
            adapt_s: 1.0,
            max_extension_nm: 250.0,
            max_flexion_nm: 120.0,
            passive_nm: 2.0,
            passive_rate_per_rad: 2.5,
            passive_slack_rad: 0.2,
            passive_damping_nm_s_per_rad: 2.0,
            max_current_a: 30.0,
            board_kp_nm_per_rad: 300.0,
            board_kd_nm_s_per_rad: 20.0,
        }
    }
}

impl HumanParams {
    /// P(theta, omega): the passive tissue's extension torque.
    pub fn passive_nm(&self, theta_rad: f64, omega_rad_s: f64) -> f64 {
        let stretch = (theta_rad - self.passive_slack_rad).max(0.0);
        self.passive_nm * (self.passive_rate_per_rad * stretch).exp_m1()
            + self.passive_damping_nm_s_per_rad * omega_rad_s
    }

    /// Check the values.
    pub fn validate(&self) -> crate::error::Result<()> {
        use crate::params::check;
        check("human.kp_nm_per_rad", self.kp_nm_per_rad, 0.0, 1e4)?;
        check("human.kd_nm_s_per_rad", self.kd_nm_s_per_rad, 0.0, 1e3)?;
        check(
            "human.feedback_delay_s",
            self.feedback_delay_s,
            0.0,
            MAX_DELAY_S,
        )?;
        check("human.adapt_s", self.adapt_s, 0.01, 60.0)?;
        check("human.max_extension_nm", self.max_extension_nm, 1.0, 1e3)?;
        check("human.max_flexion_nm", self.max_flexion_nm, 0.0, 1e3)?;
        check("human.passive_nm", self.passive_nm, 0.0, 100.0)?;
        check(
            "human.passive_rate_per_rad",
            self.passive_rate_per_rad,
            0.0,
            20.0,
        )?;
        check("human.passive_slack_rad", self.passive_slack_rad, -1.0, 2.0)?;
        check(
            "human.passive_damping_nm_s_per_rad",
            self.passive_damping_nm_s_per_rad,
            0.0,
            100.0,
        )?;
        check("human.max_current_a", self.max_current_a, 0.0, 1e3)?;
        Ok(())
    }
}

/// Longest feedback delay the plant keeps history for.
const MAX_DELAY_S: f64 = 0.5;

/// The user's sensed past: (theta, omega) per physics sub-step, oldest overwritten.
#[derive(Debug, Clone)]
struct DelayLine {
    samples: Vec<(f64, f64)>,
    next: usize,
}

impl DelayLine {
    fn new(delay_s: f64, initial: (f64, f64)) -> Self {
        let len = ((delay_s / SUBSTEP_S).round() as usize).max(1);
        Self {
            samples: vec![initial; len],
            next: 0,
        }
    }

    /// Store the present and return the sample `len` sub-steps old.
    fn push(&mut self, now: (f64, f64)) -> (f64, f64) {
        let old = std::mem::replace(&mut self.samples[self.next], now);
        self.next = (self.next + 1) % self.samples.len();
        old
    }
}

/// The simulated user + device.
#[derive(Debug, Clone)]
pub struct SimPlant {
    task: StoopTask,
    human: HumanParams,
    motor: MotorParams,
    body: Biomechanics,
    t_s: f64,
    theta: f64,
    omega: f64,
    command: Command,
    current_a: f64,
    sensed: DelayLine,
    /// The integral term of the user's torque (what they have learned away).
    adapted_nm: f64,
    muscle_nm: f64,
    /// The device's torque on the trunk at the last step (after the current limit and friction).
    device_nm: f64,
    estop: EStop,
}

/// Physics sub-steps per read (the human's PD is stiff).
const SUBSTEP_S: f64 = 2.5e-4;

impl SimPlant {
    /// A user of `profile` starting upright and still at t = 0.
    pub fn new(
        profile: &UserProfile,
        motor: MotorParams,
        human: HumanParams,
        task: StoopTask,
    ) -> Self {
        let theta = task.script(0.0).0;
        let mut plant = Self {
            body: Biomechanics::from_profile(profile),
            t_s: 0.0,
            theta,
            omega: 0.0,
            command: Command::Disable,
            current_a: 0.0,
            sensed: DelayLine::new(human.feedback_delay_s, (theta, 0.0)),
            adapted_nm: 0.0,
            muscle_nm: 0.0,
            device_nm: 0.0,
            estop: EStop::Released,
            task,
            human,
            motor,
        };
        plant.muscle_nm = plant.feed_forward_nm(0.0);
        plant
    }

    /// The user's lumbar (muscle) torque at the last step, extension positive.
    pub fn human_torque_nm(&self) -> f64 {
        self.muscle_nm
    }

    /// The torque that reached the user at the last step: the motor's output within the board's
    /// current limit, less the drive's friction (joint frame, flexion positive).
    pub fn device_torque_nm(&self) -> f64 {
        self.device_nm
    }

    /// The movement the user intends at `t_s`: the task's script angle.
    pub fn intended_theta_rad(&self, t_s: f64) -> f64 {
        self.task.script(t_s).0
    }

    /// Whether the user holds the box now.
    pub fn holding_box(&self) -> bool {
        self.task.holding(self.t_s)
    }

    /// The task being played.
    pub fn task(&self) -> &StoopTask {
        &self.task
    }

    /// Press or release the device's e-stop (reported in the sensors).
    pub fn set_estop(&mut self, estop: EStop) {
        self.estop = estop;
    }

    fn inertia(&self, holding: bool) -> f64 {
        let b = &self.body;
        let box_part = if holding {
            b.m_b_kg * (b.l_int_m * b.l_int_m + b.l_b_m * b.l_b_m)
        } else {
            0.0
        };
        1.25 * b.m_w_kg * b.l_w_m * b.l_w_m + box_part
    }

    /// Gravity of the trunk, and of the box while it is held, at `theta`.
    fn gravity_nm(&self, theta: f64, holding: bool) -> f64 {
        let g = self.body.torques(theta);
        g.tau_w_nm + if holding { g.tau_box_nm } else { 0.0 }
    }

    /// ff(t): the torque that would play the script exactly on the user's own body.
    fn feed_forward_nm(&self, t_s: f64) -> f64 {
        let holding = self.task.holding(t_s);
        let (ts, ws, acc_s) = self.task.script(t_s);
        self.gravity_nm(ts, holding) - self.human.passive_nm(ts, ws) - self.inertia(holding) * acc_s
    }

    /// The board's current loop is ideal: the current follows the command at once.
    fn drive_torque_nm(&mut self) -> f64 {
        self.current_a = self.commanded_current_a();
        self.motor.nm_per_a() * self.current_a - self.motor.friction_nm(self.omega)
    }

    fn commanded_current_a(&self) -> f64 {
        let h = &self.human;
        let tau_cmd = match self.command {
            Command::Disable => 0.0,
            Command::Torque { tau_nm } => tau_nm,
            Command::Position {
                theta_rad,
                omega_rad_s,
            } => {
                h.board_kp_nm_per_rad * (theta_rad - self.theta)
                    + h.board_kd_nm_s_per_rad * (omega_rad_s - self.omega)
            }
        };
        (tau_cmd / self.motor.nm_per_a()).clamp(-h.max_current_a, h.max_current_a)
    }

    /// tau_m: delayed PD on the sensed error plus the learned integral, within the muscles'
    /// strength (the integral stops while saturated, so it does not wind up).
    fn muscle_torque_nm(&mut self, dt: f64) -> f64 {
        let h = self.human.clone();
        let (theta_d, omega_d) = self.sensed.push((self.theta, self.omega));
        let (ts, ws, _) = self.task.script(self.t_s - h.feedback_delay_s);
        let (e, e_dot) = (theta_d - ts, omega_d - ws);
        let wanted =
            self.feed_forward_nm(self.t_s) + h.kp_nm_per_rad * e + h.kd_nm_s_per_rad * e_dot;
        let (lo, hi) = (-h.max_flexion_nm, h.max_extension_nm);
        let total = wanted + self.adapted_nm;
        if (total < hi || e < 0.0) && (total > lo || e > 0.0) {
            self.adapted_nm += h.kp_nm_per_rad / h.adapt_s * e * dt;
        }
        (wanted + self.adapted_nm).clamp(lo, hi)
    }

    fn step(&mut self, dt: f64) {
        let device = self.drive_torque_nm();
        self.device_nm = device;
        self.muscle_nm = self.muscle_torque_nm(dt);
        let holding = self.task.holding(self.t_s);
        let acc = (self.gravity_nm(self.theta, holding)
            - self.human.passive_nm(self.theta, self.omega)
            - self.muscle_nm
            + device)
            / self.inertia(holding);
        // Semi-implicit Euler.
        self.omega += acc * dt;
        self.theta += self.omega * dt;
        self.t_s += dt;
    }
}

impl Exoskeleton for SimPlant {
    fn read(&mut self, now_s: f64) -> Result<Sensors, PlantError> {
        while self.t_s + 1e-12 < now_s {
            let dt = (now_s - self.t_s).min(SUBSTEP_S);
            self.step(dt);
        }
        Ok(Sensors {
            theta_rad: self.theta,
            omega_rad_s: self.omega,
            current_a: self.current_a,
            estop: self.estop,
        })
    }

    fn command(&mut self, command: Command, _now_s: f64) -> Result<(), PlantError> {
        self.command = command;
        self.current_a = self.commanded_current_a();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_with_an_impossible_timing_is_refused() {
        StoopTask::default().validate().unwrap();
        let bad = StoopTask {
            grasp_after_s: 2.0,
            ..StoopTask::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("task.grasp_after_s")
        );
        let bad = StoopTask {
            theta_bent_rad: 0.1,
            ..StoopTask::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("task.theta_bent_rad")
        );
    }

    #[test]
    fn the_script_visits_every_phase_with_events_in_order() {
        let task = StoopTask::default();
        let e = task.events();
        assert!(
            e.grasp_s < e.lift_start_s
                && e.lift_start_s < e.lift_end_s
                && e.lift_end_s < e.release_s
        );
        // Stand, bent at the grasp, upright after the lift, bent at release, upright at the end.
        assert!((task.script(0.5).0 - 0.05).abs() < 1e-12);
        assert!((task.script(e.grasp_s).0 - 1.2).abs() < 1e-12);
        assert!((task.script(e.lift_end_s + 0.1).0 - 0.05).abs() < 1e-12);
        assert!((task.script(e.release_s).0 - 1.2).abs() < 1e-12);
        assert!((task.script(e.end_s - 0.01).0 - 0.05).abs() < 1e-12);
        assert!(task.holding(e.grasp_s + 0.1) && !task.holding(e.release_s + 0.1));
        // Minimum jerk peaks at 1.875 (b - a) / d mid-move.
        let mid = 1.0 + 0.6;
        assert!((task.script(mid).1 - 1.875 * 1.15 / 1.2).abs() < 1e-9);
    }

    #[test]
    fn the_unassisted_user_follows_the_script_and_carries_the_full_load() {
        let task = StoopTask::default();
        let profile = UserProfile::default();
        let mut plant = SimPlant::new(
            &profile,
            MotorParams::default(),
            HumanParams::default(),
            task.clone(),
        );
        let e = task.events();
        let mut worst: f64 = 0.0;
        let mut t = 0.0;
        while t < e.end_s {
            t += 0.001;
            let s = plant.read(t).unwrap();
            worst = worst.max((s.theta_rad - task.script(t).0).abs());
        }
        assert!(worst < 0.05, "tracking error {worst} rad");
        // Bent at 1.2 rad with the box, still: muscle = tau_w + tau_box - passive (no device).
        let mut plant = SimPlant::new(
            &profile,
            MotorParams::default(),
            HumanParams::default(),
            task.clone(),
        );
        plant.read(e.grasp_s + 0.3).unwrap();
        let b = Biomechanics::from_profile(&profile).torques(1.2);
        let expected = b.tau_w_nm + b.tau_box_nm - HumanParams::default().passive_nm(1.2, 0.0);
        assert!(
            (plant.human_torque_nm() - expected).abs() < 2.0,
            "{} vs {expected}",
            plant.human_torque_nm()
        );
    }

    #[test]
    fn the_passive_tissue_is_slack_upright_and_carries_tens_of_nm_near_full_flexion() {
        let h = HumanParams::default();
        assert_eq!(h.passive_nm(0.1, 0.0), 0.0);
        let bent = h.passive_nm(1.2, 0.0);
        assert!(
            (bent - 2.0 * (2.5f64.exp() - 1.0)).abs() < 1e-9 && bent > 20.0,
            "{bent}"
        );
    }

    /// The default user doing the default task, no device command yet.
    fn default_plant() -> SimPlant {
        SimPlant::new(
            &UserProfile::default(),
            MotorParams::default(),
            HumanParams::default(),
            StoopTask::default(),
        )
    }

    /// What one run with a constant device torque from 2.0 s on shows, bent still at the box
    /// from 2.2 s (stand 1 s + move 1.2 s) until before the grasp at 2.6 s.
    struct Helped {
        /// Largest |intended - theta| before 2.0 s.
        error_before: f64,
        /// Largest intended - theta (pushed up) from 2.0 s.
        error_after: f64,
        /// The user's torque at 2.55 s.
        muscle_end: f64,
    }

    fn constant_help(tau_nm: f64) -> Helped {
        let mut plant = default_plant();
        let mut out = Helped {
            error_before: 0.0,
            error_after: 0.0,
            muscle_end: 0.0,
        };
        for k in 1..=2550 {
            let t = k as f64 * 0.001;
            if t >= 2.0 {
                plant.command(Command::Torque { tau_nm }, t).unwrap();
            }
            let err = plant.intended_theta_rad(t) - plant.read(t).unwrap().theta_rad;
            if t < 2.0 {
                out.error_before = out.error_before.max(err.abs());
            } else {
                out.error_after = out.error_after.max(err);
            }
        }
        out.muscle_end = plant.human_torque_nm();
        out
    }

    #[test]
    fn the_device_changes_the_motion_first_and_the_users_effort_as_they_adapt() {
        // 30 N m of extension switched on in the last 0.2 s of the bend pushes the trunk up
        // against the intention; then the user relaxes by it.
        let free = constant_help(0.0);
        let helped = constant_help(-30.0);
        assert!(
            helped.error_after > 3.0 * helped.error_before.max(1e-3),
            "pushed off by {} after, {} before",
            helped.error_after,
            helped.error_before
        );
        assert!(
            free.muscle_end - helped.muscle_end > 20.0,
            "effort with help {} vs without {}",
            helped.muscle_end,
            free.muscle_end
        );
    }

    #[test]
    fn the_users_torque_never_exceeds_their_strength() {
        let human = HumanParams {
            max_extension_nm: 60.0,
            ..HumanParams::default()
        };
        let mut plant = SimPlant::new(
            &UserProfile::default(),
            MotorParams::default(),
            human,
            StoopTask::default(),
        );
        let e = StoopTask::default().events();
        let mut t = 0.0;
        let mut peak: f64 = 0.0;
        while t < e.lift_end_s {
            t += 0.001;
            plant.read(t).unwrap();
            peak = peak.max(plant.human_torque_nm());
        }
        assert!(peak <= 60.0 + 1e-9, "{peak}");
        // Too weak to lift the box: the trunk stays far below upright.
        let s = plant.read(e.lift_end_s).unwrap();
        assert!(s.theta_rad > 0.5, "{}", s.theta_rad);
    }
}
