//! The paper's comparison in simulation (SPEC 6): posture-only (EC2) against vision-gated
//! (EC3) assistance on the same scripted stooping task, with the numbers that tell them apart
//! and the figure (trunk angle with thresholds, tau_w and tau_box, assistance with and without
//! vision) as PNG plus the ticks as CSV.

pub(crate) mod gate_model;
pub(crate) mod metrics;
pub(crate) mod study;
pub(crate) mod sweep;

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::controller::{Controller, Tick};
use crate::error::{Error, Result};
use crate::gate::{GateSource, NoVision, Outage};
use crate::gate_model::{GateErrors, RecordedGate};
use crate::metrics::{MetricSample, SimMetrics, assistance_reaching, opposing_nm, sim_metrics};
use crate::params::ControllerParams;
use crate::plant::Exoskeleton;
use crate::profile::{Thresholds, UserProfile};
use crate::runner::{Clock, SimClock};
use crate::safety::SafePlant;
use crate::sim::{HumanParams, SimPlant, StoopTask, TaskEvents};

/// Experimental condition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Condition {
    /// Posture-only assistance (no vision).
    Ec2,
    /// Vision-gated assistance.
    Ec3,
}

impl Condition {
    /// `ec2` / `ec3`.
    pub fn name(self) -> &'static str {
        match self {
            Condition::Ec2 => "ec2",
            Condition::Ec3 => "ec3",
        }
    }
}

/// One tick of a simulated run: the controller's tick plus what only the simulator knows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimRow {
    /// The controller's tick.
    pub tick: Tick,
    /// Torque the safety wrapper sent.
    pub applied_tau_nm: f64,
    /// The device's torque that reached the user (the drive's output, friction included).
    pub device_tau_nm: f64,
    /// The user's lumbar (muscle) torque (extension positive).
    pub human_torque_nm: f64,
    /// The trunk angle the user intended (the task's script).
    pub intended_theta_rad: f64,
    /// Whether the box is in the hands.
    pub holding: bool,
}

impl SimRow {
    /// What this row contributes to the run's metrics.
    pub fn metric_sample(&self) -> MetricSample {
        let (support_nm, box_nm) = assistance_reaching(&self.tick, self.applied_tau_nm);
        MetricSample {
            t_s: self.tick.t_s,
            state: self.tick.state,
            theta_rad: self.tick.theta_rad,
            omega_rad_s: self.tick.omega_rad_s,
            intended_theta_rad: self.intended_theta_rad,
            user_nm: self.human_torque_nm,
            device_tau_nm: self.device_tau_nm,
            support_nm,
            box_nm,
        }
    }

    /// The device's torque against the user's motion in this tick ([`opposing_nm`]).
    pub fn opposing_nm(&self) -> f64 {
        let s = self.metric_sample();
        opposing_nm(s.omega_rad_s, s.device_tau_nm, s.support_nm)
    }
}

/// A whole simulated run.
#[derive(Debug, Clone)]
pub struct SimRun {
    /// The condition.
    pub condition: Condition,
    /// Event times.
    pub events: TaskEvents,
    /// Thresholds used.
    pub thresholds: Thresholds,
    /// Every tick.
    pub rows: Vec<SimRow>,
    /// The numbers.
    pub metrics: SimMetrics,
}

/// Everything a simulation needs.
#[derive(Debug, Clone, Default)]
pub struct SimSetup {
    /// Controller parameters.
    pub params: ControllerParams,
    /// The user.
    pub profile: UserProfile,
    /// The user's motor control.
    pub human: HumanParams,
    /// The task.
    pub task: StoopTask,
    /// An optional gate failure (EC3 only).
    pub outage: Option<Outage>,
    /// The gate's errors (EC3 only): bursts and dropout on top of the task's edge latencies.
    pub gate_errors: GateErrors,
    /// EC3's gate played back from the service's decisions on a recording instead of the
    /// scripted model (`gazegate sim --model --recording`, `--gate-timeline`); the sweep always
    /// uses the model.
    pub recorded_gate: Option<RecordedGate>,
}

impl SimSetup {
    /// The validated controller and the simulated user behind the safety layer, ready to run.
    pub fn rig(&self) -> Result<(Controller, SafePlant<SimPlant>)> {
        self.params.validate()?;
        self.profile.validate()?;
        self.task.validate()?;
        self.human.validate()?;
        self.gate_errors.validate()?;
        let thresholds = self
            .profile
            .require_thresholds(Path::new("<simulation profile>"))?;
        let controller = Controller::try_new(self.params.clone(), &self.profile, thresholds)?;
        let plant = SimPlant::new(
            &self.profile,
            self.params.motor.clone(),
            self.human.clone(),
            self.task.clone(),
        );
        Ok((
            controller,
            SafePlant::new(plant, self.params.safety.clone()),
        ))
    }
}

/// Run one condition on simulated time: no gate for EC2, the task's scripted gate with the
/// setup's errors (and outage, if any) for EC3.
pub fn simulate(setup: &SimSetup, condition: Condition) -> Result<SimRun> {
    let mut gate: Box<dyn GateSource> = match condition {
        Condition::Ec2 => Box::new(NoVision),
        Condition::Ec3 => match &setup.recorded_gate {
            Some(recorded) => Box::new(recorded.clone()),
            None => Box::new(setup.gate_errors.gate(&setup.task, setup.outage)),
        },
    };
    simulate_with(setup, condition, gate.as_mut(), &mut SimClock::default())
}

/// Run one condition with a given gate source on a given clock. The clock's origin is the
/// task's start: tick `k` runs at `k * dt` on it. With [`SimClock`] this is [`simulate`]; with a
/// wall clock and a [`SharedGate`](crate::SharedGate) fed by the gate service, it is EC3 live
/// (`gazegate demo` streams a recording through the service while this runs).
pub fn simulate_with(
    setup: &SimSetup,
    condition: Condition,
    gate: &mut dyn GateSource,
    clock: &mut dyn Clock,
) -> Result<SimRun> {
    let (mut controller, mut plant) = setup.rig()?;
    let thresholds = controller.thresholds();
    let events = setup.task.events();
    let mut rows = Vec::with_capacity((events.end_s * setup.params.loop_rate_hz) as usize + 16);
    // The same steps as `runner::run_loop`, done here because each row also records the
    // simulator's hidden state (the user's residual torque).
    let dt = setup.params.dt_s();
    let mut prev_t: Option<f64> = None;
    let mut k = 0u64;
    loop {
        // `k * dt` rather than a running sum, so simulated runs land on exact tick times.
        let due = k as f64 * dt;
        if due >= events.end_s - 1e-9 {
            break;
        }
        k += 1;
        clock.sleep_until(due);
        let t = clock.now_s();
        let step_dt = prev_t.map_or(dt, |p| t - p);
        prev_t = Some(t);
        let sensors = plant.read(t)?;
        let sample = gate.sample(t);
        let applied = plant.applied_torque_nm();
        let (tick, command) = controller.update(t, &sensors, &sample, applied, step_dt);
        plant.command(command, t)?;
        rows.push(SimRow {
            tick,
            applied_tau_nm: plant.applied_torque_nm(),
            device_tau_nm: plant.inner().device_torque_nm(),
            human_torque_nm: plant.inner().human_torque_nm(),
            intended_theta_rad: plant.inner().intended_theta_rad(t),
            holding: plant.inner().holding_box(),
        });
    }
    let samples: Vec<MetricSample> = rows.iter().map(SimRow::metric_sample).collect();
    let metrics = sim_metrics(&samples, &events, dt);
    Ok(SimRun {
        condition,
        events,
        thresholds,
        rows,
        metrics,
    })
}

/// Write `sim_<condition>.csv` for each run and `stooping.png` with all runs; returns the
/// paths written.
pub fn write_outputs(dir: &Path, runs: &[SimRun]) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for run in runs {
        let path = dir.join(format!("sim_{}.csv", run.condition.name()));
        write_rows_csv(&path, &run.rows)?;
        written.push(path);
    }
    let png = dir.join("stooping.png");
    draw_figure(&png, runs)?;
    written.push(png);
    Ok(written)
}

/// The column names of the tick CSV (`control --log`); simulated runs append
/// `device_tau_nm`, `opposing_nm`, `human_torque_nm`, `intended_theta_rad` and `holding`.
pub const TICK_COLUMNS: [&str; 21] = [
    "t_s",
    "theta_rad",
    "omega_rad_s",
    "current_a",
    "tau_meas_nm",
    "gate",
    "state",
    "trigger",
    "alpha_w",
    "alpha_b",
    "tau_w_nm",
    "tau_box_nm",
    "tau_ref_nm",
    "support_nm",
    "box_support_nm",
    "mode",
    "k_nm_per_rad",
    "theta_d_rad",
    "omega_d_rad_s",
    "tau_cmd_nm",
    "applied_tau_nm",
];

/// Write one tick's fields (in [`TICK_COLUMNS`] order) without ending the record, so the
/// caller can append its own columns and end it with `write_record(None::<&[u8]>)`. Numbers
/// are formatted into stack buffers: logging a tick does not allocate.
pub fn write_tick_fields<W: Write>(
    w: &mut csv::Writer<W>,
    t: &Tick,
    applied: f64,
) -> csv::Result<()> {
    use crate::admittance::Mode;
    use crate::fsm::{GateView, Trigger};
    let trigger = match t.trigger {
        None => "",
        Some(Trigger::ThetaBend) => "theta_bend",
        Some(Trigger::ThetaStand) => "theta_stand",
        Some(Trigger::GateOn) => "gate_on",
        Some(Trigger::GateOff) => "gate_off",
    };
    let gate = match t.gate {
        GateView::On => "on",
        GateView::Off => "off",
        GateView::Unavailable => "unavailable",
    };
    let mode = match t.mode {
        Mode::Soft => "soft",
        Mode::Hard => "hard",
    };
    let mut buf = NumBuf::new();
    let mut num = |w: &mut csv::Writer<W>, v: f64| {
        buf.set(v);
        w.write_field(buf.as_bytes())
    };
    num(w, t.t_s)?;
    num(w, t.theta_rad)?;
    num(w, t.omega_rad_s)?;
    num(w, t.current_a)?;
    num(w, t.tau_meas_nm)?;
    w.write_field(gate)?;
    w.write_field([b'0' + t.state.index()])?;
    w.write_field(trigger)?;
    num(w, t.alpha_w)?;
    num(w, t.alpha_b)?;
    num(w, t.tau_w_nm)?;
    num(w, t.tau_box_nm)?;
    num(w, t.tau_ref_nm)?;
    num(w, t.support_nm)?;
    num(w, t.box_support_nm)?;
    w.write_field(mode)?;
    num(w, t.k_nm_per_rad)?;
    num(w, t.theta_d_rad)?;
    num(w, t.omega_d_rad_s)?;
    num(w, t.tau_cmd_nm)?;
    num(w, applied)
}

/// A fixed buffer holding one formatted number (keeps the tick log allocation-free).
#[derive(Clone, Copy)]
struct NumBuf {
    bytes: [u8; 48],
    len: usize,
}

impl NumBuf {
    fn new() -> Self {
        Self {
            bytes: [0; 48],
            len: 0,
        }
    }

    fn set(&mut self, v: f64) {
        let mut cursor = std::io::Cursor::new(&mut self.bytes[..]);
        // Six decimals: micro-units of rad, N m, A and s are below any sensor's resolution.
        let _ = write!(cursor, "{v:.6}");
        self.len = cursor.position() as usize;
    }
    fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

/// Write ticks of a simulated run as CSV (the tick columns plus the simulator's).
pub fn write_rows_csv(path: &Path, rows: &[SimRow]) -> Result<()> {
    let mut file = gazegate_report::AtomicFile::create(path)?;
    {
        let mut w = csv::Writer::from_writer(&mut file);
        let csv_err = |e: csv::Error| Error::Io {
            path: path.into(),
            source: std::io::Error::other(e),
        };
        let mut header: Vec<&str> = TICK_COLUMNS.to_vec();
        header.extend([
            "device_tau_nm",
            "opposing_nm",
            "human_torque_nm",
            "intended_theta_rad",
            "holding",
        ]);
        w.write_record(&header).map_err(csv_err)?;
        for r in rows {
            write_tick_fields(&mut w, &r.tick, r.applied_tau_nm).map_err(csv_err)?;
            let mut buf = NumBuf::new();
            for v in [
                r.device_tau_nm,
                r.opposing_nm(),
                r.human_torque_nm,
                r.intended_theta_rad,
            ] {
                buf.set(v);
                w.write_field(buf.as_bytes()).map_err(csv_err)?;
            }
            w.write_field(if r.holding { "1" } else { "0" })
                .map_err(csv_err)?;
            w.write_record(None::<&[u8]>).map_err(csv_err)?;
        }
        w.flush().map_err(|source| Error::Io {
            path: path.into(),
            source,
        })?;
    }
    file.commit()?;
    Ok(())
}

/// The dashed threshold lines of the stooping figure: colours no other line of it uses.
pub const THETA_STAND_COLOUR: gazegate_report::plotters::style::RGBColor =
    gazegate_report::plotters::style::RGBColor(0, 150, 136);
/// See [`THETA_STAND_COLOUR`].
pub const THETA_BEND_COLOUR: gazegate_report::plotters::style::RGBColor =
    gazegate_report::plotters::style::RGBColor(230, 160, 0);

/// Draw the stooping figure: trunk angle with thresholds and events; tau_w and tau_box; the
/// assistance of each run.
pub fn draw_figure(path: &Path, runs: &[SimRun]) -> Result<()> {
    use gazegate_report::chart::{Axes, DrawResult, legend, legend_line, markers, panel};
    use gazegate_report::plotters::prelude::*;
    let Some(first) = runs.first() else {
        return Err(Error::Inconsistent {
            what: "draw_figure",
            message: "no runs to draw".into(),
        });
    };
    let end = first.events.end_s;
    let colour = |c: Condition| match c {
        Condition::Ec2 => RGBColor(200, 80, 30),
        Condition::Ec3 => RGBColor(30, 100, 200),
    };
    let events = [first.events.grasp_s, first.events.release_s];
    let max_of = |values: &mut dyn Iterator<Item = f64>| values.fold(0.0, f64::max);
    gazegate_report::render_png(path, 1200, 1300, |root| -> DrawResult {
        root.fill(&WHITE)?;
        let panels = root.split_evenly((4, 1));

        // Panel 1: trunk angle.
        let max_theta = max_of(&mut first.rows.iter().map(|r| r.tick.theta_rad)) * 1.1 + 0.05;
        let mut c = panel(
            &panels[0],
            &Axes {
                caption: "Trunk angle (thresholds dashed, grasp / release dotted)",
                x: 0.0..end,
                y: -0.1..max_theta,
                x_desc: "t [s]",
                y_desc: "theta [rad]",
            },
        )?;
        for run in runs {
            c.draw_series(LineSeries::new(
                run.rows.iter().map(|r| (r.tick.t_s, r.tick.theta_rad)),
                colour(run.condition).stroke_width(2),
            ))?
            .label(format!("theta {}", run.condition.name().to_uppercase()))
            .legend(legend_line(colour(run.condition)));
        }
        // Each threshold in its own colour, dashed in the plot and in the legend alike.
        for (value, name, tone) in [
            (
                first.thresholds.theta_stand_rad,
                "theta_stand",
                THETA_STAND_COLOUR,
            ),
            (
                first.thresholds.theta_bend_rad,
                "theta_bend",
                THETA_BEND_COLOUR,
            ),
        ] {
            c.draw_series(DashedLineSeries::new(
                [(0.0, value), (end, value)],
                8,
                6,
                tone.stroke_width(2),
            ))?
            .label(name)
            .legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (8, 0)], tone.stroke_width(2))
                    + PathElement::new(vec![(13, 0), (20, 0)], tone.stroke_width(2))
            });
        }
        markers(&mut c, &events, -0.1..max_theta)?;
        legend(&mut c)?;

        // Panel 2: gravity torques.
        let max_g = max_of(
            &mut first
                .rows
                .iter()
                .map(|r| r.tick.tau_w_nm.max(r.tick.tau_box_nm)),
        ) * 1.1
            + 1.0;
        let mut c = panel(
            &panels[1],
            &Axes {
                caption: "Gravity torques tau_w and tau_box",
                x: 0.0..end,
                y: 0.0..max_g,
                x_desc: "t [s]",
                y_desc: "torque [N m]",
            },
        )?;
        let green = RGBColor(20, 140, 60);
        let purple = RGBColor(140, 40, 160);
        c.draw_series(LineSeries::new(
            first.rows.iter().map(|r| (r.tick.t_s, r.tick.tau_w_nm)),
            green.stroke_width(2),
        ))?
        .label("tau_w")
        .legend(legend_line(green));
        c.draw_series(LineSeries::new(
            first
                .rows
                .iter()
                .map(|r| (r.tick.t_s, if r.holding { r.tick.tau_box_nm } else { 0.0 })),
            purple.stroke_width(2),
        ))?
        .label("tau_box (while held)")
        .legend(legend_line(purple));
        legend(&mut c)?;

        // Panel 3: the torque that reached the user (assistance positive; below zero it flexes).
        let assistance = || {
            runs.iter()
                .flat_map(|r| r.rows.iter().map(|x| -x.device_tau_nm))
        };
        let max_a = max_of(&mut assistance()) * 1.15 + 1.0;
        let min_a = assistance().fold(0.0, f64::min) * 1.15 - 1.0;
        let mut c = panel(
            &panels[2],
            &Axes {
                caption: "Device torque on the user (extension positive): EC2 without vision, EC3 with vision",
                x: 0.0..end,
                y: min_a..max_a,
                x_desc: "t [s]",
                y_desc: "assistance [N m]",
            },
        )?;
        for run in runs {
            let label = match run.condition {
                Condition::Ec2 => "EC2 posture-only",
                Condition::Ec3 => "EC3 vision-gated",
            };
            c.draw_series(LineSeries::new(
                run.rows.iter().map(|r| (r.tick.t_s, -r.device_tau_nm)),
                colour(run.condition).stroke_width(2),
            ))?
            .label(label)
            .legend(legend_line(colour(run.condition)));
        }
        markers(&mut c, &events, min_a..max_a)?;
        legend(&mut c)?;

        // Panel 4: what the user's back muscles do (the simulated user responds to the device).
        let users = || {
            runs.iter()
                .flat_map(|r| r.rows.iter().map(|x| x.human_torque_nm))
        };
        let max_u = max_of(&mut users()) * 1.1 + 1.0;
        let min_u = users().fold(0.0, f64::min) * 1.1 - 1.0;
        let mut c = panel(
            &panels[3],
            &Axes {
                caption: "User lumbar torque (extension): lower while lifting means the assistance helped",
                x: 0.0..end,
                y: min_u..max_u,
                x_desc: "t [s]",
                y_desc: "user torque [N m]",
            },
        )?;
        for run in runs {
            c.draw_series(LineSeries::new(
                run.rows.iter().map(|r| (r.tick.t_s, r.human_torque_nm)),
                colour(run.condition).stroke_width(2),
            ))?
            .label(format!("user {}", run.condition.name().to_uppercase()))
            .legend(legend_line(colour(run.condition)));
        }
        markers(&mut c, &events, min_u..max_u)?;
        legend(&mut c)?;
        Ok(())
    })?;
    Ok(())
}
