//! Fuzzing of the recording readers through `gazegate_recording::open`, the entry point of
//! `gazegate replay` and the live demo: each layout's files as arbitrary bytes and as mutations of
//! valid ones. Every outcome must be a recording whose times are finite and sorted and whose frame
//! files lie inside the folder, or an error naming a file of the folder; a panic fails the
//! property. `GAZEGATE_FUZZ_CASES=10000` for the long run (docs/hardening.md, "Hardening:
//! parsers").

use std::io::Write;
use std::path::{Component, Path};

use gazegate_fuzz::{mutated, mutated_json, noise};
use gazegate_recording::FrameSource;
use proptest::prelude::*;

const TOBII_G3: &str = r#"{"name":"t","duration":1.0,"scenecamera":{"file":"scenevideo.mp4","camera-calibration":{"resolution":[1920,1080]}},"gaze":{"file":"gazedata.gz"}}"#;
const GAZEDATA: [&str; 3] = [
    r#"{"type":"gaze","timestamp":0.04,"data":{"gaze2d":[0.5,0.25],"gaze3d":[1,2,3],"eyeleft":{},"eyeright":{"pupildiameter":3.1}}}"#,
    r#"{"type":"gaze","timestamp":0.02,"data":{}}"#,
    r#"{"type":"syncport","timestamp":0.03,"data":{"direction":"in","value":1}}"#,
];
const CLOUD_WORLD: &str =
    "section id,recording id,timestamp [ns]\ns,r,1700000000123456789\ns,r,1700000000156790122\n";
const CLOUD_GAZE: &str = "section id,recording id,timestamp [ns],gaze x [px],gaze y [px],worn,fixation id,blink id\ns,r,1700000000118456789,800.5,600.25,1.0,1,\ns,r,1700000000128456789,801,601,1.0,,7\ns,r,1700000000133456789,802,602,0.0,,\n";
const PLAYER_WORLD: &str = "# timestamps [seconds],pts\n100.5,0\n100.54,1024\n";
const PLAYER_GAZE: &str = "gaze_timestamp,world_index,confidence,norm_pos_x,norm_pos_y\n100.51,0,0.99,0.25,0.25\n100.53,1,0.3,0.5,0.5\n";
const RECORD_FRAMES: &str = "frame,t_s,file,phase\n0,0.000000,frames/frame_000000.jpg,holding\n1,0.040000,frames/frame_000001.jpg,holding\n";
const RECORD_GAZE: &str = "t_s,gx,gy\n0.020000,0.5,0.5\n0.000000,0.25,0.75\n0.040000,,\n";
const RECORD_JSON: &str = r#"{"config":{"width":320,"height":240}}"#;
const SYNTH_GAZE: &str = "image,gx,gy,box\na.jpg,0.5,0.25,0\nframes/b.jpg,,,\n";

/// A CSV file's bytes: mostly a mutation of `valid`, sometimes `valid` itself or noise.
fn csv(valid: &'static str) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        4 => mutated(valid.to_string(), ',').prop_map(String::into_bytes),
        1 => Just(valid.as_bytes().to_vec()),
        1 => noise(512),
    ]
}

/// A JSON file's bytes, the same way, mutated by value.
fn json(valid: &'static str) -> impl Strategy<Value = Vec<u8>> {
    let value: serde_json::Value = serde_json::from_str(valid).expect("valid JSON");
    prop_oneof![
        4 => mutated_json(value).prop_map(String::into_bytes),
        1 => Just(valid.as_bytes().to_vec()),
        1 => noise(512),
    ]
}

/// `gazedata.gz`'s JSON lines: one line mutated by value, or lines edited, or noise; then
/// gzip'd, or (one time in eight) left raw.
fn gazedata() -> impl Strategy<Value = Vec<u8>> {
    let valid = GAZEDATA.join("\n");
    let one_line = (
        0usize..3,
        mutated_json(serde_json::from_str(GAZEDATA[0]).unwrap()),
    )
        .prop_map(|(i, line)| {
            let mut lines = GAZEDATA.map(String::from);
            lines[i] = line;
            lines.join("\n")
        });
    let text = prop_oneof![3 => one_line.prop_map(String::into_bytes), 2 => mutated(valid, ',').prop_map(String::into_bytes), 1 => noise(512)];
    (text, 0u8..8).prop_map(|(bytes, raw)| {
        if raw == 0 {
            return bytes;
        }
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(&bytes).unwrap();
        gz.finish().unwrap()
    })
}

/// Write `files` into a fresh folder and open it as a recording.
fn recording_holds(files: &[(&str, &[u8])]) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().unwrap();
    for (name, bytes) in files {
        std::fs::write(dir.path().join(name), bytes).unwrap();
    }
    let root = dir.path();
    match gazegate_recording::open(root) {
        Ok(r) => {
            for w in r.gaze.windows(2) {
                prop_assert!(w[0].t_s <= w[1].t_s, "gaze out of order");
            }
            for g in &r.gaze {
                prop_assert!(g.t_s.is_finite(), "{g:?}");
                prop_assert!(
                    g.point.is_none_or(|(x, y)| x.is_finite() && y.is_finite()),
                    "{g:?}"
                );
            }
            match &r.frames {
                FrameSource::Images(frames) => {
                    for (t, path) in frames {
                        prop_assert!(t.is_finite());
                        prop_assert!(
                            inside(root, path),
                            "{} outside {}",
                            path.display(),
                            root.display()
                        );
                    }
                    // Decoding: the frame files are missing or not images; each error names one.
                    for frame in r.frames().unwrap().take(2) {
                        if let Err(e) = frame {
                            prop_assert!(
                                e.to_string().contains(&root.display().to_string()),
                                "{e}"
                            );
                        }
                    }
                }
                FrameSource::Video { path, times } => {
                    prop_assert!(inside(root, path));
                    if let Some((times, _)) = times {
                        prop_assert!(times.iter().all(|t| t.is_finite()));
                    }
                }
            }
        }
        Err(e) => prop_assert!(e.to_string().contains(&root.display().to_string()), "{e}"),
    }
    Ok(())
}

fn inside(root: &Path, path: &Path) -> bool {
    path.starts_with(root) && !path.components().any(|c| c == Component::ParentDir)
}

proptest! {
    #![proptest_config(gazegate_fuzz::config())]

    #[test]
    fn tobii_glasses_3(g3 in json(TOBII_G3), gaze in gazedata()) {
        recording_holds(&[("recording.g3", &g3), ("gazedata.gz", &gaze), ("scenevideo.mp4", b"")])?;
    }

    #[test]
    fn pupil_cloud(world in csv(CLOUD_WORLD), gaze in csv(CLOUD_GAZE)) {
        recording_holds(&[("world_timestamps.csv", &world), ("gaze.csv", &gaze), ("abcd_0-1000.mp4", b"")])?;
    }

    #[test]
    fn pupil_player(world in csv(PLAYER_WORLD), gaze in csv(PLAYER_GAZE)) {
        recording_holds(&[("world_timestamps.csv", &world), ("gaze_positions.csv", &gaze), ("world.mp4", b"")])?;
    }

    #[test]
    fn dataset_record(frames in csv(RECORD_FRAMES), gaze in csv(RECORD_GAZE), config in json(RECORD_JSON)) {
        recording_holds(&[("frames.csv", &frames), ("gaze.csv", &gaze), ("recording.json", &config)])?;
    }

    #[test]
    fn dataset_synth(gaze in csv(SYNTH_GAZE)) {
        recording_holds(&[("gaze.csv", &gaze)])?;
    }
}

#[test]
fn the_valid_recordings_open_unmutated() {
    let gz = {
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(GAZEDATA.join("\n").as_bytes()).unwrap();
        gz.finish().unwrap()
    };
    let layouts: [&[(&str, &[u8])]; 5] = [
        &[
            ("recording.g3", TOBII_G3.as_bytes()),
            ("gazedata.gz", &gz),
            ("scenevideo.mp4", b""),
        ],
        &[
            ("world_timestamps.csv", CLOUD_WORLD.as_bytes()),
            ("gaze.csv", CLOUD_GAZE.as_bytes()),
            ("a.mp4", b""),
        ],
        &[
            ("world_timestamps.csv", PLAYER_WORLD.as_bytes()),
            ("gaze_positions.csv", PLAYER_GAZE.as_bytes()),
            ("world.mp4", b""),
        ],
        &[
            ("frames.csv", RECORD_FRAMES.as_bytes()),
            ("gaze.csv", RECORD_GAZE.as_bytes()),
            ("recording.json", RECORD_JSON.as_bytes()),
        ],
        &[("gaze.csv", SYNTH_GAZE.as_bytes())],
    ];
    for files in layouts {
        let dir = tempfile::tempdir().unwrap();
        for (name, bytes) in files {
            std::fs::write(dir.path().join(name), bytes).unwrap();
        }
        let r = gazegate_recording::open(dir.path()).unwrap();
        assert!(r.gaze.len() >= 2, "{:?}", r.layout);
    }
}
