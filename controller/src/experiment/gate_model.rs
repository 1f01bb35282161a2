//! Where a simulated EC3 gets its gate: a gate error model (edges early or late, bursts of
//! false "on" or false "off", lost decisions) for the sweep, or a recorded gate timeline (the
//! service's decisions on a real or synthetic recording, streamed through the same gate as the
//! service: `gazegate sim --model --recording`, or a `gazegate replay` timeline CSV).
//!
//! ```text
//! gate on  = [grasp + on_latency, release + off_latency)  U false_on bursts  \ false_off bursts
//! decisions one per frame (gate_period_s), each lost with probability `dropout` (seeded)
//! ```
//! A negative latency is an early edge: the gate rises before the hands close on the box (the
//! gaze lingered on it) or falls before they open. The simulator's metrics then show it as
//! premature assistance or as a box term gone before the release.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::csv_file;
use crate::error::Result;
use crate::gate::{
    GateDecision, GateLevel, GateSample, GateSource, LinkState, Outage, ScriptedGate,
};
use crate::sim::StoopTask;

/// A stretch of time, in seconds from the grasp (negative: before it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Burst {
    /// Start, seconds from the grasp.
    pub from_grasp_s: f64,
    /// Length.
    pub duration_s: f64,
}

/// How the gate fails, on top of the task's edge latencies.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GateErrors {
    /// Bursts of "on" with no box in the hands (a carton eyed while bent over it).
    pub false_on: Vec<Burst>,
    /// Bursts of "off" while the box is held (the gaze leaves it, a missed detection).
    pub false_off: Vec<Burst>,
    /// Share of decisions never heard (the watchdog judges their age).
    pub dropout: f64,
    /// Seed of the dropout draws.
    pub seed: u64,
}

impl GateErrors {
    /// Check the values, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        use crate::params::check;
        check("gate_errors.dropout", self.dropout, 0.0, 1.0)?;
        for b in self.false_on.iter().chain(&self.false_off) {
            check("gate_errors.*.from_grasp_s", b.from_grasp_s, -600.0, 600.0)?;
            check("gate_errors.*.duration_s", b.duration_s, 0.0, 600.0)?;
        }
        Ok(())
    }

    /// The gate of `task` with these errors: frames at the task's gate period, its edge
    /// latencies, the bursts, the dropout, and the link failing as `outage` says.
    pub fn gate(&self, task: &StoopTask, outage: Option<Outage>) -> LossyGate<ScriptedGate> {
        let e = task.events();
        let held = (
            e.grasp_s + task.gate_on_latency_s,
            e.release_s + task.gate_off_latency_s,
        );
        let abs = |b: &Burst| {
            (
                e.grasp_s + b.from_grasp_s,
                e.grasp_s + b.from_grasp_s + b.duration_s,
            )
        };
        let mut on: Vec<(f64, f64)> = std::iter::once(held)
            .chain(self.false_on.iter().map(abs))
            .filter(|(a, b)| b > a)
            .collect();
        for off in self.false_off.iter().map(abs) {
            on = on.into_iter().flat_map(|iv| subtract(iv, off)).collect();
        }
        let scripted = ScriptedGate::new(on, task.gate_period_s);
        let scripted = match outage {
            Some(o) => scripted.with_outage(o),
            None => scripted,
        };
        LossyGate::new(scripted, self.dropout, self.seed)
    }
}

/// `[a, b)` less `[c, d)`: none, one or two intervals.
fn subtract((a, b): (f64, f64), (c, d): (f64, f64)) -> Vec<(f64, f64)> {
    [(a, b.min(c)), (a.max(d), b)]
        .into_iter()
        .filter(|(x, y)| y > x)
        .collect()
}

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

/// One decision of a recorded gate: the frame's capture time, when the decision was ready,
/// and its level.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RecordedDecision {
    /// When the glasses captured the frame (the evidence time the watchdog judges).
    pub captured_s: f64,
    /// When the decision was ready (capture plus the service's latency).
    pub ready_s: f64,
    /// The gate after this frame.
    pub level: GateLevel,
}

/// A gate played back from the service's decisions on a recording, on the recording's clock
/// (time 0 of the recording is time 0 of the task): at each tick, the latest decision ready by
/// then, dated by its frame's capture time. Before the first one the link is up with no
/// decision; after the last, the decisions simply stop and go stale.
#[derive(Debug, Clone)]
pub struct RecordedGate {
    decisions: Vec<RecordedDecision>,
    next: usize,
}

/// The columns a `gazegate replay` timeline CSV must have (it has more; read by name).
pub const TIMELINE_COLUMNS: [&str; 3] = ["timestamp_s", "gate", "latency_ms"];

impl RecordedGate {
    /// Play back `decisions` (in any order: they are sorted by the time they were ready).
    pub fn new(mut decisions: Vec<RecordedDecision>) -> Self {
        decisions.sort_by(|a, b| a.ready_s.total_cmp(&b.ready_s));
        Self { decisions, next: 0 }
    }

    /// The decisions played back.
    pub fn decisions(&self) -> &[RecordedDecision] {
        &self.decisions
    }

    /// Read a `gazegate replay` timeline CSV: one row per frame with `timestamp_s` (the
    /// frame's capture time), `gate` (0 or 1) and `latency_ms` (the service's). A bad row is
    /// an error naming the file and line.
    pub fn from_timeline_csv(path: &Path) -> Result<Self> {
        let (columns, mut reader) = csv_file::open(path, &TIMELINE_COLUMNS)?;
        let mut decisions = Vec::new();
        for record in reader.records() {
            let (line, record) = columns.row(record)?;
            let captured_s = columns.number(&record, line, 0)?;
            let level = match columns.field(&record, 1) {
                "1" => GateLevel::On,
                "0" => GateLevel::Off,
                other => {
                    return Err(columns.error(line, format!("gate = {other:?} is not 0 or 1")));
                }
            };
            let latency_ms = columns.number(&record, line, 2)?;
            if latency_ms < 0.0 {
                return Err(columns.error(line, format!("latency_ms = {latency_ms} is negative")));
            }
            decisions.push(RecordedDecision {
                captured_s,
                ready_s: captured_s + latency_ms / 1000.0,
                level,
            });
        }
        if decisions.is_empty() {
            return Err(columns.error(1, "the timeline has no frames".into()));
        }
        Ok(Self::new(decisions))
    }
}

impl GateSource for RecordedGate {
    fn sample(&mut self, now_s: f64) -> GateSample {
        // Ticks move forward: advance over what became ready (a step back rewinds).
        if self.next > 0 && self.decisions[self.next - 1].ready_s > now_s {
            self.next = 0;
        }
        while self.next < self.decisions.len() && self.decisions[self.next].ready_s <= now_s {
            self.next += 1;
        }
        GateSample {
            link: LinkState::Up,
            latest: self.next.checked_sub(1).map(|i| {
                let d = self.decisions[i];
                GateDecision {
                    level: d.level,
                    at_s: d.captured_s,
                }
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gate::GateWatchdog;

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

    /// The level the watchdog passes at `t`, from a fresh gate of `errors` on `task`.
    fn level_at(task: &StoopTask, errors: &GateErrors, t: f64) -> crate::fsm::GateView {
        let mut gate = errors.gate(task, None);
        GateWatchdog::new(0.3).view(&gate.sample(t), t)
    }

    #[test]
    fn the_error_model_makes_early_edges_and_bursts_where_it_is_told() {
        use crate::fsm::GateView::{Off, On};
        let task = StoopTask {
            gate_on_latency_s: -0.3,
            ..StoopTask::default()
        };
        let g = task.events().grasp_s;
        let errors = GateErrors {
            false_on: vec![Burst {
                from_grasp_s: -1.0,
                duration_s: 0.2,
            }],
            false_off: vec![Burst {
                from_grasp_s: 1.0,
                duration_s: 0.4,
            }],
            ..GateErrors::default()
        };
        errors.validate().unwrap();
        assert_eq!(level_at(&task, &errors, g - 1.2), Off);
        assert_eq!(level_at(&task, &errors, g - 0.9), On, "false on");
        assert_eq!(level_at(&task, &errors, g - 0.6), Off);
        assert_eq!(level_at(&task, &errors, g - 0.2), On, "the early edge");
        assert_eq!(level_at(&task, &errors, g + 1.2), Off, "false off");
        assert_eq!(level_at(&task, &errors, g + 1.5), On);
        let bad = GateErrors {
            dropout: 1.5,
            ..GateErrors::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("dropout"));
    }

    #[test]
    fn a_recorded_gate_plays_decisions_when_ready_dated_by_their_frame() {
        let d = |captured_s: f64, level| RecordedDecision {
            captured_s,
            ready_s: captured_s + 0.05,
            level,
        };
        let mut gate = RecordedGate::new(vec![d(1.04, GateLevel::On), d(1.0, GateLevel::Off)]);
        assert_eq!(gate.sample(1.0).latest, None, "nothing ready yet");
        let s = gate.sample(1.06);
        assert_eq!(
            s.latest.map(|x| (x.level, x.at_s)),
            Some((GateLevel::Off, 1.0))
        );
        let s = gate.sample(1.2);
        assert_eq!(
            s.latest.map(|x| (x.level, x.at_s)),
            Some((GateLevel::On, 1.04))
        );
        // After the last frame the decision ages: the watchdog calls it stale.
        let w = GateWatchdog::new(0.3);
        assert_eq!(
            w.view(&gate.sample(2.0), 2.0),
            crate::fsm::GateView::Unavailable
        );
        // Sampling an earlier time rewinds.
        assert_eq!(gate.sample(1.06).latest.map(|x| x.at_s), Some(1.0));
    }

    #[test]
    fn a_timeline_csv_is_read_by_column_name_and_a_bad_row_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("timeline.csv");
        std::fs::write(
            &path,
            "frame,timestamp_s,image,gate,edge,latency_ms\n0,0.0000,a.jpg,0,,12.5\n1,0.0400,b.jpg,1,rising,20\n",
        )
        .unwrap();
        let gate = RecordedGate::from_timeline_csv(&path).unwrap();
        assert_eq!(gate.decisions().len(), 2);
        assert!((gate.decisions()[1].ready_s - 0.06).abs() < 1e-12);
        std::fs::write(&path, "timestamp_s,gate,latency_ms\n0.0,1,5\n0.04,yes,5\n").unwrap();
        let err = RecordedGate::from_timeline_csv(&path)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("timeline.csv:3") && err.contains("gate"),
            "{err}"
        );
        std::fs::write(&path, "timestamp_s,gate\n0.0,1\n").unwrap();
        let err = RecordedGate::from_timeline_csv(&path)
            .unwrap_err()
            .to_string();
        assert!(err.contains("latency_ms"), "{err}");
    }
}
