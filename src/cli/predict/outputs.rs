//! What `predict` writes for each image: a JSON line on stdout, and on request an annotated
//! copy, a YOLO label file and a COCO instances entry (the pre-labels a person corrects).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use gazegate_infer::Detection;
use gazegate_infer::coco::CocoExport;
use image::RgbImage;
use serde_json::json;

use super::PredictArgs;

/// What an image is called in each output.
pub struct Named<'a> {
    /// The JSON line's `file`: the path as given, or a frame's `<recording>__t<seconds>`.
    shown: String,
    /// The stem of its label file and annotated copy.
    stem: String,
    /// Its `file_name` in the COCO file (the image `dataset extract` writes, for a frame).
    file_name: String,
    /// The input file it must never overwrite (none for a decoded frame).
    source: Option<&'a Path>,
}

impl<'a> Named<'a> {
    /// An image file.
    pub fn file(path: &'a Path) -> Self {
        let name = |n: Option<&std::ffi::OsStr>| {
            n.map_or_else(|| "image".into(), |s| s.to_string_lossy().into_owned())
        };
        Self {
            shown: path.display().to_string(),
            stem: name(path.file_stem()),
            file_name: name(path.file_name()),
            source: Some(path),
        }
    }

    /// A decoded frame of the recording (or video) `recording`, shown at `t_s`: named as
    /// `dataset extract` names its image, milliseconds included.
    pub fn frame(recording: &str, t_s: f64) -> Self {
        let stem = gazegate_recording::extract::frame_stem(recording, t_s);
        Self {
            shown: stem.clone(),
            file_name: format!("{stem}.jpg"),
            stem,
            source: None,
        }
    }
}

/// The outputs of one `predict` run.
pub struct Outputs {
    names: Vec<String>,
    /// Images done, and detections per class, for the summary.
    images: usize,
    per_class: Vec<usize>,
    bar: indicatif::ProgressBar,
    save: Option<PathBuf>,
    save_txt: Option<PathBuf>,
    save_conf: bool,
    coco: Option<(PathBuf, CocoExport)>,
}

impl Outputs {
    /// The outputs `args` asks for (annotated copies into `save`), their folders created, and a
    /// progress bar over `total` images (0: unknown) on a terminal.
    pub fn new(
        args: &PredictArgs,
        names: &[String],
        save: Option<PathBuf>,
        total: u64,
    ) -> anyhow::Result<Self> {
        for dir in [&save, &args.save_txt].into_iter().flatten() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let bar = indicatif::ProgressBar::new(total).with_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} images {per_sec} {eta}")
                .expect("valid template"),
        );
        Ok(Self {
            names: names.to_vec(),
            images: 0,
            per_class: vec![0; names.len()],
            bar,
            save,
            save_txt: args.save_txt.clone(),
            save_conf: args.save_conf,
            coco: args.save_json.clone().map(|p| (p, CocoExport::new(names))),
        })
    }

    /// One image's detections.
    pub fn emit(
        &mut self,
        out: &mut impl Write,
        name: &Named<'_>,
        img: &RgbImage,
        dets: &[Detection],
    ) -> anyhow::Result<()> {
        let line = json!({
            "file": name.shown,
            "width": img.width(),
            "height": img.height(),
            "detections": gazegate_server::detections_to_json(dets, &self.names),
        });
        writeln!(out, "{line}")?;
        self.images += 1;
        self.bar.inc(1);
        for d in dets {
            if let Some(n) = self.per_class.get_mut(d.class) {
                *n += 1;
            }
        }
        let (stem, source) = (&name.stem, name.source);
        if let Some(dir) = &self.save {
            save_annotated(
                &dir.join(format!("{stem}.jpg")),
                source,
                img,
                dets,
                &self.names,
            )?;
        }
        if let Some(dir) = &self.save_txt {
            let dest = dir.join(format!("{stem}.txt"));
            if dest.exists() {
                bail!(
                    "--save-txt: {} exists; label files are never overwritten (they may hold a person's corrections)",
                    dest.display()
                );
            }
            gazegate_report::write_atomic(&dest, yolo_lines(img, dets, self.save_conf))?;
        }
        if let Some((_, coco)) = &mut self.coco {
            coco.add_predicted(&name.file_name, img.dimensions(), dets);
        }
        Ok(())
    }

    /// Write what is kept to the end (the COCO file) and say what the run did, in `seconds`.
    pub fn finish(self, seconds: f64) -> anyhow::Result<String> {
        self.bar.finish_and_clear();
        let total: usize = self.per_class.iter().sum();
        let classes: Vec<String> = self
            .names
            .iter()
            .zip(&self.per_class)
            .map(|(n, c)| format!("{c} {n}"))
            .collect();
        let mut said = format!(
            "predicted {} images in {seconds:.1} s ({:.1} per s): {total} detections ({})",
            self.images,
            self.images as f64 / seconds.max(1e-9),
            classes.join(", ")
        );
        let mut wrote = Vec::new();
        if let Some(dir) = &self.save_txt {
            wrote.push(format!("label files in {}", dir.display()));
        }
        if let Some(dir) = &self.save {
            wrote.push(format!("annotated copies in {}", dir.display()));
        }
        if let Some((path, coco)) = self.coco {
            let text = serde_json::to_string(&coco.instances_json())?;
            gazegate_report::write_atomic(&path, text)?;
            wrote.push(format!("COCO pre-labels in {}", path.display()));
        }
        if !wrote.is_empty() {
            said.push_str(&format!("; {}", wrote.join(", ")));
        }
        Ok(said)
    }
}

/// YOLO label lines: `class cx cy w h` normalised to the image, with `conf` appended on request.
fn yolo_lines(img: &RgbImage, dets: &[Detection], conf: bool) -> String {
    let (w, h) = (img.width() as f32, img.height() as f32);
    let mut s = String::new();
    for d in dets {
        let b = d.bbox.clip(w, h).to_xywh_norm(w, h);
        s.push_str(&format!(
            "{} {:.6} {:.6} {:.6} {:.6}",
            d.class, b.cx, b.cy, b.w, b.h
        ));
        if conf {
            s.push_str(&format!(" {:.4}", d.score));
        }
        s.push('\n');
    }
    s
}

fn save_annotated(
    dest: &Path,
    source: Option<&Path>,
    img: &RgbImage,
    dets: &[Detection],
    names: &[String],
) -> anyhow::Result<()> {
    let mut canvas = img.clone();
    for d in dets {
        let name = names.get(d.class).map_or("?", String::as_str);
        gazegate_dataset::draw_box(
            &mut canvas,
            d.bbox,
            d.class,
            &format!("{name} {:.2}", d.score),
        );
    }
    if let Some(source) = source
        && std::path::absolute(dest)? == std::path::absolute(source)?
    {
        bail!(
            "--save {}: would overwrite the input {}",
            dest.parent().unwrap_or(dest).display(),
            source.display()
        );
    }
    let mut bytes = Vec::new();
    canvas.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Jpeg,
    )?;
    gazegate_report::write_atomic(dest, bytes)?;
    Ok(())
}
