//! A load generator for the service, as a client would load it: each stream is a session of its
//! own fed over gRPC `StreamFrames` or HTTP `POST /v1/sessions/{id}/frames`, paced like a live
//! camera ([`pace`], `gazegate bench serve`) or as fast as answers come ([`flood`], the soak).

use std::net::SocketAddr;
use std::time::Duration;

use bytes::Bytes;
use gazegate_api::v1::{self, gaze_gate_client::GazeGateClient, stream_frames_request::Item};
use http_body_util::{BodyExt, Full};
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use tokio::time::Instant;

/// What went wrong on the client side of a load run.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The connection or the call failed: the service dropped it, or never answered.
    #[error("{transport}: {message}")]
    Connection {
        /// `grpc` or `http`.
        transport: &'static str,
        /// The client library's reason.
        message: String,
    },
    /// The service answered with a status the load generator does not expect.
    #[error("{transport}: unexpected answer {status}: {body}")]
    Unexpected {
        /// `grpc` or `http`.
        transport: &'static str,
        /// The HTTP status or gRPC code.
        status: String,
        /// The answer's text.
        body: String,
    },
}

fn grpc_err(e: impl std::fmt::Display) -> LoadError {
    LoadError::Connection {
        transport: "grpc",
        message: e.to_string(),
    }
}

fn http_err(e: impl std::fmt::Display) -> LoadError {
    LoadError::Connection {
        transport: "http",
        message: e.to_string(),
    }
}

/// The way a stream reaches the service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// gRPC `StreamFrames`, one call at a time per stream.
    Grpc,
    /// HTTP `POST /v1/sessions/{id}/frames` over one keep-alive connection.
    Http,
}

impl Transport {
    /// `grpc` or `http`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Grpc => "grpc",
            Self::Http => "http",
        }
    }
}

/// The service's answer to one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// A gate decision (200 / OK).
    Decision,
    /// Refused for overload (503 / RESOURCE_EXHAUSTED).
    Refused,
    /// The detector did not answer in time (504 / DEADLINE_EXCEEDED).
    TimedOut,
    /// The session dropped the frame to answer a newer one in time (409 `frame_dropped` / a
    /// `FrameDecision` with `dropped` set).
    Dropped,
}

/// One stream's way to the service: a session it created, and a connection to send on.
pub trait FrameSink {
    /// Send the frame of time `t` (s, gaze at the centre) and wait for its answer.
    fn send(
        &mut self,
        t: f64,
    ) -> impl std::future::Future<Output = Result<Answer, LoadError>> + Send;

    /// The session this stream feeds.
    fn session_id(&self) -> &str;
}

/// A stream of either transport.
pub enum Sink {
    /// Over gRPC.
    Grpc(GrpcSink),
    /// Over HTTP.
    Http(HttpSink),
}

impl Sink {
    /// Create a session over `transport` and connect a stream to it.
    pub async fn connect(
        transport: Transport,
        http: SocketAddr,
        grpc: SocketAddr,
        frame: Bytes,
    ) -> Result<Self, LoadError> {
        Ok(match transport {
            Transport::Http => Self::Http(HttpSink::connect(http, frame).await?),
            Transport::Grpc => Self::Grpc(GrpcSink::connect(grpc, frame).await?),
        })
    }

    /// A second stream into the same session (its own connection).
    pub async fn join(&self) -> Result<Self, LoadError> {
        Ok(match self {
            Self::Http(s) => Self::Http(s.join()),
            Self::Grpc(s) => Self::Grpc(s.join().await?),
        })
    }
}

impl FrameSink for Sink {
    async fn send(&mut self, t: f64) -> Result<Answer, LoadError> {
        match self {
            Self::Grpc(s) => s.send(t).await,
            Self::Http(s) => s.send(t).await,
        }
    }

    fn session_id(&self) -> &str {
        match self {
            Self::Grpc(s) => s.session_id(),
            Self::Http(s) => s.session_id(),
        }
    }
}

/// A gRPC `StreamFrames` call per stream; a refused frame ends the call (the service's
/// contract) and the next frame opens a new one.
pub struct GrpcSink {
    client: GazeGateClient<tonic::transport::Channel>,
    url: String,
    id: String,
    frame: Bytes,
    call: Option<(
        tokio::sync::mpsc::Sender<v1::StreamFramesRequest>,
        tonic::Streaming<v1::FrameDecision>,
    )>,
}

impl GrpcSink {
    /// Connect to `addr` and create a session.
    pub async fn connect(addr: SocketAddr, frame: Bytes) -> Result<Self, LoadError> {
        let url = format!("http://{addr}");
        let mut client = GazeGateClient::connect(url.clone())
            .await
            .map_err(grpc_err)?;
        let id = client
            .create_session(v1::CreateSessionRequest::default())
            .await
            .map_err(grpc_err)?
            .into_inner()
            .session_id;
        Ok(Self {
            client,
            url,
            id,
            frame,
            call: None,
        })
    }

    /// Connect to `addr` for the existing session `id`.
    pub async fn attach(addr: SocketAddr, id: &str, frame: Bytes) -> Result<Self, LoadError> {
        let url = format!("http://{addr}");
        let client = GazeGateClient::connect(url.clone())
            .await
            .map_err(grpc_err)?;
        Ok(Self {
            client,
            url,
            id: id.to_string(),
            frame,
            call: None,
        })
    }

    async fn join(&self) -> Result<Self, LoadError> {
        let client = GazeGateClient::connect(self.url.clone())
            .await
            .map_err(grpc_err)?;
        Ok(Self {
            client,
            url: self.url.clone(),
            id: self.id.clone(),
            frame: self.frame.clone(),
            call: None,
        })
    }

    /// Subscribe to the session's decisions, as the controller does.
    pub async fn subscribe(&self) -> Result<tonic::Streaming<v1::DecisionEvent>, LoadError> {
        let mut client = self.client.clone();
        let req = v1::SubscribeDecisionsRequest {
            session_id: self.id.clone(),
        };
        Ok(client
            .subscribe_decisions(req)
            .await
            .map_err(grpc_err)?
            .into_inner())
    }
}

impl FrameSink for GrpcSink {
    async fn send(&mut self, t: f64) -> Result<Answer, LoadError> {
        if self.call.is_none() {
            let (tx, rx) = tokio::sync::mpsc::channel(2);
            tx.send(v1::StreamFramesRequest {
                item: Some(Item::SessionId(self.id.clone())),
            })
            .await
            .map_err(grpc_err)?;
            let out = self
                .client
                .stream_frames(tokio_stream::wrappers::ReceiverStream::new(rx))
                .await
                .map_err(grpc_err)?
                .into_inner();
            self.call = Some((tx, out));
        }
        let Some((tx, out)) = self.call.as_mut() else {
            unreachable!("opened above")
        };
        let gaze = Some(v1::GazeSample {
            timestamp_s: t,
            x: 0.5,
            y: 0.5,
            units: v1::GazeUnits::Normalized as i32,
        });
        let frame = v1::Frame {
            timestamp_s: t,
            image: self.frame.to_vec(),
            gaze,
        };
        tx.send(v1::StreamFramesRequest {
            item: Some(Item::Frame(frame)),
        })
        .await
        .map_err(grpc_err)?;
        let answer = match out.message().await {
            Ok(Some(d)) if d.dropped() != v1::DropReason::None => return Ok(Answer::Dropped),
            Ok(Some(_)) => return Ok(Answer::Decision),
            Err(s) if s.code() == tonic::Code::ResourceExhausted => Answer::Refused,
            Err(s) if s.code() == tonic::Code::DeadlineExceeded => Answer::TimedOut,
            Ok(None) => return Err(grpc_err("StreamFrames ended early")),
            Err(s) => {
                return Err(LoadError::Unexpected {
                    transport: "grpc",
                    status: format!("{:?}", s.code()),
                    body: s.message().into(),
                });
            }
        };
        self.call = None;
        Ok(answer)
    }

    fn session_id(&self) -> &str {
        &self.id
    }
}

/// `POST /v1/sessions/{id}/frames` over one keep-alive HTTP/1.1 connection per stream.
pub struct HttpSink {
    client: Client<HttpConnector, Full<Bytes>>,
    base: String,
    id: String,
    frame: Bytes,
}

impl HttpSink {
    fn client() -> Client<HttpConnector, Full<Bytes>> {
        // TCP_NODELAY, as curl and reqwest set it: a frame is small writes that Nagle would delay.
        let mut connector = HttpConnector::new();
        connector.set_nodelay(true);
        Client::builder(hyper_util::rt::TokioExecutor::new())
            .pool_max_idle_per_host(1)
            .build(connector)
    }

    /// Send one request and read the whole answer.
    pub async fn request(
        &self,
        method: hyper::Method,
        path: &str,
        content_type: &str,
        body: Bytes,
    ) -> Result<(u16, Bytes), LoadError> {
        let req = hyper::Request::builder()
            .method(method)
            .uri(format!("{}{path}", self.base))
            .header("content-type", content_type)
            .body(Full::new(body))
            .map_err(http_err)?;
        let res = self.client.request(req).await.map_err(http_err)?;
        let status = res.status().as_u16();
        Ok((
            status,
            res.into_body()
                .collect()
                .await
                .map_err(http_err)?
                .to_bytes(),
        ))
    }

    /// Connect to `addr` and create a session.
    pub async fn connect(addr: SocketAddr, frame: Bytes) -> Result<Self, LoadError> {
        let mut sink = Self {
            client: Self::client(),
            base: format!("http://{addr}"),
            id: String::new(),
            frame,
        };
        let (status, body) = sink
            .request(
                hyper::Method::POST,
                "/v1/sessions",
                "application/json",
                Bytes::from_static(b"{}"),
            )
            .await?;
        if status != 201 {
            return Err(LoadError::Unexpected {
                transport: "http",
                status: status.to_string(),
                body: String::from_utf8_lossy(&body).into(),
            });
        }
        let created: serde_json::Value = serde_json::from_slice(&body).map_err(http_err)?;
        sink.id = created["session_id"]
            .as_str()
            .unwrap_or_default()
            .to_string();
        Ok(sink)
    }

    fn join(&self) -> Self {
        Self {
            client: Self::client(),
            base: self.base.clone(),
            id: self.id.clone(),
            frame: self.frame.clone(),
        }
    }
}

impl FrameSink for HttpSink {
    async fn send(&mut self, t: f64) -> Result<Answer, LoadError> {
        let path = format!(
            "/v1/sessions/{}/frames?timestamp_s={t}&gaze_x=0.5&gaze_y=0.5",
            self.id
        );
        match self
            .request(hyper::Method::POST, &path, "image/jpeg", self.frame.clone())
            .await?
        {
            (200, _) => Ok(Answer::Decision),
            (409, _) => Ok(Answer::Dropped),
            (503, _) => Ok(Answer::Refused),
            (504, _) => Ok(Answer::TimedOut),
            (status, body) => Err(LoadError::Unexpected {
                transport: "http",
                status: status.to_string(),
                body: String::from_utf8_lossy(&body).into(),
            }),
        }
    }

    fn session_id(&self) -> &str {
        &self.id
    }
}

/// `GET path` on the service at `addr`: the status and body.
pub async fn http_get(addr: SocketAddr, path: &str) -> Result<(u16, Bytes), LoadError> {
    let probe = HttpSink {
        client: HttpSink::client(),
        base: format!("http://{addr}"),
        id: String::new(),
        frame: Bytes::new(),
    };
    probe
        .request(hyper::Method::GET, path, "text/plain", Bytes::new())
        .await
}

/// `DELETE path` on the service at `addr`: the status and body.
pub async fn http_delete(addr: SocketAddr, path: &str) -> Result<(u16, Bytes), LoadError> {
    let probe = HttpSink {
        client: HttpSink::client(),
        base: format!("http://{addr}"),
        id: String::new(),
        frame: Bytes::new(),
    };
    probe
        .request(hyper::Method::DELETE, path, "text/plain", Bytes::new())
        .await
}

/// A camera-paced stream: `frames` frames at `fps`.
#[derive(Debug, Clone, Copy)]
pub struct Pacing {
    /// Frames per second.
    pub fps: f64,
    /// Frames to send.
    pub frames: usize,
}

/// What one paced stream saw: the latency of each answered frame (send to answer), frames
/// refused (503 / RESOURCE_EXHAUSTED, 504 counted here too) and frames dropped for being late
/// (unsent because already a period late, or dropped by the service's session).
#[derive(Debug, Default)]
pub struct StreamResult {
    /// Send-to-decision times, ms.
    pub latencies_ms: Vec<f64>,
    /// Frames refused or timed out.
    pub refused: usize,
    /// Frames skipped for being late, here or by the service.
    pub dropped: usize,
}

/// Pace one stream like a live scene camera: frame k is due at `t0 + k / fps`; one frame is
/// in flight at a time (the service takes a session's frames in order anyway), and a frame
/// that is more than a period late when the previous answer arrives is dropped, not queued,
/// so an overloaded run shows as a lower achieved rate rather than a growing backlog.
pub async fn pace(
    pacing: Pacing,
    t0: Instant,
    mut sink: impl FrameSink,
) -> Result<StreamResult, LoadError> {
    let period = Duration::from_secs_f64(1.0 / pacing.fps);
    let mut r = StreamResult::default();
    for k in 0..pacing.frames {
        let due = t0 + Duration::from_secs_f64(k as f64 / pacing.fps);
        if Instant::now() > due + period {
            r.dropped += 1;
            continue;
        }
        tokio::time::sleep_until(due).await;
        let sent = Instant::now();
        match sink.send(k as f64 / pacing.fps).await? {
            Answer::Decision => r.latencies_ms.push(sent.elapsed().as_secs_f64() * 1e3),
            Answer::Refused | Answer::TimedOut => r.refused += 1,
            Answer::Dropped => r.dropped += 1,
        }
    }
    Ok(r)
}

/// Answers a flooding stream counted.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct FloodCount {
    /// Decisions.
    pub decisions: usize,
    /// 503 / RESOURCE_EXHAUSTED.
    pub refused: usize,
    /// 504 / DEADLINE_EXCEEDED.
    pub timed_out: usize,
    /// Dropped by the session to answer a newer frame (409 / a dropped answer).
    pub dropped: usize,
    /// Failed requests: a dropped connection, a transport error or an unexpected status.
    pub failed: usize,
}

impl FloodCount {
    /// Every answer counted.
    pub fn total(&self) -> usize {
        self.decisions + self.refused + self.timed_out + self.dropped + self.failed
    }

    /// Add another stream's counts.
    pub fn add(&mut self, o: FloodCount) {
        self.decisions += o.decisions;
        self.refused += o.refused;
        self.timed_out += o.timed_out;
        self.dropped += o.dropped;
        self.failed += o.failed;
    }
}

/// Send frames back to back, each as soon as the previous one is answered (frame k stamped
/// `k / 25` s), while `budget` (shared by every flooding stream) lasts: all streams run until
/// the run's frames are spent, so the load stays at the overload point to the end. A failed
/// request is counted and the stream goes on (the next frame opens a new connection or call),
/// so one fault does not hide the rest of the run.
pub async fn flood(
    mut sink: Sink,
    budget: &std::sync::atomic::AtomicUsize,
    first_error: &std::sync::Mutex<Option<String>>,
) -> FloodCount {
    use std::sync::atomic::Ordering;
    let mut c = FloodCount::default();
    let mut k = 0usize;
    while budget
        .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1))
        .is_ok()
    {
        let t = k as f64 / 25.0;
        k += 1;
        match sink.send(t).await {
            Ok(Answer::Decision) => c.decisions += 1,
            Ok(Answer::Refused) => c.refused += 1,
            Ok(Answer::TimedOut) => c.timed_out += 1,
            Ok(Answer::Dropped) => c.dropped += 1,
            Err(e) => {
                c.failed += 1;
                if let Sink::Grpc(g) = &mut sink {
                    g.call = None;
                }
                first_error
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .get_or_insert_with(|| e.to_string());
            }
        }
    }
    c
}
