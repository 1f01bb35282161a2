//! How EC3's advantage depends on the gate: the scripted gate swept over latencies and decision
//! dropouts, and the gate error model's cases (early edges, false "on" and "off" bursts, early
//! and late releases), each run through the whole simulated loop and compared with EC2 on the
//! same user. The tables show where vision stops paying: once the gate is later than posture
//! alone can tell (EC2's lag), EC3's lag and the user's lifting effort are EC2's; and what each
//! kind of gate error costs (premature assistance, a box term gone early or kept late).

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::experiment::{Condition, SimSetup, simulate};
use crate::gate_model::{Burst, GateErrors};
use crate::metrics::{METRIC_COLUMNS, SimMetrics, metric_row};

/// One case of the gate error model: edge latencies (negative: early) and errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateCase {
    /// What it stands for.
    pub name: String,
    /// Grasp to gate on.
    pub on_latency_s: f64,
    /// Release to gate off.
    pub off_latency_s: f64,
    /// Bursts and dropout.
    pub errors: GateErrors,
}

impl GateCase {
    fn new(name: &str, on_latency_s: f64, off_latency_s: f64, errors: GateErrors) -> Self {
        Self {
            name: name.into(),
            on_latency_s,
            off_latency_s,
            errors,
        }
    }
}

/// The grid of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateSweep {
    /// Grasp-to-gate-on (and release-to-gate-off) latencies, seconds.
    pub latencies_s: Vec<f64>,
    /// Fractions of decisions lost.
    pub dropouts: Vec<f64>,
    /// Seed of the dropout draws.
    pub seed: u64,
    /// The error model's cases, each run once.
    pub cases: Vec<GateCase>,
}

impl Default for GateSweep {
    fn default() -> Self {
        let burst = |from_grasp_s, duration_s| Burst {
            from_grasp_s,
            duration_s,
        };
        let on = |b| GateErrors {
            false_on: vec![b],
            ..GateErrors::default()
        };
        let off = |b| GateErrors {
            false_off: vec![b],
            ..GateErrors::default()
        };
        let none = GateErrors::default;
        // Relative to the default task: bent from 0.4 s before the grasp, lifting from 0.4 s
        // to 1.6 s after it.
        let cases = vec![
            GateCase::new(
                "early edge 0.2 s (bent, eyeing the box)",
                -0.2,
                0.25,
                none(),
            ),
            GateCase::new("early edge 0.6 s (still bending)", -0.6, 0.25, none()),
            GateCase::new(
                "false on 0.2 s, bent before the grasp",
                0.25,
                0.25,
                on(burst(-0.35, 0.2)),
            ),
            GateCase::new(
                "false on 0.3 s, upright before the bend",
                0.25,
                0.25,
                on(burst(-2.5, 0.3)),
            ),
            GateCase::new("false off 0.3 s mid-lift", 0.25, 0.25, off(burst(0.7, 0.3))),
            GateCase::new("early release 0.5 s", 0.25, -0.5, none()),
            GateCase::new("late release 1.0 s", 0.25, 1.0, none()),
            GateCase::new(
                "50 % dropout with a false on 0.2 s bent",
                0.25,
                0.25,
                GateErrors {
                    dropout: 0.5,
                    seed: 7,
                    ..on(burst(-0.35, 0.2))
                },
            ),
        ];
        Self {
            latencies_s: vec![0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0],
            dropouts: vec![0.0, 0.5, 0.9],
            seed: 7,
            cases,
        }
    }
}

/// One EC3 run of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    /// Gate latency.
    pub latency_s: f64,
    /// Fraction of decisions lost.
    pub dropout: f64,
    /// EC3's numbers.
    pub ec3: SimMetrics,
    /// EC3's lag is shorter than EC2's (and not negative), no box assistance came before the
    /// grasp, and the user's peak lifting torque is lower.
    pub beats_ec2: bool,
}

/// One error-model case of the sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CasePoint {
    /// The case's name.
    pub name: String,
    /// EC3's numbers.
    pub ec3: SimMetrics,
    /// As for [`SweepPoint::beats_ec2`].
    pub beats_ec2: bool,
}

/// The sweep's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepReport {
    /// The grid.
    pub sweep: GateSweep,
    /// EC2 on the same user and task (no gate).
    pub ec2: SimMetrics,
    /// Every (latency, dropout) point, latency-major.
    pub points: Vec<SweepPoint>,
    /// Every error-model case, in the grid's order.
    pub cases: Vec<CasePoint>,
}

impl SweepReport {
    /// For each dropout, the smallest swept latency at which EC3 no longer beats EC2.
    pub fn break_even_latency_s(&self, dropout: f64) -> Option<f64> {
        self.points
            .iter()
            .filter(|p| p.dropout == dropout && !p.beats_ec2)
            .map(|p| p.latency_s)
            .reduce(f64::min)
    }
}

impl SweepReport {
    /// The error-model cases as table cells: the case's name, the metrics' columns and the
    /// verdict.
    pub fn cases_table(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let rows = self
            .cases
            .iter()
            .map(|c| verdict_row(vec![c.name.clone()], &c.ec3, c.beats_ec2))
            .collect();
        (verdict_header(&["gate error"]), rows)
    }

    /// Every EC3 run of the sweep, points then cases.
    pub fn all_ec3(&self) -> impl Iterator<Item = &SimMetrics> {
        self.points
            .iter()
            .map(|p| &p.ec3)
            .chain(self.cases.iter().map(|c| &c.ec3))
    }

    /// The sweep as table cells: one row per point, the metrics' columns with latency and
    /// dropout first and the verdict last.
    pub fn table(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let rows = self
            .points
            .iter()
            .map(|p| {
                let first = vec![format!("{:.2}", p.latency_s), format!("{:.2}", p.dropout)];
                verdict_row(first, &p.ec3, p.beats_ec2)
            })
            .collect();
        (verdict_header(&["latency [s]", "dropout"]), rows)
    }

    /// One sentence per dropout: the latency from which vision stops paying.
    pub fn break_even_lines(&self) -> Vec<String> {
        self.sweep
            .dropouts
            .iter()
            .map(|&d| match self.break_even_latency_s(d) {
                Some(l) => {
                    format!("dropout {d:.2}: EC3 stops beating EC2 at a gate latency of {l:.2} s")
                }
                None => format!("dropout {d:.2}: EC3 beats EC2 at every swept latency"),
            })
            .collect()
    }
}

/// `first`, the metrics' columns (less the condition) and the verdict.
fn verdict_header(first: &[&str]) -> Vec<String> {
    first
        .iter()
        .chain(&METRIC_COLUMNS[1..])
        .chain(&["beats EC2"])
        .map(|c| c.to_string())
        .collect()
}

/// A row of [`verdict_header`]'s columns.
fn verdict_row(mut first: Vec<String>, ec3: &SimMetrics, beats: bool) -> Vec<String> {
    first.extend(metric_row("", ec3).into_iter().skip(1));
    first.push(if beats { "yes" } else { "no" }.into());
    first
}

fn beats(ec3: &SimMetrics, ec2: &SimMetrics) -> bool {
    let lag = |m: &SimMetrics| m.grasp_to_assistance_lag_s.unwrap_or(f64::INFINITY);
    // A millisecond and a tenth of a newton metre: below that the runs are the same. Early
    // assistance is a failure of its own, never a win.
    (0.0..ec2_lag(ec2) - 1e-3).contains(&lag(ec3))
        && ec3.premature_assistance_s == 0.0
        && ec3.lift_peak_user_nm < ec2.lift_peak_user_nm - 0.1
}

fn ec2_lag(ec2: &SimMetrics) -> f64 {
    ec2.grasp_to_assistance_lag_s.unwrap_or(f64::INFINITY)
}

/// EC3 on `setup` with the gate's edges at the given latencies and `errors`.
fn ec3_with(setup: &SimSetup, on_s: f64, off_s: f64, errors: GateErrors) -> Result<SimMetrics> {
    let mut point = setup.clone();
    point.task.gate_on_latency_s = on_s;
    point.task.gate_off_latency_s = off_s;
    point.gate_errors = errors;
    point.recorded_gate = None;
    Ok(simulate(&point, Condition::Ec3)?.metrics)
}

/// Run EC2 once and EC3 at every point of the grid and in every case.
pub fn sweep_gate(setup: &SimSetup, sweep: &GateSweep) -> Result<SweepReport> {
    let ec2 = simulate(setup, Condition::Ec2)?.metrics;
    let mut points = Vec::with_capacity(sweep.latencies_s.len() * sweep.dropouts.len());
    for &latency_s in &sweep.latencies_s {
        for &dropout in &sweep.dropouts {
            let errors = GateErrors {
                dropout,
                seed: sweep.seed,
                ..GateErrors::default()
            };
            let ec3 = ec3_with(setup, latency_s, latency_s, errors)?;
            points.push(SweepPoint {
                latency_s,
                dropout,
                ec3,
                beats_ec2: beats(&ec3, &ec2),
            });
        }
    }
    let cases = sweep
        .cases
        .iter()
        .map(|c| {
            let ec3 = ec3_with(setup, c.on_latency_s, c.off_latency_s, c.errors.clone())?;
            Ok(CasePoint {
                name: c.name.clone(),
                ec3,
                beats_ec2: beats(&ec3, &ec2),
            })
        })
        .collect::<Result<_>>()?;
    Ok(SweepReport {
        sweep: sweep.clone(),
        ec2,
        points,
        cases,
    })
}
