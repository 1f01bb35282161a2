//! `gazegate sim`: the paper's EC2 vs EC3 stooping comparison in simulation.

use std::path::PathBuf;
use std::process::ExitCode;

use gazegate_controller::{
    Condition, ControllerParams, GateSweep, METRIC_COLUMNS, SimMetrics, SimRun, SimSetup,
    SweepReport, UserProfile, metric_row, run_study,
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
    /// Gate latency from grasp to gate on, seconds.
    #[arg(long, default_value_t = 0.25)]
    pub gate_latency_s: f64,
    /// EC3 only: the gate link drops at this time (s), showing the posture-only fallback.
    #[arg(long)]
    pub gate_drop_at_s: Option<f64>,
    /// Also sweep the scripted gate over latencies and decision dropouts (`sweep.json`).
    #[arg(long)]
    pub sweep: bool,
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
    anyhow::ensure!(
        args.gate_latency_s.is_finite() && (0.0..=5.0).contains(&args.gate_latency_s),
        "--gate-latency-s {} is outside [0, 5] s",
        args.gate_latency_s
    );
    setup.task.gate_on_latency_s = args.gate_latency_s;
    setup.task.gate_off_latency_s = args.gate_latency_s;
    setup.outage = args
        .gate_drop_at_s
        .map(|at_s| gazegate_controller::Outage::Dropped { at_s });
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
}
