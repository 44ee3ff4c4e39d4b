//! `lcbc verify`'s engine: check a learned barrier certificate over a grid of
//! states (and random samples) under the world model and the true dynamics.
//!
//! [`verify`] prepares the run (every limit checked before allocating, the
//! true system, the bundle, the points), sweeps the points in batches on
//! `threads` workers with their own ONNX Runtime sessions, and builds the
//! typed report ([`crate::report::VerifyReport`]) and the verdict. What each
//! cell checks, the report's blocks and the exit criterion are specified in
//! `docs/verify.md`; the limits are the `MAX_*` constants below.

use crate::grid::{axes, default_grid, grid_cells, grid_states};
pub use crate::grid::{GridSpec, MAX_CELLS, MAX_HEADINGS};
use crate::params::{check_params, decimal, true_env};
use crate::progress::Progress;
use crate::report::{
    AbsStats, ActionsInfo, Axis, BNow, BundleInfo, CandidateError, Candidates, Classification,
    Counts, Coverage, CoverageShares, Criteria, Dynamics, ErrorCells, ErrorStats, Feasibility,
    GridCriteria, GridInfo, HistoryInfo, Leaving, PointBlocks, PointVerdict, RobustInfo, Samples,
    SetClass, SignedStats, Soundness, Timing, Verdict, VerifyFiles, VerifyReport, WorldModelError,
};
use crate::stats::{clopper_pearson_upper, percentile_sorted};
use crate::Json;
use crate::{bundles, files, history, EXIT_OK, EXIT_VIOLATED};
use anyhow::{anyhow, bail, Context, Result};
use lcbc_core::{Bundle, Models, Runtime, SessionOptions};
use lcbc_sim::{Env, EnvId, Scene, SetKind};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Confidence of the one-sided upper bounds.
pub const CONFIDENCE: f64 = 0.95;
/// Most `--samples`.
pub const MAX_SAMPLES: usize = 1 << 20;
/// Most `--grid-points` (per action dim).
pub const MAX_GRID_POINTS: usize = 1001;
/// `--grid-points` when unset: the monitor's default candidate grid.
pub const DEFAULT_GRID_POINTS: usize = 21;
/// Most candidates per cell (`grid_points^action_dim`).
pub const MAX_CANDIDATES: usize = 4096;
/// Most (cell or sample, candidate) pairs of one run with `--actions grid`.
pub const MAX_PAIRS: usize = 1 << 26;
/// Most candidate rows per model call (whole cells; a cell with more
/// candidates than this runs alone).
pub const CANDIDATE_ROWS: usize = 256;

/// Which actions `verify` checks at every cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ActionsMode {
    /// π's action only.
    Policy,
    /// π's action and every candidate of the monitor's action grid.
    Grid,
}

impl ActionsMode {
    /// Name in reports and flags.
    pub fn as_str(self) -> &'static str {
        match self {
            ActionsMode::Policy => "policy",
            ActionsMode::Grid => "grid",
        }
    }
}

impl std::str::FromStr for ActionsMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "policy" => Ok(ActionsMode::Policy),
            "grid" => Ok(ActionsMode::Grid),
            _ => Err(format!("unknown actions {s:?}: expected policy or grid")),
        }
    }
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
    /// Where shipped bundles are looked up by name.
    pub search: bundles::Search,
    /// Where the models run (`--provider`; the CPU by default).
    pub provider: lcbc_core::Provider,
    /// Which actions each cell checks.
    pub actions: ActionsMode,
    /// Candidates per action dim of the `--actions grid` check.
    pub grid_points: usize,
    /// Random states from D besides the grid (0 = none).
    pub samples: usize,
    /// The true system's parameters, a JSON object overriding the env's
    /// defaults (`None`: lcbc-sim's defaults); see [`true_env`].
    pub params: Option<String>,
    /// Verify even when the true system's parameters differ from the
    /// bundle's `env.params` (the difference is reported either way).
    pub allow_params_mismatch: bool,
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
    /// In C.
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
    /// Viable (some control keeps the true system out of U, by the
    /// conservative test of [`lcbc_sim::sets::viability`]).
    pub viable: Vec<bool>,
    /// The ε of the robust model check (the bundle's, 0 without one).
    pub epsilon: f32,
    /// Action dimension A.
    pub action_dim: usize,
    /// The candidate actions `[K, A]` (empty unless `--actions grid`).
    pub candidates: Vec<f32>,
    /// `B_model(next | a_k)` `[n, K]` (NaN where not evaluated).
    pub cand_b_model: Vec<f32>,
    /// `B_true(next | a_k)` `[n, K]` (NaN where not evaluated).
    pub cand_b_true: Vec<f32>,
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
    /// Candidates per cell K (0 unless `--actions grid`).
    pub fn n_candidates(&self) -> usize {
        self.candidates.len() / self.action_dim.max(1)
    }
    /// Whether cell `i` is certified: a valid history and a finite `B(now) <= 0`.
    pub fn certified(&self, i: usize) -> bool {
        self.history_ok[i] && self.b_now[i].is_finite() && self.b_now[i] <= 0.0
    }
    /// Whether candidate `k` of cell `i` passes the robust model check
    /// (`B_model(next) + ε <= α·B(now)`, all finite, valid history).
    pub fn robust_ok(&self, i: usize, k: usize) -> bool {
        let kk = self.n_candidates();
        self.history_ok[i]
            && lcbc_core::filter::robust_condition(
                self.b_now[i],
                self.cand_b_model[i * kk + k],
                self.alpha,
                self.epsilon,
            )
    }
    /// Whether candidate `k` of cell `i` passes the true condition
    /// (`B_true(next) <= α·B(now)`, both finite, valid history).
    pub fn true_ok(&self, i: usize, k: usize) -> bool {
        let kk = self.n_candidates();
        self.history_ok[i]
            && lcbc_core::filter::condition(self.b_now[i], self.cand_b_true[i * kk + k], self.alpha)
    }
    /// Per cell: (candidates passing the robust check, passing the true
    /// condition, passing the robust check but not the true condition).
    pub fn candidate_counts(&self, i: usize) -> (usize, usize, usize) {
        let (mut r, mut t, mut bad) = (0, 0, 0);
        for k in 0..self.n_candidates() {
            let (ro, to) = (self.robust_ok(i, k), self.true_ok(i, k));
            r += usize::from(ro);
            t += usize::from(to);
            bad += usize::from(ro && !to);
        }
        (r, t, bad)
    }
    /// Splits off the points `at..` into a new `Cells` (same settings).
    /// No values yet for the points `states` (`[n, dim]`) of a run of `mf`
    /// with the candidates `cands` (`[K, A]`).
    pub(crate) fn for_points(
        mf: &lcbc_core::Manifest,
        dim: usize,
        states: Vec<f64>,
        cands: Vec<f32>,
    ) -> Cells {
        Cells {
            dim,
            history_len: mf.history,
            states,
            alpha: mf.alpha,
            epsilon: mf.epsilon(),
            action_dim: mf.action_dim,
            candidates: cands,
            ..Cells::default()
        }
    }

    /// Fills what follows from the states and the swept values: C, U,
    /// viability and both statuses (after a sweep, or after merging shards).
    pub(crate) fn derive(&mut self, env: &Env) {
        let points = || self.states.chunks_exact(self.dim.max(1));
        self.in_c = points().map(|s| env.contains(SetKind::C, s)).collect();
        self.in_u = points().map(|s| env.contains(SetKind::U, s)).collect();
        self.viable = points()
            .map(|s| lcbc_sim::sets::viability::viable(env, s))
            .collect();
        let alpha = self.alpha;
        let status = |next: &[f32]| -> Vec<Status> {
            (0..self.b_now.len())
                .map(|i| Status::of(self.b_now[i], next[i], alpha, self.history_ok[i]))
                .collect()
        };
        self.status_model = status(&self.b_next_model);
        self.status_true = status(&self.b_next_true);
    }

    fn split_off(&mut self, at: usize) -> Cells {
        let (dim, h, k, a) = (
            self.dim,
            self.history_len,
            self.n_candidates(),
            self.action_dim,
        );
        Cells {
            shape: Vec::new(),
            dim,
            history_len: h,
            states: self.states.split_off(at * dim),
            history: self.history.split_off(at * h * dim),
            history_ok: self.history_ok.split_off(at),
            in_c: self.in_c.split_off(at),
            in_u: self.in_u.split_off(at),
            b_now: self.b_now.split_off(at),
            action: self.action.split_off(at * a),
            b_next_model: self.b_next_model.split_off(at),
            b_next_true: self.b_next_true.split_off(at),
            next_states: self.next_states.split_off(at * dim),
            status_model: self.status_model.split_off(at),
            status_true: self.status_true.split_off(at),
            alpha: self.alpha,
            viable: self.viable.split_off(at),
            epsilon: self.epsilon,
            action_dim: a,
            candidates: self.candidates.clone(),
            cand_b_model: self.cand_b_model.split_off(at * k),
            cand_b_true: self.cand_b_true.split_off(at * k),
        }
    }
}

/// The result of a verify run.
#[derive(Debug)]
pub struct Outcome {
    /// The report (what `report.json` holds).
    pub report: VerifyReport,
    /// Per-cell values.
    pub cells: Cells,
    /// Per-sample values (`--samples`; `shape` is `[N]`).
    pub samples: Option<Cells>,
    /// The true system the cells were judged under.
    pub env: Env,
    /// The grid axes: per axis (name, values).
    pub axes: Vec<(&'static str, Vec<f64>)>,
    /// Files written (`--out`; set by whoever writes them, lcbc-report).
    pub files: Option<VerifyFiles>,
    /// Wall times and settings that do not affect results.
    pub timing: Timing,
    /// Whether the certificate holds.
    pub holds: bool,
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
    cand_b_model: Vec<f32>,
    cand_b_true: Vec<f32>,
}

struct Ctx<'a> {
    env: &'a Env,
    scene: &'a Scene,
    h: usize,
    dim: usize,
    prev_action: f64,
    states: &'a [f64],
    /// Candidate actions `[K, A]` (empty: π only).
    cands: &'a [f32],
    /// Action dimension A.
    a: usize,
}

/// B at the true next states `next_states` (`[q, dim]`): rendered, encoded
/// (byte-identical frames once), proprio read from the states.
fn true_barrier(models: &mut Models, ctx: &Ctx, next_states: &[f64]) -> Result<Vec<f32>> {
    let q = next_states.len() / ctx.dim;
    if q == 0 {
        return Ok(Vec::new());
    }
    let frames = ctx.scene.render_frames(next_states)?;
    let z = models.encode_distinct(&frames, q)?;
    drop(frames);
    let p: Vec<f32> = next_states
        .chunks_exact(ctx.dim)
        .map(|s| ctx.env.proprio_one(s) as f32)
        .collect();
    Ok(models.barrier(&z, &p, q)?)
}

/// Evaluates cells `start..start + n`.
fn eval_batch(models: &mut Models, ctx: &Ctx, start: usize, n: usize) -> Result<BatchOut> {
    let (h, dim, env) = (ctx.h, ctx.dim, ctx.env);
    let kk = ctx.cands.len() / ctx.a.max(1);
    let mut out = BatchOut {
        start,
        history: vec![f64::NAN; n * h * dim],
        history_ok: vec![false; n],
        b_now: vec![f32::NAN; n],
        action: vec![f32::NAN; n],
        b_next_model: vec![f32::NAN; n],
        b_next_true: vec![f32::NAN; n],
        next_states: vec![f64::NAN; n * dim],
        cand_b_model: vec![f32::NAN; n * kk],
        cand_b_true: vec![f32::NAN; n * kk],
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
    // 2.-3. B(now), π, B_model(next): the calls of `Models::evaluate_batch`,
    // made here so that the history's tokens also serve the candidates
    let frames = ctx.scene.render_frames(&hist_states)?;
    let proprio: Vec<f32> = hist_states
        .chunks_exact(dim)
        .map(|s| env.proprio_one(s) as f32)
        .collect();
    let tokens = models.encode_distinct(&frames, m * h)?;
    drop(frames);
    let (a, p, ld) = {
        let mf = models.manifest();
        (mf.action_dim, mf.proprio_dim, mf.latent_len())
    };
    let mut z_now = Vec::with_capacity(m * ld);
    let mut p_now = Vec::with_capacity(m * p);
    for j in 0..m {
        let last = j * h + h - 1;
        z_now.extend_from_slice(&tokens[last * ld..(last + 1) * ld]);
        p_now.extend_from_slice(&proprio[last * p..(last + 1) * p]);
    }
    let b_now = models.barrier(&z_now, &p_now, m)?;
    let mut action = models.policy(&z_now, &p_now, m)?;
    drop(z_now);
    // π's action as the monitor applies it: clipped into the box (NaN stays NaN)
    {
        let mf = models.manifest();
        for row in action.chunks_exact_mut(a) {
            lcbc_core::filter::clip(row, &mf.action_low, &mf.action_high);
        }
    }
    // the world model's context of each cell's history, once: π's action and
    // every candidate complete it (with the split dynamics only the last
    // frame runs per action)
    let past = vec![ctx.prev_action as f32; m * (h - 1) * a];
    let wm = models.context(&tokens, &past, &proprio, m)?;
    drop((tokens, proprio, past));
    let cells: Vec<usize> = (0..m).collect();
    let mut b_next = Vec::with_capacity(m);
    models.step_barrier_into(&wm, &cells, &action, &mut b_next)?;
    // 4. the true next state
    let mut next_cells = Vec::with_capacity(m);
    let mut next_states = Vec::with_capacity(m * dim);
    for (j, &i) in ok_cells.iter().enumerate() {
        out.b_now[i] = b_now[j];
        out.action[i] = action[j * a];
        out.b_next_model[i] = b_next[j];
        let u = f64::from(action[j * a]);
        if !u.is_finite() {
            continue;
        }
        let s = &ctx.states[(start + i) * dim..(start + i + 1) * dim];
        let nx = history::forward(env, s, u);
        if nx.iter().all(|v| v.is_finite()) {
            out.next_states[i * dim..(i + 1) * dim].copy_from_slice(&nx);
            next_states.extend_from_slice(&nx);
            next_cells.push(i);
        }
    }
    let b = true_barrier(models, ctx, &next_states)?;
    for (j, &i) in next_cells.iter().enumerate() {
        out.b_next_true[i] = b[j];
    }
    // 5. the candidates, whole cells per chunk of at most CANDIDATE_ROWS rows
    if kk == 0 {
        return Ok(out);
    }
    let per_chunk = (CANDIDATE_ROWS / kk).max(1);
    let mut b_rows = Vec::new();
    for c0 in (0..m).step_by(per_chunk) {
        let c1 = (c0 + per_chunk).min(m);
        let rows = (c1 - c0) * kk;
        let of: Vec<usize> = (c0..c1).flat_map(|j| std::iter::repeat_n(j, kk)).collect();
        let acts: Vec<f32> = (c0..c1)
            .flat_map(|_| ctx.cands[..kk * a].iter().copied())
            .collect();
        models.step_barrier_into(&wm, &of, &acts, &mut b_rows)?;
        let mut slots = Vec::with_capacity(rows);
        let mut nexts = Vec::with_capacity(rows * dim);
        for (r, j) in (c0..c1)
            .flat_map(|j| std::iter::repeat_n(j, kk))
            .enumerate()
        {
            let (i, k) = (ok_cells[j], r % kk);
            out.cand_b_model[i * kk + k] = b_rows[r];
            let s = &ctx.states[(start + i) * dim..(start + i + 1) * dim];
            let nx = history::forward(env, s, f64::from(ctx.cands[k * a]));
            if nx.iter().all(|v| v.is_finite()) {
                nexts.extend_from_slice(&nx);
                slots.push(i * kk + k);
            }
        }
        let bt = true_barrier(models, ctx, &nexts)?;
        for (q, &slot) in slots.iter().enumerate() {
            out.cand_b_true[slot] = bt[q];
        }
    }
    Ok(out)
}

/// Runs the sweep (no files): the per-cell values, with `cands` (`[K, A]`,
/// empty for π only) checked at every cell.
pub(crate) fn sweep(
    opts: &Options,
    bundle: &Bundle,
    env: &Env,
    states: &[f64],
    cands: &[f32],
    bar: &dyn Progress,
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
        cands,
        a: mf.action_dim,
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
                let mut models = match Models::load(
                    &rt,
                    bundle,
                    &SessionOptions {
                        provider: opts.provider,
                        ..SessionOptions::default()
                    },
                ) {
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
                            bar.advance(len as u64);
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
    let mut cells = Cells::for_points(mf, dim, states.to_vec(), cands.to_vec());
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
        cells.cand_b_model.extend(r.cand_b_model);
        cells.cand_b_true.extend(r.cand_b_true);
    }
    cells.derive(env);
    let s = session_s.into_inner().unwrap_or_else(|p| p.into_inner());
    Ok((cells, s))
}

fn rate(k: usize, n: usize) -> Option<f64> {
    (n > 0).then(|| k as f64 / n as f64)
}

fn upper(k: usize, n: usize) -> f64 {
    clopper_pearson_upper(k as u64, n as u64, 1.0 - CONFIDENCE)
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Pass / violation / error counts of the cells `sel` under `status`.
fn counts(status: &[Status], sel: impl Iterator<Item = usize>) -> Counts {
    let (mut p, mut v, mut e) = (0usize, 0usize, 0usize);
    for i in sel {
        match status[i] {
            Status::Pass => p += 1,
            Status::Violation => v += 1,
            Status::Error => e += 1,
        }
    }
    Counts {
        cells: p + v + e,
        pass: p,
        violation: v,
        error: e,
        checked: p + v,
        violation_rate: rate(v, p + v),
        violation_rate_upper_95: upper(v, p + v),
    }
}

fn dynamics_block(cells: &Cells, status: &[Status], next: &[f32], inside: &[usize]) -> Dynamics {
    let n = cells.len();
    let leaving = inside
        .iter()
        .filter(|&&i| next[i].is_finite() && next[i] > 0.0)
        .count();
    let finite_next = inside.iter().filter(|&&i| next[i].is_finite()).count();
    Dynamics {
        all: counts(status, 0..n),
        inside: counts(status, inside.iter().copied()),
        leaving: Leaving {
            cells: leaving,
            of: finite_next,
            rate: rate(leaving, finite_next),
            rate_upper_95: upper(leaving, finite_next),
        },
    }
}

fn error_stats(cells: &Cells, sel: impl Iterator<Item = usize>) -> ErrorStats {
    let mut e: Vec<f64> = sel
        .filter_map(|i| {
            let (a, b) = (cells.b_next_model[i], cells.b_next_true[i]);
            (a.is_finite() && b.is_finite()).then(|| (f64::from(a) - f64::from(b)).abs())
        })
        .collect();
    e.sort_by(f64::total_cmp);
    ErrorStats {
        cells: e.len(),
        mean: mean(&e),
        p95: percentile_sorted(&e, 0.95),
        max: e.last().copied(),
    }
}

/// The points of `set` by the sign of B(now); `want_le0`: `B <= 0` is right.
fn classification(cells: &Cells, set: &[bool], want_le0: bool) -> SetClass {
    let (mut le0, mut gt0, mut err, mut tot) = (0usize, 0usize, 0usize, 0usize);
    for (i, &inside) in set.iter().enumerate() {
        if !inside {
            continue;
        }
        tot += 1;
        let b = cells.b_now[i];
        if !b.is_finite() || !cells.history_ok[i] {
            err += 1;
        } else if b <= 0.0 {
            le0 += 1;
        } else {
            gt0 += 1;
        }
    }
    SetClass {
        cells: tot,
        b_le_0: le0,
        b_gt_0: gt0,
        error: err,
        share: rate(if want_le0 { le0 } else { gt0 }, tot),
    }
}

/// The verdict's numbers over one set of points (grid cells or samples).
struct Judgement {
    /// The certified points, in order.
    inside: Vec<usize>,
    /// Inside, π's true step violates the condition or is not finite.
    true_bad_inside: usize,
    /// Points of U certified.
    u_certified: usize,
    /// Points without a finite B(now) or a valid history.
    invalid_now: usize,
    /// Error points: any value of the point not finite or not evaluated
    /// (history, B(now), B_model(next), B_true(next), a candidate's values).
    errors: ErrorCells,
    /// Pairs inside whose robust check passes and whose true condition
    /// fails or is not finite (`--actions grid` only).
    sound_bad_inside: Option<usize>,
    /// Every criterion holds.
    holds: bool,
}

fn error_cells(cells: &Cells) -> ErrorCells {
    let kk = cells.n_candidates();
    let mut e = ErrorCells::default();
    for i in 0..cells.len() {
        let h = !cells.history_ok[i];
        let b = !cells.b_now[i].is_finite();
        let a = !cells.action[i].is_finite();
        let m = !cells.b_next_model[i].is_finite();
        let t = !cells.b_next_true[i].is_finite();
        let c = (0..kk).any(|k| {
            !(cells.cand_b_model[i * kk + k].is_finite()
                && cells.cand_b_true[i * kk + k].is_finite())
        });
        e.history += usize::from(h);
        e.b_now += usize::from(b);
        e.action += usize::from(a);
        e.model_next += usize::from(m);
        e.true_next += usize::from(t);
        e.candidates += usize::from(c);
        e.total += usize::from(h || b || a || m || t || c);
    }
    e
}

fn judge(cells: &Cells) -> Judgement {
    let n = cells.len();
    let errors = error_cells(cells);
    let inside: Vec<usize> = (0..n).filter(|&i| cells.certified(i)).collect();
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
    let sound_bad_inside = (cells.n_candidates() > 0)
        .then(|| inside.iter().map(|&i| cells.candidate_counts(i).2).sum());
    // (c) every point evaluated: an error anywhere in a point (under the
    // model too: a world model that returns NaN is not a pass) fails it
    let holds = true_bad_inside == 0
        && u_certified == 0
        && invalid_now == 0
        && errors.total == 0
        && !inside.is_empty()
        && sound_bad_inside.unwrap_or(0) == 0;
    Judgement {
        inside,
        true_bad_inside,
        u_certified,
        invalid_now,
        errors,
        sound_bad_inside,
        holds,
    }
}

/// Soundness, feasibility and the world model's error over the
/// (point, candidate) pairs inside `{B <= 0}` (module docs).
fn candidates_block(cells: &Cells, inside: &[usize]) -> Candidates {
    let kk = cells.n_candidates();
    let (mut robust, mut pass, mut viol, mut err) = (0usize, 0usize, 0usize, 0usize);
    let (mut cells_unsound, mut infeasible, mut true_feasible) = (0usize, 0usize, 0usize);
    let (mut pi_bad, mut least_bad, mut least_cand) = (0usize, 0usize, 0usize);
    let mut beyond_eps = 0usize;
    let mut signed = Vec::with_capacity(inside.len() * kk);
    let eps = f64::from(cells.epsilon);
    for &i in inside {
        let (mut any_robust, mut any_true, mut unsound) = (false, false, false);
        for k in 0..kk {
            let (bm, bt) = (
                cells.cand_b_model[i * kk + k],
                cells.cand_b_true[i * kk + k],
            );
            if bm.is_finite() && bt.is_finite() {
                let d = f64::from(bm) - f64::from(bt);
                signed.push(d);
                beyond_eps += usize::from(-d > eps);
            }
            let to = cells.true_ok(i, k);
            any_true |= to;
            if cells.robust_ok(i, k) {
                any_robust = true;
                robust += 1;
                if to {
                    pass += 1;
                } else if bt.is_finite() {
                    viol += 1;
                    unsound = true;
                } else {
                    err += 1;
                    unsound = true;
                }
            }
        }
        infeasible += usize::from(!any_robust);
        true_feasible += usize::from(any_true);
        if !any_robust {
            // the monitor's backup here (lcbc_core::Backup): pi's action, or the
            // candidate predicted strictly lower than it
            let pi_ok = cells.status_true[i] == Status::Pass;
            pi_bad += usize::from(!pi_ok);
            let row = &cells.cand_b_model[i * kk..(i + 1) * kk];
            let least = lcbc_core::filter::least_violating(row.iter().copied());
            let pi_model = cells.b_next_model[i];
            let b_now = cells.b_now[i];
            match least
                .filter(|&k| lcbc_core::filter::backup_takes_candidate(b_now, row[k], pi_model))
            {
                Some(k) => {
                    least_cand += 1;
                    least_bad += usize::from(!cells.true_ok(i, k));
                }
                None => least_bad += usize::from(!pi_ok),
            }
        }
        cells_unsound += usize::from(unsound);
    }
    let mut abs: Vec<f64> = signed.iter().map(|d| d.abs()).collect();
    signed.sort_by(f64::total_cmp);
    abs.sort_by(f64::total_cmp);
    let q = |v: &[f64], p: f64| percentile_sorted(v, p);
    let n_in = inside.len();
    Candidates {
        candidates_per_cell: kk,
        cells_inside: n_in,
        pairs_inside: n_in * kk,
        soundness: Soundness {
            pairs: robust,
            pass,
            violation: viol,
            error: err,
            checked: pass + viol,
            violation_rate: rate(viol, pass + viol),
            violation_rate_upper_95: upper(viol, pass + viol),
            cells_with_violation_or_error: cells_unsound,
            definition: "pairs inside B<=0 whose robust model check passes; violation: their true condition fails, error: their true B(next) is not finite".into(),
        },
        feasibility: Feasibility {
            cells: n_in,
            feasible: n_in - infeasible,
            infeasible,
            infeasible_rate: rate(infeasible, n_in),
            infeasible_rate_upper_95: upper(infeasible, n_in),
            cells_with_a_true_passing_candidate: true_feasible,
            backup_policy_true_violations: pi_bad,
            backup_least_violating_true_violations: least_bad,
            backup_least_violating_takes_a_candidate: least_cand,
            definition: "certified cells where no candidate passes the robust model check (the monitor applies its backup there: by default the lookahead's manoeuvre, else pi's action or the lowest B_model(next) among pi's action and the candidates; verify judges the one-step backups)".into(),
        },
        world_model_error: CandidateError {
            pairs: signed.len(),
            signed: SignedStats {
                mean: mean(&signed),
                p01: q(&signed, 0.01),
                p05: q(&signed, 0.05),
                p95: q(&signed, 0.95),
                p99: q(&signed, 0.99),
                max: signed.last().copied(),
                min: signed.first().copied(),
            },
            abs: AbsStats {
                mean: mean(&abs),
                p95: q(&abs, 0.95),
                p99: q(&abs, 0.99),
                max: abs.last().copied(),
            },
            true_exceeds_model_by_more_than_epsilon: beyond_eps,
            definition: "B_model(next) - B_true(next) over the pairs inside B<=0 with both finite".into(),
        },
    }
}

/// The share of C (and of C's viable points) certified.
fn coverage_block(cells: &Cells) -> Coverage {
    let n = cells.len();
    let (mut c, mut c_cert, mut v, mut v_cert) = (0usize, 0usize, 0usize, 0usize);
    for i in 0..n {
        if !cells.in_c[i] {
            continue;
        }
        let cert = cells.certified(i);
        c += 1;
        c_cert += usize::from(cert);
        if cells.viable[i] {
            v += 1;
            v_cert += usize::from(cert);
        }
    }
    Coverage {
        c_cells: c,
        c_certified: c_cert,
        share: rate(c_cert, c),
        viable_c_cells: v,
        viable_c_certified: v_cert,
        viable_share: rate(v_cert, v),
        non_viable_c_cells: c - v,
        viable_cells: cells.viable.iter().filter(|&&x| x).count(),
        viability_test: "conservative: lcbc_sim::sets::viability (dubins: a constant turn rate in {-max, 0, +max} whose whole circle or ray misses U, possibly after a reference-controller prefix of at most 200 steps outside U; pendulum: the PD reference settles within 1e-3 of upright in at most 400 steps outside U)".into(),
    }
}

/// The verdict's fields over one set of points, with `criteria` around its criteria.
fn point_verdict<C>(
    j: &Judgement,
    coverage: &Coverage,
    criteria: impl FnOnce(Criteria) -> C,
) -> PointVerdict<C> {
    PointVerdict {
        holds: j.holds,
        criteria: criteria(Criteria {
            no_true_violation_inside: j.true_bad_inside == 0,
            no_u_cell_certified: j.u_certified == 0,
            all_cells_evaluated: j.invalid_now == 0 && j.errors.total == 0,
            certified_set_nonempty: !j.inside.is_empty(),
            sound_inside: j.sound_bad_inside.map(|k| k == 0),
        }),
        true_violations_or_errors_inside: j.true_bad_inside,
        u_cells_certified: j.u_certified,
        cells_without_finite_b_now: j.invalid_now,
        error_cells: j.errors.total,
        error_cells_by_kind: j.errors,
        certified_set_empty: j.inside.is_empty(),
        sound_violations_or_errors_inside: j.sound_bad_inside,
        coverage: CoverageShares {
            c: coverage.share,
            viable_c: coverage.viable_share,
        },
    }
}

/// The blocks every set of points reports: B(now), both dynamics, the
/// classification and the world model's error.
fn point_blocks(cells: &Cells, inside: &[usize]) -> PointBlocks {
    let n = cells.len();
    let finite_b: Vec<f64> = cells
        .b_now
        .iter()
        .filter(|b| b.is_finite())
        .map(|&b| f64::from(b))
        .collect();
    PointBlocks {
        b_now: BNow {
            finite: finite_b.len(),
            non_finite: n - finite_b.len(),
            min: finite_b.iter().copied().reduce(f64::min),
            max: finite_b.iter().copied().reduce(f64::max),
            certified_cells: inside.len(),
        },
        model: dynamics_block(cells, &cells.status_model, &cells.b_next_model, inside),
        truth: dynamics_block(cells, &cells.status_true, &cells.b_next_true, inside),
        classification: Classification {
            c: classification(cells, &cells.in_c, true),
            u: classification(cells, &cells.in_u, false),
        },
        world_model_error: WorldModelError {
            all: error_stats(cells, 0..n),
            inside: error_stats(cells, inside.iter().copied()),
        },
    }
}

/// Builds the report and the verdict from the cells (and the samples).
fn build_report(
    opts: &Options,
    bundle: &Bundle,
    env: &Env,
    axes: &[(&str, Vec<f64>)],
    cells: &Cells,
    samples: Option<&Cells>,
    params_check: Json,
) -> Result<(VerifyReport, bool)> {
    let mf = &bundle.manifest;
    let j = judge(cells);
    let sj = samples.map(judge);
    let holds = j.holds && sj.as_ref().is_none_or(|s| s.holds);
    let manifest_bytes = std::fs::read(bundle.dir.join("manifest.json"))
        .with_context(|| format!("cannot read {}", bundle.dir.join("manifest.json").display()))?;
    let grid_mode = opts.actions == ActionsMode::Grid;
    let coverage = coverage_block(cells);
    let mut grid_verdict = point_verdict(&j, &coverage, |grid| GridCriteria {
        grid,
        samples_hold: sj.as_ref().map(|s| s.holds),
    });
    grid_verdict.holds = holds;
    let samples = samples.zip(sj.as_ref()).map(|(sc, sj)| {
        let coverage = coverage_block(sc);
        Samples {
            n: sc.len(),
            seed: opts.seed,
            method:
                "uniform over D: lcbc_sim Env::sample(D, n, seed), one seeded xoshiro256** stream"
                    .into(),
            points: point_blocks(sc, &sj.inside),
            candidates: grid_mode.then(|| candidates_block(sc, &sj.inside)),
            verdict: point_verdict(sj, &coverage, |c| c),
            coverage,
        }
    });
    let report = VerifyReport {
        command: "verify".into(),
        provider: opts.provider.as_str().into(),
        lcbc_version: env!("CARGO_PKG_VERSION").into(),
        env: env.id().as_str().into(),
        params: crate::params::params_json(env),
        bundle: BundleInfo {
            path: std::fs::canonicalize(&bundle.dir).unwrap_or_else(|_| bundle.dir.clone()),
            name: mf.name.clone(),
            format_version: mf.format_version,
            frame_size: mf.frame_size,
            history: mf.history,
            manifest_sha256: lcbc_core::bundle::sha256_hex(&manifest_bytes),
            files: mf.files.clone(),
        },
        grid: GridInfo {
            shape: axes.iter().map(|a| a.1.len()).collect(),
            cells: cells.len(),
            order: "row-major, first axis slowest".into(),
            axes: axes
                .iter()
                .map(|(name, v)| Axis {
                    name: (*name).into(),
                    points: v.len(),
                    first: v.first().copied(),
                    last: v.last().copied(),
                })
                .collect(),
        },
        seed: opts.seed,
        alpha: decimal(mf.alpha),
        condition: "b_next <= alpha * b_now, both finite (NaN is not ok)".into(),
        confidence: CONFIDENCE,
        history: HistoryInfo {
            length: mf.history,
            previous_action: opts.prev_action,
            method: "true dynamics integrated backwards under the constant previous action, checked by stepping forward".into(),
            failed: cells.history_ok.iter().filter(|ok| !**ok).count(),
        },
        points: point_blocks(cells, &j.inside),
        verdict: Verdict {
            fields: grid_verdict,
            grid_holds: j.holds,
            exit_code: if holds { EXIT_OK } else { EXIT_VIOLATED },
        },
        actions: ActionsInfo {
            mode: opts.actions.as_str().into(),
            grid_points: grid_mode.then_some(opts.grid_points),
            candidates: cells.n_candidates(),
            candidate_actions: cells.candidates.iter().map(|&v| decimal(v)).collect(),
            epsilon: decimal(cells.epsilon),
            epsilon_source: if mf.robust.is_some() {
                "the bundle's robust section"
            } else {
                "none: the bundle has no robust section, epsilon = 0"
            }
            .into(),
            robust: mf.robust.as_ref().map(|r| RobustInfo {
                epsilon: decimal(r.epsilon),
                delta: r.delta,
                n: r.n,
                calibration: r.calibration.clone(),
            }),
            robust_condition: "b_model_next + epsilon <= alpha * b_now, all finite (the monitor's check)".into(),
            true_condition: "b_true_next <= alpha * b_now, both finite".into(),
        },
        candidates: grid_mode.then(|| candidates_block(cells, &j.inside)),
        coverage,
        samples,
        params_check,
    };
    Ok((report, holds))
}

/// A verify run prepared from its options: every limit checked, the true
/// system and the bundle open, the points (grid cells, then samples) drawn.
pub(crate) struct Plan {
    /// Grid shape.
    pub(crate) shape: Vec<usize>,
    /// Grid cells (the samples follow them in `states`).
    pub(crate) n: usize,
    pub(crate) env: Env,
    pub(crate) params_check: Json,
    pub(crate) bundle: Bundle,
    pub(crate) axes: Vec<(&'static str, Vec<f64>)>,
    /// Candidate actions `[K, A]` (empty: π only).
    pub(crate) cands: Vec<f32>,
    /// Every point's state, `[n + samples, dim]`.
    pub(crate) states: Vec<f64>,
}

impl Plan {
    /// Cells and samples.
    pub(crate) fn points(&self) -> usize {
        self.states.len() / self.env.state_dim()
    }
}

/// Checks `opts` (every size before anything is allocated for it), opens the
/// true system and the bundle, and draws the points.
pub(crate) fn prepare(opts: &Options) -> Result<Plan> {
    // every size the caller controls is checked before anything is allocated
    // (or any bundle read): the grid first, as counts
    let shape = opts.grid.clone().unwrap_or_else(|| default_grid(opts.env));
    let n = grid_cells(&shape)?;
    if opts.threads == 0 || opts.batch == 0 {
        bail!("threads and batch (--threads, --batch) must be at least 1");
    }
    if opts.samples > MAX_SAMPLES {
        bail!(
            "at most {MAX_SAMPLES} samples (--samples), got {}",
            opts.samples
        );
    }
    let (env, params_source) = true_env(opts.env, opts.params.as_deref())?;
    let dir = opts.search.resolve(opts.bundle.as_deref(), opts.env)?;
    let bundle = bundles::open(&dir, opts.env)?;
    let params_check = check_params(&env, params_source, &bundle, opts.allow_params_mismatch)?;
    let axes = axes(&env, &shape)?;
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
    // the action grid and the samples: every limit is checked before allocating
    let a_dim = mf.action_dim;
    let cands = match opts.actions {
        ActionsMode::Policy => Vec::new(),
        ActionsMode::Grid => {
            if !(1..=MAX_GRID_POINTS).contains(&opts.grid_points) {
                bail!(
                    "the action grid (--grid-points) has 1 to {MAX_GRID_POINTS} points per action dim, got {}",
                    opts.grid_points
                );
            }
            let k = u32::try_from(a_dim)
                .ok()
                .and_then(|a| opts.grid_points.checked_pow(a))
                .filter(|&k| k <= MAX_CANDIDATES);
            let Some(k) = k else {
                bail!(
                    "the action grid of {} points per dim over {a_dim} action dims has more than {MAX_CANDIDATES} candidates",
                    opts.grid_points
                );
            };
            let pairs = n.saturating_add(opts.samples).saturating_mul(k);
            if pairs > MAX_PAIRS {
                bail!(
                    "--actions grid would check {pairs} (point, candidate) pairs ({} cells + {} samples, {k} candidates each); at most {MAX_PAIRS}: use a coarser --grid, fewer --samples or fewer --grid-points",
                    n,
                    opts.samples
                );
            }
            lcbc_core::filter::grid(&mf.action_low, &mf.action_high, opts.grid_points)
        }
    };
    if let Some(out) = &opts.out {
        // an output folder that cannot be made fails now, not after the sweep
        files::ensure_dir(out)?;
    }
    let mut states = grid_states(&axes);
    if opts.samples > 0 {
        states.extend(env.sample(SetKind::D, opts.samples, opts.seed)?);
    }
    Ok(Plan {
        shape,
        n,
        env,
        params_check,
        bundle,
        axes,
        cands,
        states,
    })
}

/// The outcome of the swept `cells` (all of the plan's points, in order):
/// the samples split off, the report and the verdict.
pub(crate) fn finish(
    opts: &Options,
    plan: Plan,
    mut cells: Cells,
    timing: Timing,
) -> Result<Outcome> {
    let samples_n = cells.len().saturating_sub(plan.n);
    let mut samples = (samples_n > 0).then(|| cells.split_off(plan.n));
    cells.shape = plan.shape.clone();
    if let Some(s) = samples.as_mut() {
        s.shape = vec![samples_n];
    }
    let (report, holds) = build_report(
        opts,
        &plan.bundle,
        &plan.env,
        &plan.axes,
        &cells,
        samples.as_ref(),
        plan.params_check,
    )?;
    Ok(Outcome {
        report,
        cells,
        samples,
        env: plan.env,
        axes: plan.axes,
        files: None,
        timing,
        holds,
    })
}

/// Runs a whole verify: the sweep and the report (the files are lcbc-report's).
pub fn verify(opts: &Options, progress: &dyn Progress) -> Result<Outcome> {
    let t0 = Instant::now();
    let plan = prepare(opts)?;
    let total_points = plan.points();
    progress.start("verify", total_points as u64);
    let t_load = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let swept = sweep(
        opts,
        &plan.bundle,
        &plan.env,
        &plan.states,
        &plan.cands,
        progress,
    );
    progress.finish();
    let (cells, session_s) = swept?;
    let sweep_s = t1.elapsed().as_secs_f64();
    let timing = Timing {
        seconds: t0.elapsed().as_secs_f64(),
        setup_seconds: t_load,
        sweep_seconds: sweep_s,
        onnx_session_seconds: session_s,
        cells_per_second: total_points as f64 / sweep_s.max(1e-9),
        threads: opts.threads,
        batch: opts.batch,
    };
    finish(opts, plan, cells, timing)
}

/// The default number of worker threads.
pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn nan_is_an_error_not_a_pass() {
        assert_eq!(Status::of(1.0, 0.5, 0.9, true), Status::Pass);
        assert_eq!(Status::of(-1.0, -0.5, 0.9, true), Status::Violation);
        assert_eq!(Status::of(f32::NAN, 0.5, 0.9, true), Status::Error);
        assert_eq!(Status::of(1.0, f32::NAN, 0.9, true), Status::Error);
        assert_eq!(Status::of(1.0, 0.5, 0.9, false), Status::Error);
    }
}
