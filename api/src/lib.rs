//! The gazegate wire protocol (SPEC "Layout": `api/`; issue 6 items 3-4).
//!
//! - [`v1`]: the gRPC service `gazegate.v1.GazeGate` (`Detect`, `CreateSession`, `GetSession`,
//!   `DeleteSession`, bidirectional `StreamFrames`, server-streaming `SubscribeDecisions`),
//!   generated at build time from `proto/gazegate/v1/gazegate.proto` by `tonic-prost-build`
//!   with the descriptors from `protox` (pure Rust: no system `protoc` is needed). Client and
//!   server stubs are both here: `v1::gaze_gate_client::GazeGateClient` and
//!   `v1::gaze_gate_server::GazeGateServer`.
//! - [`inference`]: the client of the Open Inference Protocol (KServe v2), from
//!   `proto/inference/open_inference.proto`, for a detector served by Triton, KServe or MLServer.
//! - [`json`]: the HTTP JSON request and response types (serde), with OpenAPI schemas behind
//!   the `openapi` feature.
//! - `From` conversions both ways between the JSON and proto forms of [`json::Detection`] and
//!   [`json::GateParams`], which have the same fields.
//! - [`FILE_DESCRIPTOR_SET`]: the encoded descriptors, for gRPC reflection.
//! - [`clock`]: the glasses' clock mapped onto a receiver's ([`clock::OffsetEstimate`]), which
//!   the service and the controller both judge a frame's age by.
//!
//! This crate holds no logic beyond the protocol's clock: the controller depends on it alone
//! (never on the inference stack), so it stays light to compile.
//!
//! ```
//! use gazegate_api::v1::{GazeSample, GazeUnits};
//! let s = GazeSample { timestamp_s: 0.02, x: 0.5, y: 0.5, units: GazeUnits::Normalized as i32 };
//! assert_eq!(s.units(), GazeUnits::Normalized);
//! ```
#![deny(missing_docs)]

pub mod bearer;
pub mod clock;
pub mod connect;
pub mod json;
mod mirror;

/// The generated gRPC types of package `gazegate.v1`.
#[allow(missing_docs, clippy::all)]
pub mod v1 {
    tonic::include_proto!("gazegate.v1");
}

/// The Open Inference Protocol (KServe v2) client of package `inference`, which Triton, KServe
/// and MLServer serve: `inference::grpc_inference_service_client::GrpcInferenceServiceClient`.
#[allow(missing_docs, clippy::all)]
pub mod inference {
    tonic::include_proto!("inference");
}

/// The encoded `FileDescriptorSet` of the protocol (for `tonic-reflection`).
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/gazegate_descriptor.bin"));

/// The gRPC metadata key that carries a call's session id, which a load balancer in front of
/// several service replicas routes by (docs/deploy.md); clients send it on every call that
/// names a session.
pub const SESSION_METADATA: &str = "gazegate-session";

/// `request` with `session` as its [`SESSION_METADATA`] (left out if it is not a valid
/// metadata value, which a session id always is).
pub fn with_session<T>(request: T, session: &str) -> tonic::Request<T> {
    let mut request = tonic::Request::new(request);
    if let Ok(value) = session.parse() {
        request.metadata_mut().insert(SESSION_METADATA, value);
    }
    request
}

/// The fully qualified gRPC service name, for health checks.
pub const SERVICE_NAME: &str = "gazegate.v1.GazeGate";
