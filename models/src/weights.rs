//! Checkpoints: import of Ultralytics / official PyTorch files and safetensors by state-dict name,
//! with a report; native save and load.
//!
//! Formats read (see `shared/design/checkpoint-reading.md`, verified on the fixtures):
//! - safetensors with PyTorch state-dict names (`model.0.conv.weight`, …), any float dtype;
//! - PyTorch `.pt` (zip or legacy pickle) holding a pickled `DetectionModel` under `ema` or
//!   `model` (Ultralytics and official layouts; FP16 is widened to f32), or a plain state dict.
//!
//! Names: the module tree mirrors the PyTorch one, so the only rename is BatchNorm
//! `weight`/`bias` (PyTorch) ↔ `gamma`/`beta` (Burn), done by burn-store's PyTorch adapters.
//! BatchNorm `num_batches_tracked` counters have no Burn counterpart and are ignored.
//!
//! Native checkpoints are safetensors with exactly these PyTorch names, plus the
//! [`YoloV9Config`] as JSON in the safetensors metadata under [`CONFIG_METADATA_KEY`] and, for a
//! trained one, its class names and training size ([`CheckpointMeta`], as Ultralytics'
//! checkpoints carry `names` and `imgsz`).

use std::collections::{BTreeMap, BTreeSet};
use std::io::Read;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use burn::store::{
    BurnToPyTorchAdapter, ModuleSnapshot, ModuleStore, PyTorchToBurnAdapter, PytorchStore,
    SafetensorsStore, bridge,
};
use burn::tensor::DType;

use crate::error::Error;
use crate::head::HeadFlavour;
pub use crate::load_report::{LoadReport, ShapeMismatch};
use crate::model::{HEAD_INDEX, Variant, YoloV9, YoloV9Config};
use crate::precision::Precision;

/// Safetensors metadata key holding the model configuration JSON of a native checkpoint.
pub const CONFIG_METADATA_KEY: &str = "gazegate.model_config";

/// Safetensors metadata key holding a trained checkpoint's class names (a JSON list).
pub const NAMES_METADATA_KEY: &str = "gazegate.names";

/// Safetensors metadata key holding the image size it was trained at.
pub const IMGSZ_METADATA_KEY: &str = "gazegate.imgsz";

/// What a trained checkpoint knows besides its weights: the dataset's class names in class
/// order and the square size it was trained at. `export`, `predict`, `eval` take them as
/// defaults.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct CheckpointMeta {
    /// Class names by id.
    pub names: Vec<String>,
    /// Training image size.
    pub imgsz: u32,
}

/// The file format a checkpoint was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum CheckpointFormat {
    /// safetensors.
    Safetensors,
    /// A `torch.save` file (zip or legacy pickle).
    Pytorch,
}

/// A checkpoint read into memory: float tensors by PyTorch state-dict name, as f32.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// Where it came from.
    pub path: PathBuf,
    /// Its format.
    pub format: CheckpointFormat,
    /// For PyTorch files: the top-level entry the state dict was taken from (`ema` or `model`).
    pub entry: Option<String>,
    /// Float tensors, f32, by name.
    pub tensors: BTreeMap<String, TensorData>,
    /// Non-float entries that are not BatchNorm counters (reported as unused).
    pub other: BTreeMap<String, Vec<usize>>,
    /// Number of BatchNorm `num_batches_tracked` counters skipped.
    pub counters_ignored: usize,
    /// The model configuration embedded in a native checkpoint.
    pub config: Option<YoloV9Config>,
    /// The class names and training size of a checkpoint `gazegate train` wrote.
    pub meta: Option<CheckpointMeta>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The first bytes of a file, to tell formats apart.
fn sniff(path: &Path) -> Result<(Vec<u8>, u64), Error> {
    let mut file = std::fs::File::open(path).map_err(io_err(path))?;
    let len = file.metadata().map_err(io_err(path))?.len();
    let mut head = vec![0u8; 16.min(len as usize)];
    file.read_exact(&mut head).map_err(io_err(path))?;
    Ok((head, len))
}

/// Whether the file starts like safetensors: an 8-byte little-endian header length that fits the
/// file, then a JSON object.
fn looks_like_safetensors(head: &[u8], len: u64) -> bool {
    head.len() >= 9
        && head[8] == b'{'
        && u64::from_le_bytes(head[..8].try_into().expect("8 bytes")) <= len - 8
}

/// Map a safetensors dtype to Burn's; `None` for dtypes no model tensor uses.
fn safetensors_dtype(dtype: safetensors::Dtype) -> Option<DType> {
    use safetensors::Dtype as S;
    Some(match dtype {
        S::F64 => DType::F64,
        S::F32 => DType::F32,
        S::F16 => DType::F16,
        S::BF16 => DType::BF16,
        S::I64 => DType::I64,
        S::I32 => DType::I32,
        S::U8 => DType::U8,
        S::BOOL => DType::Bool(burn::tensor::BoolStore::Native),
        _ => return None,
    })
}

fn read_safetensors(path: &Path) -> Result<Checkpoint, Error> {
    let unreadable = |reason: String| Error::Unreadable {
        path: path.to_path_buf(),
        format: "safetensors",
        reason,
    };
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let (_, metadata) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| unreadable(e.to_string()))?;
    let config = match metadata
        .metadata()
        .as_ref()
        .and_then(|m| m.get(CONFIG_METADATA_KEY))
    {
        Some(json) => {
            Some(
                serde_json::from_str::<YoloV9Config>(json).map_err(|e| Error::Config {
                    path: path.to_path_buf(),
                    reason: e.to_string(),
                })?,
            )
        }
        None => None,
    };
    let meta = read_meta(path, metadata.metadata().as_ref())?;
    let file =
        safetensors::SafeTensors::deserialize(&bytes).map_err(|e| unreadable(e.to_string()))?;
    let mut ckpt = Checkpoint::empty(path, CheckpointFormat::Safetensors, None);
    ckpt.config = config;
    ckpt.meta = meta;
    for (name, view) in file.iter() {
        let dtype = safetensors_dtype(view.dtype());
        ckpt.add(name, dtype, view.shape(), || {
            let dtype = dtype.expect("only called for float dtypes");
            TensorData::try_from_bytes_vec(view.data().to_vec(), view.shape().to_vec(), dtype)
                .map_err(|e| unreadable(format!("tensor {name}: {e}")))
        })?;
    }
    Ok(ckpt)
}

/// The names and size a trained checkpoint carries (both or neither), a malformed entry an
/// error naming the file.
fn read_meta(
    path: &Path,
    metadata: Option<&std::collections::HashMap<String, String>>,
) -> Result<Option<CheckpointMeta>, Error> {
    let bad = |reason: String| Error::Config {
        path: path.to_path_buf(),
        reason,
    };
    let (Some(names), Some(imgsz)) = (
        metadata.and_then(|m| m.get(NAMES_METADATA_KEY)),
        metadata.and_then(|m| m.get(IMGSZ_METADATA_KEY)),
    ) else {
        return Ok(None);
    };
    let names: Vec<String> =
        serde_json::from_str(names).map_err(|e| bad(format!("{NAMES_METADATA_KEY}: {e}")))?;
    let imgsz: u32 = imgsz
        .trim()
        .parse()
        .map_err(|e| bad(format!("{IMGSZ_METADATA_KEY} `{imgsz}`: {e}")))?;
    Ok(Some(CheckpointMeta { names, imgsz }))
}

/// Read a checkpoint file (safetensors or PyTorch), widening floats to f32.
///
/// A file that is neither format, or one that is truncated or corrupt, is an error naming the
/// file and the problem.
pub fn read_checkpoint(path: impl AsRef<Path>) -> Result<Checkpoint, Error> {
    let path = path.as_ref();
    let (head, len) = sniff(path)?;
    if looks_like_safetensors(&head, len) {
        return read_safetensors(path);
    }
    // torch.save writes a zip archive (PyTorch ≥ 1.6) or a pickle (protocol 2+ starts with 0x80).
    let is_zip = head.starts_with(b"PK\x03\x04");
    let is_pickle = head.first() == Some(&0x80);
    if !is_zip && !is_pickle {
        let reason = if len == 0 {
            "the file is empty".to_string()
        } else {
            format!(
                "first bytes {:02x?} are neither safetensors, zip nor pickle",
                &head[..head.len().min(8)]
            )
        };
        return Err(Error::NotACheckpoint {
            path: path.to_path_buf(),
            reason,
        });
    }
    let unreadable = |reason: String| Error::Unreadable {
        path: path.to_path_buf(),
        format: "PyTorch",
        reason,
    };
    let mut last_error = String::new();
    // Training checkpoints keep the averaged weights under `ema`; released ones have `ema = None`
    // and the (EMA) weights under `model`. A plain state dict has no entry.
    for entry in [Some("ema"), Some("model"), None] {
        let mut store = PytorchStore::from_file(path).map_indices_contiguous(false);
        if let Some(key) = entry {
            store = store.with_top_level_key(key);
        }
        match store.get_all_tensors() {
            Ok(tensors) if !tensors.is_empty() => {
                return convert(
                    path,
                    CheckpointFormat::Pytorch,
                    entry.map(str::to_string),
                    tensors.values(),
                    unreadable,
                );
            }
            Ok(_) => last_error = format!("no tensors under {}", entry.unwrap_or("the top level")),
            Err(e) => last_error = e.to_string(),
        }
    }
    Err(unreadable(last_error))
}

fn is_float(dtype: DType) -> bool {
    matches!(
        dtype,
        DType::F64 | DType::F32 | DType::F16 | DType::BF16 | DType::Flex32
    )
}

fn convert<'a>(
    path: &Path,
    format: CheckpointFormat,
    entry: Option<String>,
    tensors: impl Iterator<Item = &'a burn::store::burn_pack::Tensor>,
    unreadable: impl Fn(String) -> Error,
) -> Result<Checkpoint, Error> {
    let mut ckpt = Checkpoint::empty(path, format, entry);
    for t in tensors {
        ckpt.add(&t.name, Some(t.dtype), &t.shape, || {
            bridge::to_data(t).map_err(|e| unreadable(format!("tensor {}: {e}", t.name)))
        })?;
    }
    Ok(ckpt)
}

impl Checkpoint {
    fn empty(path: &Path, format: CheckpointFormat, entry: Option<String>) -> Self {
        Checkpoint {
            path: path.to_path_buf(),
            format,
            entry,
            tensors: BTreeMap::new(),
            other: BTreeMap::new(),
            counters_ignored: 0,
            config: None,
            meta: None,
        }
    }

    /// File one entry: BatchNorm counters are counted, floats are read and widened to f32,
    /// anything else is kept by shape only (it will be reported as unused).
    fn add(
        &mut self,
        name: &str,
        dtype: Option<DType>,
        shape: &[usize],
        read: impl FnOnce() -> Result<TensorData, Error>,
    ) -> Result<(), Error> {
        if name.ends_with("num_batches_tracked") {
            self.counters_ignored += 1;
        } else if dtype.is_some_and(is_float) {
            self.tensors
                .insert(name.to_string(), read()?.convert::<f32>());
        } else {
            self.other.insert(name.to_string(), shape.to_vec());
        }
        Ok(())
    }

    /// Shape of a tensor, if present.
    pub fn shape(&self, key: &str) -> Option<Vec<usize>> {
        self.tensors.get(key).map(|d| d.shape().to_vec())
    }

    /// Class count from the head's class output bias (`model.22.cv3.0.2.bias`).
    pub fn nc(&self) -> Option<usize> {
        self.shape(&format!("model.{HEAD_INDEX}.cv3.0.2.bias"))
            .map(|s| s[0])
    }

    /// What network the tensor shapes describe, when recognisable: variant from the stem and the
    /// first downsample's width, head flavour from the box tower's grouped conv, nc from the
    /// class output. `None` for anything else.
    pub fn infer_config(&self) -> Option<YoloV9Config> {
        if let Some(config) = &self.config {
            return Some(config.clone());
        }
        let stem = self.shape("model.0.conv.weight")?[0];
        let down = self.shape("model.3.cv1.conv.weight").map(|s| s[0]);
        let variant = match (stem, down) {
            (16, _) => Variant::T,
            (32, Some(128)) => Variant::S,
            (32, Some(240)) => Variant::M,
            (64, _) => Variant::C,
            _ => return None,
        };
        let nc = self.nc()?;
        let box_mid = self.shape(&format!("model.{HEAD_INDEX}.cv2.0.1.conv.weight"))?;
        let head = if box_mid[1] * 4 == box_mid[0] {
            HeadFlavour::DDetect
        } else {
            HeadFlavour::Detect
        };
        Some(YoloV9Config::new(variant).with_nc(nc).with_head(head))
    }
}

/// Describe a configuration for messages: `yolov9t (nc=80, Detect head)`.
pub fn describe(config: &YoloV9Config) -> String {
    let head = match config.head {
        HeadFlavour::Detect => "Ultralytics Detect",
        HeadFlavour::DDetect => "official DDetect",
    };
    format!("{} (nc={}, {head} head)", config.variant, config.nc)
}

/// The network's tensors by PyTorch name with their shapes (BatchNorm `gamma`/`beta` named
/// `weight`/`bias`).
pub fn state_dict_shapes(model: &YoloV9) -> BTreeMap<String, Vec<usize>> {
    model
        .collect(None, Some(Box::new(BurnToPyTorchAdapter)), true)
        .into_iter()
        .map(|t| (t.name.clone(), t.shape.to_vec()))
        .collect()
}

impl YoloV9 {
    /// Load a checkpoint by name.
    ///
    /// Every network tensor must be present with the same shape and every checkpoint tensor
    /// must have a place, except that when the checkpoint's class count differs from the
    /// network's, class-branch tensors (`model.22.cv3.*`) whose shapes differ are left at their
    /// fresh initialisation and the class output bias gets the standard prior. Anything else is
    /// [`Error::CheckpointMismatch`] with the full report (the network is then unchanged).
    pub fn load_checkpoint(&mut self, ckpt: &Checkpoint) -> Result<LoadReport, Error> {
        let expected = state_dict_shapes(self);
        let checkpoint_nc = ckpt.nc();
        let nc_changed = checkpoint_nc.is_some_and(|nc| nc != self.nc());
        let class_branch = format!("model.{HEAD_INDEX}.cv3.");
        let mut report = LoadReport {
            counters_ignored: ckpt.counters_ignored,
            checkpoint_nc,
            checkpoint_looks_like: ckpt
                .infer_config()
                .filter(|c| c != self.config())
                .map(|c| describe(&c)),
            ..LoadReport::default()
        };
        let mut to_apply = Vec::new();
        for (key, data) in &ckpt.tensors {
            match expected.get(key) {
                None => report.unused.push(key.clone()),
                Some(shape) if shape.as_slice() == &data.shape()[..] => to_apply.push(key.clone()),
                Some(shape) if nc_changed && key.starts_with(&class_branch) => {
                    let _ = shape;
                    report.reinitialized.push(key.clone());
                }
                Some(shape) => report.shape_mismatches.push(ShapeMismatch {
                    key: key.clone(),
                    expected: shape.clone(),
                    found: data.shape().to_vec(),
                }),
            }
        }
        report.unused.extend(ckpt.other.keys().cloned());
        let present: BTreeSet<&String> = ckpt.tensors.keys().collect();
        report.missing = expected
            .keys()
            .filter(|k| !present.contains(k))
            .cloned()
            .collect();
        if !report.is_exact() {
            return Err(Error::CheckpointMismatch {
                path: ckpt.path.clone(),
                expected: describe(self.config()),
                report: Box::new(report),
            });
        }
        let tensors = to_apply
            .iter()
            .map(|k| bridge::from_data(ckpt.tensors[k].clone(), k.clone(), None))
            .collect();
        let result = self.apply(tensors, None, Some(Box::new(PyTorchToBurnAdapter)), true);
        if !result.errors.is_empty() {
            return Err(Error::Unreadable {
                path: ckpt.path.clone(),
                format: "tensor",
                reason: result
                    .errors
                    .iter()
                    .map(|e| e.to_string())
                    .collect::<Vec<_>>()
                    .join("; "),
            });
        }
        report.applied = to_apply;
        if !report.reinitialized.is_empty() {
            self.head_mut().init_class_bias();
        }
        Ok(report)
    }

    /// Build the network described by a native checkpoint's configuration (or by `config` when
    /// given) and load the checkpoint into it.
    pub fn from_checkpoint(
        ckpt: &Checkpoint,
        config: Option<YoloV9Config>,
        device: &Device,
    ) -> Result<(YoloV9, LoadReport), Error> {
        let config = match config.or_else(|| ckpt.infer_config()) {
            Some(c) => c,
            None => {
                return Err(Error::NotACheckpoint { path: ckpt.path.clone(), reason: "its tensors do not describe a YOLOv9 (no model.0.conv.weight / model.22 head); pass the variant explicitly".into() });
            }
        };
        let mut model = config.init(device);
        let report = model.load_checkpoint(ckpt)?;
        Ok((model, report))
    }

    /// Save as a native checkpoint: safetensors with the PyTorch state-dict names (BatchNorm
    /// `weight`/`bias`, no `num_batches_tracked`) and the configuration as JSON metadata,
    /// written atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), Error> {
        self.save_as(path, Precision::F32)
    }

    /// [`YoloV9::save`] with the float tensors stored in `precision`. F16 halves the file (the
    /// pretrained checkpoint the binary ships is one); loading casts back to f32, so a
    /// half-precision checkpoint differs from its source only by f16 rounding.
    pub fn save_as(&self, path: impl AsRef<Path>, precision: Precision) -> Result<(), Error> {
        self.write_checkpoint(path.as_ref(), precision, None)
    }

    /// [`YoloV9::save_as`] with the class names and training size (what `gazegate train`
    /// writes).
    pub fn save_with_meta(
        &self,
        path: impl AsRef<Path>,
        precision: Precision,
        meta: &CheckpointMeta,
    ) -> Result<(), Error> {
        self.write_checkpoint(path.as_ref(), precision, Some(meta))
    }

    /// Save at `path` in `precision`, with `meta` when given (what every save above does).
    pub(crate) fn write_checkpoint(
        &self,
        path: &Path,
        precision: Precision,
        meta: Option<&CheckpointMeta>,
    ) -> Result<(), Error> {
        let save_error = |reason: String| Error::Save {
            path: path.to_path_buf(),
            reason,
        };
        let config = serde_json::to_string(self.config()).map_err(|e| save_error(e.to_string()))?;
        let mut store = SafetensorsStore::from_bytes(None)
            .with_to_adapter(BurnToPyTorchAdapter)
            .skip_enum_variants(true)
            .metadata(CONFIG_METADATA_KEY, config);
        if let Some(m) = meta {
            if m.names.len() != self.config().nc {
                return Err(save_error(format!(
                    "{} class names for a model with {} classes",
                    m.names.len(),
                    self.config().nc
                )));
            }
            let names = serde_json::to_string(&m.names).map_err(|e| save_error(e.to_string()))?;
            store = store
                .metadata(NAMES_METADATA_KEY, names)
                .metadata(IMGSZ_METADATA_KEY, m.imgsz.to_string());
        }
        let save_err = |e: burn::store::SafetensorsStoreError| Error::Save {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        self.save_into(&mut store).map_err(save_err)?;
        let bytes = store.get_bytes().map_err(save_err)?;
        let bytes = match precision {
            Precision::F32 => bytes,
            Precision::F16 => to_half(&bytes).map_err(|e| Error::Save {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?,
        };
        gazegate_report::write_atomic(path, bytes)?;
        Ok(())
    }

    /// Load a native checkpoint written by [`YoloV9::save`] (or any checkpoint whose shapes
    /// identify the network).
    pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<(YoloV9, LoadReport), Error> {
        let ckpt = read_checkpoint(path)?;
        Self::from_checkpoint(&ckpt, None, device)
    }
}

/// The same safetensors file with every f32 tensor rounded to f16 (metadata kept).
fn to_half(bytes: &[u8]) -> Result<Vec<u8>, safetensors::SafeTensorError> {
    use safetensors::{Dtype, SafeTensors, tensor::TensorView};
    let (_, header) = SafeTensors::read_metadata(bytes)?;
    let file = SafeTensors::deserialize(bytes)?;
    let converted: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = file
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let (dtype, data) = match view.dtype() {
                Dtype::F32 => (
                    Dtype::F16,
                    view.data()
                        .chunks_exact(4)
                        .flat_map(|b| {
                            half::f16::from_f32(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                                .to_le_bytes()
                        })
                        .collect(),
                ),
                other => (other, view.data().to_vec()),
            };
            (name, dtype, view.shape().to_vec(), data)
        })
        .collect();
    let views = converted
        .iter()
        .map(|(name, dtype, shape, data)| {
            TensorView::new(*dtype, shape.clone(), data).map(|v| (name.as_str(), v))
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::serialize(views, header.metadata().clone())
}
