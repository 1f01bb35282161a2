//! `cargo bench -p gazegate-controller`: control-loop tick time and period jitter at 1 kHz,
//! printed as JSON (`GAZEGATE_BENCH_TICKS` sets the number of ticks, default 5000 = 5 s).

fn main() {
    let ticks = std::env::var("GAZEGATE_BENCH_TICKS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5000);
    let report = gazegate_controller::bench_control_loop(ticks).expect("benchmark runs");
    println!(
        "{}",
        serde_json::to_string_pretty(&report).expect("report serializes")
    );
}
