//! # lcbc-sim
//!
//! The environments of lcbc, with no machine-learning dependency. Everything
//! the training code and the run-time monitor know about the world comes
//! from here, so training frames and deployment frames are the same bytes.
//!
//! | folder | what |
//! |---|---|
//! | [`dynamics`] | pure transition functions (paper eq. 14 and §B) and their params |
//! | [`sets`] | the sets C, U, D: membership and seeded samplers |
//! | [`control`] | the reference controllers (PD, P-on-heading) |
//! | [`render`] | the deterministic anti-aliased rasteriser and the two scenes |
//! | [`data`] | seeded, chunked dataset generation |
//! | [`env`](mod@env) | one run-time handle over both envs, with batched functions |
//!
//! ```
//! use lcbc_sim::{dynamics::pendulum, render::pendulum::PendulumScene};
//! let p = pendulum::PendulumParams::default();
//! let next = pendulum::step(&p, &[0.1, 0.0], 1.0);
//! let frame = PendulumScene::new(&p, 64)?.render(&next)?;
//! assert_eq!(frame.len(), 64 * 64 * 3);
//! # Ok::<(), lcbc_sim::SimError>(())
//! ```

pub mod control;
pub mod data;
pub mod dynamics;
pub mod env;
pub mod error;
pub mod render;
pub mod rng;
pub mod sets;

pub use env::{Env, EnvId, Scene};
pub use error::SimError;
pub use sets::SetKind;
