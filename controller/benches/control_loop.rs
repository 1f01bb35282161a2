//! `cargo bench -p gazegate-controller`: control-loop tick time and period jitter at 1 kHz,
//! as an ordinary process and with every real-time switch (`RealTime::full()`), printed as
//! JSON (`GAZEGATE_BENCH_TICKS` sets the number of ticks per run, default 5000 = 5 s).

use gazegate_controller::RealTime;

fn main() {
    let ticks = std::env::var("GAZEGATE_BENCH_TICKS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5000);
    let report =
        gazegate_controller::bench_control_loop(ticks, &RealTime::full()).expect("benchmark runs");
    println!(
        "{}",
        serde_json::to_string_pretty(&report).expect("report serializes")
    );
}
