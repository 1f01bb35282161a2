//! A Tobii Pro Glasses 3 recording folder (domain.md 1.1-1.2; glassesTools' `tobii_G3.py`,
//! g3pylib's `recording.py`):
//! - `recording.g3`: JSON naming the scene video (`scenecamera.file`, default `scenevideo.mp4`)
//!   and the gaze file (`gaze.file`, default `gazedata.gz`), with the scene camera's
//!   `camera-calibration.resolution` [w, h];
//! - `gazedata.gz`: gzip'd JSON lines, one sample each: `{"type":"gaze","timestamp":s,
//!   "data":{"gaze2d":[x,y],...}}`, `gaze2d` normalised to the scene frame, origin top-left. An
//!   empty `data` object is a missing sample; lines of another `type` are skipped (glassesTools
//!   does the same); a sample without `gaze2d` (eye data only) is missing too;
//! - the scene video, whose presentation timestamps are on the gaze clock (glassesTools applies
//!   no offset).

use std::io::{BufRead, Read};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result, io, parse};
use crate::{FrameSource, GazeSample, GazeUnits, Layout, Recording};

/// The marker file.
pub const RECORDING_G3: &str = "recording.g3";

/// Read a Glasses 3 folder (the video is opened only when frames are asked for).
pub fn read(dir: &Path) -> Result<Recording> {
    let meta_path = crate::inside::own_file(dir, RECORDING_G3)?;
    let bytes =
        gazegate_report::bounded::read(&meta_path, gazegate_report::bounded::FileBound::SMALL)
            .map_err(io(&meta_path))?;
    let meta: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| parse(&meta_path, e.line(), format!("not JSON: {e}")))?;
    if !meta.is_object() {
        return Err(parse(&meta_path, 1, "is not a JSON object"));
    }
    let file = |section: &str, default: &str| -> Result<PathBuf> {
        match &meta[section]["file"] {
            serde_json::Value::Null => crate::inside::own_file(dir, default),
            serde_json::Value::String(s) if !s.is_empty() => {
                crate::inside::named_inside(dir, s, &meta_path, None)
            }
            other => Err(Error::Invalid {
                path: meta_path.clone(),
                message: format!("`{section}.file` is {other}, not a file name"),
            }),
        }
    };
    let (video, gaze_path) = (
        file("scenecamera", "scenevideo.mp4")?,
        file("gaze", "gazedata.gz")?,
    );
    let resolution = &meta["scenecamera"]["camera-calibration"]["resolution"];
    let dim = |i: usize| resolution[i].as_u64().and_then(|d| u32::try_from(d).ok());
    let scene_size = dim(0).zip(dim(1));
    std::fs::metadata(&video).map_err(io(&video))?;
    let gaze = read_gazedata(&gaze_path)?;
    Ok(Recording {
        dir: dir.to_path_buf(),
        layout: Layout::TobiiGlasses3,
        units: GazeUnits::Normalized,
        gaze,
        scene_size,
        frames: FrameSource::Video {
            path: video,
            times: None,
        },
    })
}

/// How much of a `gazedata.gz` is read: its bytes are untrusted, and gzip turns a few kilobytes
/// into gigabytes, or into one line without end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GazedataLimits {
    /// The longest line, in bytes (a Glasses 3 sample is about 400).
    pub line_bytes: usize,
    /// All lines together, decompressed.
    pub total_bytes: u64,
    /// Gaze samples at most: the byte limit alone let 1 GiB of 26-byte lines become 40 million
    /// samples, and the recording built from them grew past 20 GB (found by the long fuzz run).
    pub samples: usize,
}

impl Default for GazedataLimits {
    /// 64 KiB a line; 1 GiB in all (at about 350 bytes a sample, nine hours at 100 Hz); four
    /// million samples (eleven hours at 100 Hz).
    fn default() -> Self {
        Self {
            line_bytes: 64 << 10,
            total_bytes: 1 << 30,
            samples: 4_000_000,
        }
    }
}

/// Read `gazedata.gz` (gzip'd JSON lines) into time-ordered samples, within the default
/// [`GazedataLimits`].
pub fn read_gazedata(path: &Path) -> Result<Vec<GazeSample>> {
    read_gazedata_with(path, GazedataLimits::default())
}

/// [`read_gazedata`] within `limits`: a longer line is [`Error::LineTooLong`], more data
/// [`Error::TooLarge`], each found before more than the limit is held in memory.
pub fn read_gazedata_with(path: &Path, limits: GazedataLimits) -> Result<Vec<GazeSample>> {
    // The compressed file within the decompressed bound too (a regular file, not a device).
    let file = gazegate_report::bounded::open(
        path,
        gazegate_report::bounded::FileBound::of(limits.total_bytes),
    )
    .map_err(io(path))?;
    let decoded = flate2::read::MultiGzDecoder::new(std::io::BufReader::new(file));
    // One byte past the limit tells "exactly the limit" from "more".
    let mut reader = std::io::BufReader::new(decoded.take(limits.total_bytes.saturating_add(1)));
    let (mut samples, mut line, mut total) = (Vec::new(), Vec::new(), 0u64);
    for n in 1.. {
        line.clear();
        let cap = (limits.line_bytes as u64).saturating_add(1);
        let read = (&mut reader)
            .take(cap)
            .read_until(b'\n', &mut line)
            .map_err(|e| {
                parse(
                    path,
                    n,
                    format!("cannot read (is it gzip'd JSON lines?): {e}"),
                )
            })?;
        if read == 0 {
            break;
        }
        total += read as u64;
        if total > limits.total_bytes {
            return Err(Error::TooLarge {
                path: path.to_path_buf(),
                limit: limits.total_bytes,
            });
        }
        let text = line.strip_suffix(b"\n").unwrap_or(&line);
        let text = text.strip_suffix(b"\r").unwrap_or(text);
        if text.len() > limits.line_bytes {
            return Err(Error::LineTooLong {
                path: path.to_path_buf(),
                line: n,
                limit: limits.line_bytes,
            });
        }
        let text = std::str::from_utf8(text)
            .map_err(|e| parse(path, n, format!("not UTF-8 text: {e}")))?;
        if text.trim().is_empty() {
            continue;
        }
        if let Some(s) = parse_line(text).map_err(|m| parse(path, n, m))? {
            if samples.len() == limits.samples {
                return Err(Error::TooManySamples {
                    path: path.to_path_buf(),
                    limit: limits.samples,
                });
            }
            samples.push(s);
        }
    }
    crate::sort_by_time(&mut samples);
    Ok(samples)
}

/// One `gazedata` line: `Ok(None)` for a line of another type.
fn parse_line(line: &str) -> std::result::Result<Option<GazeSample>, String> {
    let v: serde_json::Value = serde_json::from_str(line).map_err(|e| format!("not JSON: {e}"))?;
    if !v.is_object() {
        return Err("not a JSON object".into());
    }
    match v.get("type") {
        Some(serde_json::Value::String(t)) if t != "gaze" => return Ok(None),
        Some(serde_json::Value::String(_)) | None => {}
        Some(other) => return Err(format!("`type` is {other}, not a string")),
    }
    let t_s = match v.get("timestamp").and_then(serde_json::Value::as_f64) {
        Some(t) if t.is_finite() => t,
        _ => return Err("no numeric `timestamp`".into()),
    };
    let data = v
        .get("data")
        .and_then(serde_json::Value::as_object)
        .ok_or("no `data` object")?;
    let point = match data.get("gaze2d") {
        // Empty `data` is Tobii's missing sample; eye data without a scene point is one too.
        None | Some(serde_json::Value::Null) => None,
        Some(g) => {
            let xy = g
                .as_array()
                .filter(|a| a.len() == 2)
                .and_then(|a| Some((a[0].as_f64()?, a[1].as_f64()?)));
            match xy {
                Some(p) => Some(p),
                None => return Err(format!("`data.gaze2d` is {g}, not [x, y]")),
            }
        }
    };
    Ok(Some(GazeSample { t_s, point }))
}

#[cfg(test)]
pub(crate) mod tests {
    use std::io::Write;

    use super::*;

    /// `recording.g3`, `gazedata.gz` with `lines`, and a placeholder `scenevideo.mp4`.
    pub(crate) fn write_tobii_files(dir: &Path, lines: &[&str]) {
        std::fs::write(
            dir.join(RECORDING_G3),
            r#"{"name":"t","duration":1.0,"scenecamera":{"file":"scenevideo.mp4","camera-calibration":{"resolution":[1920,1080]}},"gaze":{"file":"gazedata.gz"}}"#,
        )
        .unwrap();
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        for l in lines {
            writeln!(gz, "{l}").unwrap();
        }
        std::fs::write(dir.join("gazedata.gz"), gz.finish().unwrap()).unwrap();
        std::fs::write(dir.join("scenevideo.mp4"), b"").unwrap();
    }

    #[test]
    fn samples_missing_ones_and_other_types_are_read_as_tobii_writes_them() {
        let dir = tempfile::tempdir().unwrap();
        write_tobii_files(
            dir.path(),
            &[
                r#"{"type":"gaze","timestamp":0.04,"data":{"gaze2d":[0.5,0.25],"gaze3d":[1,2,3],"eyeleft":{},"eyeright":{"pupildiameter":3.1}}}"#,
                r#"{"type":"gaze","timestamp":0.02,"data":{}}"#,
                r#"{"type":"syncport","timestamp":0.03,"data":{"direction":"in","value":1}}"#,
                "",
                r#"{"type":"gaze","timestamp":0.06,"data":{"eyeleft":{"pupildiameter":3.0}}}"#,
            ],
        );
        let r = crate::open(dir.path()).unwrap();
        assert_eq!(r.layout, Layout::TobiiGlasses3);
        assert_eq!(r.scene_size, Some((1920, 1080)));
        assert_eq!(
            r.gaze,
            [
                GazeSample {
                    t_s: 0.02,
                    point: None
                },
                GazeSample {
                    t_s: 0.04,
                    point: Some((0.5, 0.25))
                },
                GazeSample {
                    t_s: 0.06,
                    point: None
                },
            ]
        );
        assert_eq!(r.video(), Some(dir.path().join("scenevideo.mp4").as_path()));
        assert_eq!(r.frame_name(3), "scenevideo.mp4#3");
    }

    #[test]
    fn malformed_lines_are_named_by_file_and_line() {
        let cases = [
            (
                r#"{"type":"gaze","timestamp":0.1,"data":{"gaze2d":[0.5]}}"#,
                "`data.gaze2d` is [0.5], not [x, y]",
            ),
            (r#"{"type":"gaze","data":{}}"#, "no numeric `timestamp`"),
            (r#"{"type":"gaze","timestamp":0.1}"#, "no `data` object"),
            (
                r#"{"type":"gaze","timestamp":0.1,"data":{"gaze2d":[0.5,"a"]}}"#,
                "not [x, y]",
            ),
            (r#"{"type":"gaze","timestamp":0.1,"da"#, "not JSON"),
            ("[1, 2]", "not a JSON object"),
        ];
        for (bad, want) in cases {
            let dir = tempfile::tempdir().unwrap();
            write_tobii_files(
                dir.path(),
                &[r#"{"type":"gaze","timestamp":0.0,"data":{}}"#, bad],
            );
            let err = crate::open(dir.path()).unwrap_err().to_string();
            assert!(
                err.contains("gazedata.gz:2: ") && err.contains(want),
                "{bad}: {err}"
            );
        }
    }

    #[test]
    fn files_named_outside_the_recording_folder_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        write_tobii_files(dir.path(), &[]);
        for (section, name) in [
            ("scenecamera", "/etc/passwd"),
            ("gaze", "../gazedata.gz"),
            ("gaze", "a/../../b.gz"),
        ] {
            let meta = format!(r#"{{"{section}":{{"file":"{name}"}}}}"#);
            std::fs::write(dir.path().join(RECORDING_G3), meta).unwrap();
            let err = crate::open(dir.path()).unwrap_err();
            assert!(matches!(err, Error::OutsideFolder { .. }), "{err}");
            let msg = err.to_string();
            let file = dir.path().join(RECORDING_G3).display().to_string();
            assert!(
                msg.starts_with(&format!("{file}: names `{name}`, which ")),
                "{msg}"
            );
            assert!(msg.ends_with(&dir.path().display().to_string()), "{msg}");
        }
    }

    #[test]
    fn default_files_linked_out_of_the_folder_are_refused_in_every_layout() {
        // A Tobii folder whose gazedata.gz (the default name: no `file` given) links outside was
        // followed; named files were already checked.
        let outside = tempfile::tempdir().unwrap();
        let dir = tempfile::tempdir().unwrap();
        write_tobii_files(dir.path(), &[]);
        std::fs::write(
            dir.path().join(RECORDING_G3),
            r#"{"scenecamera":{},"gaze":{}}"#,
        )
        .unwrap();
        let secret = outside.path().join("secret.gz");
        std::fs::rename(dir.path().join("gazedata.gz"), &secret).unwrap();
        std::os::unix::fs::symlink(&secret, dir.path().join("gazedata.gz")).unwrap();
        let err = crate::open(dir.path()).unwrap_err();
        assert!(matches!(err, Error::LinkOutside { .. }), "{err}");
        assert!(
            err.to_string()
                .contains("gazedata.gz: a symbolic link leading out of the recording folder"),
            "{err}"
        );
        // A link that stays inside the folder is fine.
        std::fs::remove_file(dir.path().join("gazedata.gz")).unwrap();
        std::fs::rename(&secret, dir.path().join("real.gz")).unwrap();
        std::os::unix::fs::symlink("real.gz", dir.path().join("gazedata.gz")).unwrap();
        crate::open(dir.path()).unwrap();
        // The marker itself, and the other layouts' own files.
        let cases: [(&[(&str, &str)], &str); 4] = [
            (&[(RECORDING_G3, "{}")], RECORDING_G3),
            (
                &[
                    (
                        "frames.csv",
                        "frame,t_s,file,phase\n0,0.0,frames/a.jpg,holding\n",
                    ),
                    ("gaze.csv", "t_s,gx,gy\n"),
                ],
                "gaze.csv",
            ),
            (
                &[
                    (
                        "frames.csv",
                        "frame,t_s,file,phase\n0,0.0,frames/a.jpg,holding\n",
                    ),
                    ("gaze.csv", "t_s,gx,gy\n"),
                    ("recording.json", "{}"),
                ],
                "recording.json",
            ),
            (&[("gaze.csv", "image,t_s,gx,gy\n")], "gaze.csv"),
        ];
        for (files, linked) in cases {
            let dir = tempfile::tempdir().unwrap();
            for (name, text) in files {
                let path = if *name == linked {
                    outside.path().join(name)
                } else {
                    dir.path().join(name)
                };
                std::fs::write(&path, text).unwrap();
                if *name == linked {
                    std::os::unix::fs::symlink(&path, dir.path().join(name)).unwrap();
                }
            }
            let err = crate::open(dir.path()).unwrap_err();
            assert!(matches!(err, Error::LinkOutside { .. }), "{linked}: {err}");
            assert!(err.to_string().contains(linked), "{err}");
        }
    }

    /// `gazedata.gz` of `bytes`, gzip'd.
    fn gzip(dir: &Path, bytes: &[u8]) -> PathBuf {
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        gz.write_all(bytes).unwrap();
        let path = dir.join("gazedata.gz");
        std::fs::write(&path, gz.finish().unwrap()).unwrap();
        path
    }

    #[test]
    fn a_line_without_end_stops_at_the_line_limit() {
        // Regression: a line without end was read whole before being parsed: 16 MiB here, from
        // 16 KiB of gzip, and as much as memory holds from a slightly larger file.
        let dir = tempfile::tempdir().unwrap();
        let path = gzip(dir.path(), &vec![b'['; 16 << 20]);
        assert!(std::fs::metadata(&path).unwrap().len() < 64 << 10);
        let err = read_gazedata(&path).unwrap_err();
        assert!(
            matches!(
                err,
                Error::LineTooLong {
                    line: 1,
                    limit: 65536,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(
            err.to_string(),
            format!("{}:1: line longer than 65536 bytes", path.display())
        );
    }

    #[test]
    fn a_gzip_bomb_stops_at_the_size_limit() {
        // Regression: the decompressed size had no bound. Blank lines pass the line limit;
        // only the total stops them. (A small total keeps the test quick; the default is 1 GiB.)
        let dir = tempfile::tempdir().unwrap();
        let path = gzip(dir.path(), &vec![b'\n'; 8 << 20]);
        let limits = GazedataLimits {
            total_bytes: 1 << 20,
            ..GazedataLimits::default()
        };
        let err = read_gazedata_with(&path, limits).unwrap_err();
        assert!(
            matches!(err, Error::TooLarge { limit: 1048576, .. }),
            "{err}"
        );
        assert!(
            err.to_string()
                .ends_with("gazedata.gz: decompresses to more than 1048576 bytes; refused"),
            "{err}"
        );
        let path = gzip(dir.path(), &[b'\n'; 1000]);
        let exact = GazedataLimits {
            total_bytes: 1000,
            line_bytes: 0,
            ..GazedataLimits::default()
        };
        assert_eq!(
            read_gazedata_with(&path, exact).unwrap(),
            [],
            "exactly the limit is accepted"
        );
        let under = GazedataLimits {
            total_bytes: 999,
            line_bytes: 0,
            ..GazedataLimits::default()
        };
        assert!(matches!(
            read_gazedata_with(&path, under),
            Err(Error::TooLarge { .. })
        ));
    }

    #[test]
    fn samples_past_the_cap_are_refused() {
        // Regression: short lines within the byte limit could be tens of millions of samples.
        let dir = tempfile::tempdir().unwrap();
        let line = b"{\"timestamp\":0.5,\"data\":{}}\n";
        let path = gzip(dir.path(), &line.repeat(11));
        let limits = GazedataLimits {
            samples: 10,
            ..GazedataLimits::default()
        };
        let err = read_gazedata_with(&path, limits).unwrap_err();
        assert!(
            err.to_string()
                .ends_with("gazedata.gz: more than 10 gaze samples; refused"),
            "{err}"
        );
        let limits = GazedataLimits {
            samples: 11,
            ..GazedataLimits::default()
        };
        assert_eq!(
            read_gazedata_with(&path, limits).unwrap().len(),
            11,
            "exactly the cap is accepted"
        );
    }

    #[test]
    fn a_broken_recording_g3_or_a_missing_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        write_tobii_files(dir.path(), &[]);
        std::fs::write(dir.path().join(RECORDING_G3), "{\n\"name\": }").unwrap();
        let err = crate::open(dir.path()).unwrap_err().to_string();
        assert!(err.contains("recording.g3:2: not JSON"), "{err}");
        write_tobii_files(dir.path(), &[]);
        std::fs::remove_file(dir.path().join("scenevideo.mp4")).unwrap();
        let err = crate::open(dir.path()).unwrap_err().to_string();
        assert!(err.contains("scenevideo.mp4"), "{err}");
        write_tobii_files(dir.path(), &[]);
        std::fs::write(dir.path().join("gazedata.gz"), b"plain text, not gzip\n").unwrap();
        let err = crate::open(dir.path()).unwrap_err().to_string();
        assert!(err.contains("gazedata.gz:1: cannot read"), "{err}");
    }
}
