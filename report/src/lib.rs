//! What the tools write to disk, done one way everywhere.
//!
//! - [`write_atomic`] / [`AtomicFile`]: a file appears whole or not at all (temp file in the same
//!   folder, fsync, rename), so a crash never leaves half a checkpoint, label or report.
//! - [`bounded`]: what the tools read from a user's disk, within a size bound (regular files
//!   only, the size from `stat` and again while reading, lines bounded for text formats).
//! - [`render_png`]: a plotters drawing area rendered to an RGB buffer and encoded as PNG with the
//!   `image` crate, using an embedded DejaVu Sans font (no system font libraries needed).
//! - [`font`]: the same font for text drawn onto images (annotated predictions, previews).
//! - [`bench`]: benchmark figures (min / median / max) and the machine they came from.
//! - [`stats`]: median and percentiles (NumPy's linear interpolation).
//! - [`results`]: `docs/results.md`, every benchmark figure rendered from their JSON files.
#![deny(missing_docs)]

mod atomic;
pub mod bench;
pub mod bounded;
pub mod chart;
pub mod html;
pub mod paths;
pub mod results;
pub mod stats;
pub mod table;

use std::io;
use std::path::{Path, PathBuf};
use std::sync::Once;

pub use atomic::{AtomicFile, sync_folder, write_atomic};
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
