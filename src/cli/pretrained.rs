//! The two yolov9-t checkpoints the binary carries (2 classes, f16); how each was trained, and
//! what it scores, is in `assets/pretrained/README.md`.

/// Trained from scratch on plain `gazegate dataset synth` scenes: the demo's start, whose short
/// fine-tune on the demo's own scenes it suits best.
pub(crate) const SYNTH: &[u8] = include_bytes!("../../assets/pretrained/yolov9t-synth.safetensors");

/// [`SYNTH`] trained on for 18 epochs on domain-randomised scenes (`dataset synth --randomize`):
/// the start that transfers to footage of another look.
pub(crate) const SYNTH_DR: &[u8] =
    include_bytes!("../../assets/pretrained/yolov9t-synth-dr.safetensors");
