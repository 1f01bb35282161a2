//! The demo's live stage (SPEC section 8): the gate service started in-process on loopback with
//! the exported model, the synthetic recording streamed through its gRPC API at its own frame
//! and gaze rates (the glasses' side, `gazegate_replay::stream`), and the controller's client subscribed
//! to the same session's decisions, driving EC3 on the simulated exoskeleton on the wall clock.
//!
//! The recording and the control loop share one clock whose zero is the recording's time 0, so
//! the simulated user grasps the box when the recorded hands do.

use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Instant;

use gazegate_api::v1::{self, gaze_gate_client::GazeGateClient};
use gazegate_controller::{
    Clock, Condition, GateClient, GateClientConfig, MonotonicClock, SharedGate, SimRun, SimSetup,
    simulate_with,
};

use gazegate_replay::{StreamOptions, Timeline, stream_async};

/// What the live stage produced.
pub struct Live {
    /// EC3 with the served gate.
    pub run: SimRun,
    /// The service's decision for every frame.
    pub timeline: Timeline,
    /// Decisions the controller's client received over `SubscribeDecisions`.
    pub decisions_heard: u64,
    /// The service's gRPC address.
    pub grpc: std::net::SocketAddr,
}

/// Run the live stage on `model` (ONNX) and the recording folder `recording`.
pub fn run(model: &Path, recording: &Path, setup: &SimSetup) -> anyhow::Result<Live> {
    let recording = gazegate_recording::open(recording)?;
    crate::cli::served::with_service(model, None, |rt, grpc| {
        let url = format!("http://{grpc}");
        let session = rt.block_on(async {
            let mut client = GazeGateClient::connect(url.clone()).await?;
            anyhow::Ok(
                client
                    .create_session(v1::CreateSessionRequest::default())
                    .await?
                    .into_inner(),
            )
        })?;
        let origin = Instant::now();
        let clock = MonotonicClock::from_origin(origin);
        let (publisher, mut gate) = SharedGate::new();
        let mut client_clock = clock;
        let client = GateClient::spawn(
            GateClientConfig::new(url.clone(), session.session_id.clone()),
            publisher,
            move || client_clock.now_s(),
        )?;
        let control = {
            let setup = setup.clone();
            std::thread::Builder::new()
                .name("gazegate-demo-control".into())
                .spawn(move || {
                    let mut clock = clock;
                    simulate_with(&setup, Condition::Ec3, &mut gate, &mut clock)
                })?
        };
        let options = StreamOptions {
            session: Some(session),
            origin: Some(origin),
            ..Default::default()
        };
        let timeline = rt.block_on(stream_async(&recording, &url, &options));
        let run = control
            .join()
            .map_err(|_| anyhow::anyhow!("the control loop panicked"))?;
        let decisions_heard = client.stats().decisions.load(Ordering::Relaxed);
        client.stop();
        Ok(Live {
            run: run?,
            timeline: timeline?,
            decisions_heard,
            grpc,
        })
    })
}
