//! `gazegate bench infer --vs PEER.onnx`: ONNX files of the same weights side by side in one
//! process, on one ONNX Runtime library with one session setting, alternating, so that only the
//! graphs differ. Ours (`gazegate export`) against a peer's (Ultralytics' `model.export(format=
//! "onnx")`, made by `scripts/export-vs-ultralytics`), and any other contender (an INT8 file of
//! either side) against the same baseline.
//!
//! What keeps the ratio honest: each repeat runs every contender of an input size in an order
//! that rotates (ours first, then the peer first, ...), `runs` runs each, and the ratio is taken
//! per repeat between medians, so a machine whose load changes slows all alike; the CPU time of
//! every run (all threads) is recorded beside the wall time, and the threads each session really
//! started are read back from `/proc`; a file said to hold the baseline's weights must give its
//! outputs (boxes within 1e-3 of the largest box value, scores within 1e-3), or no ratio is
//! reported at all.

use std::path::Path;
use std::time::Instant;

use gazegate_report::bench::{
    Measurement, Spread, load_averages, params, process_cpu_ms, process_threads,
};
use image::RgbImage;
use onnx_ir::{Message, ModelProto};
use serde_json::json;

use crate::{Detector, Error, SessionConfig};

/// Whose file it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// Written by `gazegate export` (or `--int8`).
    Ours,
    /// Another tool's export; the first peer of an input size is the baseline of its ratios.
    Peer,
}

/// One ONNX file in the contest.
#[derive(Debug, Clone)]
pub struct Contender {
    /// Its name in the figures (`ours`, `ultralytics`, `ours-int8`, ...).
    pub label: String,
    /// Whose it is.
    pub side: Side,
    /// The ONNX bytes.
    pub onnx: Vec<u8>,
    /// Where it came from (a path, or how it was exported), for the record.
    pub source: String,
    /// It holds the baseline's weights in float: its output must equal the baseline's, or the
    /// comparison is refused (an INT8 file answers differently and is only recorded).
    pub same_weights: bool,
}

/// How the contest runs.
#[derive(Debug, Clone, Copy)]
pub struct VersusConfig {
    /// Repeats; each runs every contender `runs` times, the order rotating between repeats.
    pub repeats: usize,
    /// Runs per contender per repeat (their median is the repeat's figure).
    pub runs: usize,
    /// The one session setting every contender gets.
    pub session: SessionConfig,
}

/// Largest output differences allowed for a file said to hold the baseline's weights.
const SAME_BOX_REL: f32 = 1e-3;
const SAME_SCORE_ABS: f32 = 1e-3;

/// A contender opened and warmed up.
struct Entry<'a> {
    c: &'a Contender,
    detector: Detector,
    threads_started: usize,
    nodes: usize,
    head: Vec<f32>,
    input: Vec<f32>,
    /// Per repeat: median wall and CPU ms of its runs.
    wall: Vec<f64>,
    cpu: Vec<f64>,
}

fn node_count(onnx: &[u8]) -> usize {
    ModelProto::parse_from_bytes(onnx)
        .map(|m| m.graph.node.len())
        .unwrap_or(0)
}

/// The figures: per input size, each contender's latency (ms, median over repeats of each
/// repeat's median) and CPU time per run, and each one's ratio to the size's baseline, paired per
/// repeat, with the session settings, the threads read back and the load average.
///
/// # Errors
/// An input size without a peer, a file ONNX Runtime cannot run, or a file said to hold the
/// baseline's weights whose output differs from it ([`Error::Model`], naming both).
pub fn versus(
    contenders: &[Contender],
    frame: &RgbImage,
    config: &VersusConfig,
) -> Result<Vec<Measurement>, Error> {
    let load_before = load_averages();
    let mut entries = Vec::new();
    for c in contenders {
        let before = process_threads();
        let detector = Detector::from_bytes(&c.onnx, Path::new(&c.label), config.session)?;
        let threads_started = process_threads().saturating_sub(before);
        let (input, letterboxes) = detector.prepare(std::slice::from_ref(frame));
        let n = letterboxes.len();
        for _ in 0..3 {
            detector.run_raw(&input, n)?;
        }
        let head = detector.run_raw(&input, n)?.0;
        entries.push(Entry {
            c,
            detector,
            threads_started,
            nodes: node_count(&c.onnx),
            head,
            input,
            wall: Vec::new(),
            cpu: Vec::new(),
        });
    }
    let mut sizes: Vec<[usize; 2]> = entries.iter().map(|e| e.detector.info().imgsz).collect();
    sizes.sort();
    sizes.dedup();
    let mut out = Vec::new();
    for size in sizes {
        let mut group: Vec<&mut Entry> = entries
            .iter_mut()
            .filter(|e| e.detector.info().imgsz == size)
            .collect();
        let base = group
            .iter()
            .position(|e| e.c.side == Side::Peer)
            .ok_or_else(|| Error::Model {
                path: group[0].c.label.clone().into(),
                reason: format!(
                    "no peer file at input {}x{} to compare it with",
                    size[0], size[1]
                ),
            })?;
        let reference = group[base].head.clone();
        let classes = group[base].detector.info().classes;
        let mut agreement = Vec::new();
        for e in &group {
            let (dbox, dscore) = head_difference(&reference, &e.head, classes);
            if e.c.same_weights && (dbox > SAME_BOX_REL || dscore > SAME_SCORE_ABS) {
                return Err(Error::Model {
                    path: e.c.label.clone().into(),
                    reason: format!(
                        "said to hold the weights of {} but answers differently (boxes {dbox:.2e} of the largest box, scores {dscore:.2e}): not the same weights, no ratio",
                        group[base].c.label
                    ),
                });
            }
            agreement.push((dbox, dscore));
        }
        for rep in 0..config.repeats.max(1) {
            let n = group.len();
            for k in 0..n {
                let e = &mut group[(k + rep) % n];
                let (mut wall, mut cpu) = (Vec::new(), Vec::new());
                for _ in 0..config.runs.max(1) {
                    let (t, c) = (Instant::now(), process_cpu_ms());
                    e.detector.run_raw(&e.input, 1)?;
                    wall.push(t.elapsed().as_secs_f64() * 1e3);
                    cpu.push(process_cpu_ms() - c);
                }
                e.wall.push(Spread::of(&wall).median);
                e.cpu.push(Spread::of(&cpu).median);
            }
        }
        let load_after = load_averages();
        let settings = json!({
            "intra_threads": config.session.intra_threads, "spinning": config.session.spinning,
            "optimization": format!("{:?}", config.session.optimization), "provider": "cpu",
            "onnxruntime": crate::runtime::ORT_VERSION, "batch": 1,
            "repeats": config.repeats, "runs_per_repeat": config.runs,
            "order": "rotating every repeat", "load_average_before": load_before,
            "load_average_after": load_after, "baseline": group[base].c.label,
        });
        let base_wall = group[base].wall.clone();
        for (k, (e, agrees)) in group.iter().zip(agreement).enumerate() {
            let baseline = (k != base).then_some(base_wall.as_slice());
            out.extend(entry_figures(e, size, &settings, baseline, agrees));
        }
    }
    Ok(out)
}

/// The figures of one contender; its ratio to `baseline`'s wall times unless it is the baseline.
fn entry_figures(
    e: &Entry,
    [h, w]: [usize; 2],
    settings: &serde_json::Value,
    baseline: Option<&[f64]>,
    (dbox, dscore): (f32, f32),
) -> Vec<Measurement> {
    let parallelism: Vec<f64> = e.cpu.iter().zip(&e.wall).map(|(c, w)| c / w).collect();
    let mut p = params(settings.clone());
    p.extend(params(json!({
        "file": e.c.source, "side": format!("{:?}", e.c.side).to_lowercase(),
        "graph_nodes": e.nodes, "session_threads_started": e.threads_started,
        "cpu_per_wall": Spread::of(&parallelism).median,
        "max_box_difference_rel": dbox, "max_score_difference": dscore,
    })));
    let base = format!("infer/vs/{h}x{w}/{}", e.c.label);
    let mut out = vec![
        Measurement {
            name: base.clone(),
            unit: "ms".into(),
            spread: Spread::of(&e.wall),
            params: p.clone(),
        },
        Measurement {
            name: format!("{base}/cpu"),
            unit: "ms".into(),
            spread: Spread::of(&e.cpu),
            params: p.clone(),
        },
    ];
    if let Some(base_wall) = baseline {
        let ratios: Vec<f64> = e.wall.iter().zip(base_wall).map(|(a, b)| a / b).collect();
        out.push(Measurement {
            name: format!("{base}/ratio"),
            unit: "x".into(),
            spread: Spread::of(&ratios),
            params: p,
        });
    }
    out
}

/// The largest differences between two heads `[4 + nc, A]`: boxes relative to the largest box
/// value of `a`, scores absolute.
fn head_difference(a: &[f32], b: &[f32], classes: usize) -> (f32, f32) {
    if a.len() != b.len() || a.is_empty() {
        return (f32::INFINITY, f32::INFINITY);
    }
    let anchors = a.len() / (4 + classes);
    let (boxes, scores) = a.split_at(4 * anchors);
    let scale = boxes.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
    let dbox = boxes
        .iter()
        .zip(&b[..4 * anchors])
        .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    let dscore = scores
        .iter()
        .zip(&b[4 * anchors..])
        .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    (dbox / scale, dscore)
}

#[cfg(test)]
mod tests {
    use super::head_difference;

    #[test]
    fn head_differences_are_relative_for_boxes_and_absolute_for_scores() {
        // 2 anchors, 1 class: rows cx, cy, w, h, score
        let a = [100.0, 200.0, 10.0, 20.0, 30.0, 40.0, 5.0, 6.0, 0.5, 0.25];
        let mut b = a;
        b[1] += 2.0; // 2 px off the largest box value 200
        b[9] += 0.125;
        let (dbox, dscore) = head_difference(&a, &b, 1);
        assert!((dbox - 0.01).abs() < 1e-6, "{dbox}");
        assert!((dscore - 0.125).abs() < 1e-6, "{dscore}");
        assert_eq!(head_difference(&a, &b[..5], 1).0, f32::INFINITY);
    }
}
