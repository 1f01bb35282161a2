//! A synthetic eye-tracker recording of one pick-and-place task: scene frames at the camera's
//! rate, gaze samples at the tracker's own (faster) rate, and the ground truth of every frame.
//!
//! It stands in for a Tobii / Pupil recording in the demo and the tests: the worker looks around,
//! fixates a resting carton, grasps and carries it, puts it down and looks at it once more, then
//! looks away. The gate service should switch on while the carton is held and off after it is
//! put down; [`Truth`] rows say what it should have seen. [`Task`] varies that task for the gate
//! benchmark: the hands reaching for the carton before the grasp and lingering after the release,
//! the gaze leaving the held carton before the release, two cartons in one recording, other
//! timings and the randomised looks of [`crate::randomize`].
//!
//! Folder layout (all CSV with a header row):
//! - `recording.json`: the [`RecordingConfig`] and a [`RecordingSummary`];
//! - `frames/frame_NNNNNN.jpg` and `frames.csv` (`frame,t_s,file,phase`);
//! - `gaze.csv` (`t_s,gx,gy`, gaze normalised to [0, 1] as Tobii's `gaze2d`; both empty for a lost
//!   sample, as during a blink);
//! - `truth.csv` (`frame,class,x1,y1,x2,y2,gazed`: every carton box in pixels and whether the
//!   frame's fixation point lies in it).

use std::io::Write as _;
use std::path::Path;

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::{Scene, encode_jpeg, image_rng, write_new_folder, write_report_file};
use crate::looks::{Lens, TestLook, dress_workshop, look_rng};
use crate::randomize::{Restyle, Style, apply_gamma, eye_height, randomize, restyle_rng};
use crate::{CLASS_GRASPED, CLASS_NOT_GRASPED, Error, HandRole, Result, io};
use gazegate_recording::format::{
    FRAMES_CSV, FRAMES_HEADER, GAZE_CSV, GAZE_HEADER, RECORDING_JSON, TRUTH_CSV, TRUTH_HEADER,
};

/// What the wearer is doing during a stretch of the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activity {
    /// Looking at the floor or shelves, at no carton.
    LookingAround,
    /// Fixating a resting carton (before grasping it, or after putting it down).
    EyeingCarton,
    /// Holding a carton and looking at it.
    Holding,
    /// A resting carton within reach, the hands next to it but not on it (about to grasp it, or
    /// just let go of it), the wearer looking at it: the hard case of "not grasped".
    Reaching,
    /// Holding a carton while looking elsewhere (where to put it down): still held.
    HoldingLookingAway,
}

impl Activity {
    /// Whether a carton is held.
    pub fn holds(self) -> bool {
        matches!(self, Activity::Holding | Activity::HoldingLookingAway)
    }
}

/// One stretch of time with one activity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Phase {
    /// Start, seconds from the recording's start.
    pub start_s: f64,
    /// End (exclusive).
    pub end_s: f64,
    /// What happens.
    pub activity: Activity,
}

/// What to record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingConfig {
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Scene camera rate (Tobii Pro Glasses 3: 25 fps).
    pub fps: f64,
    /// Gaze sampling rate (Tobii Pro Glasses 3: 50 or 100 Hz).
    pub gaze_hz: f64,
    /// Fixational jitter of the gaze, standard deviation in pixels (about 0.3 degrees).
    pub gaze_jitter_px: f32,
    /// Fraction of gaze samples lost (blinks, tracking loss).
    pub gaze_loss: f64,
    /// Seed; the same seed gives the same recording.
    pub seed: u64,
    /// JPEG quality of the frames.
    pub jpeg_quality: u8,
    /// The timeline, in order, without gaps.
    pub phases: Vec<Phase>,
    /// Domain randomisation of every scene in a style (no head turn, so boxes and gaze stay
    /// where the scene puts them); `None`: the renderer's own look.
    #[serde(default)]
    pub style: Option<Style>,
    /// At least this many cartons in view in every phase but looking around (2: a second carton
    /// stands beside the one handled).
    #[serde(default = "one")]
    pub cartons_in_view: usize,
    /// A test look ([`crate::looks`]) of every frame: the workshop's dress per phase, or one lens
    /// for the whole recording (boxes in the truth and the gaze move with the picture).
    #[serde(default)]
    pub look: Option<TestLook>,
}

fn one() -> usize {
    1
}

impl RecordingConfig {
    /// A pick-and-place recording around a grasp at `grasp_s` and a release at `release_s`:
    /// looking around, eyeing the carton for `eye_s` before the grasp, holding it, eyeing it for
    /// `eye_s` after putting it down, looking around until `end_s`. Frames of 320x240 at 25 fps,
    /// gaze at 50 Hz (Tobii Pro Glasses 3).
    pub fn pick_and_place(grasp_s: f64, release_s: f64, end_s: f64, eye_s: f64) -> Self {
        let eye_start = (grasp_s - eye_s).max(0.0);
        let eye_end = (release_s + eye_s).min(end_s);
        let mut phases = Vec::new();
        let mut push = |start_s: f64, end_s: f64, activity| {
            if end_s > start_s {
                phases.push(Phase {
                    start_s,
                    end_s,
                    activity,
                });
            }
        };
        push(0.0, eye_start, Activity::LookingAround);
        push(eye_start, grasp_s, Activity::EyeingCarton);
        push(grasp_s, release_s, Activity::Holding);
        push(release_s, eye_end, Activity::EyeingCarton);
        push(eye_end, end_s, Activity::LookingAround);
        Self {
            width: 320,
            height: 240,
            fps: 25.0,
            gaze_hz: 50.0,
            gaze_jitter_px: 2.0,
            gaze_loss: 0.02,
            seed: 0,
            jpeg_quality: 90,
            phases,
            style: None,
            cartons_in_view: 1,
            look: None,
        }
    }

    /// A timeline of `(activity, seconds)` stretches from 0, for [`Task`]s.
    fn from_stretches(stretches: &[(Activity, f64)]) -> Self {
        let mut config = Self::pick_and_place(1.0, 2.0, 3.0, 0.5);
        config.phases.clear();
        let mut t = 0.0;
        for &(activity, d) in stretches.iter().filter(|(_, d)| *d > 0.0) {
            config.phases.push(Phase {
                start_s: t,
                end_s: t + d,
                activity,
            });
            t += d;
        }
        config
    }

    /// When a carton is held: `(grasp, release)` seconds for each run of holding phases.
    pub fn holds(&self) -> Vec<(f64, f64)> {
        let mut out: Vec<(f64, f64)> = Vec::new();
        for p in self.phases.iter().filter(|p| p.activity.holds()) {
            match out.last_mut() {
                Some(last) if (last.1 - p.start_s).abs() < 1e-9 => last.1 = p.end_s,
                _ => out.push((p.start_s, p.end_s)),
            }
        }
        out
    }

    /// Duration in seconds.
    pub fn duration_s(&self) -> f64 {
        self.phases.last().map_or(0.0, |p| p.end_s)
    }

    /// The activity at time `t_s` (the last phase's past its end).
    pub fn activity_at(&self, t_s: f64) -> Activity {
        self.phases
            .iter()
            .find(|p| t_s < p.end_s)
            .or(self.phases.last())
            .map_or(Activity::LookingAround, |p| p.activity)
    }

    fn validate(&self) -> Result<()> {
        let invalid = |message: String| {
            Err(Error::Invalid {
                name: "recording",
                message,
            })
        };
        if self.width < 64 || self.height < 64 {
            return invalid(format!(
                "frames of {}x{} are smaller than 64x64",
                self.width, self.height
            ));
        }
        if !(self.fps > 0.0 && self.gaze_hz > 0.0) {
            return invalid(format!(
                "fps {} and gaze_hz {} must be positive",
                self.fps, self.gaze_hz
            ));
        }
        if !(0.0..1.0).contains(&self.gaze_loss) {
            return invalid(format!("gaze_loss {} is not in [0, 1)", self.gaze_loss));
        }
        if self.phases.is_empty() {
            return invalid("no phases".into());
        }
        if let (Some(look), Some(_)) = (self.look, self.style) {
            return invalid(format!(
                "the test look {} is a look of its own; leave out the style",
                look.name()
            ));
        }
        if !(1..=3).contains(&self.cartons_in_view) {
            return invalid(format!(
                "cartons_in_view {} is not 1, 2 or 3",
                self.cartons_in_view
            ));
        }
        let mut t = 0.0;
        for (i, p) in self.phases.iter().enumerate() {
            if (p.start_s - t).abs() > 1e-9 || p.end_s <= p.start_s {
                return invalid(format!(
                    "phase {i} spans {}..{} s; phases must be contiguous from 0",
                    p.start_s, p.end_s
                ));
            }
            t = p.end_s;
        }
        Ok(())
    }
}

/// Ground truth of one carton in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Frame index.
    pub frame: usize,
    /// [`CLASS_GRASPED`] or [`CLASS_NOT_GRASPED`].
    pub class: usize,
    /// Box corners in pixels.
    pub x1: f32,
    /// Top.
    pub y1: f32,
    /// Right.
    pub x2: f32,
    /// Bottom.
    pub y2: f32,
    /// Whether the frame's fixation point lies in this box.
    pub gazed: bool,
}

/// What was written.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordingSummary {
    /// Frames written.
    pub frames: usize,
    /// Gaze samples written (lost ones included).
    pub gaze_samples: usize,
    /// Gaze samples lost.
    pub gaze_lost: usize,
    /// Frames in which the wearer fixates a held carton.
    pub frames_gazing_grasped: usize,
    /// Frames in which the wearer fixates a resting carton.
    pub frames_gazing_not_grasped: usize,
}

#[derive(Serialize)]
struct Manifest<'a> {
    config: &'a RecordingConfig,
    summary: &'a RecordingSummary,
}

/// A scene that shows `activity`, restyled when the recording has a style: rejection-sampled
/// from the scene generator with phase `index`'s own random stream, so every phase gets one
/// consistent scene.
fn scene_for(
    activity: Activity,
    config: &RecordingConfig,
    index: usize,
) -> (Scene, Option<Restyle>) {
    // Each phase draws from a stream far from the per-frame noise streams.
    let stream = usize::MAX / 2 + index;
    let mut rng = image_rng(config.seed, stream);
    let mut restyle = config.style.map(|_| restyle_rng(config.seed, stream));
    let eye = restyle.as_mut().map(eye_height);
    let (w, h) = (config.width, config.height);
    let mut scene = draw_showing(&mut rng, w, h, eye, activity, config.cartons_in_view);
    let look = config.style.zip(restyle.as_mut()).map(|(style, r)| {
        let mut look = randomize(&mut scene, style, r);
        // Boxes and gaze stay where the scene puts them (truth.csv is the scene's own).
        look.turn = Default::default();
        look
    });
    if config.look == Some(TestLook::Workshop) {
        dress_workshop(&mut scene, &mut look_rng(config.seed, stream));
    }
    (scene, look)
}

/// The first scene from `rng` that [`shows`] `activity` with `cartons` cartons.
fn draw_showing(
    rng: &mut impl Rng,
    width: u32,
    height: u32,
    eye: Option<f32>,
    activity: Activity,
    cartons: usize,
) -> Scene {
    for _ in 0..20_000 {
        let scene = Scene::random_seen_from(rng, width, height, eye);
        if shows(&scene, activity, cartons) {
            return scene;
        }
    }
    unreachable!("the scene generator shows each activity in well over 1 of 20000 draws")
}

/// How often [`crate::SceneMix::Recording`] draws each phase's scene: mostly the carton within
/// reach, eyed, reached for and held, where the gate decides.
pub const PHASE_MIX: [(Activity, f64); 5] = [
    (Activity::LookingAround, 0.1),
    (Activity::EyeingCarton, 0.25),
    (Activity::Reaching, 0.25),
    (Activity::Holding, 0.3),
    (Activity::HoldingLookingAway, 0.1),
];

/// A scene of a recording's phase, the phase drawn from [`PHASE_MIX`], the scene rejection-
/// sampled from `rng` as [`record`] samples one (one carton in view at least).
pub(crate) fn phase_scene(rng: &mut impl Rng, width: u32, height: u32, eye: Option<f32>) -> Scene {
    let mut u: f64 = rng.random_range(0.0..1.0);
    let activity = PHASE_MIX
        .iter()
        .find(|(_, p)| {
            u -= p;
            u < 0.0
        })
        .map_or(Activity::Holding, |(a, _)| *a);
    draw_showing(rng, width, height, eye, activity, 1)
}

/// Whether `scene` shows `activity` with at least `cartons` cartons in view (looking around:
/// at least one).
fn shows(scene: &Scene, activity: Activity, cartons: usize) -> bool {
    let held = scene.cartons.iter().any(|c| c.class() == CLASS_GRASPED);
    let gazed = scene.gaze_box();
    let gazed_class = gazed.map(|i| scene.cartons[i].class());
    let enough = scene.cartons.len() >= cartons;
    match activity {
        Activity::LookingAround => !held && gazed.is_none() && !scene.cartons.is_empty(),
        Activity::EyeingCarton => {
            enough && !held && gazed_class == Some(CLASS_NOT_GRASPED) && eyed_within_reach(scene)
        }
        Activity::Reaching => {
            enough
                && !held
                && gazed_class == Some(CLASS_NOT_GRASPED)
                && eyed_within_reach(scene)
                && gazed
                    .is_some_and(|i| scene.hands.iter().any(|h| h.role == HandRole::Reaching(i)))
        }
        Activity::Holding => enough && gazed_class == Some(CLASS_GRASPED),
        Activity::HoldingLookingAway => enough && held && gazed.is_none(),
    }
}

/// A carton about to be picked or just put down is within arm's reach, so it fills a fair part
/// of the wearer's view: its box's shorter side is at least a tenth of the frame's height (a far
/// carton of a few pixels is a different task, and no detector can tell its class).
fn eyed_within_reach(scene: &Scene) -> bool {
    let (w, h) = (scene.width as f32, scene.height as f32);
    scene.gaze_box().is_some_and(|i| {
        let b = scene.cartons[i].solid.bbox().clip(w, h);
        (b.x2 - b.x1).min(b.y2 - b.y1) >= 0.1 * h
    })
}

/// Gaussian jitter by Box-Muller from two uniforms.
fn jitter(rng: &mut impl Rng, sigma: f32) -> (f32, f32) {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random_range(0.0..1.0);
    let r = sigma * (-2.0 * u1.ln()).sqrt();
    let a = std::f32::consts::TAU * u2;
    (r * a.cos(), r * a.sin())
}

/// Write the recording into the new (or empty) folder `out`; it appears complete or not at all.
/// `progress` gets the number of frames written so far.
pub fn record(
    config: &RecordingConfig,
    out: &Path,
    progress: &dyn Fn(usize),
) -> Result<RecordingSummary> {
    config.validate()?;
    write_new_folder(out, "recording", |staging, _| {
        write_recording(config, staging, progress)
    })
}

fn write_recording(
    config: &RecordingConfig,
    staging: &Path,
    progress: &dyn Fn(usize),
) -> Result<RecordingSummary> {
    let frames_dir = staging.join("frames");
    std::fs::create_dir_all(&frames_dir).map_err(io(&frames_dir))?;
    let scenes: Vec<(Scene, Option<Restyle>)> = config
        .phases
        .iter()
        .enumerate()
        .map(|(i, p)| scene_for(p.activity, config, i))
        .collect();
    let phase_index = |t: f64| {
        config
            .phases
            .iter()
            .position(|p| t < p.end_s)
            .unwrap_or(config.phases.len() - 1)
    };
    let duration = config.duration_s();
    let (w, h) = (config.width as f32, config.height as f32);
    // One pair of glasses for the whole recording.
    let lens = (config.look == Some(TestLook::Lens))
        .then(|| Lens::random(&mut look_rng(config.seed, usize::MAX / 4)));

    let mut summary = RecordingSummary {
        frames: 0,
        gaze_samples: 0,
        gaze_lost: 0,
        frames_gazing_grasped: 0,
        frames_gazing_not_grasped: 0,
    };
    let mut frames_csv = format!("{FRAMES_HEADER}\n");
    let mut truth_csv = format!("{TRUTH_HEADER}\n");
    let frame_count = (duration * config.fps).floor() as usize;
    for frame in 0..frame_count {
        let t = frame as f64 / config.fps;
        let phase = phase_index(t);
        let (scene, look) = &scenes[phase];
        let mut rng = image_rng(config.seed, frame);
        let mut img = scene.render(&mut rng);
        if let Some(look) = look {
            apply_gamma(&mut img, look.gamma);
        }
        if let Some(lens) = &lens {
            img = lens.apply(&img);
        }
        let quality = lens.map_or(look.map_or(config.jpeg_quality, |l| l.jpeg_quality), |l| {
            l.jpeg_quality
        });
        let file = format!("frames/frame_{frame:06}.jpg");
        let path = staging.join(&file);
        let jpeg = encode_jpeg(&img, quality).map_err(|message| Error::Image {
            path: path.clone(),
            message,
        })?;
        std::fs::File::create(&path)
            .and_then(|mut f| f.write_all(&jpeg))
            .map_err(io(&path))?;
        let activity = config.phases[phase].activity;
        frames_csv.push_str(&format!(
            "{frame},{t:.6},{file},{}\n",
            activity_name(activity)
        ));
        let gazed = scene.gaze_box();
        for (i, carton) in scene.cartons.iter().enumerate() {
            let b = match &lens {
                Some(lens) => lens.carton_box(config.width, config.height, carton),
                None => carton.solid.bbox().clip(w, h),
            };
            truth_csv.push_str(&format!(
                "{frame},{},{:.2},{:.2},{:.2},{:.2},{}\n",
                carton.class(),
                b.x1,
                b.y1,
                b.x2,
                b.y2,
                u8::from(gazed == Some(i))
            ));
        }
        match gazed.map(|i| scene.cartons[i].class()) {
            Some(CLASS_GRASPED) => summary.frames_gazing_grasped += 1,
            Some(_) => summary.frames_gazing_not_grasped += 1,
            None => {}
        }
        summary.frames += 1;
        progress(summary.frames);
    }

    let mut gaze_csv = format!("{GAZE_HEADER}\n");
    let mut rng = image_rng(config.seed ^ 0x6761_7a65, 0);
    let samples = (duration * config.gaze_hz).floor() as usize;
    for k in 0..samples {
        let t = k as f64 / config.gaze_hz;
        summary.gaze_samples += 1;
        if rng.random_bool(config.gaze_loss) {
            summary.gaze_lost += 1;
            gaze_csv.push_str(&format!("{t:.6},,\n"));
            continue;
        }
        let mut p = scenes[phase_index(t)].0.gaze.point;
        if let Some(lens) = &lens {
            p = lens.forward(config.width, config.height, p);
        }
        let (dx, dy) = jitter(&mut rng, config.gaze_jitter_px);
        let gx = ((p.x + dx) / w).clamp(0.0, 1.0);
        let gy = ((p.y + dy) / h).clamp(0.0, 1.0);
        gaze_csv.push_str(&format!("{t:.6},{gx:.6},{gy:.6}\n"));
    }

    write_report_file(&staging.join(FRAMES_CSV), frames_csv.as_bytes())?;
    write_report_file(&staging.join(TRUTH_CSV), truth_csv.as_bytes())?;
    write_report_file(&staging.join(GAZE_CSV), gaze_csv.as_bytes())?;
    let manifest = serde_json::to_vec_pretty(&Manifest {
        config,
        summary: &summary,
    })
    .expect("manifest serialises");
    write_report_file(&staging.join(RECORDING_JSON), &manifest)?;
    Ok(summary)
}

/// The `phase` column's word for an activity (the holding ones are those
/// [`gazegate_recording::format::is_holding`] knows).
pub fn activity_name(activity: Activity) -> &'static str {
    match activity {
        Activity::LookingAround => "looking_around",
        Activity::EyeingCarton => "eyeing_carton",
        Activity::Holding => gazegate_recording::format::HOLDING_PHASE,
        Activity::Reaching => "reaching",
        Activity::HoldingLookingAway => "holding_looking_away",
    }
}

/// The kinds of task [`Task::recording`] draws, each a variation of one pick-and-place.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskKind {
    /// Look around, eye a carton, hold it, eye it where it was put down, look around.
    PickAndPlace,
    /// The hands reach for the carton before the grasp (the wearer watching them) and linger by
    /// it after the release.
    Reach,
    /// The gaze leaves the held carton before the release (looking where to put it).
    GazeLeaves,
    /// After the release the carton stays in view: eyed with the hands beside it, then in view
    /// while the wearer looks around.
    PutDownInView,
    /// Two cartons handled one after the other, a second one always in view.
    TwoCartons,
}

impl TaskKind {
    /// Every kind, in the order the benchmark cycles through them.
    pub const ALL: [TaskKind; 5] = [
        TaskKind::PickAndPlace,
        TaskKind::Reach,
        TaskKind::GazeLeaves,
        TaskKind::PutDownInView,
        TaskKind::TwoCartons,
    ];

    /// The kebab-case name (as in JSON).
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::PickAndPlace => "pick-and-place",
            TaskKind::Reach => "reach",
            TaskKind::GazeLeaves => "gaze-leaves",
            TaskKind::PutDownInView => "put-down-in-view",
            TaskKind::TwoCartons => "two-cartons",
        }
    }
}

/// One task of the gate benchmark: a kind, a seed (its timings, scenes and noise) and a look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Task {
    /// What happens.
    pub kind: TaskKind,
    /// The recording's seed.
    pub seed: u64,
    /// Its look (`None`: the renderer's own).
    pub style: Option<Style>,
    /// A test look instead (`--look`), for measuring transfer.
    #[serde(default)]
    pub look: Option<TestLook>,
}

impl Task {
    /// The recording of this task: timings drawn from the seed (dwell on the carton 0.5-1.5 s
    /// before the grasp and 0.6-1.2 s after the release, holds of 2.5-5 s), frames of 320x240 at
    /// 25 fps, gaze at 50 Hz.
    pub fn recording(&self) -> RecordingConfig {
        use Activity::*;
        let mut rng = image_rng(self.seed ^ 0x7a5c_0000_0000_0001, 0);
        let mut r = |a: f64, b: f64| rng.random_range(a..b);
        let (look, before, hold, after, tail) = (
            r(0.8, 2.5),
            r(0.5, 1.5),
            r(2.5, 5.0),
            r(0.6, 1.2),
            r(1.0, 2.0),
        );
        let stretches: Vec<(Activity, f64)> = match self.kind {
            TaskKind::PickAndPlace => vec![
                (LookingAround, look),
                (EyeingCarton, before),
                (Holding, hold),
                (EyeingCarton, after),
                (LookingAround, tail),
            ],
            TaskKind::Reach => vec![
                (LookingAround, look),
                (EyeingCarton, 0.3),
                (Reaching, before),
                (Holding, hold),
                (Reaching, after),
                (LookingAround, tail),
            ],
            TaskKind::GazeLeaves => {
                let away = r(0.5, 1.2);
                vec![
                    (LookingAround, look),
                    (EyeingCarton, before),
                    (Holding, hold - away),
                    (HoldingLookingAway, away),
                    (EyeingCarton, after),
                    (LookingAround, tail),
                ]
            }
            TaskKind::PutDownInView => vec![
                (LookingAround, look),
                (EyeingCarton, before),
                (Holding, hold),
                (Reaching, 0.4),
                (EyeingCarton, after),
                (LookingAround, tail),
            ],
            TaskKind::TwoCartons => {
                let (before2, hold2, after2) = (r(0.5, 1.5), r(2.5, 4.0), r(0.6, 1.2));
                vec![
                    (LookingAround, look),
                    (EyeingCarton, before),
                    (Holding, hold),
                    (EyeingCarton, after),
                    (LookingAround, r(1.0, 2.0)),
                    (EyeingCarton, before2),
                    (Holding, hold2),
                    (EyeingCarton, after2),
                    (LookingAround, tail),
                ]
            }
        };
        let mut config = RecordingConfig::from_stretches(&stretches);
        config.seed = self.seed;
        config.style = self.style;
        config.look = self.look;
        if self.kind == TaskKind::TwoCartons {
            config.cartons_in_view = 2;
        }
        config
    }

    /// A name for the recording's folder: kind, look and seed.
    pub fn name(&self) -> String {
        let look = match self.style {
            None => self.look.map_or("plain", TestLook::name),
            Some(Style::Wide) => "wide",
            Some(Style::HeldOut) => "held-out",
            Some(Style::WideGloves) => "wide-gloves",
            Some(Style::WideSurfaces) => "wide-surfaces",
        };
        format!("{}-{look}-{}", self.kind.name(), self.seed)
    }
}

/// The gate benchmark's tasks: `n` recordings from seed `first_seed` on, the kinds in turn; in
/// `style`, or (`None`) every third one in the wide randomised look and the rest plain.
pub fn benchmark_tasks(n: usize, first_seed: u64, style: Option<Style>) -> Vec<Task> {
    (0..n)
        .map(|i| Task {
            kind: TaskKind::ALL[i % TaskKind::ALL.len()],
            seed: first_seed + i as u64,
            style: style.or((i % 3 == 2).then_some(Style::Wide)),
            look: None,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> RecordingConfig {
        let mut c = RecordingConfig::pick_and_place(1.0, 2.0, 3.0, 0.4);
        c.width = 96;
        c.height = 72;
        c
    }

    #[test]
    fn the_timeline_covers_the_task_in_order() {
        let c = RecordingConfig::pick_and_place(3.0, 6.0, 9.0, 0.8);
        let kinds: Vec<Activity> = c.phases.iter().map(|p| p.activity).collect();
        use Activity::*;
        assert_eq!(
            kinds,
            [
                LookingAround,
                EyeingCarton,
                Holding,
                EyeingCarton,
                LookingAround
            ]
        );
        assert_eq!(c.activity_at(2.5), EyeingCarton);
        assert_eq!(c.activity_at(3.0), Holding);
        assert_eq!(c.activity_at(6.5), EyeingCarton);
        assert_eq!(c.activity_at(6.9), LookingAround);
        assert_eq!(c.duration_s(), 9.0);
        c.validate().unwrap();
    }

    #[test]
    fn a_recording_has_frames_gaze_and_truth_that_agree() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("rec");
        let c = small();
        let s = record(&c, &out, &|_| {}).unwrap();
        // 3 s at 25 fps and 50 Hz.
        assert_eq!(s.frames, 75);
        assert_eq!(s.gaze_samples, 150);
        // Holding is 1.0..2.0 s: 25 frames fixate the held carton; eyeing is 0.6..1.0 and 2.0..2.4.
        assert_eq!(s.frames_gazing_grasped, 25);
        assert_eq!(s.frames_gazing_not_grasped, 20);
        let frames = std::fs::read_to_string(out.join("frames.csv")).unwrap();
        assert_eq!(frames.lines().count(), 76);
        assert!(
            frames.lines().nth(26).unwrap().ends_with(",holding"),
            "{}",
            frames.lines().nth(26).unwrap()
        );
        let img = image::open(out.join("frames/frame_000030.jpg")).unwrap();
        assert_eq!((img.width(), img.height()), (96, 72));
        let truth = std::fs::read_to_string(out.join("truth.csv")).unwrap();
        let gazed_grasped = truth
            .lines()
            .skip(1)
            .filter(|l| l.split(',').nth(1) == Some("0") && l.ends_with(",1"))
            .count();
        assert_eq!(gazed_grasped, 25);
        let gaze = std::fs::read_to_string(out.join("gaze.csv")).unwrap();
        let lost = gaze.lines().skip(1).filter(|l| l.ends_with(",,")).count();
        assert_eq!(lost, s.gaze_lost);
        for line in gaze.lines().skip(1).filter(|l| !l.ends_with(",,")) {
            let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            assert!(
                (0.0..=1.0).contains(&v[1]) && (0.0..=1.0).contains(&v[2]),
                "{line}"
            );
        }
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("recording.json")).unwrap()).unwrap();
        assert_eq!(manifest["summary"]["frames"], 75);
    }

    #[test]
    fn the_same_seed_writes_the_same_recording() {
        let dir = tempfile::tempdir().unwrap();
        let c = small();
        record(&c, &dir.path().join("a"), &|_| {}).unwrap();
        record(&c, &dir.path().join("b"), &|_| {}).unwrap();
        for f in ["gaze.csv", "truth.csv", "frames/frame_000040.jpg"] {
            assert_eq!(
                std::fs::read(dir.path().join("a").join(f)).unwrap(),
                std::fs::read(dir.path().join("b").join(f)).unwrap(),
                "{f}"
            );
        }
    }

    #[test]
    fn every_task_kind_draws_a_valid_timeline_of_its_own_shape() {
        use Activity::*;
        for (i, kind) in TaskKind::ALL.into_iter().enumerate() {
            for seed in [1000 + i as u64, 2000 + i as u64] {
                let task = Task {
                    kind,
                    seed,
                    style: None,
                    look: None,
                };
                let c = task.recording();
                c.validate().unwrap();
                assert_eq!(c.seed, seed);
                let holds = c.holds();
                assert_eq!(
                    holds.len(),
                    if kind == TaskKind::TwoCartons { 2 } else { 1 },
                    "{kind:?}"
                );
                for (g, r) in holds {
                    assert!(
                        g >= 1.3 && r - g >= 2.4 && r < c.duration_s() - 1.5,
                        "{kind:?} {g} {r}"
                    );
                }
                let has = |a: Activity| c.phases.iter().any(|p| p.activity == a);
                assert_eq!(
                    has(Reaching),
                    matches!(kind, TaskKind::Reach | TaskKind::PutDownInView),
                    "{kind:?}"
                );
                assert_eq!(
                    has(HoldingLookingAway),
                    kind == TaskKind::GazeLeaves,
                    "{kind:?}"
                );
                assert_eq!(
                    c.cartons_in_view,
                    if kind == TaskKind::TwoCartons { 2 } else { 1 }
                );
            }
        }
        // The same seed gives the same timings; another seed others.
        let t = |seed| {
            Task {
                kind: TaskKind::Reach,
                seed,
                style: None,
                look: None,
            }
            .recording()
        };
        assert_eq!(t(7), t(7));
        assert_ne!(t(7).phases, t(8).phases);
        let tasks = benchmark_tasks(6, 50, None);
        assert_eq!(tasks[5].kind, TaskKind::PickAndPlace);
        assert_eq!(tasks[2].style, Some(Style::Wide));
        assert_eq!(tasks[3].name(), "put-down-in-view-plain-53");
        let lens = Task {
            look: Some(TestLook::Lens),
            ..tasks[3]
        };
        assert_eq!(lens.name(), "put-down-in-view-lens-53");
        assert_eq!(lens.recording().look, Some(TestLook::Lens));
    }

    #[test]
    fn a_task_recording_shows_its_phases_and_its_truth_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = Task {
            kind: TaskKind::Reach,
            seed: 3,
            style: Some(Style::HeldOut),
            look: None,
        }
        .recording();
        (c.width, c.height, c.fps) = (96, 72, 5.0);
        record(&c, &dir.path().join("rec"), &|_| {}).unwrap();
        let frames = std::fs::read_to_string(dir.path().join("rec/frames.csv")).unwrap();
        assert!(
            frames.contains(",reaching\n") && frames.contains(",holding\n"),
            "{frames}"
        );
        let truth =
            gazegate_recording::truth::read_record_phases(&dir.path().join("rec/frames.csv"))
                .unwrap();
        let (g, r) = c.holds()[0];
        // Frame-quantised at 5 fps: the first holding frame is at most one period after the grasp.
        assert!(
            truth.holds[0].grasp_s >= g - 1e-9 && truth.holds[0].grasp_s < g + 0.2 + 1e-9,
            "{truth:?}"
        );
        assert!(
            truth.holds[0].release_s >= r - 1e-9 && truth.holds[0].release_s < r + 0.2 + 1e-9,
            "{truth:?}"
        );
        // The manifest records the style, and a reader of older manifests gets the defaults.
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("rec/recording.json")).unwrap())
                .unwrap();
        assert_eq!(manifest["config"]["style"], "held-out");
        let mut old = manifest["config"].clone();
        old.as_object_mut().unwrap().remove("style");
        old.as_object_mut().unwrap().remove("cartons_in_view");
        let back: RecordingConfig = serde_json::from_value(old).unwrap();
        assert_eq!((back.style, back.cartons_in_view), (None, 1));
    }

    #[test]
    fn a_broken_timeline_is_refused_before_writing() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = small();
        c.phases[1].start_s += 0.1;
        let err = record(&c, &dir.path().join("rec"), &|_| {}).unwrap_err();
        assert!(err.to_string().contains("phase 1"), "{err}");
        assert!(!dir.path().join("rec").exists());
    }
}
