//! `gazegate dataset split`: a train / val split that keeps every frame of one recording (or
//! of one folder, e.g. one subject's) on one side. Neighbouring frames of one session are
//! near-duplicates: split image by image, the validation set would grade the model on copies of
//! its training frames.
//!
//! Nothing is moved: the split is two image lists (`train.txt`, `val.txt`) and a `split.yaml`
//! naming them, written beside the images; a rerun replaces only files a split wrote.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::config::{DataConfig, Split};
use crate::error::{Error, Result, io};
use crate::layout::image_files;

/// Between a recording's name and a frame's time in the file names `dataset extract` writes
/// (`<recording>__t<seconds>.jpg`), so every frame can be traced back to its recording.
pub const FRAME_TIME_SEPARATOR: &str = "__t";

pub use crate::config::SPLIT_YAML;

/// The first line of every [`SPLIT_YAML`]: what marks it as ours, and so replaceable.
const MARKER: &str = "# written by gazegate dataset split";

/// The recording a frame came from: its file name before [`FRAME_TIME_SEPARATOR`].
pub fn recording_of(image: &Path) -> Option<&str> {
    let stem = image.file_stem()?.to_str()?;
    let (recording, _) = stem.rsplit_once(FRAME_TIME_SEPARATOR)?;
    (!recording.is_empty()).then_some(recording)
}

/// What stays together on one side of the split.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitBy {
    /// Each image on its own (frames of one session then leak across).
    Image,
    /// All frames of one recording (their names, from `dataset extract`).
    Recording,
    /// All images in one folder (one subject's or one session's).
    Folder,
}

/// How to split.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SplitConfig {
    /// The share of images for validation, in (0, 1).
    pub val: f64,
    /// What stays together.
    pub by: SplitBy,
    /// Seed of the shuffle of the groups.
    pub seed: u64,
}

/// What a split did.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitOutcome {
    /// The dataset description written.
    pub yaml: PathBuf,
    /// Images and groups in train.
    pub train: (usize, usize),
    /// Images and groups in val.
    pub val: (usize, usize),
}

/// The group key of `image` under `by` (`None`: it cannot be grouped that way).
fn group_of(image: &Path, by: SplitBy) -> Option<String> {
    match by {
        SplitBy::Image => Some(image.display().to_string()),
        SplitBy::Recording => recording_of(image).map(str::to_string),
        SplitBy::Folder => image.parent().map(|p| p.display().to_string()),
    }
}

/// Split the dataset `data` (a data.yaml or its folder: every image of its splits, its names)
/// into `train.txt` / `val.txt` and [`SPLIT_YAML`] in the dataset's root.
pub fn split_dataset(data: &Path, config: &SplitConfig) -> Result<SplitOutcome> {
    let invalid = |name, message: String| Error::Invalid { name, message };
    if !(config.val > 0.0 && config.val < 1.0) {
        return Err(invalid(
            "--val",
            format!("{}: give a share in (0, 1)", config.val),
        ));
    }
    // A folder's own data.yaml, not the split.yaml an earlier split wrote into it.
    let source = if data.is_dir() && data.join("data.yaml").is_file() {
        data.join("data.yaml")
    } else {
        data.to_path_buf()
    };
    let data = DataConfig::load(&source)?;
    let mut sources = Vec::new();
    for split in Split::ALL {
        sources.extend(data.split(split).unwrap_or_default().iter().cloned());
    }
    let images = image_files(&sources)?;
    let mut groups: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    for image in images {
        let Some(key) = group_of(&image, config.by) else {
            return Err(invalid(
                "--by recording",
                format!(
                    "{}: not named `<recording>{FRAME_TIME_SEPARATOR}<seconds>` as `dataset extract` names frames; split --by folder or --by image",
                    image.display()
                ),
            ));
        };
        groups.entry(key).or_default().push(image);
    }
    if groups.len() < 2 {
        return Err(invalid(
            "--by",
            format!(
                "{}: {} group(s) only, nothing to keep apart; add recordings or split --by image",
                data.yaml.display(),
                groups.len()
            ),
        ));
    }
    let (train, val) = assign(groups, config);
    write_split(&data, &train, &val, config)
}

/// Shuffle the groups with the seed and give val each group that brings it nearer its share of
/// the images; each side keeps at least one group.
fn assign(
    groups: BTreeMap<String, Vec<PathBuf>>,
    config: &SplitConfig,
) -> (Vec<Vec<PathBuf>>, Vec<Vec<PathBuf>>) {
    let total: usize = groups.values().map(Vec::len).sum();
    let target = (config.val * total as f64).round().max(1.0) as usize;
    let mut order: Vec<Vec<PathBuf>> = groups.into_values().collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(config.seed));
    let (mut train, mut val, mut in_val) = (Vec::new(), Vec::new(), 0);
    let groups = order.len();
    for (i, group) in order.into_iter().enumerate() {
        let last_for_train = train.is_empty() && i + 1 == groups;
        // Take a group when it brings val nearer its share than leaving it out would.
        let with = in_val + group.len();
        let nearer = with <= target || (in_val < target && with - target < target - in_val);
        if (val.is_empty() || nearer) && !last_for_train {
            in_val += group.len();
            val.push(group);
        } else {
            train.push(group);
        }
    }
    (train, val)
}

/// The image lists (paths relative to the root) and the YAML naming them.
fn write_split(
    data: &DataConfig,
    train: &[Vec<PathBuf>],
    val: &[Vec<PathBuf>],
    config: &SplitConfig,
) -> Result<SplitOutcome> {
    let yaml = data.root.join(SPLIT_YAML);
    let ours = yaml.exists() && {
        let text = gazegate_report::bounded::read_to_string(
            &yaml,
            gazegate_report::bounded::FileBound::SMALL,
        )
        .map_err(io(&yaml))?;
        text.starts_with(MARKER)
    };
    // Only a split's own files are replaced: a user's lists or YAML of these names are not.
    for name in [SPLIT_YAML, "train.txt", "val.txt"] {
        let path = data.root.join(name);
        if path.exists() && !ours {
            return Err(Error::Invalid {
                name: "split",
                message: format!(
                    "{} exists and was not written by `dataset split`; move it away first",
                    path.display()
                ),
            });
        }
    }
    let list = |groups: &[Vec<PathBuf>]| {
        let mut lines: Vec<String> = groups
            .iter()
            .flatten()
            .map(|p| {
                p.strip_prefix(&data.root)
                    .unwrap_or(p)
                    .display()
                    .to_string()
            })
            .collect();
        lines.sort();
        lines.join("\n") + "\n"
    };
    let text = crate::data_yaml_text(&yaml, &data.root, "train.txt", "val.txt", &data.names)?;
    let by = match config.by {
        SplitBy::Image => "image",
        SplitBy::Recording => "recording",
        SplitBy::Folder => "folder",
    };
    let header = format!(
        "{MARKER} (--val {} --by {by} --seed {}) from {}\n",
        config.val,
        config.seed,
        data.yaml.display()
    );
    // The marked YAML first: should the lists then fail to be written, a rerun still knows
    // them for a split's own and replaces them.
    gazegate_report::write_atomic(&yaml, header + &text)?;
    for (name, groups) in [("train.txt", train), ("val.txt", val)] {
        gazegate_report::write_atomic(data.root.join(name), list(groups))?;
    }
    let count = |groups: &[Vec<PathBuf>]| (groups.iter().map(Vec::len).sum(), groups.len());
    Ok(SplitOutcome {
        yaml,
        train: count(train),
        val: count(val),
    })
}

/// Recordings with frames in both train and val: each with its frame counts on each side.
pub fn recordings_on_both_sides(train: &[PathBuf], val: &[PathBuf]) -> Vec<(String, usize, usize)> {
    fn count(images: &[PathBuf]) -> BTreeMap<&str, usize> {
        let mut m = BTreeMap::new();
        for r in images.iter().filter_map(|p| recording_of(p)) {
            *m.entry(r).or_default() += 1;
        }
        m
    }
    let (t, v) = (count(train), count(val));
    t.iter()
        .filter_map(|(r, &nt)| v.get(r).map(|&nv| (r.to_string(), nt, nv)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(recording: &str, n: usize) -> Vec<PathBuf> {
        (0..n)
            .map(|i| PathBuf::from(format!("images/{recording}__t{:08.3}.jpg", i as f64 * 0.5)))
            .collect()
    }

    #[test]
    fn a_frame_name_gives_its_recording() {
        assert_eq!(recording_of(Path::new("a/s1__t0001.500.jpg")), Some("s1"));
        assert_eq!(
            recording_of(Path::new("a/my__take__t2.jpg")),
            Some("my__take")
        );
        assert_eq!(recording_of(Path::new("a/plain.jpg")), None);
        assert_eq!(recording_of(Path::new("a/__t1.jpg")), None);
    }

    #[test]
    fn groups_stay_whole_and_val_gets_about_its_share() {
        let mut groups = BTreeMap::new();
        for (i, n) in [10, 10, 10, 10, 10].into_iter().enumerate() {
            groups.insert(format!("r{i}"), frames(&format!("r{i}"), n));
        }
        let config = SplitConfig {
            val: 0.2,
            by: SplitBy::Recording,
            seed: 3,
        };
        let (train, val) = assign(groups.clone(), &config);
        assert_eq!((train.len(), val.len()), (4, 1));
        // 0.34 of 50 images is 17: a second group of 10 would overshoot by more than it fills.
        let config = SplitConfig {
            val: 0.34,
            ..config
        };
        let (train, val) = assign(groups, &config);
        assert_eq!(
            (train.len(), val.len()),
            (3, 2),
            "20 images is nearer 17 than 10 is"
        );
        let (t, v): (Vec<_>, Vec<_>) = (train.concat(), val.concat());
        assert!(recordings_on_both_sides(&t, &v).is_empty());
    }

    #[test]
    fn two_groups_go_one_to_each_side_whatever_the_share() {
        let mut groups = BTreeMap::new();
        groups.insert("a".to_string(), frames("a", 3));
        groups.insert("b".to_string(), frames("b", 30));
        for val in [0.01, 0.5, 0.99] {
            let config = SplitConfig {
                val,
                by: SplitBy::Recording,
                seed: 0,
            };
            let (train, val) = assign(groups.clone(), &config);
            assert_eq!((train.len(), val.len()), (1, 1));
        }
    }

    #[test]
    fn a_recording_on_both_sides_is_found_with_its_counts() {
        let (mut train, val) = (frames("a", 4), frames("a", 2));
        train.extend(frames("b", 3));
        assert_eq!(
            recordings_on_both_sides(&train, &val),
            vec![("a".into(), 4, 2)]
        );
    }

    #[test]
    fn a_split_replaces_its_own_files_only() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        std::fs::create_dir_all(root.join("images")).unwrap();
        for r in ["a", "b", "c"] {
            for t in 0..3 {
                let img = image::RgbImage::from_pixel(8, 8, image::Rgb([t, 0, 0]));
                img.save(root.join(format!("images/{r}__t{t}.000.jpg")))
                    .unwrap();
            }
        }
        let names = vec!["x".to_string()];
        crate::write_data_yaml(&root.join("data.yaml"), root, "images", "images", &names).unwrap();
        let config = SplitConfig {
            val: 0.34,
            by: SplitBy::Recording,
            seed: 1,
        };
        std::fs::write(root.join("train.txt"), "mine\n").unwrap();
        let e = split_dataset(&root.join("data.yaml"), &config)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("train.txt exists and was not written by `dataset split`"),
            "{e}"
        );
        assert_eq!(
            std::fs::read_to_string(root.join("train.txt")).unwrap(),
            "mine\n"
        );
        std::fs::remove_file(root.join("train.txt")).unwrap();
        let first = split_dataset(&root.join("data.yaml"), &config).unwrap();
        assert_eq!((first.train, first.val), ((6, 2), (3, 1)));
        // A rerun (another seed) replaces the split's own files.
        let again =
            split_dataset(&root.join("data.yaml"), &SplitConfig { seed: 2, ..config }).unwrap();
        assert_eq!(again.val.0 + again.train.0, 9);
        let data = DataConfig::load(&again.yaml).unwrap();
        assert_eq!(data.names, names);
    }
}
