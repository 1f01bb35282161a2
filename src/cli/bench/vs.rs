//! `gazegate bench infer --vs PEER.onnx`: our export against a peer's export of the same weights,
//! side by side in one process (`gazegate_infer::versus`).

use std::path::{Path, PathBuf};

use clap::Args;
use gazegate_infer::versus::{Contender, Side, VersusConfig, versus};
use gazegate_infer::{Detector, InputBatch, SessionConfig};
use gazegate_report::bench::Measurement;

/// Settings of `gazegate bench infer --vs`.
#[derive(Debug, Clone, Args)]
pub struct VsBenchArgs {
    /// infer: instead of the usual figures, time our export against these ONNX files of the same
    /// weights (comma-separated; e.g. Ultralytics' own export, made by
    /// scripts/export-vs-ultralytics), each at its own input size, alternating in one process.
    #[arg(long, value_delimiter = ',', value_name = "PEER.onnx")]
    pub vs: Vec<PathBuf>,
    /// infer --vs: the checkpoint both sides hold (ours is exported from it at each peer's
    /// input size and batch; default: the shipped assets/pretrained/yolov9t-synth.safetensors).
    #[arg(long, requires = "vs")]
    pub vs_weights: Option<PathBuf>,
    /// infer --vs: more files of ours (e.g. `export --int8`), each timed against the first peer
    /// of its input size.
    #[arg(long, value_delimiter = ',', requires = "vs")]
    pub vs_ours: Vec<PathBuf>,
    /// infer --vs: more peer files (e.g. `quantize_static` of the peer's export), each timed
    /// against the first peer of its input size.
    #[arg(long, value_delimiter = ',', requires = "vs")]
    pub vs_peers: Vec<PathBuf>,
    /// infer --vs: runs of each file per repeat (their median is the repeat's figure).
    #[arg(long, default_value_t = 10, requires = "vs")]
    pub vs_runs: usize,
    /// infer --vs: intra-op threads of every session (both sides alike).
    #[arg(long, default_value_t = 2, requires = "vs")]
    pub vs_threads: usize,
}

fn label(path: &Path) -> String {
    path.file_stem()
        .map_or_else(|| "model".into(), |s| s.to_string_lossy().into_owned())
}

fn read(path: &Path, side: Side) -> anyhow::Result<Contender> {
    let onnx = std::fs::read(path)
        .map_err(|e| anyhow::anyhow!("--vs: cannot read {}: {e}", path.display()))?;
    Ok(Contender {
        label: label(path),
        side,
        onnx,
        source: path.display().to_string(),
        same_weights: false,
    })
}

/// Our export of `weights` at `hw` with `batch`, as `gazegate export` writes it.
pub(crate) fn export_checkpoint(
    weights: &Path,
    hw: [usize; 2],
    batch: gazegate_models::export::Batch,
) -> anyhow::Result<gazegate_models::export::OnnxModel> {
    use burn::prelude::Device;
    use gazegate_models::export::ExportConfig;
    let checkpoint = gazegate_models::read_checkpoint(weights)?;
    let model = gazegate_models::YoloV9::from_checkpoint(&checkpoint, None, &Device::flex())?.0;
    Ok(model.to_onnx(
        &ExportConfig::new(hw[1].max(hw[0]))
            .with_imgsz(hw)
            .with_batch(batch),
    )?)
}

/// The contest: per peer file, our export of the same weights at its input size and batch, then
/// the extra files, timed on a synthetic 640x480 scene (seed 7).
pub(crate) fn run(args: &VsBenchArgs, repeats: usize) -> anyhow::Result<Vec<Measurement>> {
    use gazegate_models::export::Batch;
    super::super::predict::ensure_onnxruntime()?;
    let tmp = tempfile::tempdir()?;
    let weights = match &args.vs_weights {
        Some(w) => w.clone(),
        None => {
            let w = tmp.path().join("yolov9t-synth.safetensors");
            gazegate_report::write_atomic(&w, super::super::pretrained::SYNTH)?;
            w
        }
    };
    let mut contenders = Vec::new();
    let mut exported = std::collections::HashSet::new();
    for peer in &args.vs {
        let c = read(peer, Side::Peer)?;
        let probe = SessionConfig {
            intra_threads: 1,
            ..Default::default()
        };
        let info = Detector::from_bytes(&c.onnx, peer, probe)?.info().clone();
        let batch = match info.batch {
            InputBatch::Fixed(n) => Batch::Static(n),
            InputBatch::Dynamic => Batch::Dynamic,
        };
        contenders.push(c);
        if !exported.insert(info.imgsz) {
            continue; // a second peer at this size: compared with the one export of ours
        }
        let ours = export_checkpoint(&weights, info.imgsz, batch)?;
        contenders.push(Contender {
            label: "ours".into(),
            side: Side::Ours,
            onnx: ours.bytes,
            source: format!("gazegate export of {}", weights.display()),
            same_weights: true,
        });
    }
    for p in &args.vs_ours {
        contenders.push(read(p, Side::Ours)?);
    }
    for p in &args.vs_peers {
        contenders.push(read(p, Side::Peer)?);
    }
    let (frame, _) = super::synth_frame(tmp.path(), 640, 480)?;
    let frame = image::load_from_memory(&frame)?.to_rgb8();
    let config = VersusConfig {
        repeats,
        runs: args.vs_runs,
        session: SessionConfig {
            intra_threads: args.vs_threads,
            ..Default::default()
        },
    };
    let out = versus(&contenders, &frame, &config)?;
    for m in &out {
        println!("{m}");
    }
    Ok(out)
}
