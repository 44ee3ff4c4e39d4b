//! # lcbc-report
//!
//! The files of a run, from lcbc-eval's outcomes: `verify --out`
//! ([`verify::write`]: `cells.csv`, `samples.csv`, the heatmaps `b.png`,
//! `margin_model.png`, `margin_true.png`, then `report.json`) and `simulate
//! --out` ([`simulate::write`]: `trajectories.csv`, `trajectories.png`,
//! `episode0.gif`, then `summary.json`). Every file is written atomically and
//! the report last (lcbc_eval::files). The drawing is in `plot` (the state
//! plane), `heatmap` (the verify panels) and `text` (a 5×7 bitmap font and
//! tick labels); [`image`] encodes PNG and GIF. [`verify::run`] and
//! [`simulate::run`] are what the command line and the Python binding call:
//! the engine, then the files of `opts.out`.

mod heatmap;
pub mod image;
mod plot;
pub mod simulate;
mod text;
pub mod verify;
