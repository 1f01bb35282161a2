//! `gazegate bench live`: the demo's live stage (`demo/live.rs`: the service on loopback, the
//! synthetic stooping recording streamed through gRPC at its own rate, the controller's client
//! driving EC3 on the wall clock) under load, condition by condition: quiet, with 1 and 2
//! CPU-bound background threads, and with the detector slowed to 1.5x and 3x the frame period.
//! Per condition: frames the service dropped, decision age at the controller (median, p99,
//! max, on the recording's clock), onset lag and late release of the box term, time it ran on
//! stale evidence (must be 0), time in posture-only fallback, the lift's peak effort, and
//! whether EC3 beat EC2 (shorter lag and lower peak effort than the simulated EC2 on the same
//! user). The conditions rotate from repeat to repeat, so the machine's own load falls on all.
//! The model and recording are a `gazegate demo` run's, its detector fine-tuned on the demo's
//! scenes: on the shipped pretrained one a trial run's box term outlived the release by 1.41 s
//! in every condition, which would hide what load does to the release.

use std::path::Path;
use std::time::Duration;

use gazegate_controller::{Condition as Ec, SimSetup, simulate};
use gazegate_report::bench::{CpuLoad, Measurement, Spread, load_averages, params};
use serde_json::json;

use crate::cli::demo::live::{LiveOptions, MAX_FRAME_AGE_MS, run_with};

/// The recording's frame period (25 fps).
const FRAME_PERIOD_S: f64 = 0.04;

/// One condition of the benchmark.
struct Load {
    name: &'static str,
    threads: usize,
    /// The detector's run as a multiple of the frame period.
    slowed: Option<f64>,
}

const LOADS: [Load; 5] = [
    Load {
        name: "quiet",
        threads: 0,
        slowed: None,
    },
    Load {
        name: "load1",
        threads: 1,
        slowed: None,
    },
    Load {
        name: "load2",
        threads: 2,
        slowed: None,
    },
    Load {
        name: "slow1.5x",
        threads: 0,
        slowed: Some(1.5),
    },
    Load {
        name: "slow3x",
        threads: 0,
        slowed: Some(3.0),
    },
];

/// One run's figures: (name, unit, value).
type Figures = Vec<(&'static str, &'static str, f64)>;

/// Run every condition `repeats` times on the fine-tuned model and the recording of the
/// `gazegate demo` output folder `demo`.
pub(super) fn live(repeats: usize, demo: &Path) -> anyhow::Result<Vec<Measurement>> {
    crate::cli::predict::ensure_onnxruntime()?;
    let (model, recording) = (demo.join("model.onnx"), demo.join("recording"));
    for p in [&model, &recording] {
        anyhow::ensure!(
            p.exists(),
            "--live-demo {}: no {}: run `gazegate demo --quick --out {}` first",
            demo.display(),
            p.display(),
            demo.display()
        );
    }
    let setup = SimSetup::default();
    let ec2 = simulate(&setup, Ec::Ec2)?.metrics;
    let ec2_lag = ec2.grasp_to_assistance_lag_s.unwrap_or(f64::INFINITY);
    println!(
        "live: EC2 (simulated, posture only): lag {ec2_lag:.3} s, lift peak {:.1} N m",
        ec2.lift_peak_user_nm
    );
    let mut runs: Vec<Vec<Figures>> = LOADS.iter().map(|_| Vec::new()).collect();
    for r in 0..repeats {
        for k in 0..LOADS.len() {
            let i = (k + r) % LOADS.len();
            let load = &LOADS[i];
            let background = CpuLoad::start(load.threads);
            let options = LiveOptions {
                detector_run: load
                    .slowed
                    .map(|f| Duration::from_secs_f64(f * FRAME_PERIOD_S)),
            };
            let live = run_with(&model, &recording, &setup, options)?;
            let load_1m = load_averages()[0];
            drop(background);
            let m = &live.run.metrics;
            let a = &live.audit;
            let age = a.age_at_arrival;
            let lag = m.grasp_to_assistance_lag_s.unwrap_or(f64::NAN);
            let beats = lag < ec2_lag && m.lift_peak_user_nm < ec2.lift_peak_user_nm;
            println!(
                "live/{}: repeat {r}: {} of {} frames dropped; decision age {:.0} / {:.0} / {:.0} ms (median / p99 / max); lag {lag:.3} s, late release {:.3} s, box term on stale evidence {:.3} s, posture-only {:.3} s, lift peak {:.1} N m: {} EC2; load {load_1m:.2}",
                load.name,
                live.timeline.pace.frames_dropped,
                live.timeline.pace.frames_sent,
                age.map_or(f64::NAN, |t| t.p50_s * 1e3),
                age.map_or(f64::NAN, |t| t.p99_s * 1e3),
                age.map_or(f64::NAN, |t| t.max_s * 1e3),
                m.late_release_s,
                a.stale_box_s,
                a.posture_only_s,
                m.lift_peak_user_nm,
                if beats { "beats" } else { "does not beat" },
            );
            runs[i].push(vec![
                (
                    "frames_dropped",
                    "frames",
                    live.timeline.pace.frames_dropped as f64,
                ),
                (
                    "frames_sent",
                    "frames",
                    live.timeline.pace.frames_sent as f64,
                ),
                ("age_p50", "ms", age.map_or(f64::NAN, |t| t.p50_s * 1e3)),
                ("age_p99", "ms", age.map_or(f64::NAN, |t| t.p99_s * 1e3)),
                ("age_max", "ms", age.map_or(f64::NAN, |t| t.max_s * 1e3)),
                ("onset_lag", "s", lag),
                ("late_release", "s", m.late_release_s),
                ("premature", "s", m.premature_assistance_s),
                ("stale_box", "s", a.stale_box_s),
                ("posture_only", "s", a.posture_only_s),
                ("lift_peak", "N m", m.lift_peak_user_nm),
                ("beats_ec2", "1 = yes", f64::from(u8::from(beats))),
                (
                    "estimate_error",
                    "ms",
                    a.estimate_error_s.map_or(f64::NAN, |e| e * 1e3),
                ),
                ("load_1m", "load average", load_1m),
            ]);
        }
    }
    let mut out = Vec::new();
    for (load, runs) in LOADS.iter().zip(&runs) {
        let Some(first) = runs.first() else { continue };
        for (j, &(figure, unit, _)) in first.iter().enumerate() {
            let values: Vec<f64> = runs.iter().map(|f| f[j].2).collect();
            let m = Measurement {
                name: format!("live/{}/{figure}", load.name),
                unit: unit.into(),
                spread: Spread::of(&values),
                params: params(json!({
                    "background_threads": load.threads,
                    "detector_run_ms": load.slowed.map(|f| f * FRAME_PERIOD_S * 1e3),
                    "frame_period_ms": FRAME_PERIOD_S * 1e3,
                    "max_frame_age_ms": MAX_FRAME_AGE_MS,
                    "gate_max_age_s": setup.params.safety.gate_max_age_s,
                    "ec2_lag_s": ec2_lag,
                    "ec2_lift_peak_nm": ec2.lift_peak_user_nm,
                })),
            };
            super::report(m, &mut out);
        }
    }
    Ok(out)
}
