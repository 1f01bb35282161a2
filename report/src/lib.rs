//! What the tools write to disk, done one way everywhere.
//!
//! - [`write_atomic`] / [`AtomicFile`]: a file appears whole or not at all (temp file in the same
//!   folder, fsync, rename), so a crash never leaves half a checkpoint, label or report.
//! - [`render_png`]: a plotters drawing area rendered to an RGB buffer and encoded as PNG with the
//!   `image` crate, using an embedded DejaVu Sans font (no system font libraries needed).
//! - [`font`]: the same font for text drawn onto images (annotated predictions, previews).
//! - [`bench`]: benchmark figures (min / median / max) and the machine they came from.
#![deny(missing_docs)]

pub mod bench;
pub mod chart;
pub mod html;
pub mod paths;
pub mod table;

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::Once;

pub use plotters;

/// What went wrong while writing an output, with the file it concerns.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file system operation failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file being written.
        path: PathBuf,
        /// The operating system's reason.
        source: io::Error,
    },
    /// Drawing a plot failed.
    #[error("{}: drawing failed: {message}", path.display())]
    Draw {
        /// The plot file.
        path: PathBuf,
        /// The plotting library's reason.
        message: String,
    },
}

/// Shorthand for this crate's results.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// A file being written under a temporary name next to its destination; [`AtomicFile::commit`]
/// flushes it to disk and renames it into place. Dropped without commit, the temporary file is
/// removed and the destination is untouched.
pub struct AtomicFile {
    file: Option<File>,
    tmp: PathBuf,
    dest: PathBuf,
}

impl AtomicFile {
    /// Start writing `dest` (parent folders are created).
    pub fn create(dest: impl AsRef<Path>) -> Result<Self> {
        let dest = dest.as_ref().to_path_buf();
        let io_err = |source| Error::Io {
            path: dest.clone(),
            source,
        };
        if let Some(parent) = dest.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(io_err)?;
        }
        let name = dest
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // The pid keeps two processes writing the same destination from sharing a temp file.
        let tmp = dest.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
        let file = File::create(&tmp).map_err(|source| Error::Io {
            path: tmp.clone(),
            source,
        })?;
        Ok(Self {
            file: Some(file),
            tmp,
            dest,
        })
    }

    /// Flush to disk and move into place.
    pub fn commit(mut self) -> Result<()> {
        let file = self.file.take().expect("file present until commit");
        file.sync_all().map_err(|source| Error::Io {
            path: self.tmp.clone(),
            source,
        })?;
        drop(file);
        std::fs::rename(&self.tmp, &self.dest).map_err(|source| Error::Io {
            path: self.dest.clone(),
            source,
        })
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file
            .as_mut()
            .expect("file present until commit")
            .write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file
            .as_mut()
            .expect("file present until commit")
            .flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Write `bytes` to `dest` atomically.
pub fn write_atomic(dest: impl AsRef<Path>, bytes: impl AsRef<[u8]>) -> Result<()> {
    let dest = dest.as_ref();
    let mut file = AtomicFile::create(dest)?;
    file.write_all(bytes.as_ref()).map_err(|source| Error::Io {
        path: dest.to_path_buf(),
        source,
    })?;
    file.commit()
}

/// The embedded sans-serif font, for text drawn on images with `imageproc`/`ab_glyph`.
pub fn font() -> ab_glyph::FontRef<'static> {
    ab_glyph::FontRef::try_from_slice(dejavu::sans::regular())
        .expect("the embedded DejaVu Sans font parses")
}

/// Font family name to use in plotters text styles (`("sans-serif", 16)`).
pub const FONT_FAMILY: &str = "sans-serif";

fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        use plotters::style::FontStyle;
        for (style, bytes) in [
            (FontStyle::Normal, dejavu::sans::regular()),
            (FontStyle::Bold, dejavu::sans::bold()),
            (FontStyle::Italic, dejavu::sans::oblique()),
            (FontStyle::Oblique, dejavu::sans::oblique()),
        ] {
            plotters::style::register_font(FONT_FAMILY, style, bytes)
                .unwrap_or_else(|_| panic!("the embedded DejaVu font registers"));
        }
    });
}

/// The drawing area handed to a [`render_png`] closure.
pub type Canvas<'a> =
    plotters::drawing::DrawingArea<plotters::backend::BitMapBackend<'a>, plotters::coord::Shift>;

/// Draw a `width` x `height` picture with plotters and write it to `dest` as PNG, atomically.
///
/// The closure's error type is anything displayable; it is reported with the file name.
pub fn render_png<E: std::fmt::Display>(
    dest: impl AsRef<Path>,
    width: u32,
    height: u32,
    draw: impl FnOnce(&Canvas<'_>) -> std::result::Result<(), E>,
) -> Result<()> {
    let dest = dest.as_ref();
    register_fonts();
    let mut rgb = vec![255u8; width as usize * height as usize * 3];
    {
        let backend = plotters::backend::BitMapBackend::with_buffer(&mut rgb, (width, height));
        let root: Canvas<'_> = plotters::drawing::IntoDrawingArea::into_drawing_area(backend);
        let draw_err = |message: String| Error::Draw {
            path: dest.to_path_buf(),
            message,
        };
        draw(&root).map_err(|e| draw_err(e.to_string()))?;
        root.present().map_err(|e| draw_err(e.to_string()))?;
    }
    let image = image::RgbImage::from_raw(width, height, rgb).expect("buffer sized for the image");
    let mut png = Vec::new();
    image
        .write_to(&mut io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::Draw {
            path: dest.to_path_buf(),
            message: e.to_string(),
        })?;
    write_atomic(dest, png)
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::prelude::*;

    #[test]
    fn an_uncommitted_atomic_file_leaves_the_old_content() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("a.txt");
        write_atomic(&dest, "old").unwrap();
        {
            let mut f = AtomicFile::create(&dest).unwrap();
            f.write_all(b"new, half written").unwrap();
            // dropped without commit, as when a job is interrupted
        }
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "old");
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "temp file removed"
        );
        write_atomic(&dest, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "new");
    }

    #[test]
    fn a_line_chart_with_text_renders_to_png() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("plot.png");
        render_png(&dest, 320, 200, |root| {
            root.fill(&WHITE)?;
            let mut chart = ChartBuilder::on(root)
                .caption("loss", (FONT_FAMILY, 16))
                .x_label_area_size(20)
                .y_label_area_size(30)
                .build_cartesian_2d(0f32..10f32, 0f32..1f32)?;
            chart.configure_mesh().draw()?;
            chart.draw_series(LineSeries::new(
                (0..10).map(|i| (i as f32, 1.0 / (1.0 + i as f32))),
                &RED,
            ))?;
            Ok::<_, Box<dyn std::error::Error>>(())
        })
        .unwrap();
        let img = image::open(&dest).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (320, 200));
        assert!(
            img.pixels().any(|p| p.0 == [255, 0, 0]),
            "the red series is drawn"
        );
        assert!(
            img.pixels()
                .any(|p| p.0[0] < 100 && p.0[1] < 100 && p.0[2] < 100),
            "dark text/axes drawn"
        );
    }
}
