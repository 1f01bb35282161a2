//! The service logic shared by HTTP, WebSocket and gRPC: decode, detect (through the
//! scheduler), pair gaze, step the gate, publish. Handlers only parse and map.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use image::RgbImage;

use crate::config::ServerConfig;
use crate::decode::CheckedImage;
use crate::error::{Error, Result};
use crate::gate::{Detection, GateConfig, GazePoint, ResolvedGaze};
use crate::metrics::{DropLabels, EdgeLabels, Metrics};
use crate::pacing::{DropReason, FramePolicy, Ticket};
use crate::scheduler::Scheduler;
use crate::session::{FrameOutcome, Session, SessionSnapshot, Sessions, edge_label};
use crate::sync::{GazeBatch, TimedGaze};
use gazegate_infer::{Detect, ModelMeta};

/// One frame as it arrives.
#[derive(Debug, Clone)]
pub struct FrameInput {
    /// Frame time, seconds on the glasses' clock.
    pub timestamp_s: f64,
    /// Encoded JPEG / PNG.
    pub image: bytes::Bytes,
    /// Gaze carried by the frame.
    pub gaze: Option<GazePoint>,
}

/// A frame a session has accepted, waiting for its turn ([`Core::accept`], [`Core::run`]).
#[derive(Debug)]
pub struct Accepted {
    session: Arc<Session>,
    ticket: Ticket,
    image: CheckedImage,
    timestamp_s: f64,
    gaze: Option<GazePoint>,
    arrived: Instant,
}

/// A frame the session dropped unanswered (latest frame wins): what its sender is told.
#[derive(Debug, Clone, PartialEq)]
pub struct DroppedFrame {
    /// Session id.
    pub session_id: String,
    /// Its place among the session's frames evaluated or dropped.
    pub frame_index: u64,
    /// Its capture time on the glasses' clock, seconds.
    pub timestamp_s: f64,
    /// Why.
    pub reason: DropReason,
    /// The session's frames dropped so far, this one included.
    pub frames_dropped: u64,
    /// Arrival to answer, milliseconds.
    pub latency_ms: f64,
}

impl std::fmt::Display for DroppedFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "frame {} (captured at {} s) was dropped unanswered: {}",
            self.frame_index, self.timestamp_s, self.reason
        )
    }
}

/// What became of a frame a session accepted.
#[derive(Debug, Clone)]
pub enum FrameAnswer {
    /// The gate's decision.
    Decided(Arc<FrameOutcome>),
    /// Dropped, to answer a newer frame in time.
    Dropped(DroppedFrame),
}

/// Answer of a plain detection.
#[derive(Debug, Clone, PartialEq)]
pub struct Detected {
    /// Detections.
    pub detections: Vec<Detection>,
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
    /// Arrival to answer.
    pub latency_ms: f64,
}

/// The shared state of a running server.
#[derive(Debug)]
pub struct Core {
    /// Configuration.
    pub config: ServerConfig,
    /// Inference queue.
    pub scheduler: Scheduler,
    /// Sessions.
    pub sessions: Sessions,
    /// Metrics.
    pub metrics: Arc<Metrics>,
    ready: AtomicBool,
    started: Instant,
}

/// Decode a JPEG or PNG body (any other format is refused, as is one declaring more than
/// the default `max_image_pixels`).
pub fn decode_image(bytes: &[u8]) -> Result<RgbImage> {
    let max = ServerConfig::default().max_image_pixels;
    crate::decode::decode_as(bytes, crate::decode::image_format(bytes)?, max)
}

impl Core {
    /// Start the scheduler on `instances` (copies of one model, each on its own thread).
    pub fn new(config: ServerConfig, instances: Vec<Box<dyn Detect>>) -> Result<Arc<Self>> {
        config.validate()?;
        let metrics = Arc::new(Metrics::new());
        let scheduler = Scheduler::start(
            instances,
            config.detector.postprocess(),
            &config.scheduler,
            config.warmup_runs,
            Arc::clone(&metrics),
        )?;
        let sessions = Sessions::of_replica(config.sessions.clone(), config.replica.as_deref());
        Ok(Arc::new(Self {
            config,
            scheduler,
            sessions,
            metrics,
            ready: AtomicBool::new(false),
            started: Instant::now(),
        }))
    }

    /// The model served.
    pub fn model(&self) -> &ModelMeta {
        self.scheduler.meta()
    }

    /// Whether the model is loaded and warmed.
    pub fn is_ready(&self) -> bool {
        self.ready.load(Ordering::Acquire)
    }

    /// Seconds since the server started.
    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Wait for every model instance to run its `warmup_runs` grey frames, then report ready.
    pub async fn warm_up(&self) -> Result<()> {
        self.scheduler.warmed().await?;
        self.ready.store(true, Ordering::Release);
        Ok(())
    }

    fn timeout(&self) -> Duration {
        Duration::from_millis(self.config.request_timeout_ms)
    }

    fn count_rejection(&self, e: &Error) {
        match e {
            Error::Overloaded { .. } => self.metrics.reject("queue_full"),
            Error::Timeout { .. } => self.metrics.reject("timeout"),
            Error::TooManySessions { .. } => self.metrics.reject("too_many_sessions"),
            Error::ImageTooLarge { .. } => self.metrics.reject("image_too_large"),
            Error::TooManySamples { .. } => self.metrics.reject("too_many_samples"),
            Error::TimestampOutOfWindow { .. } => self.metrics.reject("timestamp_out_of_window"),
            Error::TimestampOutOfRange { .. } => self.metrics.reject("timestamp_out_of_range"),
            Error::TooManySubscribers { .. } => self.metrics.reject("too_many_subscribers"),
            _ => {}
        }
    }

    /// Decode and detect (the instance that runs the frame decodes it, off the async workers);
    /// returns the image size and the detections.
    async fn detect_image(&self, image: bytes::Bytes) -> Result<((u32, u32), Vec<Detection>)> {
        // The header is read here, so a frame too large to decode never takes a queue slot.
        let image = CheckedImage::new(image, self.config.max_image_pixels)
            .inspect_err(|e| self.count_rejection(e))?;
        self.scheduler
            .detect(image, self.timeout())
            .await
            .inspect_err(|e| self.count_rejection(e))
    }

    /// Detections in one image.
    pub async fn detect(&self, image: bytes::Bytes) -> Result<Detected> {
        let t0 = Instant::now();
        let ((width, height), detections) = self.detect_image(image).await?;
        Ok(Detected {
            detections,
            width,
            height,
            latency_ms: t0.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// A new session, of frame `policy` (none: the server's `sessions.frame_policy`).
    pub fn create_session(
        &self,
        config: GateConfig,
        policy: Option<FramePolicy>,
    ) -> Result<Arc<Session>> {
        let policy = policy.unwrap_or(self.config.sessions.frame_policy);
        let s = self
            .sessions
            .create(config, policy)
            .inspect_err(|e| self.count_rejection(e))?;
        self.metrics.sessions.set(self.sessions.len() as i64);
        Ok(s)
    }

    /// A session's snapshot.
    pub async fn snapshot(&self, id: &str) -> Result<SessionSnapshot> {
        let s = self.sessions.get(id)?;
        let state = s.state.lock().await;
        Ok(SessionSnapshot::of(&s, &state))
    }

    /// Remove a session.
    pub fn delete_session(&self, id: &str) -> Result<()> {
        self.sessions.remove(id)?;
        self.metrics.sessions.set(self.sessions.len() as i64);
        Ok(())
    }

    /// Expire idle sessions.
    pub fn expire_sessions(&self) -> usize {
        let n = self.sessions.expire(Instant::now());
        self.metrics.sessions.set(self.sessions.len() as i64);
        n
    }

    /// Add gaze samples to a session's buffer: (accepted, now buffered). At most
    /// `sessions.max_gaze_per_request` per call, every time within the session's clock window
    /// (else the whole batch is refused); sorted before the session is locked, then merged in
    /// one pass under the lock. Gaze does not keep a session alive: only frames do, so a client
    /// sending empty batches cannot hold a place in the table.
    pub async fn push_gaze(&self, id: &str, samples: &[TimedGaze]) -> Result<(usize, usize)> {
        let max = self.config.sessions.max_gaze_per_request;
        if samples.len() > max {
            let e = Error::TooManySamples {
                count: samples.len(),
                max,
            };
            self.count_rejection(&e);
            return Err(e);
        }
        let s = self.sessions.get(id)?;
        let batch = GazeBatch::new(samples);
        if let Some((first, last)) = batch.span() {
            s.clock_admits("gaze sample t_s", first, last, Instant::now())
                .inspect_err(|e| self.count_rejection(e))?;
        }
        let mut state = s.state.lock().await;
        state.gaze.merge(&batch);
        Ok((batch.len(), state.gaze.len()))
    }

    /// Subscribe to a session's decisions, at most `sessions.max_subscribers` at once.
    pub fn subscribe(
        &self,
        id: &str,
    ) -> Result<tokio::sync::broadcast::Receiver<Arc<FrameOutcome>>> {
        self.sessions
            .get(id)?
            .subscribe(self.config.sessions.max_subscribers)
            .inspect_err(|e| self.count_rejection(e))
    }

    /// One frame through detection and the session's gate ([`Core::accept`] then
    /// [`Core::run`]).
    pub async fn frame(&self, id: &str, input: FrameInput) -> Result<FrameAnswer> {
        let accepted = self.accept(id, input)?;
        self.run(accepted).await
    }

    /// Check a frame and give it its place in the session's order (at once, so frames read
    /// off one stream keep their order however their runs are scheduled).
    pub fn accept(&self, id: &str, input: FrameInput) -> Result<Accepted> {
        let arrived = Instant::now();
        if !input.timestamp_s.is_finite() {
            return Err(Error::Config {
                name: "timestamp_s",
                message: format!("{}: must be finite", input.timestamp_s),
            });
        }
        let session = self.sessions.get(id)?;
        // The header is read here, so a frame too large to decode never takes a turn.
        let image = CheckedImage::new(input.image, self.config.max_image_pixels)
            .inspect_err(|e| self.count_rejection(e))?;
        session
            .clock_admits("timestamp_s", input.timestamp_s, input.timestamp_s, arrived)
            .inspect_err(|e| self.count_rejection(e))?;
        // Only an accepted frame is activity.
        session.touch();
        let ticket = session.pacing.arrive(input.timestamp_s, arrived);
        Ok(Accepted {
            session,
            ticket,
            image,
            timestamp_s: input.timestamp_s,
            gaze: input.gaze,
            arrived,
        })
    }

    /// Run an accepted frame at its turn: detection, gaze pairing, the gate, publishing. It is
    /// dropped ([`FrameAnswer::Dropped`], counted) when a newer frame came before its turn or it
    /// would start inference older than `max_frame_age_ms` (under [`FramePolicy::Latest`]).
    pub async fn run(&self, frame: Accepted) -> Result<FrameAnswer> {
        let Accepted {
            session,
            ticket,
            image,
            timestamp_s,
            gaze,
            arrived,
        } = frame;
        let dropped = |reason: DropReason| {
            let frame_index = ticket.place();
            ticket.taken(true);
            self.metrics
                .frames_dropped
                .get_or_create(&DropLabels {
                    reason: reason.label().into(),
                })
                .inc();
            Ok(FrameAnswer::Dropped(DroppedFrame {
                session_id: session.id.clone(),
                frame_index,
                timestamp_s,
                reason,
                frames_dropped: session.pacing.dropped(),
                latency_ms: arrived.elapsed().as_secs_f64() * 1e3,
            }))
        };
        let frame_index = match ticket.turn().await {
            Ok(index) => index,
            Err(reason) => return dropped(reason),
        };
        let start_by = ticket.start_by(self.max_frame_age());
        let detected = self
            .scheduler
            .detect_by(image, self.timeout(), start_by)
            .await
            .inspect_err(|e| self.count_rejection(e));
        let ((width, height), detections) = match detected {
            Err(Error::FrameDropped(reason)) => return dropped(reason),
            other => other?,
        };
        let mut state = session.state.lock().await;
        let tolerance = state.gate.config().sync_tolerance_s;
        let pairing = state.gaze.pair(timestamp_s, gaze, tolerance);
        let gaze = ResolvedGaze::resolve(pairing.point(), width, height);
        let step = state.gate.frame(&detections, &gaze);
        drop(state);
        ticket.taken(false);
        self.metrics.frames.inc();
        if let Some(edge) = step.edge {
            self.metrics
                .edges
                .get_or_create(&EdgeLabels {
                    direction: edge_label(edge).into(),
                })
                .inc();
        }
        let outcome = Arc::new(FrameOutcome {
            session_id: session.id.clone(),
            frame_index,
            timestamp_s,
            detections,
            step,
            gaze_status: gaze.status(),
            gaze_px: gaze.point(),
            latency_ms: arrived.elapsed().as_secs_f64() * 1e3,
            frames_dropped: session.pacing.dropped(),
            evidence_age_s: ticket.captured_at().elapsed().as_secs_f64(),
        });
        session.publish(Arc::clone(&outcome), ticket.captured_at());
        session.touch();
        Ok(FrameAnswer::Decided(outcome))
    }

    fn max_frame_age(&self) -> Option<Duration> {
        self.config
            .max_frame_age_ms
            .map(|ms| Duration::from_secs_f64(ms / 1e3))
    }
}
