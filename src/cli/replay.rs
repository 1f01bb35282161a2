//! `gazegate replay`: stream a recorded session through the service's gRPC `StreamFrames` API
//! at its own frame rate and write the gate timeline as CSV.
//!
//! A recording is a folder with `gaze.csv` in the layout `gazegate dataset synth` writes
//! (`image,gx,gy,box`: image path relative to the folder, gaze normalized to [0, 1]; an empty
//! `gx` / `gy` is a missing sample), one row per frame in order. Frame `i` gets the time
//! `i / fps`. Vendor recordings (Tobii Glasses 3 `gazedata.gz` + `scenevideo.mp4`, Pupil Labs
//! `gaze.csv` + `world_timestamps.csv` + video) need scene-video decoding, which is not built yet.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, bail};
use gazegate_api::v1::{self, gaze_gate_client::GazeGateClient, stream_frames_request::Item};

/// Arguments of `gazegate replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording folder (with `gaze.csv`).
    pub recording: PathBuf,
    /// The service's gRPC URL.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub server: String,
    /// Frame rate of the recording.
    #[arg(long, default_value_t = 25.0)]
    pub fps: f64,
    /// Send frames as fast as the service answers instead of at `fps`.
    #[arg(long)]
    pub fast: bool,
    /// Timeline CSV to write (default `RECORDING/timeline.csv` is not used: recordings are
    /// never written into; the default is `timeline.csv` in the current folder).
    #[arg(long, default_value = "timeline.csv")]
    pub out: PathBuf,
    /// Gate on-window N_on (frames); unset fields take the server's defaults.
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
}

/// One frame of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedFrame {
    /// Image file.
    pub image: PathBuf,
    /// Normalized gaze, `None` when missing.
    pub gaze: Option<(f64, f64)>,
}

/// Read `gaze.csv` of a recording folder; errors name file and line.
pub fn read_recording(dir: &Path) -> anyhow::Result<Vec<RecordedFrame>> {
    let path = dir.join("gaze.csv");
    let mut reader = csv::Reader::from_path(&path).with_context(|| format!("{}: cannot read", path.display()))?;
    let headers = reader.headers().with_context(|| format!("{}: no header", path.display()))?.clone();
    let col = |name: &str| headers.iter().position(|h| h == name).with_context(|| format!("{}:1: no `{name}` column", path.display()));
    let (ci, cx, cy) = (col("image")?, col("gx")?, col("gy")?);
    let mut frames = vec![];
    for (i, row) in reader.records().enumerate() {
        let line = i + 2;
        let row = row.with_context(|| format!("{}:{line}: bad CSV row", path.display()))?;
        let field = |c: usize| row.get(c).unwrap_or("").trim();
        let num = |c: usize, name: &str| -> anyhow::Result<Option<f64>> {
            match field(c) {
                "" => Ok(None),
                t => t.parse::<f64>().map(Some).with_context(|| format!("{}:{line}: {name} {t:?} is not a number", path.display())),
            }
        };
        let gaze = match (num(cx, "gx")?, num(cy, "gy")?) {
            (Some(x), Some(y)) => Some((x, y)),
            _ => None,
        };
        frames.push(RecordedFrame { image: dir.join(field(ci)), gaze });
    }
    if frames.is_empty() {
        bail!("{}: no frames", path.display());
    }
    Ok(frames)
}

const COLUMNS: [&str; 13] =
    ["frame", "timestamp_s", "image", "gaze_x_px", "gaze_y_px", "gaze_status", "chi_plus", "chi_minus", "r_on", "r_off", "gate", "edge", "latency_ms"];

/// Run the replay.
pub fn run(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(args.fps.is_finite() && args.fps > 0.0, "--fps {} must be positive", args.fps);
    let frames = read_recording(&args.recording)?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let decisions = rt.block_on(stream(&args, &frames))?;
    let file = gazegate_report::AtomicFile::create(&args.out)?;
    let mut w = csv::Writer::from_writer(std::io::BufWriter::new(file));
    w.write_record(COLUMNS)?;
    let mut edges = (0, 0);
    for d in &decisions {
        let f = &frames[d.frame_index as usize];
        let edge = match d.edge() {
            v1::Edge::Rising => {
                edges.0 += 1;
                "rising"
            }
            v1::Edge::Falling => {
                edges.1 += 1;
                "falling"
            }
            v1::Edge::None => "",
        };
        let opt = |v: Option<f64>| v.map(|v| format!("{v:.2}")).unwrap_or_default();
        w.write_record([
            d.frame_index.to_string(),
            format!("{:.4}", d.timestamp_s),
            f.image.display().to_string(),
            opt(d.gaze_x_px),
            opt(d.gaze_y_px),
            format!("{:?}", d.gaze_status()).to_lowercase(),
            u8::from(d.chi_plus).to_string(),
            u8::from(d.chi_minus).to_string(),
            format!("{:.4}", d.r_on),
            format!("{:.4}", d.r_off),
            if d.gate() == v1::GateLevel::On { "1" } else { "0" }.to_string(),
            edge.to_string(),
            format!("{:.2}", d.latency_ms),
        ])?;
    }
    let file = w.into_inner().map_err(|e| anyhow::anyhow!("writing {}: {}", args.out.display(), e.error()))?;
    file.into_inner().map_err(|e| anyhow::anyhow!("writing {}: {}", args.out.display(), e.error()))?.commit()?;
    let mean_latency = decisions.iter().map(|d| d.latency_ms).sum::<f64>() / decisions.len().max(1) as f64;
    println!(
        "replayed {} frames: {} rising, {} falling edges, mean latency {:.1} ms; wrote {}",
        decisions.len(),
        edges.0,
        edges.1,
        mean_latency,
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

async fn stream(args: &ReplayArgs, frames: &[RecordedFrame]) -> anyhow::Result<Vec<v1::FrameDecision>> {
    let mut client = GazeGateClient::connect(args.server.clone()).await.with_context(|| format!("connecting to {}", args.server))?;
    let params = v1::GateParams { n_on: args.n_on, n_off: args.n_off, rho_on: args.rho_on, rho_off: args.rho_off, ..Default::default() };
    let session = client.create_session(v1::CreateSessionRequest { params: Some(params) }).await?.into_inner();
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(v1::StreamFramesRequest { item: Some(Item::SessionId(session.session_id.clone())) }).await?;
    let period = Duration::from_secs_f64(1.0 / args.fps);
    let (fps, fast) = (args.fps, args.fast);
    let frames_owned = frames.to_vec();
    let sender = tokio::spawn(async move {
        let mut tick = tokio::time::interval(period);
        for (i, f) in frames_owned.iter().enumerate() {
            if !fast {
                tick.tick().await;
            }
            let image = std::fs::read(&f.image).with_context(|| format!("{}: cannot read", f.image.display()))?;
            let t = i as f64 / fps;
            let gaze = f.gaze.map(|(x, y)| v1::GazeSample { timestamp_s: t, x, y, units: v1::GazeUnits::Normalized as i32 });
            let gaze = Some(gaze.unwrap_or(v1::GazeSample { timestamp_s: t, x: f64::NAN, y: f64::NAN, units: v1::GazeUnits::Normalized as i32 }));
            if tx.send(v1::StreamFramesRequest { item: Some(Item::Frame(v1::Frame { timestamp_s: t, image, gaze })) }).await.is_err() {
                break;
            }
        }
        anyhow::Ok(())
    });
    let mut out = client.stream_frames(tokio_stream::wrappers::ReceiverStream::new(rx)).await?.into_inner();
    let mut decisions = Vec::with_capacity(frames.len());
    while let Some(d) = out.message().await.with_context(|| format!("frame {}", decisions.len()))? {
        decisions.push(d);
    }
    sender.await??;
    let _ = client.delete_session(v1::DeleteSessionRequest { session_id: session.session_id }).await;
    anyhow::ensure!(decisions.len() == frames.len(), "{} decisions for {} frames", decisions.len(), frames.len());
    Ok(decisions)
}
