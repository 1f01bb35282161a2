//! `gazegate board-sim`: a simulated motor board (the scripted stooping user) on UDP loopback.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use gazegate_controller::{
    BoardConfig, DriveLimits, HumanParams, MotorParams, SimPlant, StoopTask, UserProfile,
    spawn_board,
};

/// Arguments of `gazegate board-sim`.
#[derive(Debug, clap::Args)]
pub struct BoardSimArgs {
    /// UDP port on 127.0.0.1 (0 picks a free one and prints it).
    #[arg(long, default_value_t = 9000)]
    pub port: u16,
    /// Stop after this many seconds (default: run until interrupted).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// User profile JSON of the simulated wearer.
    #[arg(long)]
    pub profile: Option<PathBuf>,
    /// No command for this many milliseconds: zero torque (motor off) until the next.
    #[arg(long, default_value_t = DriveLimits::default().command_timeout_ms)]
    pub command_timeout_ms: u64,
    /// The board's own torque limit, whatever the host asks (N m).
    #[arg(long, default_value_t = DriveLimits::default().max_torque_nm)]
    pub max_torque_nm: f64,
    /// The board's own torque-rate limit, applied on its clock between packets too (N m/s).
    #[arg(long, default_value_t = DriveLimits::default().max_torque_rate_nm_per_s)]
    pub max_torque_rate_nm_per_s: f64,
    /// A host silent for this many milliseconds is released: the next sender becomes the host
    /// (must exceed `--command-timeout-ms`).
    #[arg(long, default_value_t = 1000)]
    pub host_release_ms: u64,
}

/// Serve until the duration ends.
pub fn run(args: BoardSimArgs) -> anyhow::Result<ExitCode> {
    let profile = match &args.profile {
        Some(p) => UserProfile::load(p)?,
        None => UserProfile::default(),
    };
    let plant = SimPlant::new(
        &profile,
        MotorParams::default(),
        HumanParams::default(),
        StoopTask::default(),
    );
    let config = BoardConfig {
        bind: ([127, 0, 0, 1], args.port).into(),
        host_release_ms: args.host_release_ms,
        drive: DriveLimits {
            command_timeout_ms: args.command_timeout_ms,
            max_torque_nm: args.max_torque_nm,
            max_torque_rate_nm_per_s: args.max_torque_rate_nm_per_s,
            ..DriveLimits::default()
        },
    };
    let drive = config.drive.clone();
    let board = spawn_board(plant, config)?;
    println!(
        "board simulator listening on udp://{} (the scripted task starts at the first packet); limits: {} N m, {} N m/s, zero torque after {} ms without a command",
        board.addr(),
        drive.max_torque_nm,
        drive.max_torque_rate_nm_per_s,
        drive.command_timeout_ms
    );
    let started = Instant::now();
    let limit = args.duration_s.map(Duration::from_secs_f64);
    while board.is_running() && limit.is_none_or(|l| started.elapsed() < l) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let refused = board.refusals();
    println!(
        "accepted {} packets, {} command expirations; refused {} from another sender, {} replayed or out of order, {} non-finite",
        board.received(),
        board.expirations(),
        refused.foreign,
        refused.stale,
        refused.not_finite
    );
    board.stop();
    Ok(ExitCode::SUCCESS)
}
