//! The demo's `report/index.html`: a summary of the run first (the detector as the paper's
//! table, EC2 against EC3 with the served gate, the service), then each stage's formatted
//! tables and figures, each figure captioned with what to look at. The raw files are linked.

use std::path::{Path, PathBuf};

use anyhow::Context;
use gazegate_controller::{METRIC_COLUMNS, SimMetrics, metric_row};
use gazegate_report::html::HtmlReport;
use serde_json::Value;

fn read_json(path: &Path) -> anyhow::Result<Value> {
    serde_json::from_slice(&std::fs::read(path).with_context(|| path.display().to_string())?)
        .with_context(|| path.display().to_string())
}

/// A number to `places` decimals, or `-` when absent.
fn num(v: &Value, places: usize) -> String {
    v.as_f64()
        .map_or_else(|| "-".into(), |x| format!("{x:.places$}"))
}

const DETECTOR_COLUMNS: [&str; 7] = ["class", "instances", "P", "R", "F1", "mAP50", "mAP50-95"];

/// The paper's detector table: each class, then the macro mean.
fn detector_rows(eval: &Value) -> Vec<Vec<String>> {
    let m = &eval["metrics"];
    let row = |name: String, instances: &Value, c: &Value, ap50: &str, ap: &str| {
        vec![
            name,
            instances.to_string(),
            num(&c["precision"], 3),
            num(&c["recall"], 3),
            num(&c["f1"], 3),
            num(&c[ap50], 3),
            num(&c[ap], 3),
        ]
    };
    let mut rows: Vec<Vec<String>> = m["classes"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|c| {
            row(
                c["name"].as_str().unwrap_or("?").to_string(),
                &c["instances"],
                c,
                "ap50",
                "ap50_95",
            )
        })
        .collect();
    rows.push(row(
        "mean (macro)".into(),
        &m["instances"],
        &m["mean"],
        "map50",
        "map50_95",
    ));
    rows
}

fn sim_metrics(metrics: &Value, key: &str) -> anyhow::Result<SimMetrics> {
    serde_json::from_value(metrics[key].clone()).with_context(|| format!("metrics.json: {key}"))
}

/// The controller table's rows for the runs named `(label, key)` in a `metrics.json`.
fn controller_rows(metrics: &Value, runs: &[(&str, &str)]) -> anyhow::Result<Vec<Vec<String>>> {
    runs.iter()
        .map(|(label, key)| Ok(metric_row(label, &sim_metrics(metrics, key)?)))
        .collect()
}

const ASSISTANCE_COLUMNS: [&str; 5] = [
    "condition",
    "grasp to assistance [s]",
    "premature [n / s]",
    "late release [s]",
    "lift: user peak [N m]",
];

/// The summary's assistance rows: the timing failures and the effort, per condition.
fn assistance_rows(metrics: &Value, runs: &[(&str, &str)]) -> anyhow::Result<Vec<Vec<String>>> {
    runs.iter()
        .map(|(label, key)| {
            let m = sim_metrics(metrics, key)?;
            Ok(vec![
                label.to_string(),
                m.grasp_to_assistance_lag_s
                    .map_or("never".into(), |l| format!("{l:.3}")),
                format!(
                    "{} / {:.3}",
                    m.premature_assistance_count, m.premature_assistance_s
                ),
                format!("{:.3}", m.late_release_s),
                format!("{:.1}", m.lift_peak_user_nm),
            ])
        })
        .collect()
}

const SERVICE_COLUMNS: [&str; 6] = [
    "frames",
    "with detections",
    "mean latency [ms]",
    "gate on [frames]",
    "edges rising / falling",
    "decisions heard",
];

fn service_row(s: &Value) -> Vec<String> {
    vec![
        s["frames"].to_string(),
        s["frames_with_detections"].to_string(),
        num(&s["mean_latency_ms"], 1),
        s["frames_gate_on"].to_string(),
        format!("{} / {}", s["rising_edges"], s["falling_edges"]),
        s["decisions_heard_by_controller"].to_string(),
    ]
}

const TRAINING_COLUMNS: [&str; 9] = [
    "epoch", "time [s]", "box", "cls", "dfl", "P", "R", "mAP50", "mAP50-95",
];

/// `results.csv` rounded: losses to 4 places, metrics to 3, time to whole seconds.
fn training_rows(csv: &str) -> anyhow::Result<Vec<Vec<String>>> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("results.csv has no column {name}"))
    };
    let picks = [
        (col("epoch")?, 0),
        (col("time")?, 0),
        (col("train/box_loss")?, 4),
        (col("train/cls_loss")?, 4),
        (col("train/dfl_loss")?, 4),
        (col("metrics/precision(B)")?, 3),
        (col("metrics/recall(B)")?, 3),
        (col("metrics/mAP50(B)")?, 3),
        (col("metrics/mAP50-95(B)")?, 3),
    ];
    Ok(lines
        .map(|line| {
            let cells: Vec<&str> = line.split(',').collect();
            picks
                .iter()
                .map(|&(i, places)| {
                    cells
                        .get(i)
                        .and_then(|c| c.parse::<f64>().ok())
                        .map_or("-".into(), |x| format!("{x:.places$}"))
                })
                .collect()
        })
        .collect())
}

const GATE_COLUMNS: [&str; 6] = [
    "recording",
    "holds",
    "onset [s]",
    "premature [s]",
    "late release [s]",
    "verdict",
];

/// One row per recording of the gate stage's `scores.json` (`gazegate_replay::score`).
fn gate_rows(scores: &Value) -> Vec<Vec<String>> {
    let holds = |r: &Value| r["holds"].as_array().cloned().unwrap_or_default();
    scores["recordings"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|r| {
            let hs = holds(r);
            let onset: Option<f64> = hs
                .iter()
                .try_fold(0.0f64, |m, h| h["onset_s"].as_f64().map(|o| m.max(o)));
            let premature: f64 = hs
                .iter()
                .filter_map(|h| h["premature_s"].as_f64())
                .sum::<f64>()
                + r["on_without_hold_s"].as_f64().unwrap_or(0.0);
            let late = hs
                .iter()
                .filter_map(|h| h["late_s"].as_f64())
                .fold(0.0, f64::max);
            let never_off = r["never_off"].as_bool().unwrap_or(false);
            let failures: Vec<&str> = r["failures"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_str)
                .collect();
            vec![
                r["name"].as_str().unwrap_or("?").to_string(),
                hs.len().to_string(),
                onset.map_or("missed".into(), |o| format!("{o:.2}")),
                format!("{premature:.2}"),
                if never_off {
                    "never off".into()
                } else {
                    format!("{late:.2}")
                },
                if failures.is_empty() {
                    "clean".into()
                } else {
                    failures.join("; ")
                },
            ]
        })
        .collect()
}

/// Write `report/index.html` from the stages' outputs under `out`.
pub fn write(
    out: &Path,
    eval_dir: &Path,
    train_dir: &Path,
    live_dir: &Path,
    gate_dir: &Path,
    sim_dir: &Path,
) -> anyhow::Result<PathBuf> {
    let eval = read_json(&eval_dir.join("metrics.json"))?;
    let live = read_json(&live_dir.join("metrics.json"))?;
    let gate = read_json(&gate_dir.join("scores.json"))?;
    let sim = read_json(&sim_dir.join("metrics.json"))?;
    let mut report = HtmlReport::new("gazegate demo");

    let summary = report.section("Summary");
    summary.paragraph(format!(
        "The fine-tuned detector on the held-out split ({} images, {} boxes at {} px), the paper's table:",
        eval["metrics"]["images"], eval["metrics"]["instances"], eval["imgsz"]
    ));
    summary.table(&DETECTOR_COLUMNS, detector_rows(&eval));
    summary.paragraph("Lumbar assistance for the box with posture alone (EC2) and gated by the served detector (EC3): how late it came, whether it came before the grasp, how long it outlived the release, and the user's peak effort in the lift.");
    summary.table(
        &ASSISTANCE_COLUMNS,
        assistance_rows(
            &live,
            &[
                ("EC2 (posture only)", "ec2"),
                ("EC3 (served gate)", "ec3_live"),
            ],
        )?,
    );
    summary.paragraph("The gate service over the streamed recording:");
    summary.table(&SERVICE_COLUMNS, vec![service_row(&live["service"])]);
    let a = &gate["aggregate"];
    summary.paragraph(format!(
        "The gate per recording beside that one: {} of {} recordings the training never saw were clean (no assistance before the grasp, on within {} s of it, off within {} s of the release); premature assistance in {}, never off in {}.",
        a["clean"], a["recordings"], gate["rule"]["max_onset_s"], gate["rule"]["max_late_s"],
        a["with_premature"], a["never_off"]
    ));
    summary.table(&GATE_COLUMNS, gate_rows(&gate));

    let dataset = report.section("Dataset");
    dataset.preformatted(std::fs::read_to_string(out.join("check.txt"))?);
    dataset.figure(&out.join("preview.png"), "What training sees after mosaic and augmentation: boxes should sit on the cartons, grasped ones in the hands.")?;
    dataset.links(&[
        ("dataset check", "../check.txt"),
        ("data.yaml", "../data/data.yaml"),
    ]);

    let train = report.section("Training");
    train.table(
        &TRAINING_COLUMNS,
        training_rows(&std::fs::read_to_string(train_dir.join("results.csv"))?)?,
    );
    train.figure(&train_dir.join("results.png"), "Losses and validation metrics per epoch: the losses should fall and mAP rise; a rising validation loss means overfitting.")?;
    train.links(&[
        ("results.csv", "../train/results.csv"),
        ("args.json", "../train/args.json"),
    ]);

    let ev = report.section("Evaluation (held-out split)");
    ev.table(&DETECTOR_COLUMNS, detector_rows(&eval));
    for (file, caption) in [
        (
            "PR_curve.png",
            "Precision against recall per class: the larger the area under a curve, the higher its AP.",
        ),
        (
            "F1_curve.png",
            "F1 against the confidence threshold: its peak is the best operating threshold.",
        ),
        (
            "confusion_matrix.png",
            "Predicted against true class: grasped read as not grasped (or the reverse) is what would switch the gate wrongly.",
        ),
    ] {
        ev.figure(&eval_dir.join(file), caption)?;
    }
    ev.links(&[("metrics.json", "../eval/metrics.json")]);

    let served = report.section("Live: the gate service and the controller's client");
    served.table(
        &METRIC_COLUMNS,
        controller_rows(
            &live,
            &[
                ("EC2 (simulated)", "ec2"),
                ("EC3 (served gate)", "ec3_live"),
            ],
        )?,
    );
    served.table(&SERVICE_COLUMNS, vec![service_row(&live["service"])]);
    served.figure(&live_dir.join("timeline.png"), "The gate over the recording: gaze hits on grasped (chi+) and not-grasped (chi-) boxes, the dwell ratios, the gate; it should be on from just after the grasp to just after the release.")?;
    served.figure(&live_dir.join("stooping.png"), "EC2 against EC3 driven live by the service: the box term should ramp in at the grasp, not before, and end at the release.")?;
    served.links(&[
        ("metrics.json", "../live/metrics.json"),
        ("timeline.csv", "../live/timeline.csv"),
        ("EC2 ticks", "../live/sim_ec2.csv"),
        ("EC3 ticks", "../live/sim_ec3.csv"),
    ]);

    let per_recording = report.section("The gate per recording");
    per_recording.table(&GATE_COLUMNS, gate_rows(&gate));
    if let Some(first) = gate["recordings"][0]["name"].as_str() {
        per_recording.figure(
            &gate_dir.join("timelines").join(format!("{first}.png")),
            "The first of them: the gate (bottom) should be on across the shaded hold and off elsewhere.",
        )?;
    }
    per_recording.links(&[
        ("scores.json", "../gate/scores.json"),
        ("table.txt", "../gate/table.txt"),
    ]);

    let reference = report.section("Controller: EC2 against EC3 with the scripted gate");
    reference.table(
        &METRIC_COLUMNS,
        controller_rows(&sim, &[("EC2", "ec2"), ("EC3", "ec3")])?,
    );
    let sweep: gazegate_controller::SweepReport =
        serde_json::from_value(read_json(&sim_dir.join("sweep.json"))?)?;
    let (header, rows) = sweep.table();
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    reference
        .paragraph("EC3 with the scripted gate at each latency and fraction of lost decisions:");
    reference.table(&header, rows);
    reference.paragraph(sweep.break_even_lines().join("; "));
    reference.figure(&sim_dir.join("stooping.png"), "Trunk angle, gravity torques and assistance of the scripted task: EC3's assistance should lead EC2's at the grasp.")?;
    reference.links(&[
        ("metrics.json", "../sim/metrics.json"),
        ("sweep.json", "../sim/sweep.json"),
    ]);

    let dir = out.join("report");
    std::fs::create_dir_all(&dir)?;
    let index = dir.join("index.html");
    report.write(&index)?;
    Ok(index)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn training_rows_round_each_column_to_its_places() {
        let csv = "epoch,time,train/box_loss,train/cls_loss,train/dfl_loss,metrics/precision(B),metrics/recall(B),metrics/mAP50(B),metrics/mAP50-95(B),val/box_loss\n1,50.770,0.14236,2.21308,0.84671,0.84955,0.80331,0.91927,0.66208,0.11303\n";
        assert_eq!(
            training_rows(csv).unwrap(),
            [[
                "1", "51", "0.1424", "2.2131", "0.8467", "0.850", "0.803", "0.919", "0.662"
            ]]
        );
        assert!(
            training_rows("epoch,time\n1,2\n")
                .unwrap_err()
                .to_string()
                .contains("train/box_loss")
        );
    }

    #[test]
    fn the_detector_table_ends_with_the_macro_mean() {
        let eval = serde_json::json!({"metrics": {"instances": 20, "mean": {"precision": 0.84954, "recall": 0.8, "f1": 0.81, "map50": 0.91927, "map50_95": 0.66208},
            "classes": [{"name": "box-grasped", "instances": 10, "precision": 0.765, "recall": 0.9, "f1": 0.827, "ap50": 0.929, "ap50_95": 0.735}]}});
        let rows = detector_rows(&eval);
        assert_eq!(
            rows[0],
            [
                "box-grasped",
                "10",
                "0.765",
                "0.900",
                "0.827",
                "0.929",
                "0.735"
            ]
        );
        assert_eq!(
            rows[1],
            [
                "mean (macro)",
                "20",
                "0.850",
                "0.800",
                "0.810",
                "0.919",
                "0.662"
            ]
        );
    }
}
