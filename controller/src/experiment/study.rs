//! One simulated study as `gazegate sim` and the demo run it: the conditions on one setup, their
//! files, the metrics of each, and optionally the scripted-gate sweep.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::experiment::{Condition, SimRun, SimSetup, simulate, write_outputs};
use crate::sweep::{GateSweep, SweepReport, sweep_gate};

/// What a study produced.
#[derive(Debug, Clone)]
pub struct Study {
    /// One run per condition, in the order asked.
    pub runs: Vec<SimRun>,
    /// The gate sweep, when asked.
    pub sweep: Option<SweepReport>,
    /// Every file written.
    pub written: Vec<PathBuf>,
}

/// Simulate `conditions` on `setup` and write into `out`: `sim_<condition>.csv`, `stooping.png`,
/// `metrics.json` (each condition's metrics by name) and, with `sweep`, `sweep.json`.
pub fn run_study(
    setup: &SimSetup,
    conditions: &[Condition],
    sweep: Option<&GateSweep>,
    out: &Path,
) -> Result<Study> {
    let runs: Vec<SimRun> = conditions
        .iter()
        .map(|&c| simulate(setup, c))
        .collect::<Result<_>>()?;
    let mut written = write_outputs(out, &runs)?;
    let metrics: serde_json::Map<String, serde_json::Value> = runs
        .iter()
        .map(|r| (r.condition.name().to_string(), serde_json::json!(r.metrics)))
        .collect();
    written.push(write_json(&out.join("metrics.json"), &metrics)?);
    let sweep = sweep.map(|s| sweep_gate(setup, s)).transpose()?;
    if let Some(report) = &sweep {
        written.push(write_json(&out.join("sweep.json"), report)?);
    }
    Ok(Study {
        runs,
        sweep,
        written,
    })
}

/// `value` as pretty JSON with a final newline, written atomically; returns the path.
fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<PathBuf> {
    let text = serde_json::to_string_pretty(value).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })?;
    gazegate_report::write_atomic(path, text + "\n")?;
    Ok(path.to_path_buf())
}
