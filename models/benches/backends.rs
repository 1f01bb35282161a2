//! CPU backend throughput of yolov9-t (forward and forward + backward at 320 and 640), printed as
//! one JSON report on stdout; progress lines go to stderr.
//!
//! ```sh
//! cargo bench -p gazegate-models --features ndarray --bench backends            # full run
//! cargo bench -p gazegate-models --features ndarray --bench backends -- --quick  # 2 repeats
//! cargo bench -p gazegate-models --bench backends -- --train --repeats 5         # fwd+bwd only
//! ```
//!
//! Flags: `--quick` (2 repeats), `--repeats N`, `--train` (only the forward + backward cases),
//! `--fused-only` / `--plain-only` (one operation path instead of both, alternated).

use gazegate_models::bench::{BenchConfig, Mode, OpsPath, run};

fn main() {
    let mut config = BenchConfig::default();
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--quick") {
        config.repeats = 2;
    }
    if let Some(pos) = args.iter().position(|a| a == "--repeats") {
        config.repeats = args
            .get(pos + 1)
            .and_then(|s| s.parse().ok())
            .expect("--repeats N");
    }
    if args.iter().any(|a| a == "--train") {
        config.cases.retain(|c| c.mode == Mode::ForwardBackward);
    }
    if args.iter().any(|a| a == "--fused-only") {
        config.paths = vec![OpsPath::Fused];
    }
    if args.iter().any(|a| a == "--plain-only") {
        config.paths = vec![OpsPath::Plain];
    }
    let report = run(&config, |m| {
        let mode = match m.case.mode {
            Mode::Forward => "forward",
            Mode::ForwardBackward => "fwd+bwd",
        };
        eprintln!(
            "{:?}/{:?} {mode} {}x{} batch {}: median {:.1} ms ({:.2} img/s), CPU {:.0} ms, over {:?}",
            m.backend,
            m.path,
            m.case.imgsz,
            m.case.imgsz,
            m.case.batch,
            m.median_ms,
            m.images_per_s,
            m.median_cpu_ms,
            m.times_ms
        );
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&report).expect("report is serialisable")
    );
}
