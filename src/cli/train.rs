//! `gazegate train`: fine-tune or train YOLOv9 from scratch with the Ultralytics recipe, into a
//! run folder `runs/train/<name>` (args.json, results.csv/json/png, weights/last|best).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use burn::prelude::Device;
use clap::{Args, ValueEnum};
use gazegate_dataset::Cache;
use gazegate_models::Variant;
use gazegate_train::optim::OptimizerChoice;
use gazegate_train::schedule::Decay;
use gazegate_train::{
    BatchProgress, EpochRow, Outcome, Progress, Start, Summary, TrainConfig, Trainer, next_run_dir,
};
use indicatif::{ProgressBar, ProgressStyle};

/// Where to train.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    /// Burn's Flex CPU backend (SIMD + rayon).
    Cpu,
    /// A GPU through wgpu (needs the `wgpu` build feature).
    Wgpu,
    /// The first NVIDIA GPU through CUDA (needs the `cuda` build feature).
    Cuda,
}

/// Optimizer flag values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OptimizerArg {
    /// Ultralytics' rule: AdamW (lr from nc) for short runs, SGD beyond 10 000 iterations.
    Auto,
    /// SGD, Nesterov momentum.
    Sgd,
    /// AdamW.
    Adamw,
}

/// Arguments of `gazegate train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The dataset's data.yaml or its folder (not with --resume).
    #[arg(required_unless_present_any = ["resume", "data_flag"])]
    pub data: Option<PathBuf>,
    /// The same as DATA, as `eval --data` takes it.
    #[arg(long = "data", value_name = "DATA", conflicts_with = "data")]
    pub data_flag: Option<PathBuf>,
    /// Start from this checkpoint (safetensors or PyTorch .pt, or the name of one the binary
    /// carries; a different class count re-initialises the class branch). Without it:
    /// fine-tuning the recommended embedded checkpoint (`gazegate model info` lists them).
    #[arg(long, conflicts_with = "from_scratch")]
    pub weights: Option<PathBuf>,
    /// Train from random weights instead of fine-tuning a checkpoint.
    #[arg(long)]
    pub from_scratch: bool,
    /// Variant when training from scratch (t, s, m or c).
    #[arg(long, requires = "from_scratch")]
    pub variant: Option<Variant>,
    /// Expected class count; an error if the dataset disagrees.
    #[arg(long)]
    pub nc: Option<usize>,
    /// Epochs.
    #[arg(long, default_value_t = 100)]
    pub epochs: usize,
    /// Images per batch.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Square input size, a multiple of 32.
    #[arg(long, default_value_t = 640)]
    pub imgsz: u32,
    /// Optimizer.
    #[arg(long, value_enum, default_value = "auto")]
    pub optimizer: OptimizerArg,
    /// Initial learning rate (SGD/AdamW; `auto` picks its own).
    #[arg(long, default_value_t = 0.01)]
    pub lr0: f64,
    /// Final learning rate as a fraction of lr0.
    #[arg(long, default_value_t = 0.01)]
    pub lrf: f64,
    /// SGD momentum / AdamW beta1.
    #[arg(long, default_value_t = 0.937)]
    pub momentum: f64,
    /// Weight decay of the conv weights (scaled by batch·accumulate/nbs).
    #[arg(long, default_value_t = 5e-4)]
    pub weight_decay: f64,
    /// Warmup epochs (at least 100 iterations); 0 disables warmup.
    #[arg(long, default_value_t = 3.0)]
    pub warmup_epochs: f64,
    /// Momentum at the start of warmup.
    #[arg(long, default_value_t = 0.8)]
    pub warmup_momentum: f64,
    /// Bias learning rate at the start of warmup.
    #[arg(long, default_value_t = 0.1)]
    pub warmup_bias_lr: f64,
    /// Cosine instead of linear learning-rate decay.
    #[arg(long)]
    pub cos_lr: bool,
    /// Nominal batch size (gradients are accumulated up to it).
    #[arg(long, default_value_t = 64)]
    pub nbs: usize,
    /// Turn mosaic off for the last N epochs.
    #[arg(long, default_value_t = 10)]
    pub close_mosaic: usize,
    /// Mosaic probability.
    #[arg(long, default_value_t = 1.0)]
    pub mosaic: f32,
    /// Random scale range +- (fraction; Ultralytics `scale`). 0 with --mosaic 0 and --fliplr 0
    /// shows the network each image exactly as validation does (for deliberate overfitting).
    #[arg(long, default_value_t = 0.5)]
    pub scale: f32,
    /// Random translation +- (fraction of the image size; Ultralytics `translate`).
    #[arg(long, default_value_t = 0.1)]
    pub translate: f32,
    /// Left-right flip probability (Ultralytics `fliplr`).
    #[arg(long, default_value_t = 0.5)]
    pub fliplr: f32,
    /// Hue gain +- (fraction; Ultralytics `hsv_h`): each image's hue is scaled by a factor in
    /// [1 - h, 1 + h]. Larger values teach colours the training images never show.
    #[arg(long, default_value_t = 0.015)]
    pub hsv_h: f32,
    /// Saturation gain +- (fraction; Ultralytics `hsv_s`).
    #[arg(long, default_value_t = 0.7)]
    pub hsv_s: f32,
    /// Value (brightness) gain +- (fraction; Ultralytics `hsv_v`).
    #[arg(long, default_value_t = 0.4)]
    pub hsv_v: f32,
    /// Probability of training on an image turned grey (colours the training set never shows
    /// then matter less).
    #[arg(long, default_value_t = 0.0)]
    pub grayscale: f32,
    /// Freeze the first N layers.
    #[arg(long, default_value_t = 0)]
    pub freeze: usize,
    /// Stop after this many epochs without a better fitness.
    #[arg(long, default_value_t = 100)]
    pub patience: usize,
    /// Seed of weights, shuffling and augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Loader worker threads (default: available cores, at most 8).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Keep decoded images in RAM.
    #[arg(long)]
    pub cache: bool,
    /// Parent folder of run folders.
    #[arg(long, default_value = "runs/train")]
    pub project: PathBuf,
    /// Run name (exp, exp2, … when taken).
    #[arg(long, default_value = "exp")]
    pub name: String,
    /// Continue the run in this folder from weights/last.
    #[arg(long, conflicts_with_all = ["data", "data_flag", "weights", "from_scratch"])]
    pub resume: Option<PathBuf>,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: DeviceArg,
    /// Print the final summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Off a terminal (a log, CI, `nohup`), print a progress line within an epoch at most this
    /// often, seconds (0: every batch); each epoch's start and result are always printed. On a
    /// terminal a progress bar shows every batch.
    #[arg(long, default_value_t = 30.0)]
    pub log_every_s: f64,
    /// At the end, print where the time went: loader wait, forward, assignment + loss,
    /// backward, optimizer, EMA and validation (the trainer's own spans).
    #[arg(long)]
    pub profile: bool,
}

fn device(arg: DeviceArg) -> anyhow::Result<Device> {
    match arg {
        DeviceArg::Cpu => Ok(gazegate_models::default_device()),
        #[cfg(feature = "wgpu")]
        DeviceArg::Wgpu => Ok(Device::wgpu(Default::default())),
        #[cfg(not(feature = "wgpu"))]
        DeviceArg::Wgpu => anyhow::bail!(
            "--device wgpu: this gazegate was built without the `wgpu` feature (cargo build --features wgpu)"
        ),
        #[cfg(feature = "cuda")]
        DeviceArg::Cuda => Ok(Device::cuda(0)),
        #[cfg(not(feature = "cuda"))]
        DeviceArg::Cuda => anyhow::bail!(
            "--device cuda: this gazegate was built without the `cuda` feature (cargo build --features cuda)"
        ),
    }
}

/// Where the run starts, and the line that says so: `--from-scratch`, `--weights`, or by
/// default the recommended embedded checkpoint.
fn start(args: &TrainArgs) -> anyhow::Result<(Start, String)> {
    if args.from_scratch {
        let variant = args.variant.unwrap_or(Variant::T);
        let line = format!("start: from scratch (random weights, {variant})");
        return Ok((Start::Scratch(variant), line));
    }
    let (named, default) = match &args.weights {
        Some(w) => (w.clone(), false),
        None => (PathBuf::from(super::pretrained::RECOMMENDED), true),
    };
    let path = super::pretrained::resolve(&named)?;
    let line = match (default, path == named) {
        (true, _) => format!(
            "start: fine-tuning {} (the recommended checkpoint this gazegate carries; --weights to choose another, --from-scratch for random weights)",
            super::pretrained::RECOMMENDED
        ),
        (false, true) => format!("start: fine-tuning {}", named.display()),
        (false, false) => format!(
            "start: fine-tuning {} (carried by this gazegate)",
            named.display()
        ),
    };
    Ok((Start::Weights(path), line))
}

fn config(args: &TrainArgs, data: PathBuf, start: Start) -> TrainConfig {
    let mut c = TrainConfig::new(data);
    c.start = start;
    c.nc = args.nc;
    c.epochs = args.epochs;
    c.batch = args.batch;
    c.imgsz = args.imgsz;
    c.optimizer = match args.optimizer {
        OptimizerArg::Auto => OptimizerChoice::Auto,
        OptimizerArg::Sgd => OptimizerChoice::Sgd,
        OptimizerArg::Adamw => OptimizerChoice::AdamW,
    };
    c.schedule.lr0 = args.lr0;
    c.schedule.lrf = args.lrf;
    c.schedule.momentum = args.momentum;
    c.schedule.warmup_epochs = args.warmup_epochs;
    c.schedule.warmup_momentum = args.warmup_momentum;
    c.schedule.warmup_bias_lr = args.warmup_bias_lr;
    c.schedule.decay = if args.cos_lr {
        Decay::Cosine
    } else {
        Decay::Linear
    };
    c.schedule.nominal_batch = args.nbs.max(1);
    c.weight_decay = args.weight_decay;
    c.close_mosaic = args.close_mosaic;
    c.augment.mosaic = args.mosaic;
    c.augment.scale = args.scale;
    c.augment.translate = args.translate;
    c.augment.fliplr = args.fliplr;
    c.augment.hsv_h = args.hsv_h;
    c.augment.hsv_s = args.hsv_s;
    c.augment.hsv_v = args.hsv_v;
    c.augment.grayscale = args.grayscale;
    c.freeze = args.freeze;
    c.patience = args.patience;
    c.seed = args.seed;
    if let Some(w) = args.workers {
        c.workers = w.max(1);
    }
    c.cache = if args.cache { Cache::Ram } else { Cache::None };
    c
}

/// Renders training progress: an indicatif bar on a terminal; otherwise plain lines, one per
/// epoch plus one every `every` within it (as Ultralytics does off a terminal), so a log holds
/// a few lines per epoch rather than one per batch.
pub(crate) struct Console {
    bar: Option<ProgressBar>,
    tty: bool,
    every: std::time::Duration,
    last_line: std::time::Instant,
}

impl Console {
    /// A console that writes a plain line every `log_every_s` off a terminal.
    pub(crate) fn new(log_every_s: f64) -> Self {
        Self {
            bar: None,
            tty: std::io::stderr().is_terminal() && std::io::stdout().is_terminal(),
            every: std::time::Duration::from_secs_f64(log_every_s),
            last_line: std::time::Instant::now(),
        }
    }

    fn line(&self, text: &str) {
        match &self.bar {
            Some(bar) => bar.println(text),
            None => println!("{text}"),
        }
    }
}

fn loss_text(p: &BatchProgress) -> String {
    format!(
        "box {:.4} cls {:.4} dfl {:.4} | {:>3} inst | {:.2} img/s | ETA {:.0}s",
        p.mean.box_loss, p.mean.cls_loss, p.mean.dfl_loss, p.instances, p.images_per_s, p.eta_s
    )
}

impl Progress for Console {
    fn message(&mut self, text: &str) {
        self.line(text);
    }

    fn epoch_start(&mut self, epoch: usize, epochs: usize, batches: usize, first_batch: usize) {
        if self.tty {
            let bar = ProgressBar::new(batches as u64).with_style(
                ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg}")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            bar.set_prefix(format!("epoch {}/{epochs}", epoch + 1));
            bar.set_position(first_batch as u64);
            self.bar = Some(bar);
        } else {
            println!(
                "epoch {}/{epochs}: {batches} batches{}",
                epoch + 1,
                if first_batch > 0 {
                    format!(", resuming at batch {first_batch}")
                } else {
                    String::new()
                }
            );
            self.last_line = std::time::Instant::now();
        }
    }

    fn batch(&mut self, p: &BatchProgress) {
        match &self.bar {
            Some(bar) => {
                bar.set_position((p.batch + 1) as u64);
                bar.set_message(loss_text(p));
            }
            None if self.last_line.elapsed() >= self.every => {
                println!(
                    "  epoch {}/{} batch {}/{} {} | loss {:.6}",
                    p.epoch + 1,
                    p.epochs,
                    p.batch + 1,
                    p.batches,
                    loss_text(p),
                    p.total
                );
                self.last_line = std::time::Instant::now();
            }
            None => {}
        }
    }

    fn validating(&mut self, _epoch: usize) {
        if let Some(bar) = &self.bar {
            bar.set_message("validating");
        }
    }

    fn epoch_end(&mut self, r: &EpochRow) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
        let m = &r.metrics;
        println!(
            "epoch {} done: train box {:.4} cls {:.4} dfl {:.4} | val P {:.3} R {:.3} mAP50 {:.3} mAP50-95 {:.3} ({} images, {} instances) | {:.0}s",
            r.epoch,
            r.train.box_loss,
            r.train.cls_loss,
            r.train.dfl_loss,
            m.precision,
            m.recall,
            m.map50,
            m.map50_95,
            m.images,
            m.instances,
            r.time
        );
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

/// Run `gazegate train`.
pub fn run(args: TrainArgs) -> anyhow::Result<ExitCode> {
    let dev = device(args.device)?;
    anyhow::ensure!(
        args.log_every_s.is_finite() && (0.0..=86_400.0).contains(&args.log_every_s),
        "--log-every-s {}: give seconds in [0, 86400]",
        args.log_every_s
    );
    let mut console = Console::new(args.log_every_s);
    let mut trainer = match &args.resume {
        Some(dir) => Trainer::resume(dir.clone(), dev, &mut console)?,
        None => {
            let data = args
                .data
                .clone()
                .or(args.data_flag.clone())
                .expect("clap requires data without --resume");
            let (start, line) = start(&args)?;
            console.line(&line);
            let config = config(&args, data, start);
            config.check()?;
            let dir = next_run_dir(&args.project, &args.name);
            // Named once it exists: a bad data file fails first, and no folder is made.
            let trainer = Trainer::new(config, dir.clone(), dev, &mut console)?;
            console.line(&format!("run folder {}", dir.display()));
            trainer
        }
    };
    let summary = run_trainer(&mut trainer, &mut console)?;
    if summary.outcome != Outcome::Interrupted && summary.best.is_some() {
        report_best(&trainer)?;
    }
    if args.profile {
        print!("{}", trainer.step_times().table());
        // Benchmarks read the thread counts back (scripts/vs/compare.py): Burn's Flex backend and
        // our ops both run on rayon's global pool; the loader has its own.
        println!(
            "threads {} compute (rayon's global pool: Burn's Flex backend and gazegate's ops), {} loader workers",
            rayon::current_num_threads(),
            trainer.config().workers
        );
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(if summary.outcome == Outcome::Interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

/// Validate `best` once more on the val split, print the per-class table and say what the run
/// folder now holds (Ultralytics' end of training).
fn report_best(trainer: &Trainer) -> anyhow::Result<()> {
    println!(
        "validating {}/weights/best.safetensors ...",
        trainer.dir().display()
    );
    let report = gazegate_train::finish::finish_run(trainer.dir(), trainer.config())?;
    print!("{}", super::eval::table(&report.evaluation.report));
    let names: Vec<String> = report
        .files
        .iter()
        .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    println!("wrote {} in {}", names.join(", "), trainer.dir().display());
    Ok(())
}

/// Train to the end (Ctrl-C: finish the current step, save, exit cleanly; a second Ctrl-C exits
/// at once) and say how it ended.
pub(crate) fn run_trainer(trainer: &mut Trainer, console: &mut Console) -> anyhow::Result<Summary> {
    let _ = ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\nstopping after this step (Ctrl-C again to quit without saving)");
    });
    let summary = trainer.run(&STOP, console)?;
    if let Some(bar) = console.bar.take() {
        bar.finish_and_clear();
    }
    let dir = summary.dir.display();
    match summary.outcome {
        Outcome::Finished => println!("finished {} epochs; results in {dir}", summary.epochs_done),
        Outcome::EarlyStopped => println!(
            "stopped early after {} epochs (no better fitness for {} epochs); results in {dir}",
            summary.epochs_done,
            trainer.config().patience
        ),
        Outcome::Interrupted => {
            println!("interrupted; state saved, continue with: gazegate train --resume {dir}")
        }
    }
    if let Some((fitness, epoch)) = summary.best {
        println!("best fitness {fitness:.4} at epoch {epoch}: {dir}/weights/best.safetensors");
    }
    Ok(summary)
}
