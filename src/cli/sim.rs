//! `gazegate sim`: the paper's EC2 vs EC3 stooping comparison in simulation. EC3's gate comes
//! from the gate error model (edge latencies, false "on" / "off" bursts, dropout), from a
//! `gazegate replay` timeline CSV, or from a detector: a model and a recording streamed through
//! the service in process ([`served`]).

pub(crate) mod served;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use gazegate_controller::{
    Burst, Condition, ControllerParams, GateSweep, METRIC_COLUMNS, OPPOSING_BOUND_NM, RecordedGate,
    SimMetrics, SimRun, SimSetup, SweepReport, UserProfile, metric_row, run_study,
};
use gazegate_report::table::{TableStyle, render_table};

/// Which condition(s) to simulate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ConditionArg {
    /// Posture-only assistance (no vision).
    Ec2,
    /// Vision-gated assistance.
    Ec3,
    /// Both, on one figure.
    Both,
}

/// Arguments of `gazegate sim`.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Condition to simulate.
    #[arg(long, value_enum, default_value = "both")]
    pub condition: ConditionArg,
    /// Output folder for `stooping.png`, `sim_<condition>.csv` and `metrics.json`.
    #[arg(long, default_value = "sim-out")]
    pub out: PathBuf,
    /// User profile JSON (default: 75 kg, 1.75 m, calibrated for the scripted task).
    #[arg(long)]
    pub profile: Option<PathBuf>,
    /// Controller parameters JSON (missing keys take the paper's defaults).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Gate latency from grasp to gate on, seconds (negative: an early edge, before the grasp).
    #[arg(long, default_value_t = 0.25, allow_negative_numbers = true)]
    pub gate_latency_s: f64,
    /// Gate latency from release to gate off (default: `--gate-latency-s`; negative: early).
    #[arg(long, allow_negative_numbers = true)]
    pub gate_off_latency_s: Option<f64>,
    /// A burst of false "on" (no box in the hands): `START,DURATION` in seconds from the grasp
    /// (START negative: before it). Repeatable.
    #[arg(long, value_parser = parse_burst, allow_hyphen_values = true)]
    pub false_on: Vec<Burst>,
    /// A burst of false "off" while the box is held: `START,DURATION` from the grasp.
    #[arg(long, value_parser = parse_burst, allow_hyphen_values = true)]
    pub false_off: Vec<Burst>,
    /// Share of gate decisions lost (0 to 1, seeded).
    #[arg(long, default_value_t = 0.0)]
    pub gate_dropout: f64,
    /// EC3 only: the gate link drops at this time (s), showing the posture-only fallback.
    #[arg(long)]
    pub gate_drop_at_s: Option<f64>,
    /// EC3's gate from a `gazegate replay` timeline CSV (columns `timestamp_s`, `gate`,
    /// `latency_ms`) of a recording on the task's timeline (`gazegate dataset record`).
    #[arg(long, conflicts_with_all = ["model", "recording"])]
    pub gate_timeline: Option<PathBuf>,
    /// EC3's gate from a detector: this exported model (ONNX) in the gate service, started in
    /// process on loopback, with `--recording` streamed through it in real time.
    #[arg(long, requires = "recording")]
    pub model: Option<PathBuf>,
    /// The recording for `--model` (on the task's timeline: `gazegate dataset record`).
    #[arg(long, requires = "model")]
    pub recording: Option<PathBuf>,
    /// Also sweep the scripted gate over latencies and decision dropouts, and run the gate error
    /// model's cases (`sweep.json`).
    #[arg(long)]
    pub sweep: bool,
}

/// `START,DURATION` seconds.
fn parse_burst(text: &str) -> Result<Burst, String> {
    let (a, b) = text
        .split_once(',')
        .ok_or_else(|| format!("{text:?}: expected START,DURATION in seconds"))?;
    let num = |v: &str| {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{text:?}: {v:?} is not a number"))
    };
    Ok(Burst {
        from_grasp_s: num(a)?,
        duration_s: num(b)?,
    })
}

/// Run the simulation, write the outputs and print the numbers.
pub fn run(args: SimArgs) -> anyhow::Result<ExitCode> {
    let mut setup = SimSetup::default();
    if let Some(path) = &args.params {
        setup.params = ControllerParams::load(path)?;
    }
    if let Some(path) = &args.profile {
        setup.profile = UserProfile::load(path)?;
        setup.profile.require_thresholds(path)?;
    }
    // The task checks the range (an early edge may not reach before the task's start).
    setup.task.gate_on_latency_s = args.gate_latency_s;
    setup.task.gate_off_latency_s = args.gate_off_latency_s.unwrap_or(args.gate_latency_s);
    setup.task.validate()?;
    setup.outage = args
        .gate_drop_at_s
        .map(|at_s| gazegate_controller::Outage::Dropped { at_s });
    setup.gate_errors.false_on = args.false_on.clone();
    setup.gate_errors.false_off = args.false_off.clone();
    setup.gate_errors.dropout = args.gate_dropout;
    setup.gate_errors.validate()?;
    setup.recorded_gate = recorded_gate(&args)?;
    let conditions: &[Condition] = match args.condition {
        ConditionArg::Ec2 => &[Condition::Ec2],
        ConditionArg::Ec3 => &[Condition::Ec3],
        ConditionArg::Both => &[Condition::Ec2, Condition::Ec3],
    };
    let sweep = args.sweep.then(GateSweep::default);
    let study = run_study(&setup, conditions, sweep.as_ref(), &args.out)?;
    print_metrics(&study.runs);
    if let Some(report) = &study.sweep {
        print_sweep(report);
    }
    let written = study.written;
    for path in written {
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// EC3's recorded gate, when one is asked for: from a timeline CSV, or from the detector.
fn recorded_gate(args: &SimArgs) -> anyhow::Result<Option<RecordedGate>> {
    if let Some(path) = &args.gate_timeline {
        return Ok(Some(RecordedGate::from_timeline_csv(path)?));
    }
    let (Some(model), Some(recording)) = (&args.model, &args.recording) else {
        return Ok(None);
    };
    println!(
        "streaming {} through the gate service on {} (in process, loopback, real time)",
        recording.display(),
        model.display()
    );
    let (gate, timeline) = served::detector_gate(model, recording)
        .with_context(|| format!("EC3 from the detector on {}", recording.display()))?;
    let (rising, falling) = timeline.edges();
    println!(
        "service: {} frames, {rising} rising / {falling} falling edges, mean latency {:.1} ms",
        timeline.rows.len(),
        timeline.mean_latency_ms()
    );
    std::fs::create_dir_all(&args.out)?;
    let csv = args.out.join("timeline.csv");
    gazegate_replay::timeline::write_csv(&timeline, &csv)?;
    println!("wrote {}", csv.display());
    Ok(Some(gate))
}

fn lag(m: &SimMetrics) -> String {
    m.grasp_to_assistance_lag_s
        .map_or("never".to_string(), |l| format!("{l:.3}"))
}

/// One line per condition: timing first (late, early, too long), then what the user felt.
pub(crate) fn print_metrics(runs: &[SimRun]) {
    let rows: Vec<Vec<String>> = runs
        .iter()
        .map(|r| metric_row(&r.condition.name().to_uppercase(), &r.metrics))
        .collect();
    let header: Vec<String> = METRIC_COLUMNS.iter().map(|c| c.to_string()).collect();
    print!("{}", render_table(&header, &rows, TableStyle::Text));
    for r in runs {
        let m = &r.metrics;
        if m.opposing_peak_nm > OPPOSING_BOUND_NM {
            println!(
                "warning: {} pushed against the user's motion with up to {:.2} N m (bound {OPPOSING_BOUND_NM} N m)",
                r.condition.name().to_uppercase(),
                m.opposing_peak_nm
            );
        }
    }
}

/// The sweep's table, and where EC3 stops beating EC2 at each dropout.
pub(crate) fn print_sweep(report: &SweepReport) {
    println!(
        "gate sweep: EC3 with the scripted gate at each latency and decision dropout (EC2: lag {} s, lift user peak {:.1} N m)",
        lag(&report.ec2),
        report.ec2.lift_peak_user_nm
    );
    let (header, rows) = report.table();
    print!("{}", render_table(&header, &rows, TableStyle::Text));
    for line in report.break_even_lines() {
        println!("{line}");
    }
    println!(
        "gate error model: EC3 with early edges, false on / off bursts, early and late releases"
    );
    let (header, rows) = report.cases_table();
    print!("{}", render_table(&header, &rows, TableStyle::Text));
    let worst = report
        .all_ec3()
        .map(|m| m.opposing_peak_nm)
        .fold(report.ec2.opposing_peak_nm, f64::max);
    println!(
        "opposing torque over the sweep: at most {worst:.2} N m (bound {OPPOSING_BOUND_NM} N m)"
    );
}
