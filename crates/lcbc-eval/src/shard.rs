//! Sharded verify: `--shard K/N` evaluates a deterministic slice of a verify
//! run's points and keeps their raw values in a [`Partial`]; [`merge`] puts
//! the partials of all N shards together into the [`Outcome`] one process
//! gives, bit for bit.
//!
//! The points are the run's grid cells, then its samples, as one list of T
//! (the order [`crate::verify`] sweeps them in); shard K of N holds the points
//! `[⌊T·K/N⌋, ⌊T·(K+1)/N⌋)`, so every point is in exactly one shard and a
//! shard may hold none (N > T). Each point's values do not depend on which
//! other points share its batch (the models are batch-invariant), so the
//! merged values are the single run's, and everything after the sweep (sets,
//! statuses, the report) is computed by the same code.
//!
//! A partial records the run it belongs to ([`RunKey`]: the lcbc version, the
//! bundle's manifest hash, the env, the true parameters, the grid, the seed,
//! the samples, the actions mode); merging refuses partials of different
//! runs, of different shard counts, and a shard missing or given twice.
//! Floats are stored as their bits, so NaN and every value round-trip.

use crate::report::Timing;
use crate::verify::{finish, prepare, sweep, ActionsMode, Cells, Options, Outcome};
use crate::{bundles, progress::Progress};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The format tag of `partial.json`.
pub const FORMAT: &str = "lcbc-verify-partial/1";
/// The largest `partial.json` [`read`] accepts.
pub const MAX_PARTIAL_BYTES: u64 = 1 << 33;
/// Most shards of one run.
pub const MAX_SHARDS: usize = 1 << 20;

/// Shard `k` of `n` (0-based): `--shard K/N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard, `0..n`.
    pub k: usize,
    /// The number of shards.
    pub n: usize,
}

impl Shard {
    /// A checked shard: `n` in `1..=MAX_SHARDS`, `k < n`.
    pub fn new(k: usize, n: usize) -> Result<Shard> {
        if n == 0 || n > MAX_SHARDS || k >= n {
            bail!("a shard is K/N with 0 <= K < N <= {MAX_SHARDS} (e.g. --shard 0/4), got {k}/{n}");
        }
        Ok(Shard { k, n })
    }

    /// The points `[start, end)` of this shard among `total`.
    pub fn range(self, total: usize) -> (usize, usize) {
        let at = |k: usize| (total as u128 * k as u128 / self.n as u128) as usize;
        (at(self.k), at(self.k + 1))
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Shard, String> {
        let parsed = s
            .split_once('/')
            .and_then(|(k, n)| Some((k.trim().parse().ok()?, n.trim().parse().ok()?)));
        match parsed {
            Some((k, n)) => Shard::new(k, n).map_err(|e| e.to_string()),
            None => Err(format!("`{s}` is not a shard: expected K/N, e.g. 0/4")),
        }
    }
}

/// What makes two partials parts of the same run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunKey {
    /// The lcbc version that swept them.
    pub lcbc_version: String,
    /// The env.
    pub env: String,
    /// The bundle folder (canonical).
    pub bundle: PathBuf,
    /// The sha256 of its manifest (which holds every model file's hash).
    pub manifest_sha256: String,
    /// The grid shape.
    pub grid: Vec<usize>,
    /// The seed of the samples.
    pub seed: u64,
    /// The samples.
    pub samples: usize,
    /// The histories' previous action (bits of the f64).
    pub prev_action_bits: u64,
    /// `policy` or `grid`.
    pub actions: String,
    /// Candidates per action dim.
    pub grid_points: usize,
    /// The true system's parameters as given (`--params`), if any.
    pub params: Option<String>,
    /// The resolved true parameters.
    pub true_params: crate::Json,
    /// Whether a mismatch with the bundle's parameters was allowed.
    pub allow_params_mismatch: bool,
    /// Where the models ran (`cpu`, `cuda`): shards of one run share it.
    pub provider: String,
    /// All points of the run (cells and samples).
    pub points: usize,
}

/// The raw values of one shard's points (floats as bits).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Values {
    history: Vec<u64>,
    history_ok: Vec<bool>,
    b_now: Vec<u32>,
    action: Vec<u32>,
    b_next_model: Vec<u32>,
    b_next_true: Vec<u32>,
    next_states: Vec<u64>,
    cand_b_model: Vec<u32>,
    cand_b_true: Vec<u32>,
}

/// One shard's result: `partial.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Partial {
    /// [`FORMAT`].
    pub format: String,
    /// The run.
    pub key: RunKey,
    /// This shard.
    pub shard: Shard,
    /// Its points `[start, end)`.
    pub start: usize,
    /// End of its points (exclusive).
    pub end: usize,
    /// Its sweep's wall time.
    pub sweep_seconds: f64,
    /// Its time inside ONNX Runtime.
    pub onnx_session_seconds: f64,
    /// The values.
    pub values: Values,
}

fn bits32(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}
fn bits64(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}
fn from32(v: &[u32]) -> Vec<f32> {
    v.iter().map(|&x| f32::from_bits(x)).collect()
}
fn from64(v: &[u64]) -> Vec<f64> {
    v.iter().map(|&x| f64::from_bits(x)).collect()
}

fn run_key(opts: &Options, plan: &crate::verify::Plan) -> Result<RunKey> {
    let dir = &plan.bundle.dir;
    let manifest = std::fs::read(dir.join("manifest.json"))
        .with_context(|| format!("cannot read {}", dir.join("manifest.json").display()))?;
    Ok(RunKey {
        lcbc_version: env!("CARGO_PKG_VERSION").into(),
        env: plan.env.id().as_str().into(),
        bundle: std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone()),
        manifest_sha256: lcbc_core::bundle::sha256_hex(&manifest),
        grid: plan.shape.clone(),
        seed: opts.seed,
        samples: opts.samples,
        prev_action_bits: opts.prev_action.to_bits(),
        actions: opts.actions.as_str().into(),
        grid_points: opts.grid_points,
        params: opts.params.clone(),
        true_params: crate::params::params_json(&plan.env),
        allow_params_mismatch: opts.allow_params_mismatch,
        provider: opts.provider.as_str().into(),
        points: plan.points(),
    })
}

/// Sweeps shard `shard` of the run `opts` describes (its `out` is only
/// checked to be creatable): its points' values.
pub fn verify_shard(opts: &Options, shard: Shard, progress: &dyn Progress) -> Result<Partial> {
    let shard = Shard::new(shard.k, shard.n)?;
    let plan = prepare(opts)?;
    let key = run_key(opts, &plan)?;
    let (start, end) = shard.range(plan.points());
    let dim = plan.env.state_dim();
    progress.start("verify", (end - start) as u64);
    let t = Instant::now();
    let swept = sweep(
        opts,
        &plan.bundle,
        &plan.env,
        &plan.states[start * dim..end * dim],
        &plan.cands,
        progress,
    );
    progress.finish();
    let (c, session_s) = swept?;
    Ok(Partial {
        format: FORMAT.into(),
        key,
        shard,
        start,
        end,
        sweep_seconds: t.elapsed().as_secs_f64(),
        onnx_session_seconds: session_s,
        values: Values {
            history: bits64(&c.history),
            history_ok: c.history_ok,
            b_now: bits32(&c.b_now),
            action: bits32(&c.action),
            b_next_model: bits32(&c.b_next_model),
            b_next_true: bits32(&c.b_next_true),
            next_states: bits64(&c.next_states),
            cand_b_model: bits32(&c.cand_b_model),
            cand_b_true: bits32(&c.cand_b_true),
        },
    })
}

/// Reads `<dir>/partial.json` (or `dir` itself when it is the file).
pub fn read(dir: &Path) -> Result<Partial> {
    let file = if dir.is_dir() {
        dir.join("partial.json")
    } else {
        dir.to_path_buf()
    };
    let meta = std::fs::metadata(&file)
        .with_context(|| format!("cannot read the partial report {}", file.display()))?;
    if !meta.is_file() || meta.len() > MAX_PARTIAL_BYTES {
        bail!(
            "{} is not a partial report: a regular file of at most {MAX_PARTIAL_BYTES} bytes is expected",
            file.display()
        );
    }
    let bytes = std::fs::read(&file)
        .with_context(|| format!("cannot read the partial report {}", file.display()))?;
    let p: Partial = serde_json::from_slice(&bytes)
        .with_context(|| format!("{} is not a partial verify report", file.display()))?;
    if p.format != FORMAT {
        bail!(
            "{}: format {:?}, this lcbc reads {FORMAT:?} (partials from another version)",
            file.display(),
            p.format
        );
    }
    Ok(p)
}

/// The field of `a` and `b` that differs, for the refusal's message.
fn differs(a: &RunKey, b: &RunKey) -> &'static str {
    if a.lcbc_version != b.lcbc_version {
        "lcbc version"
    } else if a.env != b.env {
        "env"
    } else if a.bundle != b.bundle || a.manifest_sha256 != b.manifest_sha256 {
        "bundle"
    } else if a.grid != b.grid {
        "grid"
    } else if a.seed != b.seed {
        "seed"
    } else if a.samples != b.samples {
        "samples"
    } else if a.actions != b.actions || a.grid_points != b.grid_points {
        "actions"
    } else if a.prev_action_bits != b.prev_action_bits {
        "previous action"
    } else if a.provider != b.provider {
        "provider"
    } else {
        "true parameters"
    }
}

/// Merges the partials of every shard of one run into that run's outcome
/// (`out` is where the caller will write its files; only recorded). Refuses
/// partials of different runs or shard counts, and missing or repeated shards.
pub fn merge(
    parts: Vec<Partial>,
    out: Option<PathBuf>,
    search: &bundles::Search,
) -> Result<Outcome> {
    let t0 = Instant::now();
    let Some(first) = parts.first() else {
        bail!("nothing to merge: give the folders of every shard's partial.json");
    };
    let (key, n) = (first.key.clone(), first.shard.n);
    if n == 0 || n > MAX_SHARDS {
        bail!("partial 0 says it is one of {n} shards: a run has 1 to {MAX_SHARDS}");
    }
    let mut seen = vec![None::<usize>; n];
    for (i, p) in parts.iter().enumerate() {
        if p.key != key {
            bail!(
                "partial {i} is from another run than partial 0: its {} differs",
                differs(&key, &p.key)
            );
        }
        if p.shard.n != n {
            bail!(
                "partial {i} is shard {}/{} but partial 0 is one of {n} shards: all must come from one split",
                p.shard.k,
                p.shard.n
            );
        }
        let k = p.shard.k;
        if k >= n {
            bail!("partial {i}: shard {k}/{n} does not exist");
        }
        if let Some(j) = seen[k] {
            bail!("shard {k}/{n} is given more than once (partials {j} and {i})");
        }
        seen[k] = Some(i);
        if (p.start, p.end) != p.shard.range(key.points) {
            bail!(
                "partial {i}: its points {}..{} are not shard {k}/{n}'s",
                p.start,
                p.end
            );
        }
    }
    let missing: Vec<usize> = (0..n).filter(|&k| seen[k].is_none()).collect();
    if !missing.is_empty() {
        let shown: Vec<String> = missing.iter().take(8).map(|k| format!("{k}/{n}")).collect();
        bail!(
            "{} of {n} shards are missing: {}{}",
            missing.len(),
            shown.join(", "),
            if missing.len() > shown.len() {
                ", …"
            } else {
                ""
            }
        );
    }
    let opts = Options {
        env: key
            .env
            .parse()
            .map_err(|e: lcbc_sim::SimError| anyhow::anyhow!(e))?,
        bundle: Some(key.bundle.clone()),
        grid: Some(key.grid.clone()),
        seed: key.seed,
        prev_action: f64::from_bits(key.prev_action_bits),
        batch: 1,
        threads: 1,
        out,
        search: search.clone(),
        actions: key
            .actions
            .parse::<ActionsMode>()
            .map_err(|e| anyhow::anyhow!(e))?,
        grid_points: key.grid_points,
        samples: key.samples,
        params: key.params.clone(),
        allow_params_mismatch: key.allow_params_mismatch,
        provider: key
            .provider
            .parse()
            .map_err(|e: String| anyhow::anyhow!(e))?,
    };
    let mut plan = prepare(&opts)?;
    let now = run_key(&opts, &plan)?;
    if now != key {
        bail!(
            "the partials' run cannot be reproduced here: its {} differs (was the bundle changed?)",
            differs(&key, &now)
        );
    }
    let (h, dim) = (plan.bundle.manifest.history, plan.env.state_dim());
    let k_cands = plan.cands.len() / plan.bundle.manifest.action_dim.max(1);
    let points = plan.points();
    let states = std::mem::take(&mut plan.states);
    let mut cells = Cells::for_points(&plan.bundle.manifest, dim, states, plan.cands.clone());
    let (mut sweep_s, mut session_s) = (0.0, 0.0);
    let mut order: Vec<&Partial> = parts.iter().collect();
    order.sort_by_key(|p| p.shard.k);
    for p in order {
        let m = p.end - p.start;
        let v = &p.values;
        let lens_ok = v.history.len() == m * h * dim
            && v.history_ok.len() == m
            && [&v.b_now, &v.action, &v.b_next_model, &v.b_next_true]
                .iter()
                .all(|x| x.len() == m)
            && v.next_states.len() == m * dim
            && v.cand_b_model.len() == m * k_cands
            && v.cand_b_true.len() == m * k_cands;
        if !lens_ok {
            bail!(
                "shard {}/{n}: its values do not fit its {m} points",
                p.shard.k
            );
        }
        cells.history.extend(from64(&v.history));
        cells.history_ok.extend(&v.history_ok);
        cells.b_now.extend(from32(&v.b_now));
        cells.action.extend(from32(&v.action));
        cells.b_next_model.extend(from32(&v.b_next_model));
        cells.b_next_true.extend(from32(&v.b_next_true));
        cells.next_states.extend(from64(&v.next_states));
        cells.cand_b_model.extend(from32(&v.cand_b_model));
        cells.cand_b_true.extend(from32(&v.cand_b_true));
        sweep_s += p.sweep_seconds;
        session_s += p.onnx_session_seconds;
    }
    cells.derive(&plan.env);
    let timing = Timing {
        seconds: t0.elapsed().as_secs_f64(),
        setup_seconds: 0.0,
        sweep_seconds: sweep_s,
        onnx_session_seconds: session_s,
        cells_per_second: points as f64 / sweep_s.max(1e-9),
        threads: n,
        batch: 0,
    };
    finish(&opts, plan, cells, timing)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_every_point_once() {
        for total in [0usize, 1, 5, 41, 10_201] {
            for n in [1usize, 2, 3, 7, 64] {
                let mut next = 0;
                for k in 0..n {
                    let (a, b) = Shard { k, n }.range(total);
                    assert_eq!(a, next, "{total} {k}/{n}");
                    assert!(b >= a);
                    next = b;
                }
                assert_eq!(next, total);
            }
        }
    }

    #[test]
    fn shard_specs_parse() {
        assert_eq!("1/4".parse::<Shard>().unwrap(), Shard { k: 1, n: 4 });
        for bad in ["4/4", "0/0", "1", "a/b", "-1/3", "1/2/3"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }
}
