//! `gazegate control`: the control loop against a device, logging every tick.
//!
//! The gate comes from the gaze-gate service (`--server URL --session ID`: a gRPC
//! `SubscribeDecisions` stream, posture-only while it is down, reconnecting with backoff), from
//! the scripted task timing (`--gate scripted`), or not at all (`--gate none`, posture-only).

use std::io::{IsTerminal, Write};
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use gazegate_controller::{
    Clock, Controller, ControllerParams, Exoskeleton, GateClient, GateClientConfig, GateSource,
    HumanParams, MonotonicClock, NoVision, RealTime, SafePlant, SafetyState, SharedGate, SimClock,
    SimPlant, StoopTask, TICK_COLUMNS, Tick, UdpConfig, UdpExoskeleton, UserProfile, run_loop,
    write_tick_fields,
};

/// Where the gate decisions come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GateArg {
    /// The scripted task's synthetic gate timing (in-process).
    Scripted,
    /// No vision: posture-only (EC2).
    None,
}

/// Arguments of `gazegate control`.
#[derive(Debug, clap::Args)]
pub struct ControlArgs {
    /// `sim` (in-process simulated user) or `udp://IP:PORT` (a board, e.g. `gazegate board-sim`).
    #[arg(long, default_value = "sim")]
    pub device: String,
    /// Write every tick to this CSV file.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Run time in seconds (default: one scripted task).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// User profile JSON (must be calibrated; default: the built-in 75 kg / 1.75 m user).
    #[arg(long)]
    pub profile: Option<PathBuf>,
    /// Controller parameters JSON.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Gate source (ignored with `--server`).
    #[arg(long, value_enum, default_value = "scripted")]
    pub gate: GateArg,
    /// The gaze-gate service's gRPC URL, e.g. `http://127.0.0.1:50051`: follow its decisions.
    #[arg(long, requires = "session")]
    pub server: Option<String>,
    /// With `--server`: the session whose decisions to follow.
    #[arg(long, requires = "server")]
    pub session: Option<String>,
    /// With `--server`: a file holding the bearer token the service wants (as `serve
    /// --token-file`); the token may also come in GAZEGATE_TOKEN.
    #[arg(long, env = "GAZEGATE_TOKEN_FILE", requires = "server")]
    pub token_file: Option<PathBuf>,
    /// With `--server https://HOST:PORT`: the certificate authority (PEM) to trust (HOST as the
    /// server's certificate names it).
    #[arg(long, value_name = "FILE", requires = "server")]
    pub tls_ca: Option<PathBuf>,
    /// With `--gate scripted`: the gate link drops at this time (s), to see the fallback.
    #[arg(long)]
    pub gate_drop_at_s: Option<f64>,
    /// With `--device sim`: simulated time, as fast as the CPU allows.
    #[arg(long)]
    pub fast: bool,
    /// Run the loop as a real-time thread: locked memory, SCHED_FIFO priority 80, pinned to
    /// the last CPU, 1 ns timer slack, a 50 us spin; what the OS refuses is printed and the loop
    /// runs without it.
    #[arg(long, conflicts_with = "fast")]
    pub realtime: bool,
}

/// Writes the tick CSV and shows the live status.
struct Sink<W: Write> {
    csv: Option<csv::Writer<W>>,
    csv_error: Option<csv::Error>,
    bar: Option<indicatif::ProgressBar>,
    last_status_s: f64,
    status_every_s: f64,
}

impl<W: Write> Sink<W> {
    fn status(tick: &Tick, applied: f64, safety: SafetyState) -> String {
        let safety = match safety {
            SafetyState::Normal => "ok".to_string(),
            SafetyState::RampDown { fault, .. } => format!("RAMP-DOWN ({fault})"),
            SafetyState::Off { fault } => format!("OFF ({fault})"),
        };
        format!(
            "t {:6.2} s  state {:<16}  theta {:5.2} rad  support {:5.1} N m  torque {:6.1} N m  gate {:?}  safety {safety}",
            tick.t_s,
            tick.state.to_string(),
            tick.theta_rad,
            tick.support_nm,
            applied,
            tick.gate
        )
    }
}

impl<W: Write> gazegate_controller::TickSink for Sink<W> {
    fn tick(&mut self, tick: &Tick, applied: f64, safety: SafetyState) -> ControlFlow<()> {
        if let Some(w) = self.csv.as_mut()
            && self.csv_error.is_none()
        {
            let res =
                write_tick_fields(w, tick, applied).and_then(|()| w.write_record(None::<&[u8]>));
            if let Err(e) = res {
                self.csv_error = Some(e);
            }
        }
        if tick.t_s - self.last_status_s >= self.status_every_s {
            self.last_status_s = tick.t_s;
            let line = Self::status(tick, applied, safety);
            match &self.bar {
                Some(bar) => bar.set_message(line),
                None => eprintln!("{line}"),
            }
        }
        ControlFlow::Continue(())
    }
}

/// Run the loop.
pub fn run(args: ControlArgs) -> anyhow::Result<ExitCode> {
    let params = match &args.params {
        Some(p) => ControllerParams::load(p)?,
        None => ControllerParams::default(),
    };
    let (profile, profile_path) = match &args.profile {
        Some(p) => (UserProfile::load(p)?, p.clone()),
        None => (UserProfile::default(), PathBuf::from("<built-in profile>")),
    };
    let thresholds = profile.require_thresholds(&profile_path)?;
    // Refused before anything starts when the profile's assistance cannot fit the limit.
    let mut controller = Controller::try_new(params.clone(), &profile, thresholds)
        .with_context(|| format!("starting the controller for {}", profile_path.display()))?;
    let task = StoopTask::default();
    let duration = args.duration_s.unwrap_or(task.events().end_s);
    anyhow::ensure!(
        duration.is_finite() && duration > 0.0,
        "--duration-s {duration} must be positive"
    );

    let plant: Box<dyn Exoskeleton> = if args.device == "sim" {
        Box::new(SimPlant::new(
            &profile,
            params.motor.clone(),
            HumanParams::default(),
            task.clone(),
        ))
    } else {
        anyhow::ensure!(!args.fast, "--fast works with --device sim only");
        let addr = UdpExoskeleton::parse_url(&args.device)?;
        Box::new(UdpExoskeleton::connect(addr, UdpConfig::default())?)
    };
    let mut plant = SafePlant::new(plant, params.safety.clone()).with_tick_s(params.dt_s());
    anyhow::ensure!(
        !(args.fast && args.server.is_some()),
        "--fast runs on simulated time; --server needs the wall clock"
    );
    let wall = MonotonicClock::default();
    let mut client = None;
    let mut gate: Box<dyn GateSource> =
        if let (Some(url), Some(session)) = (&args.server, &args.session) {
            let (publisher, shared) = SharedGate::new();
            let mut clock = wall;
            let token = super::serve::token_from(args.token_file.as_deref())?;
            client = Some(GateClient::spawn(
                GateClientConfig {
                    token: token.map(|t| t.secret().to_string()),
                    tls_ca_pem: super::serve::tls_ca(args.tls_ca.as_deref())?,
                    ..GateClientConfig::new(url.clone(), session.clone())
                },
                publisher,
                move || clock.now_s(),
            )?);
            Box::new(shared)
        } else {
            match args.gate {
                GateArg::Scripted => match args.gate_drop_at_s {
                    Some(at_s) => Box::new(
                        task.gate()
                            .with_outage(gazegate_controller::Outage::Dropped { at_s }),
                    ),
                    None => Box::new(task.gate()),
                },
                GateArg::None => Box::new(NoVision),
            }
        };
    let realtime = if args.realtime {
        RealTime::full()
    } else {
        RealTime::default()
    };
    let mut clock: Box<dyn Clock> = if args.fast {
        Box::new(SimClock::default())
    } else {
        Box::new(wall.with_spin(Duration::from_micros(realtime.spin_us.into())))
    };

    let log = match &args.log {
        Some(path) => {
            let mut w = csv::Writer::from_writer(std::io::BufWriter::new(
                gazegate_report::AtomicFile::create(path)?,
            ));
            w.write_record(TICK_COLUMNS)
                .with_context(|| format!("writing {}", path.display()))?;
            Some(w)
        }
        None => None,
    };
    let bar = (std::io::stderr().is_terminal() && !args.fast).then(|| {
        let bar = indicatif::ProgressBar::new_spinner();
        bar.enable_steady_tick(Duration::from_millis(100));
        bar
    });
    let mut sink = Sink {
        csv: log,
        csv_error: None,
        status_every_s: if bar.is_some() { 0.05 } else { 1.0 },
        bar,
        last_status_s: f64::NEG_INFINITY,
    };
    // Last, on this thread: the threads started above (gate client, status bar) stay ordinary.
    let granted = args.realtime.then(|| {
        let granted = realtime.apply();
        for line in granted.lines() {
            eprintln!("realtime: {line}");
        }
        granted
    });
    let summary = run_loop(
        &mut controller,
        &mut plant,
        gate.as_mut(),
        clock.as_mut(),
        duration,
        &mut sink,
    )?;
    if let Some(granted) = granted {
        granted.unlock_memory();
    }
    let link = client.take().map(|c| {
        let s = c.stats();
        let line = format!(
            "gate service: {} connections, {} drops, {} decisions",
            s.connects.load(std::sync::atomic::Ordering::Relaxed),
            s.drops.load(std::sync::atomic::Ordering::Relaxed),
            s.decisions.load(std::sync::atomic::Ordering::Relaxed)
        );
        c.stop();
        line
    });
    if let Some(bar) = sink.bar.take() {
        bar.finish_and_clear();
    }
    if let Some(err) = sink.csv_error.take() {
        anyhow::bail!("writing the tick log: {err}");
    }
    if let (Some(w), Some(path)) = (sink.csv.take(), &args.log) {
        let file = w
            .into_inner()
            .map_err(|e| anyhow::anyhow!("writing {}: {}", path.display(), e.error()))?;
        let file = file
            .into_inner()
            .map_err(|e| anyhow::anyhow!("writing {}: {}", path.display(), e.error()))?;
        file.commit()?;
        println!("wrote {} ({} ticks)", path.display(), summary.ticks);
    }
    if let Some(line) = link {
        println!("{line}");
    }
    println!(
        "{} ticks, longest period {:.2} ms, {} overruns ({} ticks skipped, {} stale commands withheld), {} command errors, safety at the end: {:?}",
        summary.ticks,
        summary.max_period_s * 1e3,
        summary.overruns,
        summary.skipped_ticks,
        summary.stale_commands,
        summary.command_errors,
        summary.final_safety
    );
    Ok(ExitCode::SUCCESS)
}
