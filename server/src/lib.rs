//! The gaze-gate service (SPEC section 5, issue 6): the perception module of the paper as a
//! service. Glasses stream scene frames and gaze; the detector finds grasped / not-grasped
//! boxes; the [`Gate`] turns gaze-on-box evidence into the binary signal 1_box; the controller
//! subscribes to its edges over gRPC.
//!
//! - [`gate`]: chi+/chi- hit tests (one class per frame: [`BothClasses`]), [`DwellWindow`]
//!   sliding means, the hysteresis gate and its [`Edge`] events, per-session [`GateConfig`].
//! - [`sync`]: the per-session [`GazeBuffer`] pairing frames with the nearest gaze sample.
//! - [`Detect`]: the detector seam (the inference crate's one trait); [`onnx_instances`] opens
//!   the ONNX Runtime copies `gazegate serve` runs.
//! - [`Scheduler`]: the bounded inference queue with cross-session batching.
//! - [`pacing`]: latest frame wins: a session's frames take turns in arrival order, and one
//!   that a newer frame overtook, or too old when inference would start, is dropped.
//! - [`Core`]: the logic shared by [`http::router`] (axum: JSON, WebSocket, `/metrics`,
//!   OpenAPI) and [`grpc::GrpcService`] (tonic, plus health and reflection).
//! - [`Server`]: binding (loopback by default), warm-up, session expiry, graceful shutdown,
//!   optional TLS.
//! - [`loadgen`]: a client-side load generator over both transports, [`bench`]: `gazegate bench
//!   serve`'s sweep of server layouts and loads, and
//!   [`soak`]: the long run that checks memory, answers and leaks under overload.
//!
//! ```
//! use gazegate_server::{Edge, Gate, GateConfig, Hits};
//! let mut gate = Gate::new(GateConfig { n_on: 2, rho_on: 1.0, ..GateConfig::default() }).unwrap();
//! let grasp = Hits { chi_plus: true, chi_minus: false };
//! assert_eq!(gate.step(grasp).edge, None);
//! assert_eq!(gate.step(grasp).edge, Some(Edge::Rising));
//! ```
#![deny(missing_docs)]

pub mod attack;
mod auth;
pub mod bench;
mod config;
mod convert;
mod core;
mod decode;
mod error;
mod evict;
pub mod gate;
pub mod grpc;
pub mod http;
mod limits;
mod listen;
pub mod loadgen;
mod metrics;
mod oip;
mod onnx;
pub mod pacing;
mod refusals;
mod scheduler;
mod server;
mod session;
mod slowed;
pub mod soak;
mod stop;
pub mod sync;
mod tls;

pub use auth::{GrpcAuth, Token};
pub use config::{DetectorSettings, ServerConfig};
pub use convert::detections_to_json;
pub use core::{Accepted, Core, Detected, DroppedFrame, FrameAnswer, FrameInput, decode_image};
pub use decode::CheckedImage;
pub use error::{Error, Result};
pub use gate::{
    BothClasses, Detection, DwellWindow, Edge, Gate, GateClasses, GateConfig, GateLevel, GateStep,
    GazePoint, GazeStatus, GazeUnits, Hits, ResolvedGaze, WindowsAtEdge, hit_test,
};
pub use gazegate_infer::{Detect, ModelMeta, PostprocessConfig, SessionConfig};
pub use limits::{GrpcLimits, HttpLimits};
pub use metrics::Metrics;
pub use oip::{OipDetector, RemoteModel, oip_instances};
pub use onnx::{detector_instances, onnx_instances};
pub use pacing::{DropReason, FramePolicy};
pub use scheduler::{Scheduler, SchedulerConfig};
pub use server::Server;
pub use session::{FrameOutcome, SessionLimits, SessionSnapshot};
pub use slowed::SlowedDetector;
pub use sync::{GazeBatch, GazeBuffer, Pairing, TimedGaze};
pub use tls::TlsFiles;
