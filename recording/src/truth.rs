//! When the wearer really held a carton: the grasp / release times a gate timeline is scored
//! against (`gazegate gate-eval`, the end of `gazegate replay`), on the recording's own clock
//! (the clock of its frame times).
//!
//! Three sources, looked for in this order by [`find`]:
//! - **an annotation CSV** the user writes (`--truth FILE`): a header `grasp_s,release_s` and one
//!   row per hold, seconds on the recording's clock ([`read_csv`]);
//! - **Pupil Labs events** (`events.csv` of a Cloud / Neon export): events named `grasp` and
//!   `release` (any case; added in the Companion app or Pupil Cloud), `timestamp [ns]` made
//!   relative to the first scene frame like the gaze ([`read_pupil_events`]);
//! - **`dataset record`'s phases**: `frames.csv`'s `phase` column; a hold runs from the first
//!   frame of a holding phase to the first frame after it ([`read_record_phases`]).
//!
//! Tobii Pro Glasses 3 recordings carry no grasp events of their own: annotate them with a CSV.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result, parse};
use crate::table::Table;
use crate::{Layout, Recording};

/// The annotation file's header.
pub const TRUTH_CSV_HEADER: &str = "grasp_s,release_s";
/// Pupil Labs' event file in a Cloud / Neon export.
pub const PUPIL_EVENTS: &str = "events.csv";

/// One carton held: taken at `grasp_s`, let go at `release_s` (> `grasp_s`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Hold {
    /// Seconds on the recording's clock when the hands closed on the carton.
    pub grasp_s: f64,
    /// Seconds when they let go.
    pub release_s: f64,
}

/// Where a recording's truth came from.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "kind", content = "path", rename_all = "snake_case")]
pub enum TruthSource {
    /// A user's `grasp_s,release_s` CSV.
    Annotation(PathBuf),
    /// Pupil Labs `events.csv` (`grasp` / `release` events).
    PupilEvents(PathBuf),
    /// `dataset record`'s `frames.csv` phases.
    RecordPhases(PathBuf),
}

impl std::fmt::Display for TruthSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (what, path) = match self {
            Self::Annotation(p) => ("annotation", p),
            Self::PupilEvents(p) => ("Pupil Labs events", p),
            Self::RecordPhases(p) => ("recorded phases", p),
        };
        write!(f, "{what} {}", path.display())
    }
}

/// The holds of one recording, in time order and not overlapping.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GraspTruth {
    /// Every hold.
    pub holds: Vec<Hold>,
    /// The file they came from.
    pub source: TruthSource,
}

/// The recording's own truth, if it carries one (Pupil events or `dataset record` phases), or
/// the annotation `csv` when given (which then wins).
pub fn find(recording: &Recording, csv: Option<&Path>) -> Result<Option<GraspTruth>> {
    if let Some(path) = csv {
        return read_csv(path).map(Some);
    }
    let dir = &recording.dir;
    match recording.layout {
        Layout::PupilCloud if dir.join(PUPIL_EVENTS).is_file() => {
            let t0 = crate::pupil::first_frame_ns(dir)?;
            // An export's events.csv always has its recording.begin / end; without grasp events
            // it says nothing about holds.
            let events = read_pupil_events(&dir.join(PUPIL_EVENTS), t0)?;
            Ok((!events.holds.is_empty()).then_some(events))
        }
        Layout::DatasetRecord => read_record_phases(&dir.join(crate::format::FRAMES_CSV)).map(Some),
        _ => Ok(None),
    }
}

/// A `grasp_s,release_s` CSV: one row per hold.
pub fn read_csv(path: &Path) -> Result<GraspTruth> {
    let table = Table::open(path)?;
    let (cg, cr) = (table.column("grasp_s")?, table.column("release_s")?);
    let mut holds = Vec::new();
    for row in table.rows() {
        let row = row?;
        push_hold(&mut holds, row.f64(cg)?, row.f64(cr)?).map_err(|m| row.error(m))?;
    }
    if holds.is_empty() {
        // An annotation without a row is a mistake, not a claim that nothing was held.
        return Err(parse(path, 1, "no hold (grasp and release) in it"));
    }
    Ok(GraspTruth {
        holds,
        source: TruthSource::Annotation(path.to_path_buf()),
    })
}

/// Pupil Labs `events.csv`: `grasp` and `release` events (any case) alternate, starting with a
/// grasp; other events (`recording.begin`, ...) are skipped, so a file without grasp events
/// gives no holds. `t0_ns` is the first scene frame's timestamp, the recording's time 0.
pub fn read_pupil_events(path: &Path, t0_ns: i64) -> Result<GraspTruth> {
    let table = Table::open(path)?;
    let (ct, cn) = (table.column("timestamp [ns]")?, table.column("name")?);
    let mut holds = Vec::new();
    let mut open: Option<f64> = None;
    for row in table.rows() {
        let row = row?;
        let name = row.str(cn).to_ascii_lowercase();
        let t = (i128::from(row.i64(ct)?) - i128::from(t0_ns)) as f64 * 1e-9;
        match (name.as_str(), open) {
            ("grasp", None) => open = Some(t),
            ("release", Some(grasp_s)) => {
                push_hold(&mut holds, grasp_s, t).map_err(|m| row.error(m))?;
                open = None;
            }
            ("grasp", Some(_)) => return Err(row.error("a second `grasp` before a `release`")),
            ("release", None) => return Err(row.error("a `release` without a `grasp` before it")),
            _ => {}
        }
    }
    if let Some(g) = open {
        return Err(Error::Invalid {
            path: path.to_path_buf(),
            message: format!("the `grasp` at {g:.3} s has no `release`"),
        });
    }
    Ok(GraspTruth {
        holds,
        source: TruthSource::PupilEvents(path.to_path_buf()),
    })
}

/// `dataset record`'s `frames.csv`: a hold is a run of frames whose `phase` is a holding phase
/// ([`crate::format::is_holding`]), from its first frame's time to the next frame's (a run that
/// lasts to the end closes one frame period after its last frame). A recording without one has
/// no holds: every moment the gate is on is false assistance.
pub fn read_record_phases(path: &Path) -> Result<GraspTruth> {
    let table = Table::open(path)?;
    let (ct, cp) = (table.column("t_s")?, table.column("phase")?);
    let mut holds = Vec::new();
    let mut open: Option<f64> = None;
    // The last two frame times: a hold open at the end closes one frame period after the last.
    let (mut prev, mut last): (Option<f64>, Option<f64>) = (None, None);
    for row in table.rows() {
        let row = row?;
        let t = row.f64(ct)?;
        match (crate::format::is_holding(row.str(cp)), open) {
            (true, None) => open = Some(t),
            (false, Some(grasp_s)) => {
                push_hold(&mut holds, grasp_s, t).map_err(|m| row.error(m))?;
                open = None;
            }
            _ => {}
        }
        (prev, last) = (last, Some(t));
    }
    if let (Some(grasp_s), Some(last)) = (open, last) {
        let period = prev.map_or(0.0, |p| last - p);
        let release_s = (last + period).max(grasp_s + 1e-3);
        holds.push(Hold { grasp_s, release_s });
    }
    Ok(GraspTruth {
        holds,
        source: TruthSource::RecordPhases(path.to_path_buf()),
    })
}

/// Append the hold `grasp_s..release_s` after the holds so far, or say why it cannot follow
/// them.
fn push_hold(
    holds: &mut Vec<Hold>,
    grasp_s: f64,
    release_s: f64,
) -> std::result::Result<(), String> {
    if release_s <= grasp_s {
        return Err(format!(
            "release {release_s} s is not after grasp {grasp_s} s"
        ));
    }
    if let Some(prev) = holds.last()
        && grasp_s < prev.release_s
    {
        return Err(format!(
            "the hold from {grasp_s} s starts before the previous one ends ({} s): holds are in time order and do not overlap",
            prev.release_s
        ));
    }
    holds.push(Hold { grasp_s, release_s });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn an_annotation_csv_gives_its_holds_and_bad_rows_their_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "t.csv", "grasp_s,release_s\n1.5,3.0\n5,7.25\n");
        let t = read_csv(&p).unwrap();
        assert_eq!(
            t.holds,
            [
                Hold {
                    grasp_s: 1.5,
                    release_s: 3.0
                },
                Hold {
                    grasp_s: 5.0,
                    release_s: 7.25
                }
            ]
        );
        assert_eq!(t.source, TruthSource::Annotation(p));
        for (text, line, says) in [
            ("grasp_s,release_s\n1,2\n3,2.5\n", 3, "not after grasp"),
            (
                "grasp_s,release_s\n1,4\n3,5\n",
                3,
                "starts before the previous one ends",
            ),
            ("grasp_s,release_s\n1,x\n", 2, "not a finite number"),
            ("grasp,release\n1,2\n", 1, "no `grasp_s` column"),
            ("grasp_s,release_s\n", 1, "no hold"),
        ] {
            let p = write(dir.path(), "bad.csv", text);
            let err = read_csv(&p).unwrap_err().to_string();
            assert!(
                err.contains(&format!("bad.csv:{line}:")) && err.contains(says),
                "{err}"
            );
        }
    }

    #[test]
    fn pupil_events_pair_grasps_with_releases_on_the_first_frames_clock() {
        let dir = tempfile::tempdir().unwrap();
        let t0: i64 = 1_700_000_000_000_000_000;
        let text = format!(
            "recording id,timestamp [ns],name,type\nr,{},recording.begin,recording\nr,{},Grasp,recording\nr,{},release,cloud\n",
            t0 - 1_000,
            t0 + 2_500_000_000,
            t0 + 6_000_000_000
        );
        let p = write(dir.path(), PUPIL_EVENTS, &text);
        let t = read_pupil_events(&p, t0).unwrap();
        assert_eq!(t.holds.len(), 1);
        assert!(
            (t.holds[0].grasp_s - 2.5).abs() < 1e-9 && (t.holds[0].release_s - 6.0).abs() < 1e-9
        );
        let p = write(
            dir.path(),
            "e0.csv",
            &format!("recording id,timestamp [ns],name,type\nr,{t0},recording.begin,recording\n"),
        );
        assert!(read_pupil_events(&p, t0).unwrap().holds.is_empty());
        let p = write(
            dir.path(),
            "e2.csv",
            &format!("recording id,timestamp [ns],name,type\nr,{t0},release,cloud\n"),
        );
        let err = read_pupil_events(&p, t0).unwrap_err().to_string();
        assert!(
            err.contains("e2.csv:2:") && err.contains("without a `grasp`"),
            "{err}"
        );
        let p = write(
            dir.path(),
            "e3.csv",
            &format!("recording id,timestamp [ns],name,type\nr,{t0},grasp,cloud\n"),
        );
        let err = read_pupil_events(&p, t0).unwrap_err().to_string();
        assert!(err.contains("has no `release`"), "{err}");
    }

    #[test]
    fn recorded_phases_give_one_hold_per_holding_run() {
        let dir = tempfile::tempdir().unwrap();
        let mut text = String::from("frame,t_s,file,phase\n");
        let phase = |i: usize| match i {
            3..=5 => "holding",
            6 => "holding_looking_away",
            9..=10 => "holding",
            _ => "eyeing_carton",
        };
        for i in 0..11 {
            text.push_str(&format!(
                "{i},{:.2},f{i}.jpg,{}\n",
                i as f64 * 0.5,
                phase(i)
            ));
        }
        let p = write(dir.path(), "frames.csv", &text);
        let t = read_record_phases(&p).unwrap();
        assert_eq!(
            t.holds,
            [
                Hold {
                    grasp_s: 1.5,
                    release_s: 3.5
                },
                // Runs to the last frame (5.0 s): closes one frame period later.
                Hold {
                    grasp_s: 4.5,
                    release_s: 5.5
                }
            ]
        );
    }
}
