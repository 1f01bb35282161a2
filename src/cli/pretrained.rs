//! The four yolov9-t checkpoints the binary carries (2 classes, f16); how each was trained, and
//! what it scores, is in `assets/pretrained/README.md`. Every `--weights` takes them by name
//! ([`resolve`]).

use std::path::{Path, PathBuf};

/// Trained from scratch on plain `gazegate dataset synth` scenes: the demo's start, whose short
/// fine-tune on the demo's own scenes it suits best.
pub(crate) const SYNTH: &[u8] = include_bytes!("../../assets/pretrained/yolov9t-synth.safetensors");

/// [`SYNTH`] trained on for 18 epochs on domain-randomised scenes (`dataset synth --randomize`):
/// the start that transfers to footage of another look.
pub(crate) const SYNTH_DR: &[u8] =
    include_bytes!("../../assets/pretrained/yolov9t-synth-dr.safetensors");

/// [`SYNTH_DR`] trained on for the gate: scenes drawn from recordings' phases (approach, contact,
/// hold, release) in the plain and randomised looks, at 256 px, served at 320. The recommended
/// start, chosen by the gate benchmark (`gazegate bench gate`), not by per-frame mAP.
pub(crate) const GATE: &[u8] = include_bytes!("../../assets/pretrained/yolov9t-gate.safetensors");

/// [`GATE`] trained on for 10 epochs with scenes on grimy floors under cast shadows added
/// (`dataset synth --randomize wide-surfaces`): the start for fine-tuning on footage of another
/// look (`bench finetune`), not for serving as it is (its held-out look's gate scores below
/// [`GATE`]'s).
pub(crate) const GATE_SURFACES: &[u8] =
    include_bytes!("../../assets/pretrained/yolov9t-gate-surfaces.safetensors");

/// A checkpoint the binary carries.
pub(crate) struct Embedded {
    /// What `--weights` calls it.
    pub name: &'static str,
    /// The safetensors file.
    pub bytes: &'static [u8],
    /// One line on what it is for.
    pub about: &'static str,
}

/// Every checkpoint the binary carries, by name.
pub(crate) const EMBEDDED: [Embedded; 4] = [
    Embedded {
        name: "yolov9t-synth",
        bytes: SYNTH,
        about: "plain synthetic scenes",
    },
    Embedded {
        name: "yolov9t-synth-dr",
        bytes: SYNTH_DR,
        about: "then domain-randomised scenes; transfers to looks it never saw",
    },
    Embedded {
        name: "yolov9t-gate",
        bytes: GATE,
        about: "then scenes of recordings' phases (reach, hold, release); the gate benchmark's best",
    },
    Embedded {
        name: "yolov9t-gate-surfaces",
        bytes: GATE_SURFACES,
        about: "then textured floors under cast shadows too; the start for fine-tuning on a new look",
    },
];

/// The checkpoint `train` fine-tunes from when no `--weights` is given.
pub(crate) const RECOMMENDED: &str = "yolov9t-gate";

/// The start recommended for fine-tuning on footage of a look unlike the renderer (`bench
/// finetune`'s default; docs/transfer.md).
pub(crate) const NEW_LOOK: &str = "yolov9t-gate-surfaces";

/// The embedded checkpoint `name` (with or without `.safetensors`), if there is one.
pub(crate) fn embedded(name: &str) -> Option<&'static Embedded> {
    let name = name.strip_suffix(".safetensors").unwrap_or(name);
    EMBEDDED.iter().find(|e| e.name == name)
}

/// A `--weights` argument as a file: an existing path as it is, else the embedded checkpoint of
/// that name, written once into the cache (`~/.cache/gazegate/pretrained/`, rewritten when this
/// binary carries other bytes); anything else is an error that lists the names.
pub(crate) fn resolve(weights: &Path) -> anyhow::Result<PathBuf> {
    resolve_flag("--weights", weights)
}

/// [`resolve`] for an argument of another name, which its error names.
pub(crate) fn resolve_flag(flag: &str, weights: &Path) -> anyhow::Result<PathBuf> {
    if weights.exists() {
        return Ok(weights.to_path_buf());
    }
    let Some(e) = weights.to_str().and_then(embedded) else {
        anyhow::bail!(
            "{flag} {}: no such file, and not one of the checkpoints this gazegate carries ({}; `gazegate model info` lists them)",
            weights.display(),
            names()
        );
    };
    materialize(e)
}

/// The embedded checkpoint as a file in the cache.
pub(crate) fn materialize(e: &Embedded) -> anyhow::Result<PathBuf> {
    let root = gazegate_infer::runtime::cache_dir();
    let root = root.ancestors().nth(2).unwrap_or(&root);
    let path = root
        .join("pretrained")
        .join(format!("{}.safetensors", e.name));
    let same = std::fs::read(&path).is_ok_and(|b| b == e.bytes);
    if !same {
        gazegate_report::write_atomic(&path, e.bytes)?;
    }
    Ok(path)
}

/// The embedded names, comma-separated.
pub(crate) fn names() -> String {
    EMBEDDED.map(|e| e.name).join(", ")
}
