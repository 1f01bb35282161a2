//! The number format a model is saved or exported in, shared by checkpoints and ONNX export.

/// Number format of weights, input and output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// 32-bit floats (the default; what CPUs run).
    F32,
    /// 16-bit floats for weights, input and output (`--half`; for GPU execution providers).
    F16,
}
