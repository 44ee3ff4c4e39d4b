//! lcbc-core: the run-time side of lcbc.
//!
//! A learned control barrier certificate lives in the latent space of a world
//! model (a frozen vision encoder plus a latent transition model). This crate
//! loads a trained *bundle* (four ONNX models, six with the split dynamics of
//! format version 2, and a manifest, see [`bundle`]),
//! runs it through ONNX Runtime (`ort`, loaded dynamically from the PyPI
//! `onnxruntime` wheel, see [`runtime`]), and enforces the certificate at run
//! time with the [`Monitor`]: history of latents, B, π, d, the robust ΔB check
//! and the simplex-style safety [`filter`] (the nominal, else the nearest
//! passing candidate, else the backup, [`monitor::Backup`]) with a fail-safe
//! fallback.
//!
//! ```no_run
//! use lcbc_core::Monitor;
//! # fn main() -> Result<(), lcbc_core::Error> {
//! let mut mon = Monitor::load("models/pendulum")?;
//! // the camera's RGB frame, 64 x 64 x 3 bytes (a black one here reads as far
//! // outside the certified set: `examples/closed_loop.rs` renders real ones)
//! let frame = vec![0u8; 64 * 64 * 3];
//! let d = mon.step(&frame, &[0.0], Some(&[1.5]));
//! println!("apply {:?} ({})", d.action, d.reason.as_str());
//! # Ok(()) }
//! ```
//!
//! Modules: [`bundle`] (format and checks), [`runtime`] (finding and loading
//! ONNX Runtime), [`models`] (sessions and batched evaluation), [`filter`]
//! (barrier condition, candidate grid, choice), [`monitor`] (the Monitor),
//! [`error`] (typed errors).

pub mod bundle;
pub mod error;
pub mod filter;
pub mod models;
pub mod monitor;
pub mod runtime;

pub use bundle::{Bundle, EnvId, ManeuverValues, Manifest, ParitySet, Robust, Role};
pub use error::{BundleError, Error, Result, RuntimeError};
pub use filter::Verdict;
pub use models::{BatchEval, Context, Models};
pub use monitor::{
    Backup, Decision, DecisionKind, Lookahead, Monitor, MonitorConfig, Prediction, Reason,
    StepRecord, WarmUp, MAX_DEADLINE, MAX_LOOKAHEAD_HORIZON, MAX_LOOKAHEAD_MANEUVERS,
    VALUE_HYSTERESIS,
};
pub use runtime::{onnx_runtime_log, Provider, Runtime, SessionOptions};
