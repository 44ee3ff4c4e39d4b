//! `lcbc verify`: check a learned barrier certificate over a grid of states.
//!
//! ## Grid
//!
//! Pendulum (default `--grid 101x101`): θ over `[-π, π]` × θ̇ over
//! `[-3.5, 3.5]`, both end points included. Dubins (default `--grid
//! 41x41x8`): x and y over the arena `[-a, a]` (ends included) × headings
//! `θ_k = -π + 2πk/K`, `k = 0..K-1`. Cell `c` has grid index `(i0, i1[, i2])`
//! with the first axis slowest: `c = (i0·n1 + i1)·n2 + i2`. The state
//! evaluated for a cell is exactly its grid point.
//!
//! ## Per cell
//!
//! 1. **History.** `x_{t-H+1..t}` by integrating the true dynamics backwards
//!    under the constant previous action `--prev-action` (default 0), see
//!    [`crate::history`] (closed form for Dubins, a checked fixed-point solve
//!    for the pendulum). A history that fails its forward check makes the
//!    cell an *error* cell (counted, never silently dropped).
//! 2. **Now.** The H states are rendered by lcbc-sim at the bundle's frame
//!    size and encoded by the bundle's encoder; the proprioception is read
//!    from the states (θ̇ or θ). `B(now) = B(z_t, p_t)`, `a = π(z_t, p_t)`.
//! 3. **Model next.** `B_model(next) = B(d(z_{t-H+1..t}, a_{t-H+1..t},
//!    p_{t-H+1..t}))` with the previous actions in the first H−1 slots and `a`
//!    in the last (one call of [`lcbc_core::Models::evaluate_batch`]).
//! 4. **True next.** `x_{t+1} = step(x_t, a)` (the env's own transition,
//!    the action clipped to the box), rendered and encoded, `p_{t+1}` from
//!    `x_{t+1}`: `B_true(next) = B(z_{t+1}, p_{t+1})`. (B reads one latent,
//!    so the shifted history `x_{t-H+2..t+1}` only matters for the next π
//!    and d, which this check does not need.)
//!
//! The condition is `b_next <= α·b_now` (α from the bundle) with both values
//! finite; per cell and per dynamics (model, true) the status is *pass*,
//! *violation* (finite values, condition false) or *error* (a non-finite B,
//! action or state, or a failed history). The heatmaps and `cells.csv` show
//! the *margin* `b_next − α·b_now` (≤ 0 passes).
//!
//! ## Report
//!
//! Counts overall and inside the certified set `{B(now) ≤ 0}`; cells leaving
//! it (`B(now) ≤ 0 < B(next)`); the classification of C (`B ≤ 0`) and U
//! (`B > 0`); a one-sided 95 % Clopper–Pearson upper bound for every rate
//! (rates over the cells with finite values; errors are counted apart); the
//! world model's error `|B_model(next) − B_true(next)|` (mean, p95, max);
//! bundle path, every file's sha256, grid, seed, α, versions. The seed is
//! recorded only: the sweep has no randomness.
//!
//! **Exit criterion.** The certificate *holds* (exit 0) iff (a) no cell
//! inside `{B ≤ 0}` violates the condition under the true dynamics or has a
//! non-finite true `B(next)`, (b) no cell of U is certified (`B ≤ 0`), and
//! (c) every cell has a finite `B(now)` and a valid history. Otherwise it is
//! *violated* (exit 1). Model-dynamics violations, leaving under the model and
//! cells of C outside `{B ≤ 0}` are reported but do not decide the exit code
//! (the true dynamics are the ground truth; C ⊄ {B ≤ 0} only shrinks the
//! certified set). Run failures (flags, bundle, runtime, I/O) exit 2.
//!
//! ## Determinism and speed
//!
//! Cells are cut into batches of `--batch`; `--threads` workers each own a
//! copy of the four ONNX sessions (one intra-op thread each) and pull batches
//! from a shared counter; frames are rendered in parallel (rayon). Results
//! are written to their cell's slot and every statistic is computed
//! afterwards in cell order, so the report does not depend on the thread
//! count or batch size (the models are batch-invariant, see
//! [`lcbc_core::models`]). `report.json` holds no timing and is bit-identical
//! for the same inputs; timing (and the thread and batch settings) only goes
//! to stdout's JSON (`timing`) and the text summary.

use crate::bundles;
use crate::heatmap::{self, Panel};
use crate::history;
use crate::output::{ensure_dir, png_bytes, print_line, write_atomic};
use crate::plot::Field;
use crate::stats::{clopper_pearson_upper, percentile_sorted};
use crate::{short, EXIT_OK, EXIT_VIOLATED};
use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lcbc_core::{Bundle, Models, Runtime, SessionOptions};
use lcbc_sim::{Env, EnvId, Scene, SetKind};
use serde_json::{json, Value};
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Confidence of the one-sided upper bounds.
pub const CONFIDENCE: f64 = 0.95;
/// Largest grid, cells.
pub const MAX_CELLS: usize = 1 << 24;
/// Most headings of a Dubins grid: each is one panel of every heatmap.
pub const MAX_HEADINGS: usize = 64;

/// A grid shape, `N0xN1[xN2]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GridSpec(pub Vec<usize>);

impl std::str::FromStr for GridSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let dims: Result<Vec<usize>, _> = s.split(['x', 'X']).map(|d| d.trim().parse()).collect();
        match dims {
            Ok(d) if (2..=3).contains(&d.len()) && d.iter().all(|&n| n >= 1) => Ok(GridSpec(d)),
            _ => Err(format!(
                "`{s}` is not a grid: expected e.g. 101x101 (pendulum) or 41x41x8 (dubins), \
                 every count >= 1"
            )),
        }
    }
}

/// Arguments of `lcbc verify`.
#[derive(Debug, Args)]
pub struct VerifyArgs {
    /// Environment: pendulum or dubins.
    #[arg(long, value_parser = crate::simulate::parse_env)]
    pub env: EnvId,
    /// Model bundle directory (default: the shipped bundle `models/<env>`).
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Grid: θ×θ̇ for the pendulum (default 101x101), x×y×headings for Dubins (default 41x41x8).
    #[arg(long)]
    pub grid: Option<GridSpec>,
    /// Seed, recorded in the report (the sweep itself has no randomness).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Constant action assumed before the evaluated state when building histories.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub prev_action: f64,
    /// Directory for report.json, cells.csv and the heatmaps (b.png, margin_model.png, margin_true.png).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the text summary.
    #[arg(long)]
    pub json: bool,
    /// Cells per model call (does not change results).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=65536))]
    pub batch: u32,
    /// Worker threads, each with its own ONNX sessions (default: all cores; does not change results).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub threads: Option<u32>,
}

/// Options of one verify run (the CLI flags, also built by the Python binding).
#[derive(Clone, Debug)]
pub struct Options {
    /// Environment.
    pub env: EnvId,
    /// Bundle folder; `None` = the shipped bundle.
    pub bundle: Option<PathBuf>,
    /// Grid shape; `None` = the env's default.
    pub grid: Option<Vec<usize>>,
    /// Recorded seed.
    pub seed: u64,
    /// Previous action of the histories.
    pub prev_action: f64,
    /// Cells per batch.
    pub batch: usize,
    /// Worker threads.
    pub threads: usize,
    /// Output folder.
    pub out: Option<PathBuf>,
    /// Show a progress bar on stderr.
    pub progress: bool,
}

/// Status of one cell under one dynamics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// `b_next <= α·b_now`.
    Pass,
    /// Finite values, condition false.
    Violation,
    /// A non-finite value or a failed history.
    Error,
}

impl Status {
    /// Name in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Pass => "pass",
            Status::Violation => "violation",
            Status::Error => "error",
        }
    }
    /// Code in numeric arrays: 0 pass, 1 violation, 2 error.
    pub fn code(self) -> i8 {
        match self {
            Status::Pass => 0,
            Status::Violation => 1,
            Status::Error => 2,
        }
    }
    fn of(b_now: f32, b_next: f32, alpha: f32, valid: bool) -> Status {
        if !valid || !b_now.is_finite() || !b_next.is_finite() {
            Status::Error
        } else if lcbc_core::filter::condition(b_now, b_next, alpha) {
            Status::Pass
        } else {
            Status::Violation
        }
    }
}

/// Every cell's values, in cell order.
#[derive(Clone, Debug, Default)]
pub struct Cells {
    /// Grid shape.
    pub shape: Vec<usize>,
    /// State dimension.
    pub dim: usize,
    /// History length H.
    pub history_len: usize,
    /// Grid states `[n, dim]`.
    pub states: Vec<f64>,
    /// Histories `[n, H, dim]`, oldest first (NaN where the history failed).
    pub history: Vec<f64>,
    /// Whether the history passed its check.
    pub history_ok: Vec<bool>,
    /// In C / in U.
    pub in_c: Vec<bool>,
    /// In U.
    pub in_u: Vec<bool>,
    /// B(now).
    pub b_now: Vec<f32>,
    /// π's action.
    pub action: Vec<f32>,
    /// B(next) under the world model.
    pub b_next_model: Vec<f32>,
    /// B(next) under the true dynamics.
    pub b_next_true: Vec<f32>,
    /// The true next state `[n, dim]`.
    pub next_states: Vec<f64>,
    /// Status under the model.
    pub status_model: Vec<Status>,
    /// Status under the true dynamics.
    pub status_true: Vec<Status>,
    /// α.
    pub alpha: f32,
}

impl Cells {
    /// Number of cells.
    pub fn len(&self) -> usize {
        self.b_now.len()
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.b_now.is_empty()
    }
    /// The margin `b_next − α·b_now` (f64).
    pub fn margin(&self, next: &[f32]) -> Vec<f64> {
        self.b_now
            .iter()
            .zip(next)
            .map(|(&b, &n)| f64::from(n) - f64::from(self.alpha) * f64::from(b))
            .collect()
    }
}

/// The result of a verify run.
#[derive(Debug)]
pub struct Outcome {
    /// The report (what `report.json` holds).
    pub report: Value,
    /// Per-cell values.
    pub cells: Cells,
    /// Files written (`--out`).
    pub files: Option<Value>,
    /// Wall times and settings that do not affect results.
    pub timing: Value,
    /// Whether the certificate holds.
    pub holds: bool,
}

/// The grid axes of `env` for `shape`: per axis (name, values).
pub fn axes(env: &Env, shape: &[usize]) -> Result<Vec<(&'static str, Vec<f64>)>> {
    let lin = |lo: f64, hi: f64, n: usize| -> Vec<f64> {
        if n == 1 {
            return vec![0.5 * (lo + hi)];
        }
        (0..n)
            .map(|k| {
                if k == n - 1 {
                    hi
                } else {
                    lo + (hi - lo) * k as f64 / (n - 1) as f64
                }
            })
            .collect()
    };
    let names = env.state_names();
    match (env, shape) {
        (Env::Pendulum(_), [a, b]) => {
            let th = lcbc_sim::sets::pendulum::THETA_DOT_MAX;
            Ok(vec![
                (names[0], lin(-PI, PI, *a)),
                (names[1], lin(-th, th, *b)),
            ])
        }
        (Env::Dubins(_), [_, _, k]) if *k > MAX_HEADINGS => bail!(
            "the dubins grid has at most {MAX_HEADINGS} headings (one heatmap panel each); got {}",
            fmt_grid(shape)
        ),
        (Env::Dubins(p), [a, b, k]) => {
            let h = p.arena_half;
            let heads = (0..*k)
                .map(|i| -PI + 2.0 * PI * i as f64 / *k as f64)
                .collect();
            Ok(vec![
                (names[0], lin(-h, h, *a)),
                (names[1], lin(-h, h, *b)),
                (names[2], heads),
            ])
        }
        (Env::Pendulum(_), _) => bail!(
            "the pendulum grid has two counts (θ × θ̇), e.g. --grid 101x101 or grid=(101, 101); got {}",
            fmt_grid(shape)
        ),
        (Env::Dubins(_), _) => bail!(
            "the dubins grid has three counts (x × y × headings), e.g. --grid 41x41x8 or grid=(41, 41, 8); got {}",
            fmt_grid(shape)
        ),
    }
}

fn fmt_grid(shape: &[usize]) -> String {
    shape
        .iter()
        .map(|n| n.to_string())
        .collect::<Vec<_>>()
        .join("x")
}

/// The default grid of an env.
pub fn default_grid(env: EnvId) -> Vec<usize> {
    match env {
        EnvId::Pendulum => vec![101, 101],
        EnvId::Dubins => vec![41, 41, 8],
    }
}

/// The grid states, cell order (first axis slowest), flat `[n, dim]`.
fn grid_states(axes: &[(&str, Vec<f64>)]) -> Vec<f64> {
    let dims: Vec<usize> = axes.iter().map(|a| a.1.len()).collect();
    let n: usize = dims.iter().product();
    let mut out = Vec::with_capacity(n * dims.len());
    for c in 0..n {
        let mut rem = c;
        let mut idx = vec![0; dims.len()];
        for (k, d) in dims.iter().enumerate().rev() {
            idx[k] = rem % d;
            rem /= d;
        }
        for (k, i) in idx.iter().enumerate() {
            out.push(axes[k].1[*i]);
        }
    }
    out
}

/// Values of one batch of cells.
struct BatchOut {
    start: usize,
    history: Vec<f64>,
    history_ok: Vec<bool>,
    b_now: Vec<f32>,
    action: Vec<f32>,
    b_next_model: Vec<f32>,
    b_next_true: Vec<f32>,
    next_states: Vec<f64>,
}

struct Ctx<'a> {
    env: &'a Env,
    scene: &'a Scene,
    h: usize,
    dim: usize,
    prev_action: f64,
    states: &'a [f64],
}

/// Evaluates cells `start..start + n`.
fn eval_batch(models: &mut Models, ctx: &Ctx, start: usize, n: usize) -> Result<BatchOut> {
    let (h, dim, env) = (ctx.h, ctx.dim, ctx.env);
    let mut out = BatchOut {
        start,
        history: vec![f64::NAN; n * h * dim],
        history_ok: vec![false; n],
        b_now: vec![f32::NAN; n],
        action: vec![f32::NAN; n],
        b_next_model: vec![f32::NAN; n],
        b_next_true: vec![f32::NAN; n],
        next_states: vec![f64::NAN; n * dim],
    };
    // 1. histories; only valid cells go to the models
    let mut ok_cells = Vec::with_capacity(n);
    let mut hist_states = Vec::with_capacity(n * h * dim);
    for i in 0..n {
        let s = &ctx.states[(start + i) * dim..(start + i + 1) * dim];
        if let Some(hs) = history::history(env, s, h, ctx.prev_action) {
            out.history[i * h * dim..(i + 1) * h * dim].copy_from_slice(&hs);
            out.history_ok[i] = true;
            hist_states.extend_from_slice(&hs);
            ok_cells.push(i);
        }
    }
    let m = ok_cells.len();
    if m == 0 {
        return Ok(out);
    }
    // 2.-3. B(now), π, B_model(next)
    let frames = ctx.scene.render_frames(&hist_states)?;
    let proprio: Vec<f32> = hist_states
        .chunks_exact(dim)
        .map(|s| env.proprio_one(s) as f32)
        .collect();
    let past = vec![ctx.prev_action as f32; m * (h - 1)];
    let ev = models.evaluate_batch(&frames, &proprio, &past, m)?;
    drop(frames);
    // 4. the true next state
    let mut next_cells = Vec::with_capacity(m);
    let mut next_states = Vec::with_capacity(m * dim);
    for (k, &i) in ok_cells.iter().enumerate() {
        out.b_now[i] = ev.b_now[k];
        out.action[i] = ev.action[k];
        out.b_next_model[i] = ev.b_next[k];
        let a = f64::from(ev.action[k]);
        if !a.is_finite() {
            continue;
        }
        let s = &ctx.states[(start + i) * dim..(start + i + 1) * dim];
        let nx = history::forward(env, s, a);
        if nx.iter().all(|v| v.is_finite()) {
            out.next_states[i * dim..(i + 1) * dim].copy_from_slice(&nx);
            next_states.extend_from_slice(&nx);
            next_cells.push(i);
        }
    }
    let q = next_cells.len();
    if q > 0 {
        let frames = ctx.scene.render_frames(&next_states)?;
        let z = models.encode_distinct(&frames, q)?;
        let p: Vec<f32> = next_states
            .chunks_exact(dim)
            .map(|s| env.proprio_one(s) as f32)
            .collect();
        let b = models.barrier(&z, &p, q)?;
        for (k, &i) in next_cells.iter().enumerate() {
            out.b_next_true[i] = b[k];
        }
    }
    Ok(out)
}

/// Runs the sweep (no files): the per-cell values.
fn sweep(
    opts: &Options,
    bundle: &Bundle,
    env: &Env,
    states: &[f64],
    bar: &ProgressBar,
) -> Result<(Cells, f64)> {
    let mf = &bundle.manifest;
    let (h, dim) = (mf.history, env.state_dim());
    let n = states.len() / dim;
    let scene = env.scene(mf.frame_size)?;
    let rt = Runtime::get().context("cannot load ONNX Runtime")?;
    let batch = opts.batch.max(1);
    let nb = n.div_ceil(batch);
    let workers = opts.threads.clamp(1, nb.max(1));
    let ctx = Ctx {
        env,
        scene: &scene,
        h,
        dim,
        prev_action: opts.prev_action,
        states,
    };
    let next = AtomicUsize::new(0);
    let abort = AtomicBool::new(false);
    let results: Mutex<Vec<Option<BatchOut>>> = Mutex::new((0..nb).map(|_| None).collect());
    let first_err: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let session_s = Mutex::new(0.0f64);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                let fail = |e: anyhow::Error| {
                    abort.store(true, Ordering::SeqCst);
                    let mut g = first_err.lock().unwrap_or_else(|p| p.into_inner());
                    if g.is_none() {
                        *g = Some(e);
                    }
                };
                let mut models = match Models::load(&rt, bundle, &SessionOptions::default()) {
                    Ok(m) => m,
                    Err(e) => return fail(anyhow!(e).context("cannot load the bundle's models")),
                };
                loop {
                    if abort.load(Ordering::SeqCst) {
                        break;
                    }
                    let b = next.fetch_add(1, Ordering::SeqCst);
                    if b >= nb {
                        break;
                    }
                    let start = b * batch;
                    let len = batch.min(n - start);
                    match eval_batch(&mut models, &ctx, start, len) {
                        Ok(out) => {
                            let mut g = results.lock().unwrap_or_else(|p| p.into_inner());
                            g[b] = Some(out);
                            bar.inc(len as u64);
                        }
                        Err(e) => {
                            return fail(e.context(format!("cells {start}..{}", start + len)))
                        }
                    }
                }
                let mut s = session_s.lock().unwrap_or_else(|p| p.into_inner());
                *s += models.session_time().0.as_secs_f64();
            });
        }
    });
    if let Some(e) = first_err.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let mut cells = Cells {
        shape: Vec::new(),
        dim,
        history_len: h,
        states: states.to_vec(),
        alpha: mf.alpha,
        ..Cells::default()
    };
    for (b, r) in results
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
        .into_iter()
        .enumerate()
    {
        let r = r.ok_or_else(|| anyhow!("internal error: batch {b} was not evaluated"))?;
        debug_assert_eq!(r.start, b * batch);
        cells.history.extend(r.history);
        cells.history_ok.extend(r.history_ok);
        cells.b_now.extend(r.b_now);
        cells.action.extend(r.action);
        cells.b_next_model.extend(r.b_next_model);
        cells.b_next_true.extend(r.b_next_true);
        cells.next_states.extend(r.next_states);
    }
    for s in states.chunks_exact(dim) {
        cells.in_c.push(env.contains(SetKind::C, s));
        cells.in_u.push(env.contains(SetKind::U, s));
    }
    let alpha = mf.alpha;
    for i in 0..n {
        let ok = cells.history_ok[i];
        cells
            .status_model
            .push(Status::of(cells.b_now[i], cells.b_next_model[i], alpha, ok));
        cells
            .status_true
            .push(Status::of(cells.b_now[i], cells.b_next_true[i], alpha, ok));
    }
    let s = session_s.into_inner().unwrap_or_else(|p| p.into_inner());
    Ok((cells, s))
}

fn rate(k: usize, n: usize) -> Value {
    if n == 0 {
        Value::Null
    } else {
        json!(k as f64 / n as f64)
    }
}

fn upper(k: usize, n: usize) -> Value {
    json!(clopper_pearson_upper(k as u64, n as u64, 1.0 - CONFIDENCE))
}

/// Pass / violation / error counts of the cells `sel` under `status`.
fn counts(status: &[Status], sel: impl Iterator<Item = usize>) -> Value {
    let (mut p, mut v, mut e) = (0usize, 0usize, 0usize);
    for i in sel {
        match status[i] {
            Status::Pass => p += 1,
            Status::Violation => v += 1,
            Status::Error => e += 1,
        }
    }
    json!({
        "cells": p + v + e,
        "pass": p,
        "violation": v,
        "error": e,
        "checked": p + v,
        "violation_rate": rate(v, p + v),
        "violation_rate_upper_95": upper(v, p + v),
    })
}

fn dynamics_block(cells: &Cells, status: &[Status], next: &[f32], inside: &[usize]) -> Value {
    let n = cells.len();
    let leaving = inside
        .iter()
        .filter(|&&i| next[i].is_finite() && next[i] > 0.0)
        .count();
    let finite_next = inside.iter().filter(|&&i| next[i].is_finite()).count();
    json!({
        "all": counts(status, 0..n),
        "inside": counts(status, inside.iter().copied()),
        "leaving": {
            "cells": leaving,
            "of": finite_next,
            "rate": rate(leaving, finite_next),
            "rate_upper_95": upper(leaving, finite_next),
        },
    })
}

fn error_stats(cells: &Cells, sel: impl Iterator<Item = usize>) -> Value {
    let mut e: Vec<f64> = sel
        .filter_map(|i| {
            let (a, b) = (cells.b_next_model[i], cells.b_next_true[i]);
            (a.is_finite() && b.is_finite()).then(|| (f64::from(a) - f64::from(b)).abs())
        })
        .collect();
    e.sort_by(f64::total_cmp);
    let mean = if e.is_empty() {
        Value::Null
    } else {
        json!(e.iter().sum::<f64>() / e.len() as f64)
    };
    json!({
        "cells": e.len(),
        "mean": mean,
        "p95": percentile_sorted(&e, 0.95),
        "max": e.last(),
    })
}

fn classification(cells: &Cells, set: &[bool], want_le0: bool) -> Value {
    let (mut ok, mut bad, mut err, mut tot) = (0usize, 0usize, 0usize, 0usize);
    for (i, &inside) in set.iter().enumerate() {
        if !inside {
            continue;
        }
        tot += 1;
        let b = cells.b_now[i];
        if !b.is_finite() || !cells.history_ok[i] {
            err += 1;
        } else if (b <= 0.0) == want_le0 {
            ok += 1;
        } else {
            bad += 1;
        }
    }
    let (ok_name, bad_name) = if want_le0 {
        ("b_le_0", "b_gt_0")
    } else {
        ("b_gt_0", "b_le_0")
    };
    json!({
        "cells": tot,
        ok_name: ok,
        bad_name: bad,
        "error": err,
        "share": rate(ok, tot),
    })
}

/// Builds the report and the verdict from the cells.
fn build_report(
    opts: &Options,
    bundle: &Bundle,
    env: &Env,
    axes: &[(&str, Vec<f64>)],
    cells: &Cells,
) -> Result<(Value, bool)> {
    let mf = &bundle.manifest;
    let n = cells.len();
    let inside: Vec<usize> = (0..n)
        .filter(|&i| cells.history_ok[i] && cells.b_now[i].is_finite() && cells.b_now[i] <= 0.0)
        .collect();
    let true_bad_inside = inside
        .iter()
        .filter(|&&i| cells.status_true[i] != Status::Pass)
        .count();
    let u_certified = (0..n)
        .filter(|&i| cells.in_u[i] && cells.b_now[i].is_finite() && cells.b_now[i] <= 0.0)
        .count();
    let invalid_now = (0..n)
        .filter(|&i| !cells.history_ok[i] || !cells.b_now[i].is_finite())
        .count();
    let holds = true_bad_inside == 0 && u_certified == 0 && invalid_now == 0;
    let finite_b: Vec<f64> = cells
        .b_now
        .iter()
        .filter(|b| b.is_finite())
        .map(|&b| f64::from(b))
        .collect();
    let manifest_bytes = std::fs::read(bundle.dir.join("manifest.json"))
        .with_context(|| format!("cannot read {}", bundle.dir.join("manifest.json").display()))?;
    let bundle_path = std::fs::canonicalize(&bundle.dir).unwrap_or_else(|_| bundle.dir.clone());
    let report = json!({
        "command": "verify",
        "lcbc_version": env!("CARGO_PKG_VERSION"),
        "env": env.id().as_str(),
        "params": crate::simulate::params_json(env),
        "bundle": {
            "path": bundle_path,
            "name": mf.name,
            "format_version": mf.format_version,
            "frame_size": mf.frame_size,
            "history": mf.history,
            "manifest_sha256": lcbc_core::bundle::sha256_hex(&manifest_bytes),
            "files": mf.files,
        },
        "grid": {
            "shape": axes.iter().map(|a| a.1.len()).collect::<Vec<_>>(),
            "cells": n,
            "order": "row-major, first axis slowest",
            "axes": axes.iter().map(|(name, v)| json!({
                "name": name,
                "points": v.len(),
                "first": v.first(),
                "last": v.last(),
            })).collect::<Vec<_>>(),
        },
        "seed": opts.seed,
        "alpha": alpha_f64(mf.alpha),
        "condition": "b_next <= alpha * b_now, both finite (NaN is not ok)",
        "confidence": CONFIDENCE,
        "history": {
            "length": mf.history,
            "previous_action": opts.prev_action,
            "method": "true dynamics integrated backwards under the constant previous action, checked by stepping forward",
            "failed": cells.history_ok.iter().filter(|ok| !**ok).count(),
        },
        "b_now": {
            "finite": finite_b.len(),
            "non_finite": n - finite_b.len(),
            "min": finite_b.iter().copied().reduce(f64::min),
            "max": finite_b.iter().copied().reduce(f64::max),
            "certified_cells": inside.len(),
        },
        "model": dynamics_block(cells, &cells.status_model, &cells.b_next_model, &inside),
        "true": dynamics_block(cells, &cells.status_true, &cells.b_next_true, &inside),
        "classification": {
            "c": classification(cells, &cells.in_c, true),
            "u": classification(cells, &cells.in_u, false),
        },
        "world_model_error": {
            "all": error_stats(cells, 0..n),
            "inside": error_stats(cells, inside.iter().copied()),
        },
        "verdict": {
            "holds": holds,
            "exit_code": if holds { EXIT_OK } else { EXIT_VIOLATED },
            "criteria": {
                "no_true_violation_inside": true_bad_inside == 0,
                "no_u_cell_certified": u_certified == 0,
                "all_cells_evaluated": invalid_now == 0,
            },
            "true_violations_or_errors_inside": true_bad_inside,
            "u_cells_certified": u_certified,
            "cells_without_finite_b_now": invalid_now,
            "certified_set_empty": inside.is_empty(),
        },
    });
    Ok((report, holds))
}

/// α as the decimal the manifest wrote (the shortest form of the f32).
pub fn alpha_f64(alpha: f32) -> f64 {
    alpha.to_string().parse().unwrap_or(f64::from(alpha))
}

/// Runs a whole verify: sweep, report, files.
pub fn verify(opts: &Options) -> Result<Outcome> {
    let t0 = Instant::now();
    let dir = bundles::resolve(opts.bundle.as_deref(), opts.env)?;
    let bundle = bundles::open(&dir, opts.env)?;
    let env = bundles::env_of(&bundle, opts.env)?;
    let shape = opts.grid.clone().unwrap_or_else(|| default_grid(opts.env));
    let axes = axes(&env, &shape)?;
    let n: usize = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .unwrap_or(usize::MAX);
    if n > MAX_CELLS {
        bail!(
            "the grid {} has {n} cells; at most {MAX_CELLS}",
            fmt_grid(&shape)
        );
    }
    if opts.threads == 0 || opts.batch == 0 {
        bail!("threads and batch (--threads, --batch) must be at least 1");
    }
    let mf = &bundle.manifest;
    let (lo, hi) = (f64::from(mf.action_low[0]), f64::from(mf.action_high[0]));
    if !opts.prev_action.is_finite() || opts.prev_action < lo || opts.prev_action > hi {
        // the histories and the world model must see the same previous action:
        // one outside the box would be clipped by the true dynamics but not for the model
        bail!(
            "the previous action (--prev-action) must be a finite number in the bundle's action box [{lo}, {hi}], got {}",
            opts.prev_action
        );
    }
    if let Some(out) = &opts.out {
        ensure_dir(out)?;
    }
    let states = grid_states(&axes);
    let bar = if opts.progress {
        ProgressBar::new(n as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} cells ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix("verify");
    let t_load = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let (mut cells, session_s) = sweep(opts, &bundle, &env, &states, &bar)?;
    bar.finish_and_clear();
    cells.shape = shape.clone();
    let sweep_s = t1.elapsed().as_secs_f64();
    let (report, holds) = build_report(opts, &bundle, &env, &axes, &cells)?;
    let files = match &opts.out {
        Some(out) => Some(write_outputs(out, &env, &axes, &cells, &report)?),
        None => None,
    };
    let total = t0.elapsed().as_secs_f64();
    let timing = json!({
        "seconds": total,
        "setup_seconds": t_load,
        "sweep_seconds": sweep_s,
        "onnx_session_seconds": session_s,
        "cells_per_second": n as f64 / sweep_s.max(1e-9),
        "threads": opts.threads,
        "batch": opts.batch,
    });
    Ok(Outcome {
        report,
        cells,
        files,
        timing,
        holds,
    })
}

/// One CSV float: shortest round-trip form, `NaN` for NaN.
fn f(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else {
        format!("{v:?}")
    }
}

fn write_outputs(
    dir: &Path,
    env: &Env,
    axes: &[(&str, Vec<f64>)],
    cells: &Cells,
    report: &Value,
) -> Result<Value> {
    let dim = cells.dim;
    let shape: Vec<usize> = axes.iter().map(|a| a.1.len()).collect();
    let m_model = cells.margin(&cells.b_next_model);
    let m_true = cells.margin(&cells.b_next_true);

    // cells.csv
    let mut csv = String::from("cell,");
    for k in 0..shape.len() {
        let _ = write!(csv, "i{k},");
    }
    csv.push_str(&env.state_names().join(","));
    csv.push_str(
        ",in_c,in_u,history_ok,b_now,action,b_next_model,b_next_true,margin_model,margin_true,\
         status_model,status_true,certified,leaves_model,leaves_true\n",
    );
    for i in 0..cells.len() {
        let _ = write!(csv, "{i}");
        let mut rem = i;
        let mut idx = vec![0; shape.len()];
        for (k, d) in shape.iter().enumerate().rev() {
            idx[k] = rem % d;
            rem /= d;
        }
        for v in idx {
            let _ = write!(csv, ",{v}");
        }
        for v in &cells.states[i * dim..(i + 1) * dim] {
            let _ = write!(csv, ",{}", f(*v));
        }
        let b = cells.b_now[i];
        let cert = cells.history_ok[i] && b.is_finite() && b <= 0.0;
        let leaves = |x: f32| cert && x.is_finite() && x > 0.0;
        let _ = writeln!(
            csv,
            ",{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            u8::from(cells.in_c[i]),
            u8::from(cells.in_u[i]),
            u8::from(cells.history_ok[i]),
            f(f64::from(b)),
            f(f64::from(cells.action[i])),
            f(f64::from(cells.b_next_model[i])),
            f(f64::from(cells.b_next_true[i])),
            f(m_model[i]),
            f(m_true[i]),
            cells.status_model[i].as_str(),
            cells.status_true[i].as_str(),
            u8::from(cert),
            u8::from(leaves(cells.b_next_model[i])),
            u8::from(leaves(cells.b_next_true[i])),
        );
    }
    write_atomic(&dir.join("cells.csv"), csv.as_bytes())?;

    // heatmaps
    let b: Vec<f64> = cells.b_now.iter().map(|&v| f64::from(v)).collect();
    let (nx, ny) = (shape[0], shape[1]);
    let heads = shape.get(2).copied().unwrap_or(1);
    let range = |k: usize| {
        let v = &axes[k].1;
        let (lo, hi) = (v[0], v[v.len() - 1]);
        if hi > lo {
            (lo, hi)
        } else {
            (lo - 0.5, lo + 0.5)
        }
    };
    // per heading, the (x, y) plane with x slowest
    let plane = |values: &[f64], k: usize| -> Vec<f64> {
        (0..nx * ny).map(|c| values[c * heads + k]).collect()
    };
    // side of each panel's plot area, pixels
    let side = if heads > 1 { 296 } else { 592 };
    let mut files = serde_json::Map::new();
    let margin_scale = heatmap::abs_max(&m_model).max(heatmap::abs_max(&m_true));
    for (name, title, values, scale) in [
        ("b", heatmap::TITLE_B, &b, heatmap::abs_max(&b)),
        (
            "margin_model",
            heatmap::TITLE_MARGIN_MODEL,
            &m_model,
            margin_scale,
        ),
        (
            "margin_true",
            heatmap::TITLE_MARGIN_TRUE,
            &m_true,
            margin_scale,
        ),
    ] {
        let planes: Vec<(Vec<f64>, Vec<f64>)> = (0..heads)
            .map(|k| (plane(values, k), plane(&b, k)))
            .collect();
        let panels: Vec<Panel> = planes
            .iter()
            .enumerate()
            .map(|(k, (v, bb))| Panel {
                values: Field {
                    values: v,
                    nx,
                    ny,
                    x: range(0),
                    y: range(1),
                },
                b: Field {
                    values: bb,
                    nx,
                    ny,
                    x: range(0),
                    y: range(1),
                },
                heading: (heads > 1 || matches!(env, Env::Dubins(_))).then(|| axes[2].1[k]),
            })
            .collect();
        let (w, h, rgb) = heatmap::render(env, &panels, side, scale, title)?;
        let file = format!("{name}.png");
        write_atomic(&dir.join(&file), &png_bytes(w as u32, h as u32, rgb)?)?;
        files.insert(
            format!("{name}_png"),
            json!({"path": dir.join(&file), "colour_scale_abs_max": scale}),
        );
    }
    files.insert("cells_csv".into(), json!(dir.join("cells.csv")));
    files.insert("report_json".into(), json!(dir.join("report.json")));
    // the report last: its presence means the run completed
    let pretty = serde_json::to_string_pretty(report).context("JSON encoding failed")?;
    write_atomic(&dir.join("report.json"), pretty.as_bytes())?;
    Ok(Value::Object(files))
}

/// The default number of worker threads.
pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// The run options of the command-line flags.
pub fn options(args: &VerifyArgs) -> Options {
    Options {
        env: args.env,
        bundle: args.bundle.clone(),
        grid: args.grid.clone().map(|g| g.0),
        seed: args.seed,
        prev_action: args.prev_action,
        batch: args.batch as usize,
        threads: args.threads.map_or_else(default_threads, |t| t as usize),
        out: args.out.clone(),
        // `--json` is for programs: stdout has the one object, stderr stays
        // quiet unless there is an error (as in `lcbc simulate`)
        progress: !args.json,
    }
}

/// Runs `lcbc verify`.
pub fn run(args: &VerifyArgs) -> Result<u8> {
    let opts = options(args);
    let o = verify(&opts)?;
    let code = if o.holds { EXIT_OK } else { EXIT_VIOLATED };
    if args.json {
        let mut v = o.report.clone();
        if let Some(files) = &o.files {
            v["files"] = files.clone();
        }
        v["timing"] = o.timing.clone();
        print_line(&serde_json::to_string(&v)?)?;
    } else {
        print_line(text_summary(&o).trim_end())?;
    }
    Ok(code)
}

fn text_summary(o: &Outcome) -> String {
    let r = &o.report;
    let mut s = String::new();
    let num = |v: &Value| v.as_u64().unwrap_or(0);
    let pct = |v: &Value| {
        v.as_f64()
            .map_or("n/a".to_string(), |x| format!("{:.3} %", 100.0 * x))
    };
    let _ = writeln!(
        s,
        "lcbc verify: env={} bundle={} grid={} cells={} alpha={}",
        r["env"].as_str().unwrap_or("?"),
        r["bundle"]["path"].as_str().unwrap_or("?"),
        fmt_grid(&o.cells.shape),
        num(&r["grid"]["cells"]),
        r["alpha"],
    );
    let _ = writeln!(
        s,
        "  certified cells (B <= 0): {} of {}",
        num(&r["b_now"]["certified_cells"]),
        num(&r["grid"]["cells"])
    );
    for (label, key) in [("world model", "model"), ("true dynamics", "true")] {
        for (scope, k) in [("all cells", "all"), ("inside B<=0", "inside")] {
            let c = &r[key][k];
            let _ = writeln!(
                s,
                "  {label:<13} {scope:<12} pass {:>7}  violation {:>7}  error {:>5}  rate {} (95 % upper {})",
                num(&c["pass"]),
                num(&c["violation"]),
                num(&c["error"]),
                pct(&c["violation_rate"]),
                pct(&c["violation_rate_upper_95"]),
            );
        }
        let l = &r[key]["leaving"];
        let _ = writeln!(
            s,
            "  {label:<13} leaving B<=0: {} of {} (95 % upper {})",
            num(&l["cells"]),
            num(&l["of"]),
            pct(&l["rate_upper_95"])
        );
    }
    let c = &r["classification"];
    let _ = writeln!(
        s,
        "  classification: C with B<=0 {} of {}, U with B>0 {} of {}",
        num(&c["c"]["b_le_0"]),
        num(&c["c"]["cells"]),
        num(&c["u"]["b_gt_0"]),
        num(&c["u"]["cells"])
    );
    let e = &r["world_model_error"]["all"];
    let _ = writeln!(
        s,
        "  world-model error |B_model - B_true|: mean {} p95 {} max {}",
        short(&e["mean"]),
        short(&e["p95"]),
        short(&e["max"])
    );
    let t = &o.timing;
    let threads = num(&t["threads"]);
    let _ = writeln!(
        s,
        "  time {:.2} s ({:.0} cells/s, {threads} thread{})",
        t["seconds"].as_f64().unwrap_or(0.0),
        t["cells_per_second"].as_f64().unwrap_or(0.0),
        if threads == 1 { "" } else { "s" }
    );
    if let Some(files) = o.files.as_ref().and_then(|f| f.as_object()) {
        for (k, v) in files {
            let p = v.get("path").unwrap_or(v);
            let scale = v
                .get("colour_scale_abs_max")
                .map(|x| format!(" (colours saturate at ±{})", short(x)))
                .unwrap_or_default();
            let _ = writeln!(s, "  wrote {k}: {}{scale}", p.as_str().unwrap_or("?"));
        }
    }
    let v = &r["verdict"];
    let cells = num(&r["grid"]["cells"]);
    if o.holds {
        let vacuous = if v["certified_set_empty"] == true {
            " (vacuously: no cell has B <= 0)"
        } else {
            ""
        };
        let _ = writeln!(
            s,
            "certificate HOLDS{vacuous} at the {cells} grid points \
             (only these states were checked; a finer --grid checks more)"
        );
    } else {
        let mut why = Vec::new();
        for (key, what) in [
            (
                "true_violations_or_errors_inside",
                "true-dynamics violations or errors inside B<=0",
            ),
            ("u_cells_certified", "cells of U certified (B <= 0)"),
            (
                "cells_without_finite_b_now",
                "cells without a finite B(now) or a valid history",
            ),
        ] {
            let k = num(&v[key]);
            if k > 0 {
                why.push(format!("{k} {what}"));
            }
        }
        let _ = writeln!(s, "certificate VIOLATED: {}", why.join("; "));
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn json_runs_show_no_progress_bar() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            v: VerifyArgs,
        }
        use clap::Parser as _;
        let parse = |extra: &[&str]| {
            let mut a = vec!["verify", "--env", "pendulum"];
            a.extend_from_slice(extra);
            options(&Cli::try_parse_from(a).unwrap().v)
        };
        assert!(!parse(&["--json"]).progress);
        assert!(parse(&[]).progress);
    }

    #[test]
    fn grid_specs_parse() {
        assert_eq!("101x101".parse::<GridSpec>().unwrap().0, vec![101, 101]);
        assert_eq!("41X41x8".parse::<GridSpec>().unwrap().0, vec![41, 41, 8]);
        for bad in ["", "10", "0x5", "axb", "1x2x3x4", "-3x4"] {
            assert!(bad.parse::<GridSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn grid_covers_x_with_exact_ends_and_first_axis_slowest() {
        let env = Env::new(EnvId::Pendulum);
        let ax = axes(&env, &[3, 5]).unwrap();
        assert_eq!(ax[0].1, vec![-PI, 0.0, PI]);
        assert_eq!(ax[1].1[4], 3.5);
        let s = grid_states(&ax);
        assert_eq!(&s[..4], &[-PI, -3.5, -PI, -1.75]);
        assert_eq!(s.len(), 30);
        let env = Env::new(EnvId::Dubins);
        let ax = axes(&env, &[2, 2, 4]).unwrap();
        assert_eq!(ax[2].1, vec![-PI, -PI / 2.0, 0.0, PI / 2.0]);
        assert!(axes(&env, &[2, 2]).is_err());
        assert!(axes(&Env::new(EnvId::Pendulum), &[2, 2, 2]).is_err());
        // each heading is a heatmap panel: a huge count is refused, not allocated
        assert!(axes(&env, &[2, 2, MAX_HEADINGS]).is_ok());
        let e = axes(&env, &[1, 1, 16_000_000]).unwrap_err().to_string();
        assert!(e.contains("at most 64 headings"), "{e}");
    }

    #[test]
    fn nan_is_an_error_not_a_pass() {
        assert_eq!(Status::of(1.0, 0.5, 0.9, true), Status::Pass);
        assert_eq!(Status::of(-1.0, -0.5, 0.9, true), Status::Violation);
        assert_eq!(Status::of(f32::NAN, 0.5, 0.9, true), Status::Error);
        assert_eq!(Status::of(1.0, f32::NAN, 0.9, true), Status::Error);
        assert_eq!(Status::of(1.0, 0.5, 0.9, false), Status::Error);
    }
}
