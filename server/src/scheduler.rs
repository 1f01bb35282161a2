//! Inference scheduling: a bounded queue in front of the detector, with cross-session batching.
//!
//! Requests (frames of any session, or plain detect calls) go into a bounded queue. Each model
//! instance (Triton's instance group: one detector, one worker thread) takes the first waiting
//! frame, then waits at most `max_wait` for more (up to `max_batch`) and runs them as one batch,
//! the way Triton's dynamic batcher and BentoML's adaptive batching do. Several instances run
//! batches side by side; on a small CPU two single-threaded instances answer more frames than one
//! instance with two intra-op threads (docs/service.md, "Scheduling and limits"). While some
//! instance is idle, a batch takes only its share of the queue, so frames are spread over the
//! instances before they are batched; and only a lone instance waits `max_wait` for company. A full
//! queue is answered at once with [`Error::Overloaded`] (HTTP 503 / gRPC `RESOURCE_EXHAUSTED` with
//! a retry hint) instead of growing without bound. A caller that gave up (timed out, disconnected)
//! is skipped before the batch runs. Shutdown stops admission and drains what is queued.
//!
//! A panic in a frame's decoding, letterboxing or inference is caught per job: that frame is
//! answered [`Error::Panicked`] (HTTP 500 `internal`) and the instance serves on; a panic in the
//! worker's own loop restarts the loop on the same detector. [`Scheduler::instances`] counts the
//! live instances (`/readyz`, gRPC health).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use image::RgbImage;
use serde::{Deserialize, Serialize};
use tokio::sync::oneshot;

use crate::decode::CheckedImage;
use crate::error::{Error, Result};
use crate::gate::Detection;
use crate::metrics::Metrics;
use crate::pacing::StartBy;
use gazegate_infer::{Detect, ModelMeta, PostprocessConfig, Readiness};

/// Scheduler parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SchedulerConfig {
    /// Frames waiting at most; beyond this, requests are rejected. Default 32.
    pub queue_capacity: usize,
    /// Frames per detector run at most. Default 1: on CPU instances a batch costs nearly its
    /// frames' sum and its frames wait for each other (docs/service.md, "Scheduling and limits"); a
    /// GPU, or one instance with many threads, gains from 8.
    pub max_batch: usize,
    /// How long the first frame of a batch waits for company, in milliseconds, when the model
    /// has a single instance (several instances take only what is queued). Default 2.
    pub max_wait_ms: f64,
}

impl Default for SchedulerConfig {
    fn default() -> Self {
        Self {
            queue_capacity: 32,
            max_batch: 1,
            max_wait_ms: 2.0,
        }
    }
}

impl SchedulerConfig {
    /// Check the fields.
    pub fn validate(&self) -> Result<()> {
        // The queue is allocated whole at start: `--queue 100000000000` would ask for terabytes.
        crate::limits::count_in("scheduler.queue_capacity", self.queue_capacity, 1..=100_000)?;
        crate::limits::count_in("scheduler.max_batch", self.max_batch, 1..=256)?;
        if !(self.max_wait_ms.is_finite() && (0.0..=1000.0).contains(&self.max_wait_ms)) {
            return Err(Error::Config {
                name: "scheduler.max_wait_ms",
                message: format!("{}: must be in [0, 1000]", self.max_wait_ms),
            });
        }
        Ok(())
    }
}

/// The image size and its detections.
type Answer = Result<((u32, u32), Vec<Detection>)>;

/// An encoded frame, which the instance that runs it decodes: on its own core, between its
/// inferences, rather than on yet another thread competing for the cores.
struct Job {
    image: CheckedImage,
    reply: oneshot::Sender<Answer>,
    /// A frame that may not start inference after this is answered [`Error::FrameDropped`].
    start_by: Option<StartBy>,
}

/// The queue and its workers, one per model instance.
pub struct Scheduler {
    tx: Sender<Job>,
    capacity: usize,
    closing: Arc<AtomicBool>,
    /// Instances whose worker thread is running.
    live: Arc<AtomicUsize>,
    started: usize,
    workers: std::sync::Mutex<Vec<JoinHandle<()>>>,
    warm: std::sync::Mutex<Vec<oneshot::Receiver<Result<()>>>>,
    meta: ModelMeta,
    remote: Option<Arc<dyn Readiness>>,
}

impl std::fmt::Debug for Scheduler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scheduler")
            .field("capacity", &self.capacity)
            .field("queued", &self.tx.len())
            .field("instances", &self.instances())
            .finish()
    }
}

impl Scheduler {
    /// Start one worker thread per detector in `instances` (copies of one model), all fed
    /// from the same queue. Each first runs its detector `warmup_runs` times on a grey frame
    /// (see [`Scheduler::warmed`]), so that every instance, not just the first free one, has
    /// paid ONNX Runtime's first-run costs before the service reports ready.
    pub fn start(
        instances: Vec<Box<dyn Detect>>,
        post: PostprocessConfig,
        config: &SchedulerConfig,
        warmup_runs: usize,
        metrics: Arc<Metrics>,
    ) -> Result<Self> {
        config.validate()?;
        let (meta, remote) = match instances.first() {
            Some(d) => (d.meta(), d.readiness()),
            None => {
                return Err(Error::Config {
                    name: "detector.instances",
                    message: "no model instance to serve".into(),
                });
            }
        };
        let (tx, rx) = crossbeam_channel::bounded(config.queue_capacity);
        let closing = Arc::new(AtomicBool::new(false));
        let idle = Arc::new(AtomicUsize::new(0));
        let live = Arc::new(AtomicUsize::new(0));
        let solo = instances.len() == 1;
        let started = instances.len();
        let mut workers = Vec::with_capacity(instances.len());
        let mut warm = Vec::with_capacity(instances.len());
        for (i, detector) in instances.into_iter().enumerate() {
            let (warmed, warm_rx) = oneshot::channel();
            warm.push(warm_rx);
            let worker = Worker {
                detector,
                post,
                rx: rx.clone(),
                idle: Arc::clone(&idle),
                solo,
                max_batch: config.max_batch,
                max_wait: Duration::from_secs_f64(config.max_wait_ms / 1e3),
                closing: Arc::clone(&closing),
                metrics: Arc::clone(&metrics),
                _live: Live::count(&live),
            };
            let handle = std::thread::Builder::new()
                .name(format!("gazegate-infer-{i}"))
                .spawn(move || worker.work(warmup_runs, warmed))
                .map_err(|source| Error::Io {
                    what: "starting an inference thread".into(),
                    source,
                });
            match handle {
                Ok(h) => workers.push(h),
                Err(e) => {
                    // Let the workers already started finish rather than leak them.
                    closing.store(true, Ordering::Release);
                    drop(tx);
                    for h in workers {
                        let _ = h.join();
                    }
                    return Err(e);
                }
            }
        }
        Ok(Self {
            tx,
            capacity: config.queue_capacity,
            closing,
            live,
            started,
            workers: std::sync::Mutex::new(workers),
            warm: std::sync::Mutex::new(warm),
            meta,
            remote,
        })
    }

    /// `Ok` unless the detector runs on a remote server that cannot take frames now (why not).
    pub fn remote_ready(&self) -> std::result::Result<(), String> {
        self.remote.as_ref().map_or(Ok(()), |r| r.check())
    }

    /// Wait until every instance has finished its warm-up runs; the first failure is returned.
    /// Later calls return at once.
    pub async fn warmed(&self) -> Result<()> {
        let pending = std::mem::take(&mut *self.warm.lock().unwrap_or_else(|p| p.into_inner()));
        for rx in pending {
            rx.await.map_err(|_| Error::ShuttingDown)??;
        }
        Ok(())
    }

    /// Model instances serving the queue now (0 after shutdown).
    pub fn instances(&self) -> usize {
        self.live.load(Ordering::Acquire)
    }

    /// Model instances started.
    pub fn instances_started(&self) -> usize {
        self.started
    }

    /// The model served.
    pub fn meta(&self) -> &ModelMeta {
        &self.meta
    }

    /// Frames waiting now.
    pub fn queued(&self) -> usize {
        self.tx.len()
    }

    /// Queue one checked frame; the answer arrives on the returned receiver. Fails at once when
    /// the queue is full or the scheduler is shutting down.
    fn submit(
        &self,
        image: CheckedImage,
        start_by: Option<StartBy>,
    ) -> Result<oneshot::Receiver<Answer>> {
        if self.closing.load(Ordering::Acquire) {
            return Err(Error::ShuttingDown);
        }
        if let Some(reason) = start_by.and_then(|s| s.check(Instant::now())) {
            return Err(Error::FrameDropped(reason));
        }
        let (reply, rx) = oneshot::channel();
        match self.tx.try_send(Job {
            image,
            reply,
            start_by,
        }) {
            Ok(()) => Ok(rx),
            Err(TrySendError::Full(_)) => Err(Error::Overloaded {
                capacity: self.capacity,
            }),
            Err(TrySendError::Disconnected(_)) => Err(Error::ShuttingDown),
        }
    }

    /// Queue one checked frame and wait, at most `timeout`, for its size and detections. A body
    /// that does not decode is [`Error::Image`].
    pub async fn detect(&self, image: CheckedImage, timeout: Duration) -> Answer {
        self.detect_by(image, timeout, None).await
    }

    /// [`Scheduler::detect`] for a frame that must start inference by `start_by`: one that
    /// would start later is answered [`Error::FrameDropped`] without a detector run.
    pub async fn detect_by(
        &self,
        image: CheckedImage,
        timeout: Duration,
        start_by: Option<StartBy>,
    ) -> Answer {
        let rx = self.submit(image, start_by)?;
        match tokio::time::timeout(timeout, rx).await {
            Ok(Ok(result)) => result,
            Ok(Err(_)) => Err(Error::ShuttingDown),
            Err(_) => Err(Error::Timeout {
                ms: timeout.as_millis() as u64,
            }),
        }
    }

    /// Stop admitting work, answer everything queued, and stop the workers (blocking).
    pub fn shutdown(&self) {
        self.closing.store(true, Ordering::Release);
        let handles = std::mem::take(&mut *self.workers.lock().unwrap_or_else(|p| p.into_inner()));
        for h in handles {
            let _ = h.join();
        }
    }
}

impl Drop for Scheduler {
    fn drop(&mut self) {
        self.shutdown();
    }
}

struct Worker {
    detector: Box<dyn Detect>,
    /// The service's confidence, NMS and `max_det` settings.
    post: PostprocessConfig,
    rx: Receiver<Job>,
    /// Instances waiting for a first frame.
    idle: Arc<AtomicUsize>,
    /// Whether this is the only instance.
    solo: bool,
    max_batch: usize,
    max_wait: Duration,
    closing: Arc<AtomicBool>,
    metrics: Arc<Metrics>,
    _live: Live,
}

/// One live instance in the count while its worker runs (dropped on return and on unwinding).
struct Live(Arc<AtomicUsize>);

impl Live {
    fn count(live: &Arc<AtomicUsize>) -> Self {
        live.fetch_add(1, Ordering::AcqRel);
        Self(Arc::clone(live))
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Run `f`, turning a panic into [`Error::Panicked`] naming `what` and the panic's message.
fn contain<T>(what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|payload| {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned());
        Err(Error::Panicked(format!(
            "{what} ({})",
            message.unwrap_or_else(|| "no message".into())
        )))
    })
}

impl Worker {
    /// One detector run with the service's post-processing.
    fn run(&mut self, images: &[RgbImage]) -> Result<Vec<Vec<Detection>>> {
        self.detector
            .detect(images, &self.post)
            .map_err(Error::from_detector)
    }

    fn work(mut self, warmup_runs: usize, warmed: oneshot::Sender<Result<()>>) {
        let (w, h) = self.detector.meta().input_size;
        let grey = vec![RgbImage::from_pixel(
            w.max(32),
            h.max(32),
            image::Rgb([114, 114, 114]),
        )];
        let warm = (0..warmup_runs)
            .try_for_each(|_| contain("warm-up inference", || self.run(&grey)).map(drop));
        let _ = warmed.send(warm);
        // Jobs contain their own panics; one anywhere else in the loop restarts it on the same
        // detector rather than losing the instance.
        while catch_unwind(AssertUnwindSafe(|| self.serve())).is_err() {
            self.metrics.instance_restarts.inc();
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Take batches from the queue until shutdown.
    fn serve(&mut self) {
        let poll = Duration::from_millis(20);
        loop {
            self.idle.fetch_add(1, Ordering::AcqRel);
            let received = self.rx.recv_timeout(poll);
            let others_idle = self.idle.fetch_sub(1, Ordering::AcqRel) - 1;
            let first = match received {
                Ok(job) => job,
                Err(RecvTimeoutError::Timeout) => {
                    if self.closing.load(Ordering::Acquire) && self.rx.is_empty() {
                        return;
                    }
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => return,
            };
            // While other instances are idle, a batch takes only its share of what is queued: they
            // run the rest side by side. Only a lone instance waits for company; with several, an
            // instance that waited would leave its core idle while frames queue for it
            // (docs/service.md, "Scheduling and limits"), so batches form from frames already
            // queued.
            let limit = if others_idle == 0 {
                self.max_batch
            } else {
                self.max_batch
                    .min((1 + self.rx.len()).div_ceil(1 + others_idle))
            };
            let wait = if self.solo {
                self.max_wait
            } else {
                Duration::ZERO
            };
            let mut batch = vec![first];
            let deadline = Instant::now() + wait;
            while batch.len() < limit {
                // Take what is already queued without waiting, then wait for the rest.
                match self.rx.try_recv() {
                    Ok(job) => {
                        batch.push(job);
                        continue;
                    }
                    Err(_) if wait.is_zero() => break,
                    Err(_) => {}
                }
                match self.rx.recv_deadline(deadline) {
                    Ok(job) => batch.push(job),
                    Err(_) => break,
                }
            }
            self.metrics.queue_depth.set(self.rx.len() as i64);
            self.run_batch(batch);
        }
    }

    fn run_batch(&mut self, batch: Vec<Job>) {
        // Callers that stopped waiting are not worth a detector run, nor frames too old by now;
        // bodies that do not decode are answered at once.
        let (mut images, mut replies) = (
            Vec::with_capacity(batch.len()),
            Vec::with_capacity(batch.len()),
        );
        let now = Instant::now();
        for job in batch.into_iter().filter(|j| !j.reply.is_closed()) {
            if let Some(reason) = job.start_by.and_then(|s| s.check(now)) {
                let _ = job.reply.send(Err(Error::FrameDropped(reason)));
                continue;
            }
            match contain("decoding", || job.image.decode()) {
                Ok(image) => {
                    images.push(image);
                    replies.push(job.reply);
                }
                Err(e) => {
                    self.count_panic(&e);
                    let _ = job.reply.send(Err(e));
                }
            }
        }
        if images.is_empty() {
            return;
        }
        self.metrics.batch_size.observe(images.len() as f64);
        let t0 = Instant::now();
        let result = contain("inference", || self.run(&images));
        self.metrics
            .inference_seconds
            .observe(t0.elapsed().as_secs_f64());
        self.count_panic_of(&result);
        if matches!(result, Err(Error::Panicked(_))) && images.len() > 1 {
            // Find the frame that panicked: alone, the others are answered as usual.
            for (image, reply) in images.into_iter().zip(replies) {
                let alone = contain("inference", || self.run(std::slice::from_ref(&image)));
                self.count_panic_of(&alone);
                answer(vec![reply], &[image], alone);
            }
            return;
        }
        answer(replies, &images, result);
    }

    fn count_panic(&self, e: &Error) {
        if matches!(e, Error::Panicked(_)) {
            self.metrics.panics.inc();
        }
    }

    fn count_panic_of<T>(&self, r: &Result<T>) {
        if let Err(e) = r {
            self.count_panic(e);
        }
    }
}

/// Send each frame of a batch its detections, or every frame the batch's error.
fn answer(
    replies: Vec<oneshot::Sender<Answer>>,
    images: &[RgbImage],
    result: Result<Vec<Vec<Detection>>>,
) {
    let e = match result {
        Ok(per_image) if per_image.len() == replies.len() => {
            for ((reply, dets), image) in replies.into_iter().zip(per_image).zip(images) {
                let _ = reply.send(Ok((image.dimensions(), dets)));
            }
            return;
        }
        Ok(per_image) => Error::Detector(format!(
            "{} results for a batch of {}",
            per_image.len(),
            replies.len()
        )),
        Err(e) => e,
    };
    for reply in replies {
        let copy = e
            .detector_copy()
            .unwrap_or_else(|| Error::Detector(e.to_string()));
        let _ = reply.send(Err(copy));
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::sync::Mutex;

    use super::*;
    use crate::gate::XyxyPx;

    /// A detector double: one box per image whose class is the image's red value at (0, 0),
    /// recording the batch sizes it saw and how many of its clones ran at once, optionally slow.
    /// A batch holding a frame of red [`MARKED`] panics, the way a bug in letterboxing would.
    #[derive(Clone)]
    pub(crate) struct FakeDetector {
        pub batches: Arc<Mutex<Vec<usize>>>,
        pub delay: Duration,
        running: Arc<AtomicUsize>,
        peak: Arc<AtomicUsize>,
    }

    impl FakeDetector {
        pub(crate) fn new(delay: Duration) -> (Self, Arc<Mutex<Vec<usize>>>) {
            let batches = Arc::new(Mutex::new(vec![]));
            let zero = || Arc::new(AtomicUsize::new(0));
            (
                Self {
                    batches: Arc::clone(&batches),
                    delay,
                    running: zero(),
                    peak: zero(),
                },
                batches,
            )
        }
    }

    impl Detect for FakeDetector {
        fn meta(&self) -> ModelMeta {
            ModelMeta::square_named("fake", 64, ["box-grasped", "box-not-grasped"])
        }

        fn head(
            &mut self,
            _: &[f32],
            _: usize,
        ) -> std::result::Result<(Vec<f32>, gazegate_infer::HeadShape), gazegate_infer::Error>
        {
            unreachable!("the double answers whole frames (detect)")
        }

        fn detect(
            &mut self,
            images: &[RgbImage],
            _: &PostprocessConfig,
        ) -> std::result::Result<Vec<Vec<Detection>>, gazegate_infer::Error> {
            self.batches.lock().unwrap().push(images.len());
            if images.iter().any(|im| im.get_pixel(0, 0)[0] == MARKED) {
                panic!("marked frame");
            }
            let now = self.running.fetch_add(1, Ordering::SeqCst) + 1;
            self.peak.fetch_max(now, Ordering::SeqCst);
            std::thread::sleep(self.delay);
            self.running.fetch_sub(1, Ordering::SeqCst);
            Ok(images
                .iter()
                .map(|im| {
                    let class = usize::from(im.get_pixel(0, 0)[0]);
                    if class > 1 {
                        return vec![];
                    }
                    let (w, h) = (im.width() as f32, im.height() as f32);
                    vec![Detection {
                        bbox: XyxyPx {
                            x1: 0.0,
                            y1: 0.0,
                            x2: w / 2.0,
                            y2: h,
                        },
                        score: 0.9,
                        class,
                    }]
                })
                .collect())
        }
    }

    /// The service's default post-processing.
    pub(crate) fn post() -> PostprocessConfig {
        crate::DetectorSettings::default().postprocess()
    }

    /// The red value of a frame [`FakeDetector`] panics on.
    pub(crate) const MARKED: u8 = 255;

    /// An 8x8 PNG whose red value is `class`.
    pub(crate) fn image(class: u8) -> CheckedImage {
        let mut png = Vec::new();
        RgbImage::from_pixel(8, 8, image::Rgb([class, 0, 0]))
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        CheckedImage::new(png.into(), 64).unwrap()
    }

    fn rt() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap()
    }

    #[test]
    fn frames_from_concurrent_callers_share_a_batch() {
        let (det, batches) = FakeDetector::new(Duration::from_millis(30));
        let cfg = SchedulerConfig {
            queue_capacity: 16,
            max_batch: 4,
            max_wait_ms: 20.0,
        };
        let s = Arc::new(
            Scheduler::start(
                vec![Box::new(det)],
                post(),
                &cfg,
                0,
                Arc::new(Metrics::new()),
            )
            .unwrap(),
        );
        let rt = rt();
        let results = rt.block_on(async {
            let calls = (0..8).map(|i| {
                let s = Arc::clone(&s);
                tokio::spawn(
                    async move { s.detect(image((i % 2) as u8), Duration::from_secs(5)).await },
                )
            });
            futures_util::future::join_all(calls).await
        });
        for (i, r) in results.into_iter().enumerate() {
            let ((w, h), dets) = r.unwrap().unwrap();
            assert_eq!(
                (w, h, dets[0].class),
                (8, 8, i % 2),
                "each caller gets its own answer"
            );
        }
        let b = batches.lock().unwrap().clone();
        assert_eq!(b.iter().sum::<usize>(), 8);
        assert!(b.iter().all(|&n| n <= 4), "max_batch respected: {b:?}");
        assert!(
            b.iter().any(|&n| n > 1),
            "some frames were batched together: {b:?}"
        );
    }

    #[test]
    fn instances_run_batches_side_by_side_and_all_drain() {
        let (det, batches) = FakeDetector::new(Duration::from_millis(50));
        // A long batch wait: one instance alone would gather all six frames into one batch.
        let cfg = SchedulerConfig {
            queue_capacity: 16,
            max_batch: 8,
            max_wait_ms: 20.0,
        };
        let s = Scheduler::start(
            vec![Box::new(det.clone()), Box::new(det.clone())],
            post(),
            &cfg,
            2,
            Arc::new(Metrics::new()),
        )
        .unwrap();
        assert_eq!(s.instances(), 2);
        rt().block_on(s.warmed()).unwrap();
        assert_eq!(
            batches.lock().unwrap().clone(),
            vec![1; 4],
            "each instance ran its own two warm-up frames"
        );
        batches.lock().unwrap().clear();
        det.peak.store(0, Ordering::SeqCst);
        let held: Vec<_> = (0..6)
            .map(|i| s.submit(image((i % 2) as u8), None).unwrap())
            .collect();
        s.shutdown();
        assert_eq!(s.instances(), 0);
        for (i, rx) in held.into_iter().enumerate() {
            assert_eq!(
                rx.blocking_recv().unwrap().unwrap().1[0].class,
                i % 2,
                "every accepted frame answered, its own answer"
            );
        }
        assert_eq!(batches.lock().unwrap().iter().sum::<usize>(), 6);
        // With the other instance idle, the first batch neither waits nor takes everything.
        assert_eq!(
            det.peak.load(Ordering::SeqCst),
            2,
            "both instances ran at once: {:?}",
            batches.lock().unwrap()
        );
        let none = Scheduler::start(vec![], post(), &cfg, 0, Arc::new(Metrics::new()))
            .unwrap_err()
            .to_string();
        assert!(none.contains("instances"), "{none}");
    }

    #[test]
    fn a_full_queue_is_rejected_not_grown() {
        let (det, _) = FakeDetector::new(Duration::from_millis(200));
        let cfg = SchedulerConfig {
            queue_capacity: 2,
            max_batch: 1,
            max_wait_ms: 0.0,
        };
        let s = Scheduler::start(
            vec![Box::new(det)],
            post(),
            &cfg,
            0,
            Arc::new(Metrics::new()),
        )
        .unwrap();
        let mut held = vec![];
        let mut rejected = 0;
        for _ in 0..10 {
            match s.submit(image(0), None) {
                Ok(rx) => held.push(rx),
                Err(Error::Overloaded { capacity }) => {
                    assert_eq!(capacity, 2);
                    rejected += 1;
                }
                Err(e) => panic!("{e}"),
            }
        }
        // One job may already be on the worker, plus two queued.
        assert!(rejected >= 7, "rejected {rejected}");
        s.shutdown();
        for rx in held {
            assert!(
                rx.blocking_recv().unwrap().is_ok(),
                "shutdown drained every accepted frame"
            );
        }
        assert!(matches!(s.submit(image(0), None), Err(Error::ShuttingDown)));
    }

    /// One fake instance taking `delay` a batch, the default queue; its batch sizes.
    fn solo(delay: Duration) -> (Scheduler, Arc<Mutex<Vec<usize>>>) {
        let (det, batches) = FakeDetector::new(delay);
        let s = Scheduler::start(
            vec![Box::new(det)],
            post(),
            &SchedulerConfig::default(),
            0,
            Arc::new(Metrics::new()),
        )
        .unwrap();
        (s, batches)
    }

    #[test]
    fn a_caller_that_waits_too_long_gets_a_timeout() {
        let (s, _) = solo(Duration::from_millis(300));
        let r = rt().block_on(s.detect(image(0), Duration::from_millis(20)));
        assert!(matches!(r, Err(Error::Timeout { ms: 20 })), "{r:?}");
    }

    #[test]
    fn a_frame_that_would_start_too_late_is_dropped_without_a_run() {
        let (s, batches) = solo(Duration::from_millis(150));
        let max_age = Duration::from_millis(50);
        let start_by = |age: Duration| StartBy {
            by: Instant::now() + max_age - age,
            max_age,
        };
        let rt = rt();
        let (first, queued) = rt.block_on(async {
            let first = s.detect_by(
                image(0),
                Duration::from_secs(5),
                Some(start_by(Duration::ZERO)),
            );
            // Queued behind a 150 ms run with 50 ms to go: too old by the time an instance is free.
            let queued = async {
                tokio::time::sleep(Duration::from_millis(10)).await;
                s.detect_by(
                    image(1),
                    Duration::from_secs(5),
                    Some(start_by(Duration::ZERO)),
                )
                .await
            };
            tokio::join!(first, queued)
        });
        assert!(first.is_ok(), "{first:?}");
        match queued {
            Err(Error::FrameDropped(crate::pacing::DropReason::TooOld { age_ms, max_ms })) => {
                assert!(age_ms > 100.0 && max_ms == 50.0, "{age_ms} ms")
            }
            other => panic!("{other:?}"),
        }
        let stale = rt.block_on(s.detect_by(
            image(0),
            Duration::from_secs(5),
            Some(start_by(Duration::from_millis(80))),
        ));
        assert!(
            matches!(stale, Err(Error::FrameDropped(_))),
            "too old on arrival: {stale:?}"
        );
        assert_eq!(
            batches.lock().unwrap().iter().sum::<usize>(),
            1,
            "only the first frame ran"
        );
    }

    #[test]
    fn a_panicking_frame_gets_internal_and_the_instance_serves_on() {
        let (det, batches) = FakeDetector::new(Duration::from_millis(5));
        // A long batch wait, so the marked frame also shares batches with good ones.
        let cfg = SchedulerConfig {
            queue_capacity: 16,
            max_batch: 4,
            max_wait_ms: 30.0,
        };
        let metrics = Arc::new(Metrics::new());
        let s = Arc::new(
            Scheduler::start(vec![Box::new(det)], post(), &cfg, 0, Arc::clone(&metrics)).unwrap(),
        );
        let rt = rt();
        for round in 0..3 {
            let results = rt.block_on(async {
                let calls = [0, MARKED, 1].map(|red| {
                    let s = Arc::clone(&s);
                    tokio::spawn(async move { s.detect(image(red), Duration::from_secs(5)).await })
                });
                futures_util::future::join_all(calls).await
            });
            let r: Vec<_> = results.into_iter().map(|r| r.unwrap()).collect();
            assert!(
                matches!(&r[1], Err(Error::Panicked(m)) if m.contains("inference") && m.contains("marked frame")),
                "round {round}: {:?}",
                r[1]
            );
            assert_eq!(
                r[0].as_ref().unwrap().1[0].class,
                0,
                "round {round}: a good frame in the same batch is answered"
            );
            assert_eq!(r[2].as_ref().unwrap().1[0].class, 1, "round {round}");
            assert_eq!(s.instances(), 1, "round {round}: the instance lives");
        }
        assert!(
            batches.lock().unwrap().iter().any(|&n| n > 1),
            "the marked frame shared a batch: {:?}",
            batches.lock().unwrap()
        );
        assert!(metrics.panics.get() >= 3, "{}", metrics.panics.get());
        assert_eq!(
            metrics.instance_restarts.get(),
            0,
            "contained per job, not by restarting the loop"
        );
        s.shutdown();
        assert_eq!(s.instances(), 0);
    }

    #[test]
    fn bad_scheduler_configs_name_the_field() {
        for (cfg, name) in [
            (
                SchedulerConfig {
                    queue_capacity: 0,
                    ..Default::default()
                },
                "queue_capacity",
            ),
            (
                SchedulerConfig {
                    max_batch: 0,
                    ..Default::default()
                },
                "max_batch",
            ),
            (
                SchedulerConfig {
                    max_wait_ms: -1.0,
                    ..Default::default()
                },
                "max_wait_ms",
            ),
        ] {
            assert!(cfg.validate().unwrap_err().to_string().contains(name));
        }
    }
}
