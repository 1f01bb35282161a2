//! The `gazegate dataset synth` folder: `gaze.csv` (`image,gx,gy,box`), one row per frame in
//! order, the image path relative to the folder, gaze normalised, an empty `gx` / `gy` a missing
//! sample. The layout has no times: frame `i` is at `i / fps`, and its gaze sample at the same
//! instant.

use std::path::Path;

use crate::error::{Error, Result};
use crate::table::Table;
use crate::{FrameSource, GazeSample, GazeUnits, Layout, Recording};

pub use crate::format::GAZE_CSV;

/// Read a synth folder with frames at `fps`.
pub fn read(dir: &Path, fps: f64) -> Result<Recording> {
    let path = crate::inside::own_file(dir, GAZE_CSV)?;
    if !(fps.is_finite() && fps > 0.0) {
        return Err(Error::Invalid {
            path,
            message: format!("frame rate {fps} must be positive"),
        });
    }
    let table = Table::open(&path)?;
    if !table.has("image") && table.has("t_s") {
        return Err(Error::Invalid {
            path,
            message: format!(
                "has timed gaze (`t_s`) but the folder has no {}",
                crate::format::FRAMES_CSV
            ),
        });
    }
    let (ci, cx, cy) = (
        table.column("image")?,
        table.column("gx")?,
        table.column("gy")?,
    );
    let mut frames = Vec::new();
    let mut gaze = Vec::new();
    for row in table.rows() {
        let row = row?;
        let file = row.str(ci);
        if file.is_empty() {
            return Err(row.error("`image` is empty"));
        }
        let t_s = frames.len() as f64 / fps;
        let point = match (row.opt_f64(cx)?, row.opt_f64(cy)?) {
            (Some(x), Some(y)) => Some((x, y)),
            _ => None,
        };
        frames.push((
            t_s,
            crate::inside::named_inside(dir, file, &path, Some(row.line()))?,
        ));
        gaze.push(GazeSample { t_s, point });
    }
    if frames.is_empty() {
        return Err(Error::Invalid {
            path,
            message: "no frames".into(),
        });
    }
    Ok(Recording {
        dir: dir.to_path_buf(),
        layout: Layout::DatasetSynth,
        units: GazeUnits::Normalized,
        gaze,
        scene_size: None,
        frames: FrameSource::Images(frames),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_become_frames_at_the_given_rate_with_their_own_gaze() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(GAZE_CSV),
            "image,gx,gy,box\na.jpg,0.5,0.25,0\nb.jpg,,,\n",
        )
        .unwrap();
        let r = read(dir.path(), 50.0).unwrap();
        assert_eq!(
            r.gaze,
            [
                GazeSample {
                    t_s: 0.0,
                    point: Some((0.5, 0.25))
                },
                GazeSample {
                    t_s: 0.02,
                    point: None
                }
            ]
        );
        assert_eq!(r.frame_name(1), "b.jpg");
    }

    #[test]
    fn a_bad_number_is_reported_at_its_line() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(GAZE_CSV),
            "image,gx,gy,box\na.jpg,0.5,0.25,0\nb.jpg,half,0.1,\n",
        )
        .unwrap();
        let err = read(dir.path(), 25.0).unwrap_err().to_string();
        assert!(
            err.ends_with("gaze.csv:3: `gx` \"half\" is not a finite number"),
            "{err}"
        );
        std::fs::write(dir.path().join(GAZE_CSV), "image,x,y\n").unwrap();
        let err = read(dir.path(), 25.0).unwrap_err().to_string();
        assert!(err.contains("gaze.csv:1: no `gx` column"), "{err}");
    }

    #[test]
    fn an_image_outside_the_folder_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(GAZE_CSV),
            "image,gx,gy\na.jpg,0.5,0.5\n../b.jpg,0.5,0.5\n",
        )
        .unwrap();
        let err = read(dir.path(), 25.0).unwrap_err().to_string();
        assert!(
            err.ends_with(&format!(
                "gaze.csv:3: names `../b.jpg`, which climbs out (`..`) of {}",
                dir.path().display()
            )),
            "{err}"
        );
    }
}
