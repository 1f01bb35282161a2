//! What loading a checkpoint by name did: applied, missing, unused and mismatched tensors.

use std::fmt;

/// How many keys of each kind an error message lists before "and N more".
const LIST_LIMIT: usize = 8;

/// A key whose shape differs between checkpoint and network.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ShapeMismatch {
    /// PyTorch state-dict name.
    pub key: String,
    /// Shape in the network.
    pub expected: Vec<usize>,
    /// Shape in the checkpoint.
    pub found: Vec<usize>,
}

/// What loading a checkpoint did, by PyTorch state-dict name.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LoadReport {
    /// Tensors copied into the network.
    pub applied: Vec<String>,
    /// Network tensors the checkpoint lacks.
    pub missing: Vec<String>,
    /// Checkpoint tensors the network has no place for.
    pub unused: Vec<String>,
    /// Keys present in both with different shapes.
    pub shape_mismatches: Vec<ShapeMismatch>,
    /// Class-branch tensors left at their fresh initialisation because the class count differs
    /// (the output bias gets the standard prior).
    pub reinitialized: Vec<String>,
    /// BatchNorm `num_batches_tracked` counters skipped.
    pub counters_ignored: usize,
    /// Class count of the checkpoint (from the shape of `model.22.cv3.0.2.bias`).
    pub checkpoint_nc: Option<usize>,
    /// What the checkpoint's shapes say it is, when recognisable.
    pub checkpoint_looks_like: Option<String>,
}

impl LoadReport {
    /// True when nothing was missing, unused or mismatched.
    pub fn is_exact(&self) -> bool {
        self.missing.is_empty() && self.unused.is_empty() && self.shape_mismatches.is_empty()
    }

    /// One line per problem kind, listing the first keys.
    pub fn mismatch_summary(&self) -> String {
        let mut parts = Vec::new();
        if !self.shape_mismatches.is_empty() {
            let shown: Vec<String> = self
                .shape_mismatches
                .iter()
                .take(LIST_LIMIT)
                .map(|m| format!("{} expected {:?} found {:?}", m.key, m.expected, m.found))
                .collect();
            parts.push(format!(
                "{} shape mismatches ({}{})",
                self.shape_mismatches.len(),
                shown.join("; "),
                more(self.shape_mismatches.len())
            ));
        }
        for (what, keys) in [("missing", &self.missing), ("unused", &self.unused)] {
            if !keys.is_empty() {
                let shown: Vec<&str> = keys.iter().take(LIST_LIMIT).map(String::as_str).collect();
                parts.push(format!(
                    "{} {what} keys ({}{})",
                    keys.len(),
                    shown.join(", "),
                    more(keys.len())
                ));
            }
        }
        if let Some(like) = &self.checkpoint_looks_like {
            parts.push(format!("the checkpoint looks like {like}"));
        }
        if parts.is_empty() {
            "no problems".to_string()
        } else {
            parts.join("; ")
        }
    }
}

fn more(n: usize) -> String {
    if n > LIST_LIMIT {
        format!(", and {} more", n - LIST_LIMIT)
    } else {
        String::new()
    }
}

impl fmt::Display for LoadReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "applied {} tensors", self.applied.len())?;
        writeln!(f, "missing {}", self.missing.len())?;
        for k in &self.missing {
            writeln!(f, "  missing {k}")?;
        }
        writeln!(f, "unused {}", self.unused.len())?;
        for k in &self.unused {
            writeln!(f, "  unused {k}")?;
        }
        writeln!(f, "shape mismatches {}", self.shape_mismatches.len())?;
        for m in &self.shape_mismatches {
            writeln!(
                f,
                "  {} expected {:?} found {:?}",
                m.key, m.expected, m.found
            )?;
        }
        writeln!(
            f,
            "re-initialised (class count changed) {}",
            self.reinitialized.len()
        )?;
        for k in &self.reinitialized {
            writeln!(f, "  {k}")?;
        }
        write!(f, "BatchNorm counters ignored {}", self.counters_ignored)
    }
}
