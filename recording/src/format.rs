//! The files and CSV headers of gazegate's own recording layouts, written by `gazegate-synth`
//! (`dataset record`, `dataset synth`) and read here, so writer and reader share one definition.
//! A `dataset record` folder has both marker files, a `dataset synth` folder only the gaze file.

/// A `dataset record` folder's marker file: frames and their times.
pub const FRAMES_CSV: &str = "frames.csv";
/// The header of [`FRAMES_CSV`]: frame index, time in seconds, image file, task phase.
pub const FRAMES_HEADER: &str = "frame,t_s,file,phase";

/// The gaze file of both layouts; a `dataset synth` folder's marker (and only data) file.
pub const GAZE_CSV: &str = "gaze.csv";
/// The header of a `dataset record` gaze file: time, gaze normalised to the frame (empty = lost).
pub const GAZE_HEADER: &str = "t_s,gx,gy";
/// The header of a `dataset synth` gaze file: image path, gaze, the label line gazed at.
pub const SYNTH_GAZE_HEADER: &str = "image,gx,gy,box";

/// A `dataset record` folder's ground truth: every carton box per frame.
pub const TRUTH_CSV: &str = "truth.csv";
/// The header of [`TRUTH_CSV`]: frame, class, box corners in pixels, whether the gaze is in it.
pub const TRUTH_HEADER: &str = "frame,class,x1,y1,x2,y2,gazed";

/// A `dataset record` folder's configuration and counts.
pub const RECORDING_JSON: &str = "recording.json";

/// The `phase` word of frames in which the wearer holds a carton and looks at it.
pub const HOLDING_PHASE: &str = "holding";

/// Whether a [`FRAMES_CSV`] `phase` is one of holding a carton: `holding`, or a variant of it
/// (`holding_looking_away`: held, with the gaze elsewhere).
pub fn is_holding(phase: &str) -> bool {
    phase == HOLDING_PHASE
        || phase
            .strip_prefix(HOLDING_PHASE)
            .is_some_and(|rest| rest.starts_with('_'))
}
