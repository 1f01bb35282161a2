//! CPU backend throughput of YOLOv9: forward (inference, eval BatchNorm) and forward + backward
//! (training BatchNorm, autodiff), measured per backend and per operation path ([`OpsPath`]:
//! our fused [`crate::ops`] or Burn's plain ones), all alternating inside each repeat, so
//! drifting machine load hits them alike. Medians over repeats.
//!
//! Used by `benches/backends.rs` (JSON to stdout) and reported in `notes/models-readme.md`.

use std::time::Instant;

use burn::prelude::*;
use gazegate_report::bench::median;

use crate::model::{Variant, YoloV9, YoloV9Config};

/// A Burn backend that can run here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// burn-flex, pure-Rust CPU (SIMD + rayon).
    Flex,
    /// burn-ndarray (deprecated in 0.22), CPU; needs the crate feature `ndarray`.
    NdArray,
    /// wgpu (Vulkan; Mesa lavapipe on a CPU-only machine); needs the crate feature `wgpu`.
    Wgpu,
    /// CUDA on the first NVIDIA GPU; needs the crate feature `cuda`.
    Cuda,
}

impl Backend {
    /// The backends compiled into this build.
    pub fn available() -> Vec<Backend> {
        let mut v = vec![Backend::Flex];
        if cfg!(feature = "ndarray") {
            v.push(Backend::NdArray);
        }
        if cfg!(feature = "wgpu") {
            v.push(Backend::Wgpu);
        }
        if cfg!(feature = "cuda") {
            v.push(Backend::Cuda);
        }
        v
    }

    /// Its inference device, or `None` when not compiled in.
    pub fn device(self) -> Option<Device> {
        match self {
            Backend::Flex => Some(Device::flex()),
            // Deprecated in 0.22 in favour of Flex; measured here to show that choice holds.
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Backend::NdArray => Some(Device::ndarray()),
            #[cfg(feature = "wgpu")]
            Backend::Wgpu => Some(Device::wgpu(Default::default())),
            #[cfg(feature = "cuda")]
            Backend::Cuda => Some(Device::cuda(0)),
            #[allow(unreachable_patterns)]
            _ => None,
        }
    }
}

/// Which training operations a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OpsPath {
    /// [`crate::ops`] where it applies (conv + BN + SiLU as one node, fast SiLU).
    Fused,
    /// Burn's own operations only (`crate::ops::set_enabled(false)`).
    Plain,
}

/// What is timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// `model.valid().forward(x)`: eval BatchNorm, no autodiff graph.
    Forward,
    /// Forward on the autodiff device in training mode (batch statistics), `sum` of the raw head
    /// maps as loss, and `backward()`.
    ForwardBackward,
}

/// One case to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Case {
    /// Forward or forward + backward.
    pub mode: Mode,
    /// Square input size.
    pub imgsz: usize,
    /// Batch size.
    pub batch: usize,
}

/// Benchmark settings.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BenchConfig {
    /// Network measured.
    pub variant: Variant,
    /// Backends compared.
    pub backends: Vec<Backend>,
    /// Operation paths compared (each backend runs each path).
    #[serde(default = "default_paths")]
    pub paths: Vec<OpsPath>,
    /// Cases.
    pub cases: Vec<Case>,
    /// Timed repeats per case and backend (the median is reported).
    pub repeats: usize,
    /// Untimed warm-up runs per case and backend.
    pub warmup: usize,
}

impl Default for BenchConfig {
    /// yolov9-t; forward at 320 and 640 with batch 1 and 8; forward + backward at 320 with batch 8
    /// and at 640 with batch 2 (batch 8 at 640 takes tens of seconds per step on 2 cores).
    fn default() -> Self {
        let f = |imgsz, batch| Case {
            mode: Mode::Forward,
            imgsz,
            batch,
        };
        let b = |imgsz, batch| Case {
            mode: Mode::ForwardBackward,
            imgsz,
            batch,
        };
        BenchConfig {
            variant: Variant::T,
            backends: Backend::available(),
            paths: default_paths(),
            cases: vec![
                f(320, 1),
                f(320, 8),
                f(640, 1),
                f(640, 8),
                b(320, 8),
                b(640, 2),
            ],
            repeats: 5,
            warmup: 1,
        }
    }
}

fn default_paths() -> Vec<OpsPath> {
    vec![OpsPath::Fused, OpsPath::Plain]
}

/// Timings of one case on one backend.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Measurement {
    /// Backend.
    pub backend: Backend,
    /// Operation path.
    #[serde(default = "plain_path")]
    pub path: OpsPath,
    /// Case.
    pub case: Case,
    /// Every timed repeat, milliseconds.
    pub times_ms: Vec<f64>,
    /// Median of `times_ms`.
    pub median_ms: f64,
    /// Images per second at the median.
    pub images_per_s: f64,
    /// Process CPU time (user + system, all threads) of every timed repeat, milliseconds, where
    /// the OS reports it (Linux). On a shared machine this is steadier than wall time: waiting
    /// for a core does not count.
    #[serde(default)]
    pub cpu_ms: Vec<f64>,
    /// Median of `cpu_ms` (NaN when not available).
    #[serde(default)]
    pub median_cpu_ms: f64,
}

pub use gazegate_report::bench::process_cpu_ms;

/// The whole run.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BenchReport {
    /// Settings used.
    pub config: BenchConfig,
    /// Worker threads available (rayon's pool size).
    pub threads: usize,
    /// One entry per case and backend.
    pub measurements: Vec<Measurement>,
    /// Per case, the backend and path with the lowest median.
    pub fastest: Vec<(Case, Backend, OpsPath)>,
}

fn plain_path() -> OpsPath {
    OpsPath::Plain
}

/// Per-backend state: the same weights on the inference and the training device.
struct Runner {
    backend: Backend,
    path: OpsPath,
    infer: YoloV9,
    train: YoloV9,
    device: Device,
    train_device: Device,
}

impl Runner {
    /// Wall and CPU milliseconds of one run.
    fn run_once(&self, case: Case) -> (f64, f64) {
        crate::ops::set_enabled(self.path == OpsPath::Fused);
        let cpu0 = process_cpu_ms();
        let start = Instant::now();
        match case.mode {
            Mode::Forward => {
                let x =
                    Tensor::<4>::ones([case.batch, 3, case.imgsz, case.imgsz], &self.device) * 0.5;
                let y = self.infer.forward(x);
                let _ = y.sum().into_data();
            }
            Mode::ForwardBackward => {
                let x =
                    Tensor::<4>::ones([case.batch, 3, case.imgsz, case.imgsz], &self.train_device)
                        * 0.5;
                let maps = self.train.forward_train(x);
                let loss = maps
                    .levels()
                    .into_iter()
                    .map(|m| m.sum())
                    .reduce(|a, b| a + b)
                    .expect("three levels");
                let grads = loss.backward();
                drop(grads);
            }
        }
        let wall = start.elapsed().as_secs_f64() * 1e3;
        let cpu = process_cpu_ms() - cpu0;
        (wall, cpu)
    }
}

/// Run the benchmark; `progress` sees each measurement as it completes (the library never prints).
pub fn run(config: &BenchConfig, mut progress: impl FnMut(&Measurement)) -> BenchReport {
    let net = YoloV9Config::new(config.variant);
    let was_enabled = crate::ops::enabled();
    let runners: Vec<Runner> = config
        .backends
        .iter()
        .flat_map(|&backend| config.paths.iter().map(move |&path| (backend, path)))
        .filter_map(|(backend, path)| {
            let device = backend.device()?;
            let train_device = device.clone().autodiff();
            Some(Runner {
                backend,
                path,
                infer: net.init(&device).valid(),
                train: net.init(&train_device),
                device,
                train_device,
            })
        })
        .collect();
    let mut measurements = Vec::new();
    let mut fastest = Vec::new();
    for &case in &config.cases {
        for runner in &runners {
            for _ in 0..config.warmup {
                runner.run_once(case);
            }
        }
        let mut times = vec![Vec::with_capacity(config.repeats); runners.len()];
        let mut cpu = vec![Vec::with_capacity(config.repeats); runners.len()];
        for _ in 0..config.repeats {
            for ((runner, t), c) in runners.iter().zip(&mut times).zip(&mut cpu) {
                let (wall, cpu_ms) = runner.run_once(case);
                t.push(wall);
                c.push(cpu_ms);
            }
        }
        let mut best: Option<(f64, Backend, OpsPath)> = None;
        for ((runner, times_ms), cpu_ms) in runners.iter().zip(times).zip(cpu) {
            let median_ms = median(&times_ms);
            let median_cpu_ms = median(&cpu_ms);
            let m = Measurement {
                backend: runner.backend,
                path: runner.path,
                case,
                images_per_s: case.batch as f64 / (median_ms / 1e3),
                median_ms,
                times_ms,
                cpu_ms,
                median_cpu_ms,
            };
            progress(&m);
            if best.is_none_or(|(t, _, _)| median_ms < t) {
                best = Some((median_ms, runner.backend, runner.path));
            }
            measurements.push(m);
        }
        if let Some((_, b, p)) = best {
            fastest.push((case, b, p));
        }
    }
    crate::ops::set_enabled(was_enabled);
    BenchReport {
        config: config.clone(),
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        measurements,
        fastest,
    }
}
