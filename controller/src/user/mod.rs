//! One wearer: the stored profile (body mass, height, thresholds) and its calibration from
//! encoder logs.

pub(crate) mod calibrate;
pub(crate) mod profile;
