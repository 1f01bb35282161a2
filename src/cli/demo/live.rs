//! The demo's live stage (SPEC section 8): the gate service started in-process on loopback with
//! the exported model, the synthetic recording streamed through its gRPC API at its own frame
//! and gaze rates (the glasses' side, `gazegate_replay::stream`), and the controller's client subscribed
//! to the same session's decisions, driving EC3 on the simulated exoskeleton on the wall clock.
//!
//! The recording and the control loop share one clock whose zero is the recording's time 0, so
//! the simulated user grasps the box when the recorded hands do, and the controller's client
//! maps the frames' capture times onto its clock exactly (`GlassesClock::Shared`, offset 0).
//! The service drops the frames it can no longer answer in time (latest frame wins, frames
//! older than [`MAX_FRAME_AGE_MS`] when inference would start included), and the run is
//! audited against that clock: how long the box term ran on evidence older than the watchdog's
//! bound (`gazegate_controller::audit_evidence`; it must be 0).

use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use gazegate_api::v1::{self, gaze_gate_client::GazeGateClient};
use gazegate_controller::{
    AuditTick, Clock, Condition, EvidenceAudit, GateClient, GateClientConfig, GlassesClock,
    MonotonicClock, SharedGate, SimRun, SimSetup, audit_evidence, simulate_with,
};

/// The service's bound on a frame's age when its inference starts: below the controller's
/// 0.3 s watchdog bound less a slow inference, since an older frame's decision would arrive
/// too old to be used.
pub const MAX_FRAME_AGE_MS: f64 = 200.0;

/// How the live stage is run (the demo's defaults; `gazegate bench live` varies them).
#[derive(Debug, Clone, Copy, Default)]
pub struct LiveOptions {
    /// Pad every detector run to this long (a detector slower than the frame rate).
    pub detector_run: Option<Duration>,
}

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
    /// The run audited on the recording's clock: decision ages at the controller, time the
    /// box term ran on stale evidence, time in posture-only fallback.
    pub audit: EvidenceAudit,
}

/// Run the live stage on `model` (ONNX) and the recording folder `recording`.
pub fn run(model: &Path, recording: &Path, setup: &SimSetup) -> anyhow::Result<Live> {
    run_with(model, recording, setup, LiveOptions::default())
}

/// [`run`] as `options` say.
pub fn run_with(
    model: &Path,
    recording: &Path,
    setup: &SimSetup,
    options: LiveOptions,
) -> anyhow::Result<Live> {
    let recording = gazegate_recording::open(recording)?;
    let service = crate::cli::served::ServiceSetup {
        max_frame_age_ms: Some(MAX_FRAME_AGE_MS),
        detector_run: options.detector_run,
        ..Default::default()
    };
    crate::cli::served::with_service(model, &service, |rt, grpc| {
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
        let follow = GateClientConfig {
            glasses_clock: GlassesClock::Shared { offset_s: 0.0 },
            ..GateClientConfig::new(url.clone(), session.session_id.clone())
        };
        // Room for every decision and keep-alive of the task at 25 fps, many times over.
        let client =
            GateClient::spawn_recording(follow, publisher, move || client_clock.now_s(), 100_000)?;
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
        let heard = client.heard();
        client.stop();
        let run = run?;
        let ticks: Vec<AuditTick> = run
            .rows
            .iter()
            .map(|r| AuditTick {
                t_s: r.tick.t_s,
                alpha_b: r.tick.alpha_b,
                gate: r.tick.gate,
            })
            .collect();
        let params = &setup.params;
        let audit = audit_evidence(
            &ticks,
            &heard,
            0.0,
            params.safety.gate_max_age_s,
            params.dt_s(),
        );
        Ok(Live {
            run,
            timeline: timeline?,
            decisions_heard,
            grpc,
            audit,
        })
    })
}
