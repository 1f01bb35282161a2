//! `gazegate replay RECORDING`: a recorded session (Tobii Pro Glasses 3, Pupil Labs, or
//! gazegate's own `dataset record` / `dataset synth` folders; see `gazegate_recording`) streamed
//! through the service's gRPC `StreamFrames` at its own frame and gaze rates, written out as a
//! gate timeline (CSV and PNG) and optionally as annotated frames or video.
//!
//! The recording folder is only read: every output must lie outside it.

use std::path::PathBuf;
use std::process::ExitCode;

use gazegate_api::v1;
use gazegate_replay::{StreamOptions, annotate, check_outside, stream, timeline};

/// Arguments of `gazegate replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording folder: Tobii Glasses 3 (`recording.g3`), Pupil Labs export
    /// (`world_timestamps.csv`), `gazegate dataset record` (`frames.csv`) or `dataset synth`
    /// (`gaze.csv`).
    pub recording: PathBuf,
    /// The service's gRPC URL.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub server: String,
    /// A file holding the bearer token the service wants (as `serve --token-file`); the token
    /// may also come in GAZEGATE_TOKEN.
    #[arg(long, env = "GAZEGATE_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// The certificate authority (PEM) to trust for a TLS service (`--server https://HOST:PORT`,
    /// HOST as the server's certificate names it).
    #[arg(long, value_name = "FILE")]
    pub tls_ca: Option<PathBuf>,
    /// Stream into this existing session (created with `POST /v1/sessions`), so that a
    /// subscriber such as `gazegate control --server URL --session ID` follows its decisions;
    /// the gate flags below are then the session's own. Default: a new session, deleted after.
    #[arg(long, conflicts_with_all = ["n_on", "n_off", "rho_on", "rho_off", "margin_px", "sync_tolerance_ms"])]
    pub session: Option<String>,
    /// How long to wait for the service to become ready (its gRPC health SERVING), seconds:
    /// `gazegate serve ... &` may still be loading its model.
    #[arg(long, default_value_t = 30.0)]
    pub wait_s: f64,
    /// Frame rate of a recording without frame times (`dataset synth`); others use their own.
    #[arg(long, default_value_t = 25.0)]
    pub fps: f64,
    /// Send frames as fast as the service answers instead of at the recording's rate.
    #[arg(long)]
    pub fast: bool,
    /// Timeline CSV to write (outside the recording folder).
    #[arg(long, default_value = "timeline.csv")]
    pub out: PathBuf,
    /// Timeline figure (PNG); default: `--out` with the extension `.png`.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Write annotated frames (boxes, gaze, gate) as JPEGs into this new folder.
    #[arg(long)]
    pub annotate: Option<PathBuf>,
    /// Write an annotated H.264 MP4 video.
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// The gate's parameters for the session.
    #[command(flatten)]
    pub gate: GateFlags,
    /// The recording's truth as a `grasp_s,release_s` CSV, to say at the end how the gate's edges
    /// lined up with it (default: the recording's own, from Pupil Labs `events.csv` or `dataset
    /// record`'s phases).
    #[arg(long)]
    pub truth: Option<PathBuf>,
}

/// A session's gate parameters on the command line (`replay`, `gate-eval`); unset ones take the
/// server's defaults.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct GateFlags {
    /// Gate on-window N_on (frames).
    #[arg(long)]
    pub n_on: Option<u32>,
    /// Gate off-window N_off (frames).
    #[arg(long)]
    pub n_off: Option<u32>,
    /// rho_on.
    #[arg(long)]
    pub rho_on: Option<f64>,
    /// rho_off.
    #[arg(long)]
    pub rho_off: Option<f64>,
    /// Box margin in pixels for tracker accuracy.
    #[arg(long)]
    pub margin_px: Option<f64>,
    /// Frame / gaze pairing tolerance in milliseconds.
    #[arg(long)]
    pub sync_tolerance_ms: Option<f64>,
    /// Detections below this confidence are not read by the gate.
    #[arg(long)]
    pub min_confidence: Option<f64>,
}

impl GateFlags {
    /// The session parameters these flags ask for.
    pub fn params(&self) -> v1::GateParams {
        v1::GateParams {
            n_on: self.n_on,
            n_off: self.n_off,
            rho_on: self.rho_on,
            rho_off: self.rho_off,
            margin_px: self.margin_px,
            sync_tolerance_ms: self.sync_tolerance_ms,
            min_confidence: self.min_confidence,
            ..Default::default()
        }
    }
}

/// The session `id` of the service at `url`, as `GetSession` reports it.
fn existing_session(
    url: &str,
    ca_pem: Option<&[u8]>,
    id: &str,
    token: Option<&str>,
) -> anyhow::Result<v1::SessionInfo> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let channel = gazegate_api::connect::endpoint(url, ca_pem)?
            .connect()
            .await?;
        let bearer = gazegate_api::bearer::Bearer::new(token).map_err(anyhow::Error::msg)?;
        let mut client = v1::gaze_gate_client::GazeGateClient::with_interceptor(channel, bearer);
        let request = v1::GetSessionRequest {
            session_id: id.to_string(),
        };
        let info = client
            .get_session(gazegate_api::with_session(request, id))
            .await
            .map_err(|s| anyhow::anyhow!("--session {id}: {}", s.message()))?;
        Ok(info.into_inner())
    })
}

/// Run the replay.
pub fn run(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.fps.is_finite() && args.fps > 0.0,
        "--fps {} must be positive",
        args.fps
    );
    let options = gazegate_recording::OpenOptions {
        untimed_fps: args.fps,
    };
    let recording = gazegate_recording::open_with(&args.recording, &options)?;
    let plot = args
        .plot
        .clone()
        .unwrap_or_else(|| args.out.with_extension("png"));
    check_outside(&args.recording, &args.out, "--out")?;
    check_outside(&args.recording, &plot, "--plot")?;
    for (flag, path) in [("--annotate", &args.annotate), ("--video", &args.video)] {
        if let Some(p) = path {
            check_outside(&args.recording, p, flag)?;
        }
    }

    // A bad truth file should fail before the recording is streamed.
    let truth = gazegate_recording::truth::find(&recording, args.truth.as_deref())?;
    let params = args.gate.params();
    anyhow::ensure!(
        args.wait_s.is_finite() && (0.0..=3600.0).contains(&args.wait_s),
        "--wait-s {}: give seconds in [0, 3600]",
        args.wait_s
    );
    let ca_pem = super::serve::tls_ca(args.tls_ca.as_deref())?;
    super::wait::wait_for_gate(
        &args.server,
        ca_pem.as_deref(),
        std::time::Duration::from_secs_f64(args.wait_s),
        &|line| eprintln!("{line}"),
    )?;
    let token =
        super::serve::token_from(args.token_file.as_deref())?.map(|t| t.secret().to_string());
    let session = match &args.session {
        Some(id) => Some(existing_session(
            &args.server,
            ca_pem.as_deref(),
            id,
            token.as_deref(),
        )?),
        None => None,
    };
    let timeline = stream(
        &recording,
        &args.server,
        &StreamOptions {
            fast: args.fast,
            params,
            session,
            token,
            tls_ca_pem: ca_pem,
            ..Default::default()
        },
    )?;
    timeline::write_csv(&timeline, &args.out)?;
    let title = format!(
        "{} ({})",
        recording
            .dir
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        timeline.layout.name()
    );
    let holds = truth.as_ref().map_or(&[][..], |t| &t.holds[..]);
    timeline::write_png(&timeline, &title, holds, &plot)?;

    let (rising, falling) = timeline.edges();
    let [valid, missing, invalid, out_of_frame] = timeline.gaze_statuses();
    println!(
        "replayed {} frames of a {} recording ({} gaze samples sent, {} of them missing): {rising} rising, {falling} falling edges; gaze per frame: {valid} valid, {missing} without a sample within the tolerance, {invalid} lost, {out_of_frame} out of frame; mean latency {:.1} ms",
        timeline.rows.len(),
        recording.layout.name(),
        timeline.gaze_sent.0,
        timeline.gaze_sent.1,
        timeline.mean_latency_ms(),
    );
    println!("{}", timeline.pace.describe());
    println!("{}", outcome_line(&timeline, truth.as_ref()));
    println!("wrote {} and {}", args.out.display(), plot.display());
    if args.annotate.is_some() || args.video.is_some() {
        let outputs = annotate::Outputs {
            frames_dir: args.annotate.as_deref(),
            video: args.video.as_deref(),
        };
        let n = annotate::annotate(&recording, &timeline, &outputs)?;
        for p in [&args.annotate, &args.video].into_iter().flatten() {
            println!("wrote {n} annotated frames to {}", p.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// How the gate ended, and with a truth how its edges lined up with the holds (the gate per
/// recording, `gazegate_replay::score`).
pub fn outcome_line(
    timeline: &gazegate_replay::Timeline,
    truth: Option<&gazegate_recording::truth::GraspTruth>,
) -> String {
    use gazegate_replay::score;
    let levels = score::levels(timeline);
    let on_at_end = levels.last().is_some_and(|l| l.on);
    let Some(truth) = truth else {
        return format!(
            "gate at the end: {} (no grasp / release truth for this recording: pass --truth FILE.csv with grasp_s,release_s rows to score it)",
            if on_at_end { "still ON" } else { "off" }
        );
    };
    let s = score::score_truth("", &levels, truth, score::CleanRule::default());
    let last = s.holds.len().saturating_sub(1);
    let holds: Vec<String> = s
        .holds
        .iter()
        .enumerate()
        .map(|(i, h)| {
            let onset = h.onset_s.map_or_else(
                || "never on (missed)".to_string(),
                |o| format!("on {o:.2} s after"),
            );
            let early = if h.premature_s > 0.0 {
                format!(" (and {:.2} s on before it)", h.premature_s)
            } else {
                String::new()
            };
            let off = if i == last && s.never_off {
                "still on at the end".to_string()
            } else {
                format!("off {:.2} s after", h.late_s)
            };
            format!(
                "grasp {:.2} s: {onset}{early}; release {:.2} s: {off}",
                h.grasp_s, h.release_s
            )
        })
        .collect();
    format!(
        "against {}: {}; gate at the end: {}; {}",
        truth.source,
        holds.join("; "),
        if on_at_end { "still ON" } else { "off" },
        if s.clean {
            "clean".to_string()
        } else {
            format!("NOT clean: {}", s.failures.join(", "))
        }
    )
}
