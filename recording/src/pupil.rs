//! A Pupil Labs export (domain.md 1.4; pupil-docs' data-format pages, glassesTools'
//! `pupilLabs.py`), in either of its two shapes:
//! - **Pupil Cloud / Neon** timeseries export: `world_timestamps.csv` (`timestamp [ns]`, one row
//!   per scene frame), `gaze.csv` (`timestamp [ns]`, `gaze x [px]`, `gaze y [px]`, scene pixels,
//!   origin top-left; a sample with `worn` 0 or a `blink id` is missing, as glassesTools marks it)
//!   and the scene video `<id>_<start>-<end>.mp4`;
//! - **Pupil Player** (Core) export: `world_timestamps.csv` (`# timestamps [seconds]`),
//!   `gaze_positions.csv` (`gaze_timestamp` s, `norm_pos_x` / `norm_pos_y` normalised with the
//!   origin bottom-left, so y is flipped here; `confidence` below 0.6, Pupil's default minimum,
//!   is a missing sample) and `world.mp4`.
//!
//! Times are made relative to the first scene frame (glassesTools' t = 0), so frame `i` is at
//! `world_timestamps[i] - world_timestamps[0]`, and video frame `i` pairs with row `i`.

use crate::inside::own_file;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result, io};
use crate::table::Table;
use crate::{FrameSource, GazeSample, GazeUnits, Layout, Recording};

/// The marker file: one row per scene frame.
pub const WORLD_TIMESTAMPS: &str = "world_timestamps.csv";

const NS: &str = "timestamp [ns]";
const SECONDS: &str = "# timestamps [seconds]";
/// Pupil Player's default minimum data confidence.
pub const MIN_CONFIDENCE: f64 = 0.6;

/// The two clocks a world timestamp file can be on.
enum Clock {
    /// Unix nanoseconds (Cloud / Neon); the first frame's.
    Nanos(i64),
    /// Seconds (Player); the first frame's.
    Seconds(f64),
}

/// Read a Pupil export.
pub fn read(dir: &Path) -> Result<Recording> {
    let world = own_file(dir, WORLD_TIMESTAMPS)?;
    let (times, clock) = read_world(&world)?;
    let (layout, units, gaze) = match clock {
        Clock::Nanos(t0) => {
            let path = own_file(dir, "gaze.csv")?;
            (
                Layout::PupilCloud,
                GazeUnits::Pixels,
                read_cloud_gaze(&path, t0)?,
            )
        }
        Clock::Seconds(t0) => {
            let path = own_file(dir, "gaze_positions.csv")?;
            (
                Layout::PupilPlayer,
                GazeUnits::Normalized,
                read_player_gaze(&path, t0)?,
            )
        }
    };
    Ok(Recording {
        dir: dir.to_path_buf(),
        layout,
        units,
        gaze,
        scene_size: None,
        frames: FrameSource::Video {
            path: scene_video(dir)?,
            times: Some((times, world)),
        },
    })
}

/// The first scene frame's Unix-nanosecond timestamp of a Cloud / Neon export (time 0 of the
/// recording's clock); a Pupil Player export (seconds) is refused.
pub(crate) fn first_frame_ns(dir: &Path) -> Result<i64> {
    let path = own_file(dir, WORLD_TIMESTAMPS)?;
    match read_world(&path)?.1 {
        Clock::Nanos(t0) => Ok(t0),
        Clock::Seconds(_) => Err(Error::Invalid {
            path,
            message: format!(
                "is a Pupil Player export (seconds), not the `{NS}` of a Cloud / Neon export"
            ),
        }),
    }
}

/// Frame times relative to the first, and the clock they were on.
fn read_world(path: &Path) -> Result<(Vec<f64>, Clock)> {
    let table = Table::open(path)?;
    let nanos = table.has(NS);
    let c = if nanos {
        table.column(NS)?
    } else {
        table
            .optional_column(SECONDS)
            .map_or_else(|| table.column(NS), Ok)?
    };
    let mut raw_ns = Vec::new();
    let mut raw_s = Vec::new();
    for row in table.rows() {
        let row = row?;
        // Compared in the file's own type: Unix nanoseconds differ below f64's resolution.
        let backwards = if nanos {
            let t = row.i64(c)?;
            raw_ns.push(t);
            raw_ns.len() > 1 && t < raw_ns[raw_ns.len() - 2]
        } else {
            let t = row.f64(c)?;
            raw_s.push(t);
            raw_s.len() > 1 && t < raw_s[raw_s.len() - 2]
        };
        if backwards {
            return Err(row.error("frame time goes backwards"));
        }
    }
    if raw_ns.is_empty() && raw_s.is_empty() {
        return Err(Error::Invalid {
            path: path.to_path_buf(),
            message: "no frames".into(),
        });
    }
    Ok(if nanos {
        let t0 = raw_ns[0];
        (
            raw_ns.iter().map(|&t| ns_to_s(t, t0)).collect(),
            Clock::Nanos(t0),
        )
    } else {
        let t0 = raw_s[0];
        // Times only increase, so the last is the furthest from the first.
        if raw_s.last().is_some_and(|&t| !(t - t0).is_finite()) {
            return Err(Error::Invalid {
                path: path.to_path_buf(),
                message: format!("frame times span more than f64 holds, from {t0}"),
            });
        }
        (raw_s.iter().map(|&t| t - t0).collect(), Clock::Seconds(t0))
    })
}

/// Nanoseconds since `t0` as seconds, exact in integers first (Unix ns exceed f64's 53 bits),
/// and in i128: two i64 timestamps can be further apart than i64 holds.
fn ns_to_s(t: i64, t0: i64) -> f64 {
    (i128::from(t) - i128::from(t0)) as f64 * 1e-9
}

fn read_cloud_gaze(path: &Path, t0: i64) -> Result<Vec<GazeSample>> {
    let table = Table::open(path)?;
    let (ct, cx, cy) = (
        table.column(NS)?,
        table.column("gaze x [px]")?,
        table.column("gaze y [px]")?,
    );
    let (worn, blink) = (
        table.optional_column("worn"),
        table.optional_column("blink id"),
    );
    let mut gaze = Vec::new();
    for row in table.rows() {
        let row = row?;
        let t_s = ns_to_s(row.i64(ct)?, t0);
        let not_worn = match worn {
            Some(c) => row.opt_f64(c)? == Some(0.0),
            None => false,
        };
        let blinking = blink.is_some_and(|c| !row.str(c).is_empty());
        let point = match (row.opt_f64(cx)?, row.opt_f64(cy)?) {
            (Some(x), Some(y)) if !not_worn && !blinking => Some((x, y)),
            _ => None,
        };
        gaze.push(GazeSample { t_s, point });
    }
    crate::sort_by_time(&mut gaze);
    Ok(gaze)
}

fn read_player_gaze(path: &Path, t0: f64) -> Result<Vec<GazeSample>> {
    let table = Table::open(path)?;
    let (ct, cx, cy) = (
        table.column("gaze_timestamp")?,
        table.column("norm_pos_x")?,
        table.column("norm_pos_y")?,
    );
    let conf = table.optional_column("confidence");
    let mut gaze = Vec::new();
    for row in table.rows() {
        let row = row?;
        let confident = match conf {
            Some(c) => row.opt_f64(c)?.is_some_and(|v| v >= MIN_CONFIDENCE),
            None => true,
        };
        let point = match (row.opt_f64(cx)?, row.opt_f64(cy)?) {
            // Pupil Core's normalised origin is bottom-left; gazegate's is top-left.
            (Some(x), Some(y)) if confident => Some((x, 1.0 - y)),
            _ => None,
        };
        let t_s = row.f64(ct)? - t0;
        // Two finite times can still be more than f64's range apart.
        if !t_s.is_finite() {
            return Err(row.error(format!(
                "`gaze_timestamp` is too far from the first frame's ({t0})"
            )));
        }
        gaze.push(GazeSample { t_s, point });
    }
    crate::sort_by_time(&mut gaze);
    Ok(gaze)
}

/// `world.mp4` (Player), else the folder's only `.mp4` (Cloud names it after the section).
fn scene_video(dir: &Path) -> Result<PathBuf> {
    let world = own_file(dir, "world.mp4")?;
    if world.is_file() {
        return Ok(world);
    }
    let mut videos: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x.eq_ignore_ascii_case("mp4")))
        .collect();
    for video in &videos {
        let name = video.file_name().map(|n| n.to_string_lossy().into_owned());
        own_file(dir, &name.unwrap_or_default())?;
    }
    videos.sort();
    match videos.len() {
        1 => Ok(videos.remove(0)),
        0 => Err(Error::Invalid {
            path: dir.to_path_buf(),
            message: "no scene video (*.mp4) beside world_timestamps.csv".into(),
        }),
        _ => Err(Error::Invalid {
            path: dir.to_path_buf(),
            message: format!(
                "several scene videos, which is the scene? {}",
                videos
                    .iter()
                    .map(|p| p
                        .file_name()
                        .unwrap_or_default()
                        .to_string_lossy()
                        .into_owned())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T0: i64 = 1_700_000_000_123_456_789;

    fn cloud(dir: &Path, gaze: &str) {
        let world = format!(
            "section id,recording id,timestamp [ns]\ns,r,{T0}\ns,r,{}\n",
            T0 + 33_333_333
        );
        std::fs::write(dir.join(WORLD_TIMESTAMPS), world).unwrap();
        std::fs::write(dir.join("gaze.csv"), gaze).unwrap();
        std::fs::write(dir.join("abcd1234_0-1000.mp4"), b"").unwrap();
    }

    const CLOUD_HEADER: &str = "section id,recording id,timestamp [ns],gaze x [px],gaze y [px],worn,fixation id,blink id,azimuth [deg],elevation [deg]\n";

    #[test]
    fn a_cloud_export_is_read_relative_to_the_first_frame_with_blinks_and_unworn_missing() {
        let dir = tempfile::tempdir().unwrap();
        let gaze = format!(
            "{CLOUD_HEADER}s,r,{},800.5,600.25,1.0,1,,0,0\ns,r,{},801,601,1.0,,7,0,0\ns,r,{},802,602,0.0,,,0,0\ns,r,{},803,603,1.0,,,0,0\n",
            T0 - 5_000_000,
            T0 + 5_000_000,
            T0 + 10_000_000,
            T0 + 15_000_000
        );
        cloud(dir.path(), &gaze);
        let r = crate::open(dir.path()).unwrap();
        assert_eq!(r.layout, Layout::PupilCloud);
        assert_eq!(r.units, GazeUnits::Pixels);
        let FrameSource::Video {
            path,
            times: Some((t, _)),
        } = &r.frames
        else {
            panic!("{:?}", r.frames)
        };
        assert!(path.ends_with("abcd1234_0-1000.mp4"));
        assert_eq!(t[0], 0.0);
        assert!(
            (t[1] - 0.033_333_333).abs() < 1e-12,
            "nanosecond precision kept: {}",
            t[1]
        );
        let pts: Vec<Option<(f64, f64)>> = r.gaze.iter().map(|g| g.point).collect();
        assert_eq!(
            pts,
            [Some((800.5, 600.25)), None, None, Some((803.0, 603.0))],
            "blink id 7 and worn 0 are missing"
        );
        assert!(
            (r.gaze[0].t_s + 0.005).abs() < 1e-12,
            "before the first frame: negative"
        );
        assert_eq!(r.frame_count(), Some(2));
    }

    #[test]
    fn a_player_export_flips_y_and_drops_low_confidence() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join(WORLD_TIMESTAMPS),
            "# timestamps [seconds],pts\n100.5,0\n100.54,1024\n",
        )
        .unwrap();
        std::fs::write(
            dir.path().join("gaze_positions.csv"),
            "gaze_timestamp,world_index,confidence,norm_pos_x,norm_pos_y\n100.51,0,0.99,0.25,0.25\n100.53,1,0.3,0.5,0.5\n",
        )
        .unwrap();
        std::fs::write(dir.path().join("world.mp4"), b"").unwrap();
        std::fs::write(dir.path().join("other.mp4"), b"").unwrap();
        let r = crate::open(dir.path()).unwrap();
        assert_eq!(r.layout, Layout::PupilPlayer);
        assert!(r.video().unwrap().ends_with("world.mp4"));
        assert_eq!(r.gaze[0].point, Some((0.25, 0.75)));
        assert!((r.gaze[0].t_s - 0.01).abs() < 1e-9);
        assert_eq!(r.gaze[1].point, None, "confidence 0.3");
    }

    #[test]
    fn timestamps_further_apart_than_i64_holds_do_not_overflow() {
        // Regression: `t - t0` in i64 overflowed (a panic in debug builds, a wrapped time in
        // release).
        let dir = tempfile::tempdir().unwrap();
        cloud(
            dir.path(),
            &format!("{CLOUD_HEADER}s,r,{},1,2,1,,,0,0\n", i64::MIN),
        );
        std::fs::write(
            dir.path().join(WORLD_TIMESTAMPS),
            format!("timestamp [ns]\n{}\n", i64::MAX),
        )
        .unwrap();
        let r = crate::open(dir.path()).unwrap();
        assert_eq!(r.gaze[0].t_s, -(u64::MAX as f64) * 1e-9);
    }

    #[test]
    fn malformed_lines_and_missing_parts_are_named() {
        let dir = tempfile::tempdir().unwrap();
        cloud(
            dir.path(),
            &format!("{CLOUD_HEADER}s,r,{T0},1,2,1,,,0,0\ns,r,12.5,1,2,1,,,0,0\n"),
        );
        let e = crate::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("gaze.csv:3: `timestamp [ns]` \"12.5\" is not an integer"),
            "{e}"
        );
        cloud(dir.path(), "timestamp [ns],x,y\n");
        let e = crate::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("gaze.csv:1: no `gaze x [px]` column"), "{e}");
        cloud(dir.path(), CLOUD_HEADER);
        std::fs::write(dir.path().join("second.mp4"), b"").unwrap();
        let e = crate::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("several scene videos") && e.contains("second.mp4"),
            "{e}"
        );
        std::fs::write(
            dir.path().join(WORLD_TIMESTAMPS),
            format!("timestamp [ns]\n{T0}\n{}\n", T0 - 1),
        )
        .unwrap();
        let e = crate::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("world_timestamps.csv:3: frame time goes backwards"),
            "{e}"
        );
    }
}
