//! `gazegate dataset merge`: several YOLO datasets into one, classes matched by name. Labs merge
//! sessions labelled with different class lists: a name the first dataset does not have is
//! refused unless `--map old=new` renames it or `--add-classes` appends it, so a typo never
//! becomes a class of its own.
//!
//! The inputs are only read; an image two splits of one input list goes to the first of them. Images keep their file names (so `dataset split --by recording`
//! still finds their recordings) unless two inputs share a name, which then gets its input's
//! number in front; `sources.csv` traces every image back to its source.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::config::{DataConfig, Split};
use crate::error::{Error, Result, io};
use crate::labels::{format_labels, parse_labels};
use crate::layout::{image_files, label_path};

/// How classes are matched.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MergeConfig {
    /// Renames applied to every input's class names before matching (`old` -> `new`).
    pub map: BTreeMap<String, String>,
    /// Append names the first input lacks instead of refusing them.
    pub add_classes: bool,
}

/// What a merge wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct MergeOutcome {
    /// The merged data.yaml.
    pub yaml: PathBuf,
    /// The merged class names.
    pub names: Vec<String>,
    /// Images per split, in [`Split::ALL`] order.
    pub images: [usize; 3],
    /// Images renamed because another input had the same name.
    pub renamed: usize,
    /// Rows of the merged `gaze.csv` (the inputs' gaze files, their images renamed).
    pub gaze_rows: usize,
}

/// Merge `inputs` (data.yaml files or their folders) into the new folder `out`.
pub fn merge_datasets(
    inputs: &[PathBuf],
    out: &Path,
    config: &MergeConfig,
) -> Result<MergeOutcome> {
    if inputs.len() < 2 {
        return Err(Error::Invalid {
            name: "merge",
            message: "give at least two datasets".into(),
        });
    }
    let datasets: Vec<DataConfig> = inputs.iter().map(DataConfig::load).collect::<Result<_>>()?;
    let (names, maps) = class_maps(&datasets, config)?;
    crate::ensure_empty_dir(out)?;
    // Built beside `out` and renamed into place at the end: a failure leaves no half dataset.
    let work = out.with_file_name(format!(".{}.partial", file_name(out)));
    if work.exists() {
        std::fs::remove_dir_all(&work).map_err(io(&work))?;
    }
    let filled = fill(&datasets, &maps, &work).and_then(|counts| {
        let yaml = work.join("data.yaml");
        crate::write_data_yaml(&yaml, out, "images/train", "images/val", &names)?;
        std::fs::rename(&work, out).map_err(io(out))?;
        Ok(counts)
    });
    let (images, renamed, gaze_rows) = filled.inspect_err(|_| {
        let _ = std::fs::remove_dir_all(&work);
    })?;
    Ok(MergeOutcome {
        yaml: out.join("data.yaml"),
        names,
        images,
        renamed,
        gaze_rows,
    })
}

/// Copy every input's images into `out` with their labels renumbered, and their gaze rows into
/// one `gaze.csv`; returns the images per split, how many were renamed, and the gaze rows.
fn fill(
    datasets: &[DataConfig],
    maps: &[Vec<usize>],
    out: &Path,
) -> Result<([usize; 3], usize, usize)> {
    let mut taken: BTreeSet<(Split, String)> = BTreeSet::new();
    let (mut images, mut renamed, mut sources) = ([0usize; 3], 0, String::from("image,source\n"));
    let mut gaze = GazeRows::default();
    for (k, (data, map)) in datasets.iter().zip(maps).enumerate() {
        // An image listed by several splits (extract's data.yaml names `images` for both) goes
        // to the first of them only.
        let mut placed = BTreeSet::new();
        let mut renamed_to = BTreeMap::new();
        for (s, split) in Split::ALL.into_iter().enumerate() {
            let Some(split_sources) = data.split(split) else {
                continue;
            };
            let dir = out.join("images").join(split.key());
            std::fs::create_dir_all(&dir).map_err(io(&dir))?;
            for image in image_files(split_sources)? {
                if !placed.insert(image.clone()) {
                    continue;
                }
                let name = file_name(&image);
                let name = if taken.contains(&(split, name.clone())) {
                    renamed += 1;
                    format!("{k}-{name}")
                } else {
                    name
                };
                taken.insert((split, name.clone()));
                let dest = dir.join(&name);
                copy_image(&image, &dest)?;
                write_labels(&image, &label_path(&dest), data.nc(), map)?;
                sources.push_str(&format!("{},{}\n", csv_field(&dest, out), image.display()));
                renamed_to.insert(file_name(&image), csv_field(&dest, out));
                images[s] += 1;
            }
        }
        gaze.add(&data.root.join(GAZE_CSV), &renamed_to)?;
    }
    gazegate_report::write_atomic(out.join("sources.csv"), sources)?;
    if let Some(text) = &gaze.text {
        gazegate_report::write_atomic(out.join(GAZE_CSV), text)?;
    }
    Ok((images, renamed, gaze.rows))
}

/// The per-image gaze file `dataset extract` (and `dataset synth`) writes beside `images/`.
const GAZE_CSV: &str = "gaze.csv";

/// The inputs' `gaze.csv` rows, their first field (the image) renamed to the merged image.
#[derive(Default)]
struct GazeRows {
    /// The merged file (header first), once an input had one.
    text: Option<String>,
    rows: usize,
}

/// A dataset's `gaze.csv` at most: 1 GiB, lines of 64 KiB.
const GAZE_CSV_BOUND: gazegate_report::bounded::FileBound =
    gazegate_report::bounded::FileBound::lines(1 << 30, 64 << 10);

impl GazeRows {
    /// Add the rows of `path` (if it exists) whose image was merged, as `renamed_to` (the
    /// image's file name -> its path in the merged dataset) renames them. A header unlike the
    /// first input's is refused: the columns would not line up.
    fn add(&mut self, path: &Path, renamed_to: &BTreeMap<String, String>) -> Result<()> {
        if !path.is_file() {
            return Ok(());
        }
        let content =
            gazegate_report::bounded::read_to_string(path, GAZE_CSV_BOUND).map_err(io(path))?;
        let mut lines = content.lines();
        let header = lines.next().unwrap_or_default();
        let text = self.text.get_or_insert_with(|| format!("{header}\n"));
        let first = text.lines().next().unwrap_or_default().to_string();
        if first != header {
            return Err(Error::Invalid {
                name: "merge",
                message: format!(
                    "{}:1: gaze columns `{header}` differ from the first input's `{first}`",
                    path.display()
                ),
            });
        }
        for line in lines {
            let (image, rest) = line.split_once(',').unwrap_or((line, ""));
            let name = file_name(Path::new(image.trim_matches('"')));
            if let Some(new) = renamed_to.get(&name) {
                text.push_str(&format!("{new},{rest}\n"));
                self.rows += 1;
            }
        }
        Ok(())
    }
}

/// The merged names and, per input, its class id -> merged id.
fn class_maps(
    datasets: &[DataConfig],
    config: &MergeConfig,
) -> Result<(Vec<String>, Vec<Vec<usize>>)> {
    let rename = |n: &String| config.map.get(n).cloned().unwrap_or_else(|| n.clone());
    let mut names: Vec<String> = Vec::new();
    let mut maps = Vec::new();
    for (k, data) in datasets.iter().enumerate() {
        let mut map = Vec::new();
        for (id, name) in data.names.iter().enumerate() {
            let merged = rename(name);
            let at = match names.iter().position(|n| *n == merged) {
                Some(at) => at,
                None if k == 0 || config.add_classes => {
                    names.push(merged);
                    names.len() - 1
                }
                None => {
                    return Err(Error::Invalid {
                        name: "merge",
                        message: format!(
                            "{}: class {id} `{name}` is not among the merged classes ({}); rename it with --map '{name}=NEW' or append it with --add-classes",
                            data.yaml.display(),
                            names.join(", ")
                        ),
                    });
                }
            };
            map.push(at);
        }
        maps.push(map);
    }
    Ok((names, maps))
}

fn file_name(image: &Path) -> String {
    image
        .file_name()
        .map_or_else(|| "image".into(), |n| n.to_string_lossy().into_owned())
}

/// `path` relative to `root`, quoted for CSV when it needs it.
fn csv_field(path: &Path, root: &Path) -> String {
    let s = path
        .strip_prefix(root)
        .unwrap_or(path)
        .display()
        .to_string();
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s
    }
}

fn copy_image(from: &Path, to: &Path) -> Result<()> {
    std::fs::copy(from, to).map_err(io(from))?;
    Ok(())
}

/// `image`'s labels with their classes renumbered by `map`, at `dest` (no file: background).
fn write_labels(image: &Path, dest: &Path, nc: usize, map: &[usize]) -> Result<()> {
    let source = label_path(image);
    let text = match gazegate_report::bounded::read_to_string(
        &source,
        gazegate_report::bounded::FileBound::SMALL,
    ) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io(&source)(e)),
    };
    let parsed = parse_labels(&text, nc);
    if let Some((line, fault)) = parsed.faults.first() {
        return Err(Error::Label {
            path: source,
            line: *line,
            message: format!("{fault} (fix it with `dataset check` before merging)"),
        });
    }
    let mut labels = parsed.boxes();
    for l in &mut labels {
        l.class = map[l.class];
    }
    if let Some(dir) = dest.parent() {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    gazegate_report::write_atomic(dest, format_labels(&labels))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dataset(dir: &Path, names: &[&str], images: &[(&str, &str)]) -> PathBuf {
        for split in ["train", "val"] {
            std::fs::create_dir_all(dir.join("images").join(split)).unwrap();
            std::fs::create_dir_all(dir.join("labels").join(split)).unwrap();
        }
        for (i, (name, label)) in images.iter().enumerate() {
            let split = if i % 2 == 0 { "train" } else { "val" };
            let img = image::RgbImage::from_pixel(8, 8, image::Rgb([i as u8, 0, 0]));
            img.save(dir.join("images").join(split).join(name)).unwrap();
            let stem = Path::new(name).with_extension("txt");
            std::fs::write(dir.join("labels").join(split).join(stem), label).unwrap();
        }
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        let yaml = dir.join("data.yaml");
        crate::write_data_yaml(&yaml, dir, "images/train", "images/val", &names).unwrap();
        yaml
    }

    #[test]
    fn classes_are_matched_by_name_and_an_unknown_name_is_refused_unless_mapped() {
        let tmp = tempfile::tempdir().unwrap();
        let a = dataset(
            &tmp.path().join("a"),
            &["grasped", "free"],
            &[("s1__t0.jpg", "1 0.5 0.5 0.2 0.2\n"), ("s1__t1.jpg", "")],
        );
        let b = dataset(
            &tmp.path().join("b"),
            &["free", "held"],
            &[("s1__t0.jpg", "0 0.5 0.5 0.2 0.2\n1 0.3 0.3 0.1 0.1\n")],
        );
        let refused = merge_datasets(
            &[a.clone(), b.clone()],
            &tmp.path().join("x"),
            &MergeConfig::default(),
        );
        let e = refused.unwrap_err().to_string();
        assert!(e.contains("class 1 `held`") && e.contains("--map"), "{e}");
        assert!(
            !tmp.path().join("x").exists(),
            "nothing is written before the classes agree"
        );

        let config = MergeConfig {
            map: [("held".to_string(), "grasped".to_string())].into(),
            add_classes: false,
        };
        let out = tmp.path().join("m");
        let merged = merge_datasets(&[a, b], &out, &config).unwrap();
        assert_eq!(merged.names, ["grasped", "free"]);
        assert_eq!((merged.images, merged.renamed), ([2, 1, 0], 1));
        // b's s1__t0 collides with a's in train: it keeps its recording name behind the prefix.
        let moved = std::fs::read_to_string(out.join("labels/train/1-s1__t0.txt")).unwrap();
        assert_eq!(
            moved.lines().map(|l| &l[..1]).collect::<Vec<_>>(),
            ["1", "0"]
        );
        let kept = std::fs::read_to_string(out.join("labels/train/s1__t0.txt")).unwrap();
        assert!(kept.starts_with("1 "), "{kept}");
        let sources = std::fs::read_to_string(out.join("sources.csv")).unwrap();
        assert_eq!(sources.lines().count(), 4, "{sources}");
        let data = DataConfig::load(&merged.yaml).unwrap();
        assert_eq!(data.names, ["grasped", "free"]);
    }

    #[test]
    fn a_bad_label_line_is_named_by_file_and_line() {
        let tmp = tempfile::tempdir().unwrap();
        let a = dataset(
            &tmp.path().join("a"),
            &["c"],
            &[("x.jpg", "0 0.5 0.5 0.2 0.2\n")],
        );
        let b = dataset(
            &tmp.path().join("b"),
            &["c"],
            &[("y.jpg", "0 0.5 0.5 0.2 0.2\n7 0.5 0.5 0.1 0.1\n")],
        );
        let e = merge_datasets(&[a, b], &tmp.path().join("m"), &MergeConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("y.txt:2:"), "{e}");
    }
}
