//! The gate service in this process on loopback, for commands that stream recordings through it
//! (`gate-eval --model`, `bench gate`, `sim --model`, the demo's live stage): the same server
//! `gazegate serve` runs, on ephemeral ports, fed by `gazegate_replay`'s sender as `replay` feeds
//! a remote one.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::Context;
use gazegate_replay::{StreamOptions, Timeline};

/// A model to serve: an ONNX export, or a checkpoint (a file, or the name of one the binary
/// carries) exported here at `imgsz`.
pub fn onnx_model(model: &Path, imgsz: usize, scratch: &Path) -> anyhow::Result<PathBuf> {
    if model
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("onnx"))
    {
        return Ok(model.to_path_buf());
    }
    let model = &crate::cli::pretrained::resolve(model)?;
    let dest = scratch.join(format!(
        "{}-{imgsz}.onnx",
        model
            .file_stem()
            .map_or_else(|| "model".into(), |s| s.to_string_lossy())
    ));
    export_onnx(model, imgsz, &dest).with_context(|| format!("exporting {}", model.display()))?;
    Ok(dest)
}

/// `gazegate export --weights WEIGHTS --imgsz IMGSZ --dynamic` with the synthetic scenes' class
/// names when the checkpoint carries none; returns what was exported, in words.
pub fn export_onnx(weights: &Path, imgsz: usize, dest: &Path) -> anyhow::Result<ExportedOnnx> {
    use gazegate_models::export::{Batch, ExportConfig};
    let checkpoint = gazegate_models::read_checkpoint(weights)?;
    let names = checkpoint
        .meta
        .as_ref()
        .map(|m| m.names.clone())
        .filter(|n| !n.is_empty())
        .unwrap_or_else(|| gazegate_synth::SYNTH_NAMES.map(String::from).to_vec());
    let device = gazegate_models::default_device();
    let (model, _) = gazegate_models::YoloV9::from_checkpoint(&checkpoint, None, &device)?;
    let config = ExportConfig::new(imgsz)
        .with_batch(Batch::Dynamic)
        .with_names(names);
    let what = gazegate_models::describe(model.config());
    let exported = model.to_onnx(&config)?;
    exported.save(dest)?;
    Ok(ExportedOnnx { what, exported })
}

/// What [`export_onnx`] wrote.
pub struct ExportedOnnx {
    /// The network, in words.
    pub what: String,
    /// The graph and its bytes.
    pub exported: gazegate_models::export::OnnxModel,
}

/// How [`with_service`] runs the service; the defaults are `gazegate serve`'s.
#[derive(Debug, Clone, Default)]
pub(crate) struct ServiceSetup {
    /// Model instances (default: the service's).
    pub instances: Option<usize>,
    /// The bound on a frame's age when its inference starts (`serve --max-frame-age-ms`).
    pub max_frame_age_ms: Option<f64>,
    /// Pad every detector run to this long (a detector slower than the frames, for
    /// `bench live`).
    pub detector_run: Option<std::time::Duration>,
}

/// Start the service on `model` (ONNX) on ephemeral loopback ports as `setup` says, wait until
/// it is ready, run `f` with the runtime and its gRPC address, and shut it down whatever `f`
/// returned.
pub(crate) fn with_service<T>(
    model: &Path,
    setup: &ServiceSetup,
    f: impl FnOnce(&tokio::runtime::Runtime, SocketAddr) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    crate::cli::predict::ensure_onnxruntime()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    // Ephemeral loopback ports: never collide with a service the user runs.
    let mut config = gazegate_server::ServerConfig {
        http: "127.0.0.1:0".parse()?,
        grpc: "127.0.0.1:0".parse()?,
        max_frame_age_ms: setup.max_frame_age_ms,
        ..Default::default()
    };
    if let Some(n) = setup.instances {
        config.detector.instances = n.max(1);
    }
    let mut detectors = gazegate_server::onnx_instances(model, &config.detector)
        .with_context(|| format!("loading {}", model.display()))?;
    if let Some(per_run) = setup.detector_run {
        detectors = gazegate_server::SlowedDetector::all(detectors, per_run);
    }
    let mut server = rt.block_on(gazegate_server::Server::start(config, detectors))?;
    let grpc = server.grpc_addr();
    let result = rt
        .block_on(server.ready())
        .map_err(anyhow::Error::new)
        .and_then(|()| f(&rt, grpc));
    rt.block_on(server.shutdown());
    result
}

/// Stream each recording through the service at `grpc` as fast as it answers, `parallel`
/// sessions at a time (one per model instance keeps them all busy), in the order given.
pub(crate) fn replay_all(
    rt: &tokio::runtime::Runtime,
    grpc: SocketAddr,
    recordings: &[gazegate_recording::Recording],
    options: &StreamOptions,
    parallel: usize,
) -> Vec<gazegate_replay::Result<Timeline>> {
    let url = format!("http://{grpc}");
    let options = StreamOptions {
        fast: true,
        ..options.clone()
    };
    rt.block_on(async {
        use futures_util::StreamExt as _;
        futures_util::stream::iter(recordings.iter())
            .map(|r| gazegate_replay::stream_async(r, &url, &options))
            .buffered(parallel.max(1))
            .collect()
            .await
    })
}
