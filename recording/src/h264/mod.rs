//! H.264 scene video in MP4 / MOV with no system libraries: the MP4 boxes through `re_mp4`
//! (reading) and `mp4` (writing), the pictures through Cisco's OpenH264, built from the source
//! the `openh264` crate bundles. This is what Tobii Pro Glasses 3 (`scenevideo.mp4`) and Pupil
//! Labs cameras record.

mod avc;
mod read;
mod write;

pub use read::{H264Reader, Unsupported};
pub use write::H264Writer;
