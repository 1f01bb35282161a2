//! The gRPC API (tonic): the `gazegate.v1.GazeGate` service over the same [`Core`] as HTTP,
//! plus the standard health service (`grpc.health.v1`) and reflection.
//!
//! Streams run in a task per call feeding a small bounded channel (tonic's routeguide
//! pattern), so a client that stops reading applies back-pressure and a dropped client is a
//! failed send that ends the task.

use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::{Stream, StreamExt};
use gazegate_api::v1::gaze_gate_server::GazeGate;
use gazegate_api::v1::{self, stream_frames_request::Item};
use tokio::sync::{broadcast, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::convert;
use crate::core::{Core, FrameAnswer, FrameInput};
use crate::error::Error;
use crate::pacing::STREAM_IN_FLIGHT;
use crate::session::LastDecision;

/// The service implementation.
#[derive(Debug, Clone)]
pub struct GrpcService {
    core: Arc<Core>,
}

impl GrpcService {
    /// Over `core`.
    pub fn new(core: Arc<Core>) -> Self {
        Self { core }
    }

    fn record<T>(&self, method: &str, t0: Instant, r: &Result<T, Status>) {
        let code = match r {
            Ok(_) => "OK".to_string(),
            Err(s) => format!("{:?}", s.code()),
        };
        self.core
            .metrics
            .request("grpc", method, &code, t0.elapsed().as_secs_f64());
    }
}

/// An error as a gRPC status; capacity errors carry a `retry-after` (seconds) metadata entry.
pub fn status_of(e: Error) -> Status {
    let msg = e.to_string();
    let mut s = match e {
        Error::Config { .. }
        | Error::ConfigFile { .. }
        | Error::Image(_)
        | Error::ImageTooLarge { .. } => Status::invalid_argument(msg),
        Error::TooManySamples { .. }
        | Error::TimestampOutOfWindow { .. }
        | Error::TimestampOutOfRange { .. } => Status::out_of_range(msg),
        Error::UnknownSession(_) => Status::not_found(msg),
        Error::TooManySessions { .. }
        | Error::TooManySubscribers { .. }
        | Error::Overloaded { .. } => Status::resource_exhausted(msg),
        Error::Timeout { .. } => Status::deadline_exceeded(msg),
        // The session answers a dropped frame itself; this never reaches a client.
        Error::FrameDropped(_) => Status::aborted(msg),
        Error::ShuttingDown => Status::unavailable(msg),
        Error::DetectorUnavailable(_) => Status::unavailable(msg),
        Error::DetectorTimeout(_) => Status::deadline_exceeded(msg),
        Error::Detector(_) | Error::Panicked(_) | Error::Io { .. } => Status::internal(msg),
    };
    if matches!(
        s.code(),
        tonic::Code::ResourceExhausted | tonic::Code::Unavailable
    ) {
        s.metadata_mut().insert(
            "retry-after",
            tonic::metadata::MetadataValue::from_static("1"),
        );
    }
    s
}

/// A keep-alive restating the session's last decision with its frame's capture time and age
/// now (SPEC section 6: the controller judges the age of the last frame, not of the link);
/// evidence older than `stale_after` restates no level (STALE).
fn keep_alive(server_time_s: f64, last: &LastDecision, stale_after: Duration) -> v1::KeepAlive {
    let last = last.at(Instant::now());
    v1::KeepAlive {
        server_time_s,
        last_decision_age_s: last.map(|r| r.age.as_secs_f64()),
        last_gate: last.map_or(v1::GateLevel::Unspecified, |r| {
            if r.is_stale(stale_after) {
                v1::GateLevel::Stale
            } else {
                convert::level_proto(r.level)
            }
        }) as i32,
        last_capture_time_s: last.map(|r| r.capture_s),
    }
}

/// An answer on `StreamFrames` as it will be sent, in the order of the messages it answers:
/// a frame's run (its decision, the answer to a dropped frame, or the error status that ends
/// the stream), or at once an error about a message.
type Answering = futures_util::future::BoxFuture<'static, Result<v1::FrameDecision, Status>>;

/// A frame's run, recorded in the request metrics when it is answered.
fn running(core: Arc<Core>, accepted: crate::core::Accepted) -> Answering {
    let t0 = Instant::now();
    let run = tokio::spawn({
        let core = Arc::clone(&core);
        async move { core.run(accepted).await }
    });
    Box::pin(async move {
        let r = match run.await {
            Ok(Ok(FrameAnswer::Decided(o))) => {
                Ok(convert::outcome_to_proto(&o, &core.model().names))
            }
            Ok(Ok(FrameAnswer::Dropped(d))) => Ok(convert::dropped_to_proto(&d)),
            Ok(Err(e)) => Err(status_of(e)),
            Err(e) => Err(Status::internal(format!("a frame's run failed: {e}"))),
        };
        let code = r
            .as_ref()
            .map_or_else(|s| format!("{:?}", s.code()), |_| "OK".into());
        core.metrics.request(
            "grpc",
            "StreamFrames/frame",
            &code,
            t0.elapsed().as_secs_f64(),
        );
        r
    })
}

/// One `StreamFrames` message after the first: a frame starts its run (its place in the
/// session is taken at once), a gaze batch goes into the buffer. The frame's answer to come,
/// or why the message is refused (which ends the stream once the answers before it are out).
async fn read_item(
    core: &Arc<Core>,
    id: &str,
    item: Option<Item>,
) -> Option<Result<Answering, Status>> {
    let refused = |s: Status| Some(Err(s));
    match item {
        Some(Item::Frame(f)) => {
            let gaze = match f.gaze.as_ref().map(convert::gaze_from_proto).transpose() {
                Ok(g) => g.map(|g| g.point),
                Err(e) => return refused(status_of(e)),
            };
            let input = FrameInput {
                timestamp_s: f.timestamp_s,
                image: f.image.into(),
                gaze,
            };
            match core.accept(id, input) {
                Ok(accepted) => Some(Ok(running(Arc::clone(core), accepted))),
                Err(e) => refused(status_of(e)),
            }
        }
        Some(Item::Gaze(batch)) => {
            let samples: Result<Vec<_>, _> =
                batch.samples.iter().map(convert::gaze_from_proto).collect();
            match samples {
                Ok(s) => match core.push_gaze(id, &s).await {
                    Ok(_) => None,
                    Err(e) => refused(status_of(e)),
                },
                Err(e) => refused(status_of(e)),
            }
        }
        Some(Item::SessionId(_)) => {
            refused(Status::invalid_argument("session_id may only come first"))
        }
        None => None,
    }
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

#[tonic::async_trait]
impl GazeGate for GrpcService {
    async fn detect(
        &self,
        req: Request<v1::DetectRequest>,
    ) -> Result<Response<v1::DetectResponse>, Status> {
        let t0 = Instant::now();
        let r = async {
            let d = self
                .core
                .detect(req.into_inner().image.into())
                .await
                .map_err(status_of)?;
            Ok(Response::new(v1::DetectResponse {
                detections: convert::detections_to_proto(&d.detections, &self.core.model().names),
                image_width: d.width,
                image_height: d.height,
                latency_ms: d.latency_ms,
            }))
        }
        .await;
        self.record("Detect", t0, &r);
        r
    }

    async fn create_session(
        &self,
        req: Request<v1::CreateSessionRequest>,
    ) -> Result<Response<v1::SessionInfo>, Status> {
        let t0 = Instant::now();
        let r = async {
            let params = req.into_inner().params.map(Into::into).unwrap_or_default();
            let config =
                convert::config_from_json(&self.core.config.gate, &params).map_err(status_of)?;
            let s = self
                .core
                .create_session(config, params.frame_policy)
                .map_err(status_of)?;
            let snap = self.core.snapshot(&s.id).await.map_err(status_of)?;
            Ok(Response::new(convert::snapshot_to_proto(&snap)))
        }
        .await;
        self.record("CreateSession", t0, &r);
        r
    }

    async fn get_session(
        &self,
        req: Request<v1::GetSessionRequest>,
    ) -> Result<Response<v1::SessionInfo>, Status> {
        let snap = self
            .core
            .snapshot(&req.get_ref().session_id)
            .await
            .map_err(status_of)?;
        Ok(Response::new(convert::snapshot_to_proto(&snap)))
    }

    async fn delete_session(
        &self,
        req: Request<v1::DeleteSessionRequest>,
    ) -> Result<Response<v1::DeleteSessionResponse>, Status> {
        self.core
            .delete_session(&req.get_ref().session_id)
            .map_err(status_of)?;
        Ok(Response::new(v1::DeleteSessionResponse {}))
    }

    type StreamFramesStream = BoxStream<v1::FrameDecision>;

    async fn stream_frames(
        &self,
        req: Request<Streaming<v1::StreamFramesRequest>>,
    ) -> Result<Response<Self::StreamFramesStream>, Status> {
        let mut inbound = req.into_inner();
        let core = Arc::clone(&self.core);
        // An opened stream that never names its session would hold its task and connection.
        let wait = Duration::from_millis(core.config.grpc_limits.first_message_timeout_ms);
        let first = tokio::time::timeout(wait, inbound.message()).await.map_err(|_| {
            Status::deadline_exceeded(format!("no first StreamFrames message within grpc_limits.first_message_timeout_ms = {} ms", wait.as_millis()))
        })??;
        let first = first.and_then(|m| m.item);
        let Some(Item::SessionId(id)) = first else {
            return Err(Status::invalid_argument(
                "the first StreamFrames message must carry session_id",
            ));
        };
        core.sessions.get(&id).map_err(status_of)?;
        let (tx, rx) = mpsc::channel(4);
        let open = core.metrics.stream_open("grpc_stream_frames");
        tokio::spawn(async move {
            let _open = open;
            // Messages are read while earlier frames run, so a frame that arrives while the
            // session is busy can overtake the one waiting (latest frame wins); answers go out
            // in frame order.
            let mut answers = futures_util::stream::FuturesOrdered::<Answering>::new();
            let mut reading = true;
            while reading || !answers.is_empty() {
                let answer = tokio::select! {
                    Some(a) = answers.next(), if !answers.is_empty() => Some(a),
                    msg = inbound.message(), if reading && answers.len() < STREAM_IN_FLIGHT => {
                        match msg {
                            Ok(Some(m)) => {
                                match read_item(&core, &id, m.item).await {
                                    Some(Ok(a)) => answers.push_back(a),
                                    Some(Err(s)) => {
                                        reading = false;
                                        answers.push_back(Box::pin(async move { Err(s) }));
                                    }
                                    None => {}
                                }
                                None
                            }
                            // The client is done sending: answer what runs, then end.
                            Ok(None) => {
                                reading = false;
                                None
                            }
                            // A message tonic could not take (over the size limit, not
                            // decodable) ends the stream with its status, not with OK.
                            Err(s) => {
                                reading = false;
                                let s = Status::new(s.code(), format!("a StreamFrames message was refused: {}", s.message()));
                                answers.push_back(Box::pin(async move { Err(s) }));
                                None
                            }
                        }
                    }
                };
                if let Some(a) = answer {
                    // A frame the server could not take (overload, bad image) is answered
                    // with an error status, which ends the stream: the client reconnects.
                    let stop = a.is_err();
                    if tx.send(a).await.is_err() || stop {
                        break;
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    type SubscribeDecisionsStream = BoxStream<v1::DecisionEvent>;

    async fn subscribe_decisions(
        &self,
        req: Request<v1::SubscribeDecisionsRequest>,
    ) -> Result<Response<Self::SubscribeDecisionsStream>, Status> {
        // Hold only the receiver and the last-decision record: the stream ends when the
        // session is removed.
        let id = &req.get_ref().session_id;
        let mut decisions = self.core.subscribe(id).map_err(status_of)?;
        let session = self.core.sessions.get(id).map_err(status_of)?;
        let (last, stale_after) = (session.last_decision(), session.stale_after);
        drop(session);
        let core = Arc::clone(&self.core);
        let keepalive = Duration::from_millis(core.config.keepalive_ms);
        let (tx, rx) = mpsc::channel(16);
        let open = core.metrics.stream_open("grpc_subscribe");
        tokio::spawn(async move {
            let _open = open;
            let mut tick = tokio::time::interval(keepalive);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                let event = tokio::select! {
                    d = decisions.recv() => match d {
                        Ok(o) => v1::decision_event::Event::Decision(convert::outcome_to_proto(&o, &core.model().names)),
                        // A slow subscriber skips decisions; the next one is current.
                        Err(broadcast::error::RecvError::Lagged(_)) => continue,
                        Err(broadcast::error::RecvError::Closed) => break,
                    },
                    // The first tick is at once: a new subscriber learns the last decision's age.
                    _ = tick.tick() => v1::decision_event::Event::KeepAlive(keep_alive(core.uptime_s(), &last, stale_after)),
                };
                if tx
                    .send(Ok(v1::DecisionEvent { event: Some(event) }))
                    .await
                    .is_err()
                {
                    break;
                }
                tick.reset();
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}
