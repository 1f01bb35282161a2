//! A recording streamed through the service's gRPC `StreamFrames`: frames at the recording's
//! own times, gaze samples at theirs as gaze batches, one decision per frame back.
//!
//! The service pairs each frame with the buffered gaze sample nearest in time within its sync
//! tolerance (`server/src/sync.rs`). So that the pairing can see the sample just after a frame,
//! each sample is sent `lead` seconds early (the session's tolerance + 2 ms): by the time frame `t`
//! goes out, every sample up to `t + tolerance` is in the buffer, exactly as if the glasses'
//! gaze stream ran that much ahead of their video. Samples due at the same moment travel in one
//! batch; with `fast`, all samples due before a frame go in one batch and nothing waits.
//!
//! Paced like the glasses, the stream is a live one: when the service is slower than the frame
//! rate it drops the frames it can no longer answer in time (latest frame wins) and the
//! timeline holds the frames answered; [`Pace`] says how many were dropped and how far behind
//! the recording's own time the answers came. With `fast` the replay's own session evaluates
//! every frame in order (`FRAME_POLICY_EVERY_FRAME`): an offline analysis.

use std::time::Duration;

use gazegate_api::v1::{self, gaze_gate_client::GazeGateClient, stream_frames_request::Item};
use gazegate_recording::{FrameSource, GazeUnits, Layout, Recording};
use gazegate_report::stats::Tail;
use tokio::sync::mpsc;
use tokio::time::Instant;

use crate::error::{Error, Result};

/// How to stream.
#[derive(Debug, Clone, Default)]
pub struct StreamOptions {
    /// Send as fast as the service answers instead of at the recording's rate.
    pub fast: bool,
    /// Gate parameters for the session (unset fields take the server's defaults).
    pub params: v1::GateParams,
    /// Stream into this session, already created (so a subscriber such as the controller's
    /// client can follow it from the first frame), instead of creating one; it is left open.
    pub session: Option<v1::SessionInfo>,
    /// The wall-clock instant of recording time 0, shared with whoever else runs on the
    /// recording's timeline (default: the first frame goes out at once).
    pub origin: Option<std::time::Instant>,
    /// The bearer token the service wants (`serve --token-file`). Default none.
    pub token: Option<String>,
    /// The certificate authority (PEM) to trust for a TLS service (`https://` URL). Default
    /// none: plain.
    pub tls_ca_pem: Option<Vec<u8>>,
}

/// One frame's row of the timeline.
#[derive(Debug, Clone)]
pub struct TimelineRow {
    /// The frame's image file relative to the recording, or `VIDEO#index`.
    pub source: String,
    /// The service's decision (frame index, time, detections, chi+/-, r_on/r_off, gate, edge,
    /// gaze status and point, latency).
    pub decision: v1::FrameDecision,
}

/// How a replay kept up with the recording's own time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Pace {
    /// Frames sent.
    pub frames_sent: usize,
    /// Frames the service dropped without a decision: its session could no longer answer them
    /// in time.
    pub frames_dropped: usize,
    /// How far behind real time the answers came: each one's arrival less its frame's capture,
    /// on the recording's clock (`None` with `fast`, which runs on no clock).
    pub behind: Option<Tail>,
}

impl Pace {
    /// One line for a summary: frames sent and dropped, and how far behind real time.
    pub fn describe(&self) -> String {
        let Some(b) = self.behind else {
            return format!(
                "{} frames sent as fast as the service answered, every one evaluated",
                self.frames_sent
            );
        };
        format!(
            "{} frames sent at the recording's rate, {} dropped unanswered by the service (it answers the newest); answers came {:.0} ms (median), {:.0} ms (p99), {:.0} ms (max) behind real time",
            self.frames_sent,
            self.frames_dropped,
            b.p50_s * 1e3,
            b.p99_s * 1e3,
            b.max_s * 1e3
        )
    }
}

/// What a replay produced.
#[derive(Debug, Clone)]
pub struct Timeline {
    /// The recording's layout.
    pub layout: Layout,
    /// The session's effective gate parameters (server defaults filled in).
    pub params: v1::GateParams,
    /// One row per frame, in order.
    pub rows: Vec<TimelineRow>,
    /// Gaze samples sent, and how many of them were missing (sent as NaN).
    pub gaze_sent: (usize, usize),
    /// Frames sent and dropped, and how far behind real time the answers came.
    pub pace: Pace,
}

impl Timeline {
    /// Rising and falling edges.
    pub fn edges(&self) -> (usize, usize) {
        let count = |e: v1::Edge| self.rows.iter().filter(|r| r.decision.edge() == e).count();
        (count(v1::Edge::Rising), count(v1::Edge::Falling))
    }

    /// Frames per gaze status: valid, missing (no sample in tolerance), invalid (a missing
    /// sample was nearest), out of frame.
    pub fn gaze_statuses(&self) -> [usize; 4] {
        use v1::GazeStatus as S;
        let count = |s: S| {
            self.rows
                .iter()
                .filter(|r| r.decision.gaze_status() == s)
                .count()
        };
        [
            count(S::Valid),
            count(S::Missing),
            count(S::Invalid),
            count(S::OutOfFrame),
        ]
    }

    /// Mean service latency, milliseconds.
    pub fn mean_latency_ms(&self) -> f64 {
        self.rows.iter().map(|r| r.decision.latency_ms).sum::<f64>() / self.rows.len().max(1) as f64
    }
}

/// Stream `recording` to the service at `server` (a gRPC URL) and collect its decisions; builds
/// its own runtime, so call it from outside one (else use [`stream_async`]).
pub fn stream(recording: &Recording, server: &str, options: &StreamOptions) -> Result<Timeline> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| Error::Stream(format!("starting the replay's runtime: {e}")))?;
    rt.block_on(stream_async(recording, server, options))
}

/// What the sender sent.
#[derive(Debug, Default)]
struct Sent {
    frames: usize,
    gaze: usize,
    missing: usize,
}

/// One frame ready to send.
struct Outgoing {
    t_s: f64,
    image: Vec<u8>,
}

/// [`stream`] inside a running tokio runtime.
pub async fn stream_async(
    recording: &Recording,
    server: &str,
    options: &StreamOptions,
) -> Result<Timeline> {
    // Fail on an unopenable video (or a build without video) before a session exists; the
    // reader thread opens it again (FFmpeg's scaler may not move between threads).
    drop(recording.frames()?);
    let connect_err = |source| Error::Connect {
        url: server.to_string(),
        source,
    };
    let channel = gazegate_api::connect::endpoint(server, options.tls_ca_pem.as_deref())
        .map_err(connect_err)?
        .connect()
        .await
        .map_err(connect_err)?;
    let bearer = gazegate_api::bearer::Bearer::new(options.token.as_deref())
        .map_err(|m| Error::Stream(format!("--token-file: {m}")))?;
    let mut client = GazeGateClient::with_interceptor(channel, bearer);
    let own_session = options.session.is_none();
    let mut params = options.params;
    if options.fast {
        // Not the glasses' pace: every frame is evaluated, none dropped for being late.
        params.frame_policy = Some(v1::FramePolicy::EveryFrame as i32);
    }
    let session = match &options.session {
        Some(session) => session.clone(),
        None => client
            .create_session(v1::CreateSessionRequest {
                params: Some(params),
            })
            .await
            .map_err(|s| Error::rpc("creating a session", &s))?
            .into_inner(),
    };
    let params = session.params.unwrap_or_default();
    // The tolerance plus 2 ms, so a sample exactly at the tolerance is in the buffer too.
    let lead_s = params.sync_tolerance_ms.unwrap_or(20.0).max(0.0) / 1000.0 + 0.002;

    // Frames are read (and decoded and JPEG-encoded, for video) on their own thread, a few ahead.
    let (frame_tx, mut frame_rx) = mpsc::channel::<Result<Outgoing>>(4);
    let producer = {
        let recording = recording.clone();
        std::thread::spawn(move || produce(&recording, &frame_tx))
    };

    let (tx, rx) = mpsc::channel(8);
    tx.send(v1::StreamFramesRequest {
        item: Some(Item::SessionId(session.session_id.clone())),
    })
    .await
    .map_err(|_| closed())?;
    let gaze = recording.gaze.clone();
    let units = match recording.units {
        GazeUnits::Normalized => v1::GazeUnits::Normalized,
        GazeUnits::Pixels => v1::GazeUnits::Pixels,
    } as i32;
    let fast = options.fast;
    let origin = options.origin.map(Instant::from_std);
    // Where recording time meets the wall clock, set by the first frame sent.
    let (clock_tx, clock_rx) = tokio::sync::watch::channel(None::<(Instant, f64)>);
    let sender = tokio::spawn(async move {
        let mut next_gaze = 0;
        let mut clock: Option<(Instant, f64)> = None;
        let mut sent = Sent::default();
        while let Some(frame) = frame_rx.recv().await {
            let frame = frame?;
            // The wall clock starts at the given origin, else with the first frame, `lead` before
            // it.
            let (wall0, rec0) = *clock.get_or_insert_with(|| {
                let start = match origin {
                    Some(origin) => (origin, 0.0),
                    None => (Instant::now(), frame.t_s - lead_s),
                };
                clock_tx.send_replace(Some(start));
                start
            });
            let at = |t: f64| wall0 + Duration::from_secs_f64((t - rec0).max(0.0));
            while next_gaze < gaze.len() && gaze[next_gaze].t_s - lead_s <= frame.t_s {
                if !fast {
                    tokio::time::sleep_until(at(gaze[next_gaze].t_s - lead_s)).await;
                }
                // Everything due by now (fast: by the frame) goes in this batch.
                let due = if fast {
                    frame.t_s
                } else {
                    rec0 + wall0.elapsed().as_secs_f64()
                };
                let mut samples = Vec::new();
                loop {
                    let g = gaze[next_gaze];
                    // A missing sample goes as NaN: the protocol's "no gaze here".
                    let (x, y) = g.point.unwrap_or((f64::NAN, f64::NAN));
                    sent.missing += usize::from(g.point.is_none());
                    samples.push(v1::GazeSample {
                        timestamp_s: g.t_s,
                        x,
                        y,
                        units,
                    });
                    next_gaze += 1;
                    if next_gaze == gaze.len() || gaze[next_gaze].t_s - lead_s > due.min(frame.t_s)
                    {
                        break;
                    }
                }
                sent.gaze += samples.len();
                if tx
                    .send(v1::StreamFramesRequest {
                        item: Some(Item::Gaze(v1::GazeBatch { samples })),
                    })
                    .await
                    .is_err()
                {
                    return Ok(sent);
                }
            }
            if !fast {
                tokio::time::sleep_until(at(frame.t_s)).await;
            }
            let item = Item::Frame(v1::Frame {
                timestamp_s: frame.t_s,
                image: frame.image,
                gaze: None,
            });
            if tx
                .send(v1::StreamFramesRequest { item: Some(item) })
                .await
                .is_err()
            {
                break;
            }
            sent.frames += 1;
        }
        Ok::<_, Error>(sent)
    });

    let frames = tokio_stream::wrappers::ReceiverStream::new(rx);
    let mut out = client
        .stream_frames(gazegate_api::with_session(frames, &session.session_id))
        .await
        .map_err(|s| Error::rpc("opening the frame stream", &s))?
        .into_inner();
    let mut rows = Vec::with_capacity(recording.frame_count().unwrap_or(0));
    let mut behind = Vec::with_capacity(rows.capacity());
    let mut dropped = 0;
    let received = loop {
        match out.message().await {
            // A frame the service dropped to answer a newer one in time: no decision.
            Ok(Some(d)) if d.dropped() != v1::DropReason::None => dropped += 1,
            Ok(Some(d)) => {
                if let Some((wall0, rec0)) = *clock_rx.borrow() {
                    behind.push(rec0 + wall0.elapsed().as_secs_f64() - d.timestamp_s);
                }
                rows.push(TimelineRow {
                    source: recording.frame_name(d.frame_index as usize),
                    decision: d,
                })
            }
            Ok(None) => break Ok(()),
            Err(e) => {
                break Err(Error::rpc(
                    format!("the service refused frame {}", rows.len()),
                    &e,
                ));
            }
        }
    };
    // A reading error (bad frame, broken video) is the root cause of an early end: report it first.
    let sent = sender
        .await
        .map_err(|e| Error::Stream(format!("the frame sender failed: {e}")))?;
    let produced = producer
        .join()
        .map_err(|_| Error::Stream("the frame reader panicked".into()))?;
    if own_session {
        let id = session.session_id;
        let request = v1::DeleteSessionRequest {
            session_id: id.clone(),
        };
        let _ = client
            .delete_session(gazegate_api::with_session(request, &id))
            .await;
    }
    produced?;
    let sent = sent?;
    received?;
    if sent.frames == 0 {
        let dir = recording.dir.display();
        return Err(Error::Stream(format!("{dir}: no frames were replayed")));
    }
    // Every frame is answered, with a decision or as dropped.
    if rows.len() + dropped != sent.frames {
        let (got, sent) = (rows.len(), sent.frames);
        return Err(Error::Stream(format!(
            "{got} decisions and {dropped} frames dropped for {sent} frames sent"
        )));
    }
    Ok(Timeline {
        layout: recording.layout,
        params,
        rows,
        gaze_sent: (sent.gaze, sent.missing),
        pace: Pace {
            frames_sent: sent.frames,
            frames_dropped: dropped,
            behind: if fast { None } else { Tail::of(behind) },
        },
    })
}

/// The request stream's receiver is gone (the call ended).
fn closed() -> Error {
    Error::Stream("the service closed the frame stream".into())
}

/// Read frames into `tx`: image files as they are, video frames decoded and JPEG-encoded.
fn produce(recording: &Recording, tx: &mpsc::Sender<Result<Outgoing>>) -> Result<()> {
    let send = |item: Result<Outgoing>| {
        let failed = item.is_err();
        tx.blocking_send(item).is_ok() && !failed
    };
    match &recording.frames {
        FrameSource::Images(list) => {
            for (t_s, path) in list {
                // 256 MiB at most, far past any encoded frame.
                let bound = gazegate_report::bounded::FileBound::of(256 << 20);
                let image =
                    gazegate_report::bounded::read(path, bound).map_err(|source| Error::Io {
                        path: path.clone(),
                        source,
                    });
                if !send(image.map(|image| Outgoing { t_s: *t_s, image })) {
                    break;
                }
            }
        }
        FrameSource::Video { .. } => {
            for frame in recording.frames()? {
                let item = frame.map_err(Error::from).and_then(|f| {
                    let image =
                        gazegate_recording::encode_jpeg(&f.image, 90).map_err(|message| {
                            Error::Frame {
                                index: f.index,
                                message,
                            }
                        })?;
                    Ok(Outgoing { t_s: f.t_s, image })
                });
                if !send(item) {
                    break;
                }
            }
        }
    }
    Ok(())
}
