//! `gazegate replay` end to end: recordings in each layout streamed through a real server on
//! loopback (the freshly exported model of `server.rs`), the timeline checked against what the
//! recording says: a row per frame at the frame's own time, each frame paired with the gaze
//! sample nearest in time (which may come after the frame), lost samples and gaps reported as
//! such, the figure written and the recording left as it was.
//!
//! The Tobii Pro Glasses 3 folder and the Pupil Cloud export are generated here in the vendors'
//! documented layouts (domain.md 1.1-1.4), their scene videos encoded through FFmpeg from
//! synthetic frames (feature `video`).

use std::collections::BTreeMap;
use std::path::Path;

use crate::server::support::{offline_config, runtime, start};
use crate::util::{csv_rows as timeline, gazegate_in as gazegate, stderr, stdout};

fn num(row: &BTreeMap<String, String>, col: &str) -> f64 {
    row[col]
        .parse()
        .unwrap_or_else(|_| panic!("{col} = {:?} in {row:?}", row[col]))
}

/// Names, sizes and modification times of every file under `dir`.
fn snapshot(dir: &Path) -> Vec<(String, u64, std::time::SystemTime)> {
    let mut v: Vec<_> = walkdir::WalkDir::new(dir)
        .into_iter()
        .map(Result::unwrap)
        .filter(|e| e.file_type().is_file())
        .map(|e| {
            let m = e.metadata().unwrap();
            (
                e.path().display().to_string(),
                m.len(),
                m.modified().unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

/// The figure is a real PNG of the documented size.
fn assert_figure(path: &Path) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!((img.width(), img.height()), (1200, 900));
}

/// Every chi+ / chi- comes with a valid gaze point, never without one.
fn assert_hits_need_gaze(rows: &[BTreeMap<String, String>]) {
    for r in rows {
        if r["chi_plus"] == "1" || r["chi_minus"] == "1" {
            assert_eq!(r["gaze_status"], "valid", "{r:?}");
        }
        assert_eq!(
            r["gaze_x_px"].is_empty(),
            r["gaze_status"] != "valid",
            "{r:?}"
        );
    }
}

#[test]
fn replay_pairs_a_dataset_record_folder_at_its_own_frame_and_gaze_rates() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    // 9.9 s at 10 fps, gaze at 50 Hz (5 samples per frame, 2% lost).
    let rec = gazegate(
        &[
            "dataset", "record", "--out", "rec", "--imgsz", "96,72", "--fps", "10",
        ],
        root,
    );
    assert!(rec.status.success(), "{}", stderr(&rec));
    let before = snapshot(&root.join("rec"));
    let rt = runtime();
    let server = start(&rt, offline_config());
    let url = format!("http://{}", server.grpc_addr());

    let inside = gazegate(
        &[
            "replay",
            "rec",
            "--server",
            &url,
            "--fast",
            "--out",
            "rec/timeline.csv",
        ],
        root,
    );
    assert_eq!(inside.status.code(), Some(2));
    assert!(
        stderr(&inside).contains("inside the recording folder"),
        "{}",
        stderr(&inside)
    );

    let out = gazegate(
        &[
            "replay",
            "rec",
            "--server",
            &url,
            "--fast",
            "--out",
            "out/timeline.csv",
        ],
        root,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = timeline(&root.join("out/timeline.csv"));
    let frames = timeline(&root.join("rec/frames.csv"));
    let samples = timeline(&root.join("rec/gaze.csv"));
    // Samples up to the last frame's pairing horizon (20 ms tolerance) are sent, later ones not.
    let last = num(frames.last().unwrap(), "t_s");
    let sent = samples
        .iter()
        .filter(|g| num(g, "t_s") <= last + 0.021)
        .count();
    let head = format!(
        "replayed {} frames of a gazegate dataset record recording ({sent} gaze samples sent",
        frames.len()
    );
    assert!(stdout(&out).contains(&head), "{}", stdout(&out));
    assert!(
        frames.len() >= 98,
        "about 9.9 s at 10 fps: {}",
        frames.len()
    );
    let gaze: BTreeMap<String, (String, String)> = samples
        .into_iter()
        .map(|g| (g["t_s"].clone(), (g["gx"].clone(), g["gy"].clone())))
        .collect();
    assert_eq!(rows.len(), frames.len());
    let mut lost = 0;
    for (r, f) in rows.iter().zip(&frames) {
        assert_eq!(r["frame"], f["frame"]);
        assert_eq!(r["image"], f["file"]);
        assert!(
            (num(r, "timestamp_s") - num(f, "t_s")).abs() < 1e-4,
            "{r:?} {f:?}"
        );
        // Frame k at k/10 s has a sample at the very same time: the nearest, whatever it holds.
        let (gx, _) = &gaze[&f["t_s"]];
        if gx.is_empty() {
            lost += 1;
            assert_eq!(
                r["gaze_status"], "invalid",
                "a lost sample stays lost: {r:?}"
            );
        } else {
            assert_eq!(r["gaze_status"], "valid", "{r:?}");
            assert!(
                (num(r, "gaze_x_px") - gx.parse::<f64>().unwrap() * 96.0).abs() < 0.006,
                "{r:?} gx {gx}"
            );
        }
    }
    assert_eq!(
        rows.iter()
            .filter(|r| r["gaze_status"] == "invalid")
            .count(),
        lost
    );
    assert_hits_need_gaze(&rows);
    assert_figure(&root.join("out/timeline.png"));
    assert_eq!(
        snapshot(&root.join("rec")),
        before,
        "the recording is never written into"
    );
    rt.block_on(server.shutdown());
}

/// Vendor recordings with H.264 scene video, written by the bundled encoder and read by the
/// built-in decoder (every build).
pub(crate) mod video {
    use std::io::Write;

    use gazegate_recording::video::{H264Writer, VideoReader};
    use image::{Rgb, RgbImage};

    use super::*;

    pub(crate) const FRAMES: usize = 64;
    const W: u32 = 160;
    const H: u32 = 120;

    /// Synthetic scene frame `i`: a bright carton-coloured block drifting over a textured floor.
    fn scene(i: usize) -> RgbImage {
        RgbImage::from_fn(W, H, |x, y| {
            let bx = 30 + i as u32;
            if (bx..bx + 50).contains(&x) && (30..90).contains(&y) {
                Rgb([196, 150, 92])
            } else {
                let v = ((x / 8 + y / 8) % 2) as u8 * 40 + 60;
                Rgb([v, v, v + 10])
            }
        })
    }

    fn encode(path: &Path, fps: f64) {
        let mut w = H264Writer::create(path, W, H, fps).unwrap();
        for i in 0..FRAMES {
            w.write(&scene(i), i as f64 / fps).unwrap();
        }
        w.finish().unwrap();
    }

    /// A Glasses 3 folder: 64 frames at 25 fps in H.264, gaze at 50 Hz 5 ms after each
    /// half-frame, so frame i's nearest sample is j = 2i, 5 ms *after* it. Samples 20, 22, 24,
    /// 26 (frames 10-13) are Tobii's empty `data` (missing); samples 39-47 are absent (frames
    /// 20-23 have no sample within 20 ms).
    pub(crate) fn tobii_folder(dir: &Path) {
        std::fs::create_dir_all(dir.join("meta")).unwrap();
        let g3 = serde_json::json!({
            "uuid": "2f6a3c55-9f7e-4c1e-8a57-2c1d5e1f0a11",
            "name": "replay-test",
            "version": 2,
            "created": "2026-12-15T10:00:00.000000Z",
            "duration": FRAMES as f64 / 25.0,
            "meta-folder": "meta",
            "scenecamera": {
                "file": "scenevideo.mp4",
                "snapshots": [],
                "camera-calibration": {
                    "position": [0.0, 0.0, 0.0],
                    "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                    "focal-length": [73.3, 73.3],
                    "skew": 0.0,
                    "principal-point": [80.0, 60.0],
                    "radial-distortion": [0.0, 0.0, 0.0],
                    "tangential-distortion": [0.0, 0.0],
                    "resolution": [W, H]
                }
            },
            "eyecameras": {"file": "eyevideo.mp4"},
            "gaze": {"file": "gazedata.gz", "samples": 128, "valid-samples": 115},
            "events": {"file": "eventdata.gz"},
            "imu": {"file": "imudata.gz"}
        });
        std::fs::write(
            dir.join("recording.g3"),
            serde_json::to_vec_pretty(&g3).unwrap(),
        )
        .unwrap();
        std::fs::write(dir.join("meta/participant"), r#"{"name":"test"}"#).unwrap();
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        for j in 0..2 * FRAMES {
            if (39..=47).contains(&j) {
                continue;
            }
            let t = 0.005 + j as f64 * 0.02;
            let line = if [20, 22, 24, 26].contains(&j) {
                serde_json::json!({"type": "gaze", "timestamp": t, "data": {}})
            } else {
                serde_json::json!({"type": "gaze", "timestamp": t, "data": {
                    "gaze2d": [tobii_x(j), 0.5],
                    "gaze3d": [10.0, 5.0, 600.0],
                    "eyeleft": {"gazeorigin": [30.0, 0.0, 0.0], "gazedirection": [0.0, 0.0, 1.0], "pupildiameter": 3.2},
                    "eyeright": {"gazeorigin": [-30.0, 0.0, 0.0], "gazedirection": [0.0, 0.0, 1.0], "pupildiameter": 3.1}
                }})
            };
            writeln!(gz, "{line}").unwrap();
        }
        std::fs::write(dir.join("gazedata.gz"), gz.finish().unwrap()).unwrap();
        let empty = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default())
            .finish()
            .unwrap();
        std::fs::write(dir.join("eventdata.gz"), &empty).unwrap();
        std::fs::write(dir.join("imudata.gz"), &empty).unwrap();
        encode(&dir.join("scenevideo.mp4"), 25.0);
    }

    fn tobii_x(j: usize) -> f64 {
        0.05 + 0.9 * j as f64 / 128.0
    }

    #[test]
    fn replay_reads_a_tobii_glasses_3_folder_at_its_own_rate_with_annotated_output() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let rec = root.join("20261215T100000Z");
        tobii_folder(&rec);
        let before = snapshot(&rec);
        let rt = runtime();
        let server = start(&rt, offline_config());
        let url = format!("http://{}", server.grpc_addr());
        // At the recording's own rate (2.6 s), with annotated frames and video. The last sample
        // (3 ms past the last frame's pairing horizon) is not needed and not sent.
        let args = [
            "replay",
            "20261215T100000Z",
            "--server",
            &url,
            "--out",
            "t.csv",
            "--annotate",
            "ann",
            "--video",
            "ann.mp4",
        ];
        let out = gazegate(&args, root);
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(stdout(&out).contains("replayed 64 frames of a Tobii Pro Glasses 3 recording (118 gaze samples sent, 4 of them missing)"), "{}", stdout(&out));
        let rows = timeline(&root.join("t.csv"));
        assert_eq!(rows.len(), FRAMES);
        for (i, r) in rows.iter().enumerate() {
            assert_eq!(r["image"], format!("scenevideo.mp4#{i}"));
            assert!(
                (num(r, "timestamp_s") - i as f64 * 0.04).abs() < 1e-3,
                "frame times from the video: {r:?}"
            );
            let want = match i {
                10..=13 => "invalid",
                20..=23 => "missing",
                _ => "valid",
            };
            assert_eq!(r["gaze_status"], want, "frame {i}: {r:?}");
            if want == "valid" {
                // The sample 5 ms after the frame, not the one 15 ms before it.
                assert!(
                    (num(r, "gaze_x_px") - tobii_x(2 * i) * W as f64).abs() < 0.006,
                    "frame {i}: {r:?}"
                );
                assert!((num(r, "gaze_y_px") - 60.0).abs() < 0.006);
            }
        }
        assert_hits_need_gaze(&rows);
        assert_figure(&root.join("t.png"));
        let annotated: Vec<_> = std::fs::read_dir(root.join("ann")).unwrap().collect();
        assert_eq!(annotated.len(), FRAMES);
        let frame = image::open(root.join("ann/frame_000005.jpg"))
            .unwrap()
            .to_rgb8();
        assert_eq!(frame.dimensions(), (W, H));
        assert_ne!(frame, scene(5), "drawn on");
        let video: Vec<_> = VideoReader::open(&root.join("ann.mp4"))
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(video.len(), FRAMES);
        assert!(
            (video[63].t_s - 63.0 * 0.04).abs() < 2e-3,
            "{}",
            video[63].t_s
        );
        assert_eq!(
            snapshot(&rec),
            before,
            "the recording is never written into"
        );
        rt.block_on(server.shutdown());
    }

    const T0_NS: i64 = 1_765_792_800_123_456_789;

    /// A Pupil Cloud export: 64 world frames at 30 fps (H.264), gaze at 60 Hz in pixels 4 ms
    /// after each half-frame (frame i's nearest is j = 2i); blinks on samples 20-26 (frames
    /// 10-13), the glasses off the face on samples 60, 62 (frames 30, 31).
    fn pupil_export(dir: &Path) {
        std::fs::create_dir_all(dir).unwrap();
        let ns = |t: f64| T0_NS + (t * 1e9).round() as i64;
        let mut world = String::from("section id,recording id,timestamp [ns]\n");
        for i in 0..FRAMES {
            world.push_str(&format!(
                "4c9e1f0a-sec,9b2d7c31-rec,{}\n",
                ns(i as f64 / 30.0)
            ));
        }
        std::fs::write(dir.join("world_timestamps.csv"), world).unwrap();
        let mut gaze = String::from(
            "section id,recording id,timestamp [ns],gaze x [px],gaze y [px],worn,fixation id,blink id,azimuth [deg],elevation [deg]\n",
        );
        for j in -2..2 * FRAMES as i64 {
            let t = 0.004 + j as f64 / 60.0;
            let blink = if (20..=26).contains(&j) { "3" } else { "" };
            let worn = if j == 60 || j == 62 { "0.0" } else { "1.0" };
            let fixation = if j % 10 < 6 {
                (j / 10 + 1).to_string()
            } else {
                String::new()
            };
            gaze.push_str(&format!(
                "4c9e1f0a-sec,9b2d7c31-rec,{},{},44.25,{worn},{fixation},{blink},-1.5,2.0\n",
                ns(t),
                pupil_x(j)
            ));
        }
        std::fs::write(dir.join("gaze.csv"), gaze).unwrap();
        std::fs::write(
            dir.join("info.json"),
            format!(r#"{{"recording_id":"9b2d7c31-rec","start_time":{T0_NS},"duration":2133333333,"gaze_offset":[0.0,0.0],"gaze_mode":"binocular"}}"#),
        )
        .unwrap();
        std::fs::write(dir.join("events.csv"), format!("recording id,timestamp [ns],name,type\n9b2d7c31-rec,{T0_NS},recording.begin,recording\n")).unwrap();
        encode(
            &dir.join(format!("4c9e1f0a_{T0_NS}-{}.mp4", T0_NS + 2_133_333_333)),
            30.0,
        );
    }

    fn pupil_x(j: i64) -> f64 {
        20.5 + j as f64
    }

    #[test]
    fn replay_reads_a_pupil_cloud_export_with_blinks_and_unworn_samples_missing() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let rec = root.join("replay-test-9b2d7c31");
        pupil_export(&rec);
        let before = snapshot(&rec);
        let rt = runtime();
        let server = start(&rt, offline_config());
        let url = format!("http://{}", server.grpc_addr());
        let out = gazegate(
            &[
                "replay",
                "replay-test-9b2d7c31",
                "--server",
                &url,
                "--fast",
                "--out",
                "p.csv",
                "--plot",
                "fig/p.png",
            ],
            root,
        );
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(stdout(&out).contains("replayed 64 frames of a Pupil Labs (Cloud / Neon export) recording (130 gaze samples sent, 9 of them missing)"), "{}", stdout(&out));
        let rows = timeline(&root.join("p.csv"));
        assert_eq!(rows.len(), FRAMES);
        for (i, r) in rows.iter().enumerate() {
            assert!(
                (num(r, "timestamp_s") - i as f64 / 30.0).abs() < 1e-4,
                "times from world_timestamps.csv: {r:?}"
            );
            let want = if (10..=13).contains(&i) || i == 30 || i == 31 {
                "invalid"
            } else {
                "valid"
            };
            assert_eq!(r["gaze_status"], want, "frame {i}: {r:?}");
            if want == "valid" {
                assert!(
                    (num(r, "gaze_x_px") - pupil_x(2 * i as i64)).abs() < 0.006,
                    "pixels as recorded, frame {i}: {r:?}"
                );
                assert!((num(r, "gaze_y_px") - 44.25).abs() < 0.006);
            }
        }
        assert_hits_need_gaze(&rows);
        assert_figure(&root.join("fig/p.png"));
        assert_eq!(
            snapshot(&rec),
            before,
            "the recording is never written into"
        );
        rt.block_on(server.shutdown());
    }
}
