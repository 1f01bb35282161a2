//! From split sources to image and label files, as Ultralytics finds them
//! (`ultralytics/data/base.py: get_img_files`, `data/utils.py: img2label_paths`).

use std::path::{Path, PathBuf};

use crate::config::normalize;
use crate::error::{Error, Result, io};

/// File extensions read as images (lower-case comparison).
pub const IMAGE_EXTENSIONS: [&str; 5] = ["jpg", "jpeg", "png", "bmp", "webp"];

/// A list of image paths (`train.txt`) at most: 256 MiB, lines of 64 KiB.
const LIST_BOUND: gazegate_report::bounded::FileBound =
    gazegate_report::bounded::FileBound::lines(256 << 20, 64 << 10);

/// Whether a path names an image by its extension.
pub fn is_image_path(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)))
}

/// Every image of the given sources (folders searched recursively, `.txt` lists read line by line,
/// relative lines taken from the list's folder), sorted and without repeats.
pub fn image_files(sources: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for source in sources {
        if source.is_dir() {
            for entry in walkdir::WalkDir::new(source).follow_links(true) {
                let entry = entry.map_err(|e| {
                    let path = e.path().unwrap_or(source).to_path_buf();
                    Error::Io {
                        path,
                        source: e.into(),
                    }
                })?;
                if entry.file_type().is_file() && is_image_path(entry.path()) {
                    files.push(entry.into_path());
                }
            }
        } else if source.is_file() && source.extension().is_some_and(|e| e == "txt") {
            let text =
                gazegate_report::bounded::read_to_string(source, LIST_BOUND).map_err(io(source))?;
            let parent = source.parent().unwrap_or(Path::new("."));
            for line in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
                let p = Path::new(line);
                let p = if p.is_absolute() {
                    p.to_path_buf()
                } else {
                    normalize(&parent.join(p))
                };
                if is_image_path(&p) {
                    files.push(p);
                }
            }
        } else if source.exists() {
            return Err(Error::Invalid {
                name: "split source",
                message: format!(
                    "{}: neither a folder nor a .txt list of images",
                    source.display()
                ),
            });
        } else {
            return Err(Error::Io {
                path: source.clone(),
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "split source does not exist",
                ),
            });
        }
    }
    files.sort();
    files.dedup();
    Ok(files)
}

/// The label file of an image: the last `images` path segment becomes `labels`, the extension
/// `.txt`. An image path without an `images` segment keeps its folder.
pub fn label_path(image: &Path) -> PathBuf {
    let mut parts: Vec<_> = image.iter().map(|p| p.to_os_string()).collect();
    if let Some(pos) = parts
        .iter()
        .take(parts.len().saturating_sub(1))
        .rposition(|p| p == "images")
    {
        parts[pos] = "labels".into();
    }
    let mut out: PathBuf = parts.into_iter().collect();
    out.set_extension("txt");
    out
}

/// The folders that hold the labels of the given image folders (for finding labels that have no
/// image).
pub fn label_dirs(sources: &[PathBuf]) -> Vec<PathBuf> {
    sources
        .iter()
        .filter(|s| s.is_dir())
        .map(|s| {
            label_path(&s.join("x.jpg"))
                .parent()
                .map(Path::to_path_buf)
                .unwrap_or_default()
        })
        .filter(|d| d.is_dir())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_last_images_segment_becomes_labels() {
        assert_eq!(
            label_path(Path::new("/d/images/train/a.b.jpg")),
            PathBuf::from("/d/labels/train/a.b.txt")
        );
        assert_eq!(
            label_path(Path::new("/images/d/images/x.PNG")),
            PathBuf::from("/images/d/labels/x.txt")
        );
        assert_eq!(
            label_path(Path::new("/d/train/x.jpg")),
            PathBuf::from("/d/train/x.txt")
        );
        // a file called `images.jpg` is not a folder segment
        assert_eq!(
            label_path(Path::new("/d/images.jpg")),
            PathBuf::from("/d/images.txt")
        );
    }

    #[test]
    fn image_extensions_ignore_case() {
        assert!(is_image_path(Path::new("a.JPEG")) && is_image_path(Path::new("a.webp")));
        assert!(!is_image_path(Path::new("a.txt")) && !is_image_path(Path::new("a")));
    }
}
