//! EC3 from a detector: the gate service started in process on loopback with an exported model
//! (the same service `gazegate serve` runs), a recording streamed through its gRPC API at the
//! recording's own frame and gaze rates (`gazegate_replay::stream_async`), and the decisions it
//! made, each dated by its frame's capture time and ready after the service's latency, played
//! back to the simulated controller. The demo's live stage starts the service the same way.

use std::net::SocketAddr;
use std::path::Path;

use anyhow::Context;
use gazegate_api::v1;
use gazegate_controller::{GateLevel, RecordedDecision, RecordedGate};
use gazegate_replay::{StreamOptions, Timeline, stream_async};

/// Start the service on `model` (ONNX) on ephemeral loopback ports, wait until it is ready,
/// run `f` with the runtime and its gRPC address, and shut it down whatever `f` returned.
pub(crate) fn with_service<T>(
    model: &Path,
    f: impl FnOnce(&tokio::runtime::Runtime, SocketAddr) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    crate::cli::predict::ensure_onnxruntime()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    // Ephemeral loopback ports: never collide with a service the user runs.
    let config = gazegate_server::ServerConfig {
        http: "127.0.0.1:0".parse()?,
        grpc: "127.0.0.1:0".parse()?,
        ..Default::default()
    };
    let instances = gazegate_server::onnx_instances(model, &config.detector)
        .with_context(|| format!("loading {}", model.display()))?;
    let mut server = rt.block_on(gazegate_server::Server::start(config, instances))?;
    let grpc = server.grpc_addr();
    let result = rt
        .block_on(server.ready())
        .map_err(anyhow::Error::new)
        .and_then(|()| f(&rt, grpc));
    rt.block_on(server.shutdown());
    result
}

/// The service's decision for every frame of `recording`, streamed in real time through the
/// service on `model`; and the timeline they came in.
pub(crate) fn detector_gate(
    model: &Path,
    recording: &Path,
) -> anyhow::Result<(RecordedGate, Timeline)> {
    let recording = gazegate_recording::open(recording)?;
    let timeline = with_service(model, |rt, grpc| {
        let url = format!("http://{grpc}");
        Ok(rt.block_on(stream_async(&recording, &url, &StreamOptions::default()))?)
    })?;
    Ok((recorded_gate(&timeline), timeline))
}

/// A timeline's decisions as the controller plays them back.
pub(crate) fn recorded_gate(timeline: &Timeline) -> RecordedGate {
    RecordedGate::new(
        timeline
            .rows
            .iter()
            .map(|r| {
                let d = &r.decision;
                RecordedDecision {
                    captured_s: d.timestamp_s,
                    ready_s: d.timestamp_s + d.latency_ms.max(0.0) / 1000.0,
                    level: if d.gate() == v1::GateLevel::On {
                        GateLevel::On
                    } else {
                        GateLevel::Off
                    },
                }
            })
            .collect(),
    )
}
