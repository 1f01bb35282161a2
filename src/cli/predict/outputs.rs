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

/// The outputs of one `predict` run.
pub struct Outputs {
    names: Vec<String>,
    save: Option<PathBuf>,
    save_txt: Option<PathBuf>,
    save_conf: bool,
    coco: Option<(PathBuf, CocoExport)>,
}

impl Outputs {
    /// The outputs `args` asks for, their folders created.
    pub fn new(args: &PredictArgs, names: &[String]) -> anyhow::Result<Self> {
        for dir in [&args.save, &args.save_txt].into_iter().flatten() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        Ok(Self {
            names: names.to_vec(),
            save: args.save.clone(),
            save_txt: args.save_txt.clone(),
            save_conf: args.save_conf,
            coco: args.save_json.clone().map(|p| (p, CocoExport::new(names))),
        })
    }

    /// One image's detections: `name` is what the JSON line calls it, `source` the input file
    /// it must never overwrite (none for a video frame).
    pub fn emit(
        &mut self,
        out: &mut impl Write,
        name: &str,
        source: Option<&Path>,
        img: &RgbImage,
        dets: &[Detection],
    ) -> anyhow::Result<()> {
        let line = json!({
            "file": name,
            "width": img.width(),
            "height": img.height(),
            "detections": gazegate_server::detections_to_json(dets, &self.names),
        });
        writeln!(out, "{line}")?;
        let stem = Path::new(name)
            .file_stem()
            .map_or_else(|| "image".into(), |s| s.to_string_lossy().into_owned());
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
            let file = Path::new(name)
                .file_name()
                .map_or_else(|| name.into(), |f| f.to_string_lossy());
            coco.add_predicted(&file, img.dimensions(), dets);
        }
        Ok(())
    }

    /// Write what is kept to the end (the COCO file).
    pub fn finish(self) -> anyhow::Result<()> {
        if let Some((path, coco)) = self.coco {
            let text = serde_json::to_string(&coco.instances_json())?;
            gazegate_report::write_atomic(&path, text)?;
        }
        Ok(())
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
