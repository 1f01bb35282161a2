//! `data.yaml`: the dataset description Ultralytics and Roboflow write, read the way Ultralytics
//! reads it (`ultralytics/data/utils.py: check_det_dataset`).
//!
//! - `path` is the dataset root; absent, it is the YAML's folder. A relative `path` is taken
//!   relative to the YAML's folder (Ultralytics tries the working directory and its datasets
//!   folder; the YAML's folder is what a dataset shipped as one folder means).
//! - `train`, `val` (or `validation`), `test`: a folder, a `.txt` list of image paths, or a list of
//!   either, relative to the root. A missing `../x` is retried as `x`, which is how Ultralytics
//!   accepts Roboflow exports (`train: ../train/images` next to `data.yaml`).
//! - `names`: a list or a `{index: name}` map; `nc` optional but must agree. At most
//!   [`MAX_CLASSES`] classes: `nc: 100000000000` alone would otherwise name that many.

use std::path::{Path, PathBuf};

use serde_norway::Value;

use crate::error::{Error, Result, io};

/// The most classes a `data.yaml` may declare. Detection heads have tens to a few thousand
/// (LVIS: 1203); the cap keeps a hostile `nc` from allocating without bound.
pub const MAX_CLASSES: usize = 10_000;

/// The splits a dataset may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training images.
    Train,
    /// Validation images (`val` or `validation` in the YAML).
    Val,
    /// Held-out test images.
    Test,
}

impl Split {
    /// Every split, in the order reports list them.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// The YAML key.
    pub fn key(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.key())
    }
}

impl std::str::FromStr for Split {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "train" => Ok(Split::Train),
            "val" | "validation" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            other => Err(Error::Invalid {
                name: "split",
                message: format!("`{other}` is not train, val or test"),
            }),
        }
    }
}

/// The file `dataset split` writes its dataset description to; a dataset folder stands for it
/// when it is there ([`DataConfig::in_folder`]).
pub const SPLIT_YAML: &str = "split.yaml";

/// A parsed `data.yaml` with every split resolved to absolute sources.
#[derive(Debug, Clone)]
pub struct DataConfig {
    /// The YAML file itself.
    pub yaml: PathBuf,
    /// The dataset root.
    pub root: PathBuf,
    /// Class names, index = class id.
    pub names: Vec<String>,
    /// Per split, the folders and `.txt` lists it is made of.
    pub splits: Vec<(Split, Vec<PathBuf>)>,
}

impl DataConfig {
    /// Read and resolve a `data.yaml`, or a dataset's folder: its `split.yaml` when `dataset
    /// split` wrote one (the description with a val split of its own), else its `data.yaml`.
    pub fn load(yaml: impl AsRef<Path>) -> Result<Self> {
        let yaml = yaml.as_ref();
        // A dataset's folder stands for its YAML (as Ultralytics' `--data DIR`).
        let in_folder;
        let yaml = if yaml.is_dir() {
            in_folder = Self::in_folder(yaml).ok_or_else(|| {
                let why = std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "a folder without a data.yaml (or the split.yaml of `dataset split`): name the dataset's YAML file",
                );
                io(yaml)(why)
            })?;
            in_folder.as_path()
        } else {
            yaml
        };
        let text = gazegate_report::bounded::read_to_string(
            yaml,
            gazegate_report::bounded::FileBound::SMALL,
        )
        .map_err(io(yaml))?;
        Self::parse(&text, yaml)
    }

    /// The YAML a dataset folder stands for: `split.yaml` (written by `dataset split`), else
    /// `data.yaml`; none when it has neither.
    pub fn in_folder(dir: &Path) -> Option<PathBuf> {
        [SPLIT_YAML, "data.yaml"]
            .into_iter()
            .map(|name| dir.join(name))
            .find(|p| p.is_file())
    }

    /// Parse YAML text as if it had been read from `yaml`.
    pub fn parse(text: &str, yaml: &Path) -> Result<Self> {
        let doc: Value = serde_norway::from_str(text).map_err(|e| Error::Yaml {
            path: yaml.to_path_buf(),
            message: e.to_string(),
        })?;
        let map = doc
            .as_mapping()
            .ok_or_else(|| key_err(yaml, "(top level)", "expected a mapping of keys"))?;
        let get = |k: &str| {
            map.get(Value::String(k.to_string()))
                .filter(|v| !v.is_null())
        };

        let yaml_dir = yaml
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let yaml_dir = std::path::absolute(yaml_dir).map_err(io(yaml_dir))?;
        let root = match get("path") {
            None => yaml_dir.clone(),
            Some(v) => {
                let p = PathBuf::from(
                    scalar_str(v).ok_or_else(|| key_err(yaml, "path", "expected a folder path"))?,
                );
                if p.is_absolute() { p } else { yaml_dir.join(p) }
            }
        };
        let root = normalize(&root);

        let names = parse_names(yaml, get("names"), get("nc"))?;

        let mut splits = Vec::new();
        for split in Split::ALL {
            let value = match split {
                Split::Val => get("val").or_else(|| get("validation")),
                _ => get(split.key()),
            };
            let Some(value) = value else { continue };
            let entries: Vec<String> = match value {
                Value::Sequence(items) => items
                    .iter()
                    .map(|v| {
                        scalar_str(v)
                            .ok_or_else(|| key_err(yaml, split.key(), "list items must be paths"))
                    })
                    .collect::<Result<_>>()?,
                v => vec![scalar_str(v).ok_or_else(|| {
                    key_err(yaml, split.key(), "expected a path or a list of paths")
                })?],
            };
            let sources = entries.iter().map(|e| resolve_source(&root, e)).collect();
            splits.push((split, sources));
        }
        for required in [Split::Train, Split::Val] {
            if !splits.iter().any(|(s, _)| *s == required) {
                return Err(key_err(
                    yaml,
                    required.key(),
                    "missing (every dataset needs train and val)",
                ));
            }
        }
        Ok(Self {
            yaml: yaml.to_path_buf(),
            root,
            names,
            splits,
        })
    }

    /// The sources of one split, if the YAML names it.
    pub fn split(&self, split: Split) -> Option<&[PathBuf]> {
        self.splits
            .iter()
            .find(|(s, _)| *s == split)
            .map(|(_, v)| v.as_slice())
    }

    /// Number of classes.
    pub fn nc(&self) -> usize {
        self.names.len()
    }
}

fn key_err(yaml: &Path, key: &str, message: impl Into<String>) -> Error {
    Error::Key {
        path: yaml.to_path_buf(),
        key: key.to_string(),
        message: message.into(),
    }
}

fn scalar_str(v: &Value) -> Option<String> {
    match v {
        Value::String(s) => Some(s.clone()),
        Value::Number(n) => Some(n.to_string()),
        _ => None,
    }
}

fn parse_names(yaml: &Path, names: Option<&Value>, nc: Option<&Value>) -> Result<Vec<String>> {
    let nc = match nc {
        None => None,
        Some(v) => {
            let n = v
                .as_u64()
                .filter(|&n| n > 0)
                .ok_or_else(|| key_err(yaml, "nc", "expected a positive whole number"))?;
            if n > MAX_CLASSES as u64 {
                return Err(key_err(
                    yaml,
                    "nc",
                    format!("nc is {n}; at most {MAX_CLASSES} classes are supported"),
                ));
            }
            Some(n as usize)
        }
    };
    let too_many = |n: usize| {
        key_err(
            yaml,
            "names",
            format!("{n} classes; at most {MAX_CLASSES} are supported"),
        )
    };
    let names = match names {
        None => match nc {
            Some(n) => (0..n).map(|i| format!("class{i}")).collect(),
            None => {
                return Err(key_err(
                    yaml,
                    "names",
                    "missing (give `names`, or at least `nc`)",
                ));
            }
        },
        Some(Value::Sequence(items)) if items.len() > MAX_CLASSES => {
            return Err(too_many(items.len()));
        }
        Some(Value::Mapping(map)) if map.len() > MAX_CLASSES => return Err(too_many(map.len())),
        Some(Value::Sequence(items)) => items
            .iter()
            .enumerate()
            .map(|(i, v)| {
                scalar_str(v)
                    .ok_or_else(|| key_err(yaml, "names", format!("entry {i} is not a name")))
            })
            .collect::<Result<Vec<_>>>()?,
        Some(Value::Mapping(map)) => {
            let mut pairs = Vec::with_capacity(map.len());
            for (k, v) in map {
                let index = k
                    .as_u64()
                    .or_else(|| k.as_str().and_then(|s| s.trim().parse().ok()))
                    .ok_or_else(|| {
                        key_err(yaml, "names", format!("map key {k:?} is not a class index"))
                    })?;
                let name = scalar_str(v)
                    .ok_or_else(|| key_err(yaml, "names", format!("class {index} has no name")))?;
                pairs.push((index as usize, name));
            }
            pairs.sort_by_key(|(i, _)| *i);
            for (expected, (got, _)) in pairs.iter().enumerate() {
                if *got != expected {
                    return Err(key_err(
                        yaml,
                        "names",
                        format!(
                            "class indices must run 0..{} without gaps; {expected} is missing",
                            pairs.len()
                        ),
                    ));
                }
            }
            pairs.into_iter().map(|(_, n)| n).collect()
        }
        Some(_) => {
            return Err(key_err(
                yaml,
                "names",
                "expected a list or an {index: name} map",
            ));
        }
    };
    if names.is_empty() {
        return Err(key_err(yaml, "names", "no classes"));
    }
    if let Some(n) = nc.filter(|&n| n != names.len()) {
        return Err(key_err(
            yaml,
            "nc",
            format!("nc is {n} but `names` has {} entries", names.len()),
        ));
    }
    Ok(names)
}

fn resolve_source(root: &Path, entry: &str) -> PathBuf {
    let direct = normalize(&root.join(entry));
    if !direct.exists()
        && let Some(stripped) = entry.strip_prefix("../")
    {
        let retry = normalize(&root.join(stripped));
        if retry.exists() {
            return retry;
        }
    }
    direct
}

/// Lexically remove `.` and `..` (like Python's `resolve()` without following links), so paths in
/// reports read cleanly and the `images` -> `labels` swap sees real segments.
pub(crate) fn normalize(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    out.push("..");
                }
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<DataConfig> {
        DataConfig::parse(text, Path::new("/data/set/data.yaml"))
    }

    #[test]
    fn names_may_be_a_list_or_an_index_map() {
        let a =
            parse("train: images/train\nval: images/val\nnames: [box-grasped, box-not-grasped]\n")
                .unwrap();
        let b = parse("train: images/train\nval: images/val\nnames:\n  0: box-grasped\n  1: box-not-grasped\nnc: 2\n").unwrap();
        assert_eq!(a.names, b.names);
        assert_eq!(a.root, PathBuf::from("/data/set"));
        assert_eq!(
            a.split(Split::Train).unwrap(),
            [PathBuf::from("/data/set/images/train")]
        );
    }

    #[test]
    fn a_relative_root_is_taken_from_the_yaml_folder_and_lists_are_allowed() {
        let c =
            parse("path: ../root\ntrain: [a/images, b/images]\nvalidation: list.txt\nnames: [x]\n")
                .unwrap();
        assert_eq!(c.root, PathBuf::from("/data/root"));
        assert_eq!(c.split(Split::Train).unwrap().len(), 2);
        assert_eq!(
            c.split(Split::Val).unwrap(),
            [PathBuf::from("/data/root/list.txt")]
        );
        assert!(c.split(Split::Test).is_none());
    }

    #[test]
    fn bad_keys_are_named() {
        let cases = [
            ("val: v\nnames: [a]\n", "key `train`"),
            ("train: t\nval: v\n", "key `names`"),
            ("train: t\nval: v\nnames: [a, b]\nnc: 3\n", "nc is 3"),
            ("train: t\nval: v\nnames: {0: a, 2: b}\n", "1 is missing"),
            ("train: t\nval: v\nnames: 5\n", "key `names`"),
            ("train: [t, {x: 1}]\nval: v\nnames: [a]\n", "key `train`"),
            ("- just\n- a list\n", "(top level)"),
            ("train: [unclosed\n", "not valid YAML"),
        ];
        for (text, needle) in cases {
            let msg = parse(text).unwrap_err().to_string();
            assert!(
                msg.contains(needle) && msg.contains("data.yaml"),
                "{text:?} gave {msg:?}"
            );
        }
    }

    #[test]
    fn class_counts_past_the_cap_are_refused_before_anything_is_allocated() {
        // Regression: `nc: 100000000000` without names built that many class names.
        let msg = parse("train: t\nval: v\nnc: 100000000000\n")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("data.yaml: key `nc`: nc is 100000000000; at most 10000 classes"),
            "{msg}"
        );
        let many = format!(
            "train: t\nval: v\nnames: [{}]\n",
            vec!["x"; MAX_CLASSES + 1].join(", ")
        );
        let msg = parse(&many).unwrap_err().to_string();
        assert!(
            msg.contains("key `names`: 10001 classes; at most 10000"),
            "{msg}"
        );
        assert_eq!(
            parse(&format!("train: t\nval: v\nnc: {MAX_CLASSES}\n"))
                .unwrap()
                .nc(),
            MAX_CLASSES
        );
    }

    #[test]
    fn a_yaml_alias_bomb_is_refused() {
        let mut text = String::from("a: &a [x, x, x, x, x, x, x, x, x, x]\n");
        for level in 1..12 {
            let prev = (b'a' + level - 1) as char;
            let this = (b'a' + level) as char;
            text.push_str(&format!(
                "{this}: &{this} [{}]\n",
                vec![format!("*{prev}"); 10].join(", ")
            ));
        }
        text.push_str("train: t\nval: v\nnames: [x]\n");
        let msg = parse(&text).unwrap_err().to_string();
        assert!(
            msg.contains("data.yaml: not valid YAML") && msg.contains("repetition limit"),
            "{msg}"
        );
    }

    #[test]
    fn nc_alone_names_classes_by_number() {
        let c = parse("train: t\nval: v\nnc: 2\n").unwrap();
        assert_eq!(c.names, ["class0", "class1"]);
    }
}
