//! A recorded session streamed through the gate service (`gazegate replay`, and the demo's live
//! stage): Tobii Pro Glasses 3, Pupil Labs, or gazegate's own `dataset record` / `dataset synth`
//! folders (read by `gazegate_recording`), sent over gRPC `StreamFrames` at the recording's own
//! frame and gaze rates, with one decision per frame back.
//!
//! - [`stream`]: the sender (frames and gaze batches on the recording's clock) and the
//!   [`Timeline`] of decisions it collects.
//! - [`timeline`]: that timeline as CSV and as a figure.
//! - [`score`]: the timeline held against when the wearer really held a carton (the gate per
//!   recording).
//! - [`annotate`]: annotated copies of the frames (JPEGs, or an MP4 with `video`).
//!
//! The recording folder is only read: [`check_outside`] (the recording crate's) refuses an
//! output inside it.
#![deny(missing_docs)]

pub mod annotate;
mod error;
pub mod score;
pub mod stream;
pub mod timeline;

pub use error::{Error, Result};
pub use gazegate_recording::check_outside;
pub use stream::{Pace, StreamOptions, Timeline, TimelineRow, stream, stream_async};
