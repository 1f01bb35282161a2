//! `gazegate bench serve`: the service under load, Triton perf_analyzer's way. Each layout of
//! [`LAYOUTS`] is a server on loopback; for each number of streams and transport, every repeat
//! drives each server once with the same offered load, in an order that rotates every repeat so
//! that the machine's changing load falls on all alike. The caller exports the models (this
//! crate does not link the model code) and prints the figures.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use bytes::Bytes;
use gazegate_report::bench::{Measurement, Spread, load_averages, params};
use gazegate_report::stats::percentile;
use serde_json::json;

use crate::error::{Error, Result};
use crate::loadgen::{LoadError, Pacing, Sink, Transport, pace};
use crate::{SchedulerConfig, Server, ServerConfig, detector_instances};

/// When the streams send their frames relative to each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Spread evenly over a frame period (stream i starts i/S of a period late): independent
    /// cameras, and the constant request rate of Triton's perf_analyzer.
    Staggered,
    /// All at the same instants: every period opens with a burst of S frames (the worst case).
    Aligned,
}

impl Phase {
    /// Its name in the figures' parameters.
    pub fn name(self) -> &'static str {
        match self {
            Self::Staggered => "staggered",
            Self::Aligned => "aligned",
        }
    }
}

/// How a benchmarked server runs its model: copies of it (each its own ONNX Runtime session and
/// thread), intra-op threads per copy, the largest cross-session batch, the model's number
/// format (float32, or the `export --int8` quantization), and its input: square `imgsz`, or
/// `rect`, the rectangle that fits the frames (`export --imgsz H,W`; 256x320 for 4:3 at 320).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Model copies.
    pub instances: usize,
    /// Intra-op threads per copy.
    pub threads: usize,
    /// Largest cross-session batch.
    pub max_batch: usize,
    /// The INT8 model instead of float32.
    pub int8: bool,
    /// The input fitted to the frames instead of the square.
    pub rect: bool,
    /// The model on the plan's remote Open Inference Protocol server instead of in process.
    pub remote: bool,
}

impl Layout {
    /// Its name in the figures (`2x1t-batch8`, `int8-2x1t-batch1-rect`, `remote-2x-batch1`).
    pub fn name(&self) -> String {
        if self.remote {
            return format!("remote-{}x-batch{}", self.instances, self.max_batch);
        }
        format!(
            "{}{}x{}t-batch{}{}",
            if self.int8 { "int8-" } else { "" },
            self.instances,
            self.threads,
            self.max_batch,
            if self.rect { "-rect" } else { "" }
        )
    }

    /// The model input `[h, w]` at `imgsz` for frames of `frame` (`(w, h)`): the square, or the
    /// fitted frame with each side rounded up to the stride (Ultralytics' minimal letterbox).
    pub fn input(&self, imgsz: usize, frame: (u32, u32)) -> [usize; 2] {
        if !self.rect {
            return [imgsz, imgsz];
        }
        let (w, h) = gazegate_dataset::fit_size(frame, (imgsz as u32, imgsz as u32));
        [
            (h as usize).div_ceil(32) * 32,
            (w as usize).div_ceil(32) * 32,
        ]
    }
}

const fn layout(instances: usize, threads: usize, max_batch: usize, int8: bool) -> Layout {
    Layout {
        instances,
        threads,
        max_batch,
        int8,
        rect: false,
        remote: false,
    }
}

/// The remote layout `bench serve --remote` adds: 2 calls in flight, no batching (the
/// in-process default, [`LAYOUTS`]`[1]`, which it is paired with).
pub const REMOTE_LAYOUT: Layout = Layout {
    remote: true,
    ..layout(2, 1, 1, false)
};

/// The in-process layout the remote one is compared with.
const REMOTE_BASELINE: usize = 1;

/// The layouts compared: 2 single-threaded instances batching up to 8, the same without
/// batching (the server's default), one instance owning both threads (the layout before
/// instances), the first two again on the INT8 model, and the INT8 default on the input
/// fitted to the frames.
pub const LAYOUTS: [Layout; 6] = [
    layout(2, 1, 8, false),
    layout(2, 1, 1, false),
    layout(1, 2, 8, false),
    layout(2, 1, 8, true),
    layout(2, 1, 1, true),
    Layout {
        rect: true,
        ..layout(2, 1, 1, true)
    },
];

/// Paired ratios reported per load: (name, numerator layout, denominator layout).
pub const GAINS: [(&str, usize, usize); 5] = [
    ("batching-gain", 0, 1),
    ("instances-gain", 0, 2),
    ("int8-gain", 3, 0),
    ("int8-batching-gain", 3, 4),
    ("rect-gain", 5, 4),
];

/// What to offer: each stream sends `frame` with carried gaze every 1/`fps` s for `seconds`.
#[derive(Debug, Clone)]
pub struct ServePlan {
    /// The transports driven, in turn.
    pub transports: Vec<Transport>,
    /// Numbers of concurrent streams offered.
    pub streams: Vec<usize>,
    /// How the streams are phased.
    pub phase: Phase,
    /// How long a batch waits for more frames, ms (none: the server's default).
    pub max_wait_ms: Option<f64>,
    /// Frames per second per stream.
    pub fps: f64,
    /// Seconds each stream sends for.
    pub seconds: f64,
    /// Repeats per load.
    pub repeats: usize,
    /// The encoded frame every stream sends.
    pub frame: Bytes,
    /// Its `(width, height)`.
    pub frame_size: (u32, u32),
    /// An Open Inference Protocol server serving the same model (the shipped checkpoint exported
    /// at the square `imgsz`), measured as [`REMOTE_LAYOUT`] beside the in-process layouts.
    pub remote: Option<crate::RemoteModel>,
}

/// The model files one input size needs: by (input `[h, w]`, INT8), for every [`LAYOUTS`] entry.
pub type Models = BTreeMap<([usize; 2], bool), PathBuf>;

impl ServePlan {
    /// Refuse a plan that cannot run.
    pub fn validate(&self) -> Result<()> {
        let bad = |name, message: &str| Error::Config {
            name,
            message: message.into(),
        };
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(bad("fps", "must be > 0"));
        }
        if !(self.seconds.is_finite() && self.seconds > 0.0) {
            return Err(bad("seconds", "must be > 0"));
        }
        if self.streams.is_empty() || self.streams.contains(&0) {
            return Err(bad("streams", "give positive numbers, e.g. 1,2,4"));
        }
        Ok(())
    }

    /// Each (input, number format) the layouts need at `imgsz`.
    pub fn inputs(&self, imgsz: usize) -> Vec<([usize; 2], bool)> {
        let mut v: Vec<_> = LAYOUTS
            .iter()
            .map(|l| (l.input(imgsz, self.frame_size), l.int8))
            .collect();
        v.dedup();
        v
    }
}

/// What one load run measured.
struct ServeRun {
    fps: f64,
    latencies_ms: Vec<f64>,
    refused: usize,
    dropped: usize,
    mean_batch: f64,
    load_1m: f64,
}

/// The sum and count of the server's batch-size histogram.
fn batch_totals(server: &Server) -> (f64, f64) {
    let text = server.core().metrics.render();
    let read = |name: &str| {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (
        read("gazegate_inference_batch_size_sum"),
        read("gazegate_inference_batch_size_count"),
    )
}

fn load_error(e: LoadError) -> Error {
    Error::Detector(format!("load generator: {e}"))
}

/// Drive `server` with `streams` streams of `plan` over `transport`.
async fn serve_run(
    server: &Server,
    transport: Transport,
    plan: &ServePlan,
    streams: usize,
) -> Result<ServeRun> {
    let (sum0, count0) = batch_totals(server);
    // Connect and create the sessions first; the clock starts once every stream is ready.
    let mut sinks = Vec::new();
    for _ in 0..streams {
        let (http, grpc, frame) = (server.http_addr(), server.grpc_addr(), plan.frame.clone());
        sinks.push(
            Sink::connect(transport, http, grpc, frame)
                .await
                .map_err(load_error)?,
        );
    }
    let pacing = Pacing {
        fps: plan.fps,
        frames: (plan.fps * plan.seconds).round() as usize,
    };
    let t0 = tokio::time::Instant::now() + Duration::from_millis(50);
    let tasks: Vec<_> = sinks
        .into_iter()
        .enumerate()
        .map(|(i, sink)| {
            let start = match plan.phase {
                Phase::Staggered => {
                    t0 + Duration::from_secs_f64(i as f64 / (streams as f64 * plan.fps))
                }
                Phase::Aligned => t0,
            };
            tokio::spawn(pace(pacing, start, sink))
        })
        .collect();
    let (mut latencies, mut refused, mut dropped) = (Vec::new(), 0, 0);
    for t in tasks {
        let r = t
            .await
            .map_err(|e| Error::Detector(format!("a load stream failed: {e}")))?
            .map_err(load_error)?;
        latencies.extend(r.latencies_ms);
        refused += r.refused;
        dropped += r.dropped;
    }
    let (sum1, count1) = batch_totals(server);
    latencies.sort_by(f64::total_cmp);
    Ok(ServeRun {
        fps: latencies.len() as f64 / plan.seconds,
        latencies_ms: latencies,
        refused,
        dropped,
        mean_batch: (sum1 - sum0) / (count1 - count0),
        load_1m: load_averages()[0],
    })
}

/// A server on loopback over `model` laid out as `layout` (the default batch wait unless given);
/// a remote layout calls `remote`, checked against `model`.
async fn start_server(
    model: &Path,
    layout: Layout,
    max_wait_ms: Option<f64>,
    remote: Option<&crate::RemoteModel>,
) -> Result<Server> {
    let mut config = ServerConfig::default();
    if let Some(ms) = max_wait_ms {
        config.scheduler.max_wait_ms = ms;
    }
    config.http = ([127, 0, 0, 1], 0).into();
    config.grpc = ([127, 0, 0, 1], 0).into();
    config.scheduler.max_batch = layout.max_batch;
    config.detector.instances = layout.instances;
    config.detector.intra_threads = layout.threads;
    config.detector.remote = remote.filter(|_| layout.remote).cloned();
    let instances = detector_instances(model, &config.detector).await?;
    let mut server = Server::start(config, instances).await?;
    server.ready().await?;
    Ok(server)
}

/// The figures of `plan` at model size `imgsz` over `models` (every [`ServePlan::inputs`]
/// entry): achieved frames/s, p50 / p99 latency per layout, then the [`GAINS`] ratios of
/// frames/s, paired per repeat. Runs on the caller's tokio runtime.
pub async fn serve_bench(
    plan: &ServePlan,
    imgsz: usize,
    models: &Models,
) -> Result<Vec<Measurement>> {
    plan.validate()?;
    let mut layouts = LAYOUTS.to_vec();
    layouts.extend(plan.remote.as_ref().map(|_| REMOTE_LAYOUT));
    let mut servers = Vec::new();
    for &layout in &layouts {
        let key = (layout.input(imgsz, plan.frame_size), layout.int8);
        let model = models.get(&key).ok_or_else(|| Error::Config {
            name: "models",
            message: format!("no model for input {:?} (int8 {})", key.0, key.1),
        })?;
        let server = start_server(model, layout, plan.max_wait_ms, plan.remote.as_ref());
        servers.push(server.await?);
    }
    let mut out = Vec::new();
    for &streams in &plan.streams {
        for &transport in &plan.transports {
            // runs[layout][repeat]
            let mut runs: Vec<Vec<ServeRun>> = layouts.iter().map(|_| Vec::new()).collect();
            for rep in 0..plan.repeats.max(1) {
                for k in 0..layouts.len() {
                    let l = (k + rep) % layouts.len();
                    runs[l].push(serve_run(&servers[l], transport, plan, streams).await?);
                }
            }
            let at = Point {
                imgsz,
                streams,
                transport,
            };
            for (layout, rs) in layouts.iter().zip(&runs) {
                out.extend(layout_figures(plan, &at, layout, rs));
            }
            out.extend(gain_figures(&at, &runs));
            if let Some(remote) = runs.get(LAYOUTS.len()) {
                out.push(remote_overhead(&at, &runs[REMOTE_BASELINE], remote));
            }
        }
    }
    for s in servers {
        s.shutdown().await;
    }
    Ok(out)
}

/// Where in the sweep a figure was taken.
struct Point {
    imgsz: usize,
    streams: usize,
    transport: Transport,
}

/// Frames/s, p50 and p99 of one layout's repeats, with what a reader needs to judge them.
fn layout_figures(
    plan: &ServePlan,
    at: &Point,
    layout: &Layout,
    rs: &[ServeRun],
) -> Vec<Measurement> {
    let fps: Vec<f64> = rs.iter().map(|r| r.fps).collect();
    let p50: Vec<f64> = rs
        .iter()
        .map(|r| percentile(&r.latencies_ms, 0.50))
        .collect();
    let p99: Vec<f64> = rs
        .iter()
        .map(|r| percentile(&r.latencies_ms, 0.99))
        .collect();
    let offered = at.streams as f64 * plan.fps;
    let refused: usize = rs.iter().map(|r| r.refused).sum();
    let dropped: usize = rs.iter().map(|r| r.dropped).sum();
    let (fps_m, p99_m) = (Spread::of(&fps).median, Spread::of(&p99).median);
    // Sustained: the offered rate is answered (within 5%), nothing refused.
    let sustained = fps_m >= 0.95 * offered && refused == 0 && dropped == 0;
    let max_wait_ms = plan
        .max_wait_ms
        .unwrap_or(SchedulerConfig::default().max_wait_ms);
    let model = if layout.int8 {
        "pretrained yolov9t int8"
    } else {
        "pretrained yolov9t fp32"
    };
    let (w, h) = plan.frame_size;
    let p = params(json!({
        "imgsz": at.imgsz, "streams": at.streams, "phase": plan.phase.name(),
        "fps_per_stream": plan.fps, "offered_fps": offered, "seconds": plan.seconds,
        "transport": at.transport.name(), "model": model,
        "input_hw": layout.input(at.imgsz, plan.frame_size),
        "instances": layout.instances, "intra_threads": layout.threads,
        "max_batch": layout.max_batch, "max_wait_ms": max_wait_ms, "spinning": false,
        "frame": format!("{w}x{h} jpeg (synth)"), "refused": refused, "dropped_late": dropped,
        "frames_answered": rs.iter().map(|r| r.latencies_ms.len()).sum::<usize>(),
        "mean_batch": Spread::of(&rs.iter().map(|r| r.mean_batch).collect::<Vec<_>>()).median,
        "sustained": sustained, "target_met": sustained && p99_m < 40.0,
        "load_avg_1m": rs.iter().map(|r| r.load_1m).collect::<Vec<_>>(),
    }));
    let base = format!(
        "serve/{}/{}/s{}/{}",
        at.imgsz,
        at.transport.name(),
        at.streams,
        layout.name()
    );
    named_figures(
        &base,
        &p,
        [
            ("fps", "frames/s", fps),
            ("p50", "ms", p50),
            ("p99", "ms", p99),
        ],
    )
}

/// `base/what` figures of per-repeat `values`, all with the settings `p`.
fn named_figures<const N: usize>(
    base: &str,
    p: &serde_json::Map<String, serde_json::Value>,
    rows: [(&str, &str, Vec<f64>); N],
) -> Vec<Measurement> {
    rows.into_iter()
        .map(|(what, unit, values)| Measurement {
            name: format!("{base}/{what}"),
            unit: unit.into(),
            spread: Spread::of(&values),
            params: p.clone(),
        })
        .collect()
}

/// What the remote server adds to each frame: the p50 latency of [`REMOTE_LAYOUT`] less that
/// of the in-process layout it mirrors, paired per repeat (both answer the same offered load).
fn remote_overhead(at: &Point, local: &[ServeRun], remote: &[ServeRun]) -> Measurement {
    let added: Vec<f64> = local
        .iter()
        .zip(remote)
        .map(|(l, r)| percentile(&r.latencies_ms, 0.50) - percentile(&l.latencies_ms, 0.50))
        .collect();
    let p = params(json!({
        "imgsz": at.imgsz, "streams": at.streams, "transport": at.transport.name(),
        "what": format!(
            "p50 latency of {} less that of {}, paired per repeat: the Open Inference Protocol call (encode, gRPC on loopback, the server's own runtime) per frame",
            REMOTE_LAYOUT.name(),
            LAYOUTS[REMOTE_BASELINE].name()
        ),
    }));
    Measurement {
        name: format!(
            "serve/{}/{}/s{}/remote-overhead",
            at.imgsz,
            at.transport.name(),
            at.streams
        ),
        unit: "ms".into(),
        spread: Spread::of(&added),
        params: p,
    }
}

/// The [`GAINS`] ratios at one point of the sweep.
fn gain_figures(at: &Point, runs: &[Vec<ServeRun>]) -> Vec<Measurement> {
    let gain = |a: usize, b: usize| -> Vec<f64> {
        runs[a]
            .iter()
            .zip(&runs[b])
            .map(|(x, y)| x.fps / y.fps)
            .collect()
    };
    GAINS
        .iter()
        .map(|&(what, a, b)| {
            let (na, nb) = (LAYOUTS[a].name(), LAYOUTS[b].name());
            let p = params(json!({
                "imgsz": at.imgsz, "streams": at.streams, "transport": at.transport.name(),
                "what": format!("achieved frames/s of {na} over {nb}, paired per repeat"),
            }));
            Measurement {
                name: format!(
                    "serve/{}/{}/s{}/{what}",
                    at.imgsz,
                    at.transport.name(),
                    at.streams
                ),
                unit: "x".into(),
                spread: Spread::of(&gain(a, b)),
                params: p,
            }
        })
        .collect()
}

/// A CPU-bound thread at the service's own priority, spinning until dropped: the one busy
/// neighbour of `bench serve --headroom`.
struct Spinner {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl Spinner {
    fn start() -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::spawn(move || {
            let mut x = 1u64;
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                for _ in 0..10_000 {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            }
        });
        Self {
            stop,
            handle: Some(handle),
        }
    }
}

impl Drop for Spinner {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The layouts `bench serve --headroom` runs: the server's default (2 single-threaded
/// instances, no batching) on the float32 model, on the INT8 one, and on the INT8 one fitted
/// to the frames.
pub const HEADROOM_LAYOUTS: [Layout; 3] = [LAYOUTS[1], LAYOUTS[4], LAYOUTS[5]];

/// The p99 frame latency a wearer's stream must stay under at 25 fps: one frame period.
pub const HEADROOM_P99_MS: f64 = 40.0;

/// `bench serve --headroom`: for each of `layouts` and each count of `background` CPU-bound
/// threads (0: the machine otherwise as it is; 1: one busy neighbour), `plan.repeats` runs of
/// every load of `plan.streams` over each transport, in an order that rotates every repeat.
/// Per run the figures are the achieved frames/s, p50 / p99 / largest latency, and the frames
/// dropped (a period late, never sent) or refused; `target_met` is p99 under
/// [`HEADROOM_P99_MS`] with none dropped or refused in any repeat.
pub async fn headroom_bench(
    plan: &ServePlan,
    imgsz: usize,
    models: &Models,
    layouts: &[Layout],
    background: &[usize],
) -> Result<Vec<Measurement>> {
    plan.validate()?;
    let mut servers = Vec::new();
    for &layout in layouts {
        let key = (layout.input(imgsz, plan.frame_size), layout.int8);
        let model = models.get(&key).ok_or_else(|| Error::Config {
            name: "models",
            message: format!("no model for input {:?} (int8 {})", key.0, key.1),
        })?;
        servers.push(start_server(model, layout, plan.max_wait_ms, None).await?);
    }
    let cases: Vec<(usize, usize)> = (0..layouts.len())
        .flat_map(|l| background.iter().map(move |&b| (l, b)))
        .collect();
    let mut out = Vec::new();
    for &streams in &plan.streams {
        for &transport in &plan.transports {
            let mut runs: Vec<Vec<(ServeRun, [f64; 3])>> =
                cases.iter().map(|_| Vec::new()).collect();
            for rep in 0..plan.repeats.max(1) {
                for k in 0..cases.len() {
                    let c = (k + rep) % cases.len();
                    let (l, bg) = cases[c];
                    let before = load_averages();
                    let spinners: Vec<Spinner> = (0..bg).map(|_| Spinner::start()).collect();
                    let run = serve_run(&servers[l], transport, plan, streams).await;
                    drop(spinners);
                    runs[c].push((run?, before));
                }
            }
            let at = Point {
                imgsz,
                streams,
                transport,
            };
            for (&(l, bg), rs) in cases.iter().zip(&runs) {
                out.extend(headroom_figures(plan, &at, &layouts[l], bg, rs));
            }
        }
    }
    for s in servers {
        s.shutdown().await;
    }
    Ok(out)
}

/// The figures of one layout and background count.
fn headroom_figures(
    plan: &ServePlan,
    at: &Point,
    layout: &Layout,
    background: usize,
    rs: &[(ServeRun, [f64; 3])],
) -> Vec<Measurement> {
    let of = |f: &dyn Fn(&ServeRun) -> f64| rs.iter().map(|(r, _)| f(r)).collect::<Vec<f64>>();
    let p99 = of(&|r| percentile(&r.latencies_ms, 0.99));
    let dropped: usize = rs.iter().map(|(r, _)| r.dropped).sum();
    let refused: usize = rs.iter().map(|(r, _)| r.refused).sum();
    let worst_p99 = p99.iter().copied().fold(f64::NAN, f64::max);
    let p = params(json!({
        "imgsz": at.imgsz, "streams": at.streams, "phase": plan.phase.name(),
        "fps_per_stream": plan.fps, "seconds": plan.seconds, "transport": at.transport.name(),
        "model": if layout.int8 { "pretrained yolov9t int8" } else { "pretrained yolov9t fp32" },
        "input_hw": layout.input(at.imgsz, plan.frame_size), "instances": layout.instances,
        "intra_threads": layout.threads, "max_batch": layout.max_batch,
        "background_cpu_threads": background, "dropped_late": dropped, "refused": refused,
        "frames_offered": rs.len() * (plan.fps * plan.seconds).round() as usize * at.streams,
        "frames_answered": rs.iter().map(|(r, _)| r.latencies_ms.len()).sum::<usize>(),
        "worst_p99_ms": worst_p99, "p99_bound_ms": HEADROOM_P99_MS,
        "target_met": worst_p99 < HEADROOM_P99_MS && dropped == 0 && refused == 0,
        "load_avg_before": rs.iter().map(|(_, l)| l.to_vec()).collect::<Vec<_>>(),
        "load_avg_1m_after": of(&|r| r.load_1m),
    }));
    let base = format!(
        "serve/{}/{}/s{}/{}/bg{background}",
        at.imgsz,
        at.transport.name(),
        at.streams,
        layout.name()
    );
    let max = of(&|r| r.latencies_ms.last().copied().unwrap_or(f64::NAN));
    let rows = [
        ("fps", "frames/s", of(&|r| r.fps)),
        ("p50", "ms", of(&|r| percentile(&r.latencies_ms, 0.50))),
        ("p99", "ms", p99),
        ("max", "ms", max),
    ];
    named_figures(&base, &p, rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan() -> ServePlan {
        ServePlan {
            transports: vec![Transport::Grpc],
            streams: vec![2],
            phase: Phase::Staggered,
            max_wait_ms: None,
            fps: 25.0,
            seconds: 60.0,
            repeats: 2,
            frame: Bytes::new(),
            frame_size: (640, 480),
            remote: None,
        }
    }

    fn run(p99_ms: f64, dropped: usize) -> (ServeRun, [f64; 3]) {
        // 100 answers: 98 at 10 ms, then the two slowest at p99_ms
        let mut latencies_ms = vec![10.0; 98];
        latencies_ms.extend([p99_ms, p99_ms]);
        let r = ServeRun {
            fps: 50.0,
            latencies_ms,
            refused: 0,
            dropped,
            mean_batch: 1.0,
            load_1m: 1.0,
        };
        (r, [1.0; 3])
    }

    fn target_met(runs: &[(ServeRun, [f64; 3])]) -> bool {
        let at = Point {
            imgsz: 320,
            streams: 2,
            transport: Transport::Grpc,
        };
        let figures = headroom_figures(&plan(), &at, &HEADROOM_LAYOUTS[0], 1, runs);
        assert_eq!(figures.len(), 4);
        assert_eq!(figures[2].name, "serve/320/grpc/s2/2x1t-batch1/bg1/p99");
        figures[0].params["target_met"].as_bool().unwrap()
    }

    #[test]
    fn headroom_is_met_only_when_every_repeat_is_under_a_period_with_nothing_dropped() {
        assert!(target_met(&[run(30.0, 0), run(39.0, 0)]));
        // one repeat over a frame period fails the whole case, however good the median
        assert!(!target_met(&[run(30.0, 0), run(30.0, 0), run(41.0, 0)]));
        // a single frame dropped late fails it too
        assert!(!target_met(&[run(20.0, 0), run(20.0, 1)]));
    }
}
