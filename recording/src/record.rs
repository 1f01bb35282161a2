//! The `gazegate dataset record` folder: `frames.csv` (`frame,t_s,file,phase`: one row per
//! scene frame, its time and its image under `frames/`), `gaze.csv` (`t_s,gx,gy` at the
//! tracker's own rate, normalised like Tobii `gaze2d`, both empty for a lost sample) and
//! `recording.json` (the configuration; its `width` / `height` give the scene size).

use gazegate_report::bounded::FileBound;
use std::path::Path;

use crate::error::{Error, Result};
use crate::table::Table;
use crate::{FrameSource, GazeSample, GazeUnits, Layout, Recording};

pub use crate::format::FRAMES_CSV;

/// Read a `dataset record` folder.
pub fn read(dir: &Path) -> Result<Recording> {
    let own = |name: &str| crate::inside::own_file(dir, name);
    let frames_path = own(FRAMES_CSV)?;
    let table = Table::open(&frames_path)?;
    let (ct, cf) = (table.column("t_s")?, table.column("file")?);
    let mut frames = Vec::new();
    let mut last = f64::NEG_INFINITY;
    for row in table.rows() {
        let row = row?;
        let t_s = row.f64(ct)?;
        if t_s < last {
            return Err(row.error(format!(
                "frame time {t_s} is before the previous frame's ({last})"
            )));
        }
        last = t_s;
        let file = row.str(cf);
        if file.is_empty() {
            return Err(row.error("`file` is empty"));
        }
        frames.push((
            t_s,
            crate::inside::named_inside(dir, file, &frames_path, Some(row.line()))?,
        ));
    }
    if frames.is_empty() {
        return Err(Error::Invalid {
            path: frames_path,
            message: "no frames".into(),
        });
    }
    let gaze = read_gaze(&own(crate::format::GAZE_CSV)?)?;
    Ok(Recording {
        dir: dir.to_path_buf(),
        layout: Layout::DatasetRecord,
        units: GazeUnits::Normalized,
        gaze,
        scene_size: scene_size(&own("recording.json")?)?,
        frames: FrameSource::Images(frames),
    })
}

/// `t_s,gx,gy` rows; empty coordinates are a lost sample.
fn read_gaze(path: &Path) -> Result<Vec<GazeSample>> {
    let table = Table::open(path)?;
    let (ct, cx, cy) = (
        table.column("t_s")?,
        table.column("gx")?,
        table.column("gy")?,
    );
    let mut gaze = Vec::new();
    for row in table.rows() {
        let row = row?;
        let point = match (row.opt_f64(cx)?, row.opt_f64(cy)?) {
            (Some(x), Some(y)) => Some((x, y)),
            (None, None) => None,
            _ => return Err(row.error("one of `gx`, `gy` is empty: both or neither")),
        };
        gaze.push(GazeSample {
            t_s: row.f64(ct)?,
            point,
        });
    }
    crate::sort_by_time(&mut gaze);
    Ok(gaze)
}

/// `config.width` x `config.height` of `recording.json`; a missing file is no error (it is
/// only informative), a malformed one is.
fn scene_size(path: &Path) -> Result<Option<(u32, u32)>> {
    let bytes = match gazegate_report::bounded::read(path, FileBound::SMALL) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(crate::error::io(path)(e)),
    };
    let v: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| crate::error::parse(path, e.line(), format!("not JSON: {e}")))?;
    let dim = |k: &str| v["config"][k].as_u64().and_then(|d| u32::try_from(d).ok());
    Ok(dim("width").zip(dim("height")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(frames: &str, gaze: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(FRAMES_CSV), frames).unwrap();
        std::fs::write(dir.path().join("gaze.csv"), gaze).unwrap();
        dir
    }

    #[test]
    fn frames_and_gaze_keep_their_own_times() {
        let dir = folder(
            "frame,t_s,file,phase\n0,0.000000,frames/frame_000000.jpg,holding\n1,0.040000,frames/frame_000001.jpg,holding\n",
            "t_s,gx,gy\n0.020000,0.5,0.5\n0.000000,0.25,0.75\n0.040000,,\n",
        );
        std::fs::write(
            dir.path().join("recording.json"),
            r#"{"config":{"width":320,"height":240}}"#,
        )
        .unwrap();
        let r = crate::open(dir.path()).unwrap();
        assert_eq!(r.layout, Layout::DatasetRecord);
        assert_eq!(r.scene_size, Some((320, 240)));
        let FrameSource::Images(f) = &r.frames else {
            panic!()
        };
        assert_eq!(f.iter().map(|(t, _)| *t).collect::<Vec<_>>(), [0.0, 0.04]);
        assert_eq!(
            r.gaze.iter().map(|g| g.t_s).collect::<Vec<_>>(),
            [0.0, 0.02, 0.04],
            "sorted by time"
        );
        assert_eq!(r.gaze[2].point, None);
        assert_eq!(r.frame_name(1), "frames/frame_000001.jpg");
    }

    #[test]
    fn files_linked_to_a_device_or_past_their_bound_are_named_errors_not_aborts() {
        let frames = "frame,t_s,file,phase\n0,0.0,frames/frame_000000.jpg,holding\n";
        let dir = folder(frames, "t_s,gx,gy\n0.0,0.5,0.5\n");
        let (gaze, json) = (
            dir.path().join("gaze.csv"),
            dir.path().join("recording.json"),
        );
        // gaze.csv linked to /dev/zero aborted: `memory allocation of 4294967296 bytes failed`.
        // Such a link leaves the folder (item 9); a device or pipe inside it is no regular file.
        std::fs::remove_file(&gaze).unwrap();
        std::os::unix::fs::symlink("/dev/zero", &gaze).unwrap();
        let e = crate::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("gaze.csv") && e.contains("leading out of the recording folder"),
            "{e}"
        );
        std::fs::remove_file(&gaze).unwrap();
        let mkfifo = |p: &Path| {
            let status = std::process::Command::new("mkfifo").arg(p).status();
            status.unwrap().success()
        };
        assert!(mkfifo(&gaze));
        let e = crate::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("gaze.csv") && e.contains("not a regular file"),
            "{e}"
        );
        // A regular gaze.csv whose line never ends stops at the line bound.
        std::fs::remove_file(&gaze).unwrap();
        std::fs::write(&gaze, format!("t_s,gx,gy\n0.0,{}", "5".repeat(100 << 10))).unwrap();
        let e = crate::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("gaze.csv") && e.contains("a line longer than 65536 bytes"),
            "{e}"
        );
        // recording.json read 2.1 GB until the memory limit: now 16 MiB at most, from stat.
        std::fs::write(&gaze, "t_s,gx,gy\n0.0,0.5,0.5\n").unwrap();
        assert!(mkfifo(&json));
        let e = crate::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("recording.json") && e.contains("not a regular file"),
            "{e}"
        );
        std::fs::remove_file(&json).unwrap();
        let big = std::fs::File::create(&json).unwrap();
        big.set_len((16 << 20) + 1).unwrap(); // sparse: nothing written
        let e = crate::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("recording.json") && e.contains("more than the 16777216 bytes"),
            "{e}"
        );
    }

    #[test]
    fn malformed_lines_are_named_by_file_and_line() {
        let d = folder(
            "frame,t_s,file,phase\n0,0.0,a.jpg,x\n1,soon,b.jpg,x\n",
            "t_s,gx,gy\n",
        );
        let e = read(d.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("frames.csv:3: `t_s` \"soon\" is not a finite number"),
            "{e}"
        );
        let d = folder(
            "frame,t_s,file,phase\n0,0.0,a.jpg,x\n",
            "t_s,gx,gy\n0.0,0.5,0.5\n0.02,0.5,\n",
        );
        let e = read(d.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("gaze.csv:3: one of `gx`, `gy` is empty: both or neither"),
            "{e}"
        );
        let d = folder(
            "frame,t_s,file,phase\n0,0.1,a.jpg,x\n1,0.05,b.jpg,x\n",
            "t_s,gx,gy\n",
        );
        let e = read(d.path()).unwrap_err().to_string();
        assert!(e.contains("frames.csv:3: frame time 0.05 is before"), "{e}");
        let d = folder("frame,t_s,file,phase\n0,inf,a.jpg,x\n", "t_s,gx,gy\n");
        assert!(
            read(d.path())
                .unwrap_err()
                .to_string()
                .contains("frames.csv:2:")
        );
    }

    #[test]
    fn frame_files_outside_the_recording_folder_are_refused() {
        for name in ["/etc/passwd", "../x.jpg", "frames/../../x.jpg"] {
            let d = folder(
                &format!("frame,t_s,file,phase\n0,0.0,a.jpg,x\n1,0.04,{name},x\n"),
                "t_s,gx,gy\n",
            );
            let err = read(d.path()).unwrap_err();
            assert!(
                matches!(err, Error::OutsideFolder { line: Some(3), .. }),
                "{err}"
            );
            let msg = err.to_string();
            let file = d.path().join(FRAMES_CSV).display().to_string();
            assert!(
                msg.starts_with(&format!("{file}:3: names `{name}`, which ")),
                "{msg}"
            );
        }
    }
}
