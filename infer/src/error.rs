//! Errors of the inference crate.

/// What can go wrong while running or scoring a detector.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A head output whose length does not match its declared shape.
    #[error(
        "detection head output has {got} values, expected {expected} ((4 + {classes} classes) x {anchors} anchors per image)"
    )]
    HeadLength {
        /// Values expected.
        expected: usize,
        /// Values given.
        got: usize,
        /// Declared class count.
        classes: usize,
        /// Declared anchor count.
        anchors: usize,
    },
    /// An output tensor that is not `[N, 4 + nc, A]` with `nc >= 1`.
    #[error("output of shape {dims:?} is not a detection head [N, 4 + nc, A] with nc >= 1")]
    NotADetectionHead {
        /// Its dimensions.
        dims: Vec<usize>,
    },
    /// A batch with a different number of letterboxes than images.
    #[error("{images} images in the batch but {letterboxes} letterboxes")]
    LetterboxCount {
        /// Images in the batch.
        images: usize,
        /// Letterboxes given.
        letterboxes: usize,
    },
    /// A threshold outside `[0, 1]`.
    #[error("{what} threshold {value} is outside [0, 1]")]
    Threshold {
        /// Which threshold.
        what: &'static str,
        /// Its value.
        value: f32,
    },
    /// A class index not below the number of classes.
    #[error("{what} class {class} is out of range: the model has {classes} classes")]
    ClassOutOfRange {
        /// "prediction" or "ground truth".
        what: &'static str,
        /// The class index.
        class: usize,
        /// Number of classes.
        classes: usize,
    },
    /// The ONNX Runtime library is not where we look for it.
    #[error("ONNX Runtime library not found (looked for {}): {hint}", looked.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))]
    OnnxRuntimeMissing {
        /// The paths tried.
        looked: Vec<std::path::PathBuf>,
        /// How to provision it.
        hint: String,
    },
    /// Installing the ONNX Runtime wheel failed.
    #[error("installing ONNX Runtime: {reason}")]
    OnnxRuntimeInstall {
        /// Why.
        reason: String,
    },
    /// The ONNX Runtime library could not be loaded or initialised.
    #[error("ONNX Runtime: {reason}")]
    OnnxRuntime {
        /// Why.
        reason: String,
    },
    /// A model file that ONNX Runtime cannot load, or whose input is unusable.
    #[error("{}: {reason}", path.display())]
    Model {
        /// The model file.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
    /// A model that loads but is not a YOLO detection model (`[N, 3, H, W]` → `[N, 4 + nc, A]`).
    #[error("{}: not a detection model: {reason}", path.display())]
    NotADetectionModel {
        /// The model file.
        path: std::path::PathBuf,
        /// What is wrong with its layout.
        reason: String,
    },
    /// Running the model failed.
    #[error("{}: inference failed: {reason}", path.display())]
    Inference {
        /// The model file.
        path: std::path::PathBuf,
        /// ONNX Runtime's message.
        reason: String,
    },
    /// An input buffer of the wrong length.
    #[error("input has {got} values, expected {expected}")]
    InputSize {
        /// Values expected.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// An image that cannot be decoded.
    #[error("{reason}")]
    Image {
        /// The image file.
        path: std::path::PathBuf,
        /// The decoder's message (it names the file).
        reason: String,
    },
    /// Writing a report file or plot failed.
    #[error(transparent)]
    Report(#[from] gazegate_report::Error),
    /// A detector served elsewhere could not be reached, or failed the call.
    #[error("{endpoint}: unavailable: {reason}")]
    Unavailable {
        /// The server (`oip://HOST:PORT`).
        endpoint: String,
        /// What happened.
        reason: String,
    },
    /// A detector served elsewhere did not answer in time.
    #[error("{endpoint}: no answer within {timeout_ms} ms")]
    DeadlineExceeded {
        /// The server.
        endpoint: String,
        /// The deadline, milliseconds.
        timeout_ms: u64,
    },
}
