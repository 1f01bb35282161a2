//! EC3 from a detector: the gate service started in process on loopback with an exported model
//! (`crate::cli::served`, the same service `gazegate serve` runs), a recording streamed through its gRPC API at the
//! recording's own frame and gaze rates (`gazegate_replay::stream_async`), and the decisions it
//! made, each dated by its frame's capture time and ready after the service's latency, played
//! back to the simulated controller.

use std::path::Path;

use gazegate_api::v1;
use gazegate_controller::{GateLevel, RecordedDecision, RecordedGate};
use gazegate_replay::{StreamOptions, Timeline, stream_async};

/// The service's decision for every frame of `recording`, streamed in real time through the
/// service on `model`; and the timeline they came in.
pub(crate) fn detector_gate(
    model: &Path,
    recording: &Path,
) -> anyhow::Result<(RecordedGate, Timeline)> {
    let recording = gazegate_recording::open(recording)?;
    let timeline = crate::cli::served::with_service(model, &Default::default(), |rt, grpc| {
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
