//! A simulated user wearing the device: a rigid trunk about the hip, driven by muscle torque
//! that follows a scripted stooping task (SPEC 6: bend, grasp, lift, stand, bend, place,
//! release, stand), plus synthetic gate timing.
//!
//! ```text
//! J theta'' = tau_w(theta) + h tau_box(theta) - tau_muscle + tau_device - b_p theta'
//! J         = 1.25 m_w l_w^2 + h m_b (l_int^2 + l_b^2)        (h = 1 while the box is held)
//! tau_device = k_t N eta i - friction(theta')                  (the same drive model as the estimator)
//! tau_muscle = tau_w + h tau_box - J theta_s'' - b_p theta_s'
//!              + kp_h (theta - theta_s) + kd_h (theta' - theta_s') + lowpass(tau_device)
//! ```
//! theta_s(t) is the task script (minimum-jerk moves between postures). The user feeds forward
//! their own gravity load (and the box's once it is grasped), corrects errors with a PD, and
//! relaxes by the device torque they feel with a short lag (`adapt_s`): what remains,
//! tau_muscle, is the user's residual torque. The factor 1.25 spreads the trunk's mass
//! beyond a point at the sternum.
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
    /// Gaze gate latency from grasp to gate on (dwell window + inference).
    pub gate_on_latency_s: f64,
    /// Gate latency from release to gate off.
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
        check("task.gate_on_latency_s", self.gate_on_latency_s, 0.0, 10.0)?;
        check(
            "task.gate_off_latency_s",
            self.gate_off_latency_s,
            0.0,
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

/// The simulated user's motor control.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanParams {
    /// Trunk stiffness of the user's tracking (muscle co-contraction and reflexes).
    pub kp_nm_per_rad: f64,
    /// Trunk damping of the user's tracking.
    pub kd_nm_s_per_rad: f64,
    /// Passive tissue damping at the hip.
    pub passive_damping_nm_s_per_rad: f64,
    /// Time constant with which the user relaxes by the device torque they feel.
    pub adapt_s: f64,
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
            kp_nm_per_rad: 400.0,
            kd_nm_s_per_rad: 40.0,
            passive_damping_nm_s_per_rad: 2.0,
            adapt_s: 0.15,
            max_current_a: 30.0,
            board_kp_nm_per_rad: 300.0,
            board_kd_nm_s_per_rad: 20.0,
        }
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
    felt_device_nm: f64,
    muscle_nm: f64,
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
            felt_device_nm: 0.0,
            muscle_nm: 0.0,
            estop: EStop::Released,
            task,
            human,
            motor,
        };
        plant.muscle_nm = plant.body.torques(theta).tau_w_nm;
        plant
    }

    /// The user's residual (muscle) torque at the last step, extension positive.
    pub fn human_torque_nm(&self) -> f64 {
        self.muscle_nm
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

    fn step(&mut self, dt: f64) {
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
        self.current_a = (tau_cmd / self.motor.nm_per_a()).clamp(-h.max_current_a, h.max_current_a);
        let device = self.motor.nm_per_a() * self.current_a - self.motor.friction_nm(self.omega);
        let holding = self.task.holding(self.t_s);
        let g = self.body.torques(self.theta);
        let load = g.tau_w_nm + if holding { g.tau_box_nm } else { 0.0 };
        let j = self.inertia(holding);
        let (ts, ws, acc_s) = self.task.script(self.t_s);
        self.felt_device_nm += (device - self.felt_device_nm) * (dt / h.adapt_s).min(1.0);
        let b = h.passive_damping_nm_s_per_rad;
        self.muscle_nm = load - j * acc_s - b * ws
            + h.kp_nm_per_rad * (self.theta - ts)
            + h.kd_nm_s_per_rad * (self.omega - ws)
            + self.felt_device_nm;
        let acc = (load - self.muscle_nm + device - b * self.omega) / j;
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
        // Bent at 1.2 rad with the box, standing still: muscle = tau_w + tau_box (no device).
        let mut plant = SimPlant::new(
            &profile,
            MotorParams::default(),
            HumanParams::default(),
            task.clone(),
        );
        plant.read(e.grasp_s + 0.3).unwrap();
        let b = Biomechanics::from_profile(&profile).torques(1.2);
        let expected = b.tau_w_nm + b.tau_box_nm;
        assert!(
            (plant.human_torque_nm() - expected).abs() < 2.0,
            "{} vs {expected}",
            plant.human_torque_nm()
        );
    }
}
