//! A synthetic eye-tracker recording of one pick-and-place task: scene frames at the camera's
//! rate, gaze samples at the tracker's own (faster) rate, and the ground truth of every frame.
//!
//! It stands in for a Tobii / Pupil recording in the demo and the tests: the worker looks around,
//! fixates a resting carton, grasps and carries it, puts it down and looks at it once more, then
//! looks away. The gate service should switch on while the carton is held and off after it is
//! put down; [`Truth`] rows say what it should have seen.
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
use crate::{CLASS_GRASPED, CLASS_NOT_GRASPED, Error, Result, io};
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
        }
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

/// A scene that shows `activity`: rejection-sampled from the scene generator with phase `index`'s
/// own random stream, so every phase gets one consistent scene.
fn scene_for(activity: Activity, config: &RecordingConfig, index: usize) -> Scene {
    // Each phase draws from a stream far from the per-frame noise streams.
    let mut rng = image_rng(config.seed, usize::MAX / 2 + index);
    for _ in 0..10_000 {
        let scene = Scene::random(&mut rng, config.width, config.height);
        let held = scene.cartons.iter().any(|c| c.class() == CLASS_GRASPED);
        let gazed = scene.gaze_box().map(|i| scene.cartons[i].class());
        let ok = match activity {
            Activity::LookingAround => !held && gazed.is_none() && !scene.cartons.is_empty(),
            Activity::EyeingCarton => {
                !held && gazed == Some(CLASS_NOT_GRASPED) && eyed_within_reach(&scene)
            }
            Activity::Holding => gazed == Some(CLASS_GRASPED),
        };
        if ok {
            return scene;
        }
    }
    unreachable!("the scene generator shows each activity in well over 1 of 10000 draws")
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
    let scenes: Vec<Scene> = config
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
        let scene = &scenes[phase];
        let mut rng = image_rng(config.seed, frame);
        let img = scene.render(&mut rng);
        let file = format!("frames/frame_{frame:06}.jpg");
        let path = staging.join(&file);
        let jpeg = encode_jpeg(&img, config.jpeg_quality).map_err(|message| Error::Image {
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
            let b = carton.solid.bbox().clip(w, h);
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
        let p = scenes[phase_index(t)].gaze.point;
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

/// The `phase` column's word for an activity.
pub fn activity_name(activity: Activity) -> &'static str {
    match activity {
        Activity::LookingAround => "looking_around",
        Activity::EyeingCarton => "eyeing_carton",
        Activity::Holding => "holding",
    }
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
    fn a_broken_timeline_is_refused_before_writing() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = small();
        c.phases[1].start_s += 0.1;
        let err = record(&c, &dir.path().join("rec"), &|_| {}).unwrap_err();
        assert!(err.to_string().contains("phase 1"), "{err}");
        assert!(!dir.path().join("rec").exists());
    }
}
