//! # lcbc-eval
//!
//! The evaluation engine behind `lcbc simulate` and `lcbc verify`, as a
//! library: typed options in, the per-cell (or per-episode) values and the
//! report out. No command line, progress bar or image code lives here: the
//! caller passes a [`progress::Progress`] and the folders to search for
//! shipped bundles ([`bundles::Search`]); the files of a run are written by
//! lcbc-report.
//!
//! Modules: [`verify`] (the certificate check over a grid and random states:
//! [`grid`] for the grid, [`history`] for histories consistent with the true
//! dynamics, [`stats`] for the bounds), [`simulate`] (closed-loop episodes),
//! [`report`] (the typed reports, `report.json` and `summary.json`),
//! [`params`] (the true system's parameters), [`bundles`] (bundle arguments:
//! folders and shipped bundles by name) and [`files`] (atomic result files).
//! ARCHITECTURE.md has the data flow of both commands.

pub mod bundles;
pub mod files;
pub mod grid;
pub mod history;
pub mod params;
pub mod progress;
pub mod report;
pub mod shard;
pub mod simulate;
pub mod stats;
pub mod verify;

/// The filter's backup and its lookahead settings, and where the models run
/// (`--provider`).
pub use lcbc_core::{Backup, Lookahead, Provider, MAX_LOOKAHEAD_HORIZON, MAX_LOOKAHEAD_MANEUVERS};

/// The error type of the engine: an error chain whose causes include the
/// typed `lcbc_core` / `lcbc_sim` errors and [`bundles::UnknownBundle`].
pub type Error = anyhow::Error;

/// The JSON value type of the reports' free-form blocks (and of [`report::to_json`]).
pub type Json = serde_json::Value;

/// Exit code of a successful run (and `verdict.exit_code` of a certificate that holds).
pub const EXIT_OK: u8 = 0;
/// Exit code when a checked safety property fails.
pub const EXIT_VIOLATED: u8 = 1;
/// Exit code of a usage error or any failure.
pub const EXIT_ERROR: u8 = 2;
