//! How EC3's advantage depends on the gate: the scripted gate swept over latencies and decision
//! dropouts, each run through the whole simulated loop and compared with EC2 on the same user.
//! The table shows where vision stops paying: once the gate is later than posture alone can
//! tell (EC2's lag), EC3's lag and the user's lifting effort are EC2's.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::experiment::{Condition, SimSetup, simulate, simulate_with};
use crate::gate::{GateSample, GateSource, ScriptedGate};
use crate::metrics::{METRIC_COLUMNS, SimMetrics, metric_row};
use crate::runner::SimClock;

/// A gate whose decisions are lost with probability `dropout` each (seeded, so a sweep is
/// reproducible): a lost decision is never heard, so the controller's watchdog sees its age.
#[derive(Debug, Clone)]
pub struct LossyGate<G> {
    inner: G,
    dropout: f64,
    rng: ChaCha8Rng,
    seen_at_s: Option<f64>,
    delivered: GateSample,
}

impl<G: GateSource> LossyGate<G> {
    /// Drop each of `inner`'s decisions with probability `dropout` (clamped to [0, 1]).
    pub fn new(inner: G, dropout: f64, seed: u64) -> Self {
        Self {
            inner,
            dropout: dropout.clamp(0.0, 1.0),
            rng: ChaCha8Rng::seed_from_u64(seed),
            seen_at_s: None,
            delivered: GateSample::DOWN,
        }
    }
}

impl<G: GateSource> GateSource for LossyGate<G> {
    fn sample(&mut self, now_s: f64) -> GateSample {
        let fresh = self.inner.sample(now_s);
        let at = fresh.latest.map(|d| d.at_s);
        if at != self.seen_at_s {
            self.seen_at_s = at;
            if self.rng.random::<f64>() >= self.dropout {
                self.delivered = fresh;
            }
        }
        GateSample {
            link: fresh.link,
            ..self.delivered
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
}

impl Default for GateSweep {
    fn default() -> Self {
        Self {
            latencies_s: vec![0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0],
            dropouts: vec![0.0, 0.5, 0.9],
            seed: 7,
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
    /// EC3's lag is shorter than EC2's, and the user's peak lifting torque lower.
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
    /// The sweep as table cells: one row per point, the metrics' columns with latency and
    /// dropout first and the verdict last.
    pub fn table(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let mut header = vec!["latency [s]".to_string(), "dropout".to_string()];
        header.extend(METRIC_COLUMNS[1..].iter().map(|c| c.to_string()));
        header.push("beats EC2".into());
        let rows = self
            .points
            .iter()
            .map(|p| {
                let mut row = vec![format!("{:.2}", p.latency_s), format!("{:.2}", p.dropout)];
                row.extend(metric_row("", &p.ec3).into_iter().skip(1));
                row.push(if p.beats_ec2 { "yes" } else { "no" }.into());
                row
            })
            .collect();
        (header, rows)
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

fn beats(ec3: &SimMetrics, ec2: &SimMetrics) -> bool {
    let lag = |m: &SimMetrics| m.grasp_to_assistance_lag_s.unwrap_or(f64::INFINITY);
    // A millisecond and a tenth of a newton metre: below that the runs are the same.
    lag(ec3) < lag(ec2) - 1e-3 && ec3.lift_peak_user_nm < ec2.lift_peak_user_nm - 0.1
}

/// Run EC2 once and EC3 at every point of the grid.
pub fn sweep_gate(setup: &SimSetup, sweep: &GateSweep) -> Result<SweepReport> {
    let ec2 = simulate(setup, Condition::Ec2)?.metrics;
    let mut points = Vec::with_capacity(sweep.latencies_s.len() * sweep.dropouts.len());
    for &latency_s in &sweep.latencies_s {
        for &dropout in &sweep.dropouts {
            let mut point = setup.clone();
            point.task.gate_on_latency_s = latency_s;
            point.task.gate_off_latency_s = latency_s;
            let gate: ScriptedGate = point.task.gate();
            let mut gate = LossyGate::new(gate, dropout, sweep.seed);
            let ec3 =
                simulate_with(&point, Condition::Ec3, &mut gate, &mut SimClock::default())?.metrics;
            points.push(SweepPoint {
                latency_s,
                dropout,
                ec3,
                beats_ec2: beats(&ec3, &ec2),
            });
        }
    }
    Ok(SweepReport {
        sweep: sweep.clone(),
        ec2,
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gate::{GateLevel, LinkState};

    #[test]
    fn a_lossy_gate_drops_about_its_share_of_decisions_and_never_invents_one() {
        let gate = ScriptedGate::new(vec![(0.0, 100.0)], 0.04);
        let mut lossy = LossyGate::new(gate, 0.5, 1);
        let (mut decisions, mut heard) = (0, 0);
        let mut last = None;
        for i in 0..100_000 {
            let t = i as f64 * 0.001;
            let s = lossy.sample(t);
            assert_eq!(s.link, LinkState::Up);
            if let Some(d) = s.latest {
                assert_eq!(d.level, GateLevel::On);
                assert!(d.at_s <= t);
                if last != Some(d.at_s) {
                    heard += 1;
                    last = Some(d.at_s);
                }
            }
            if i % 40 == 0 {
                decisions += 1;
            }
        }
        let share = heard as f64 / decisions as f64;
        assert!((share - 0.5).abs() < 0.05, "{heard} of {decisions}");
    }
}
