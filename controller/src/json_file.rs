//! The JSON files the controller reads (parameters, user profiles): bounded like every file a
//! parser reads from a user's disk (16 MiB, a regular file), errors naming the file.

use std::path::Path;

use crate::error::{Error, Result};

/// `path` parsed as `T`.
pub(crate) fn read<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let small = gazegate_report::bounded::FileBound::SMALL;
    let text =
        gazegate_report::bounded::read_to_string(path, small).map_err(|source| Error::Io {
            path: path.into(),
            source,
        })?;
    serde_json::from_str(&text).map_err(|source| Error::Json {
        path: path.into(),
        source,
    })
}
