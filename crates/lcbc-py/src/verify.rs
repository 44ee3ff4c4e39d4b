//! `lcbc.verify(...)`: the CLI's command as a Python function returning the
//! same report as a dict, plus numpy arrays (`simulate.rs` does `lcbc.simulate`).
//!
//! A thin layer over [`lcbc_report::verify::run`] (lcbc-eval's verify and the
//! files of `out`, run with the GIL released).
//! The report dict is exactly what `report.json` holds, plus `timing` (and
//! `files` with `out`), `cells`, a dict of per-cell arrays, and `sample_cells`
//! (the same arrays per sample, only with `samples`). Errors map
//! in one place ([`cli_err`]): a bad bundle (or a bundle argument that is
//! neither a folder nor a shipped bundle's name) is `lcbc.BundleError`, a missing
//! ONNX Runtime `lcbc.RuntimeLoadError`, any other core error the class the
//! Monitor would raise for it (a failing model `lcbc.InferenceError`, ...),
//! anything else (bad arguments, a missing shipped bundle, I/O) `ValueError`.

use std::path::PathBuf;

use lcbc_eval::grid::grid_index;
use lcbc_eval::shard::Shard;
use lcbc_eval::verify::{self as verify_cli, Cells};
use lcbc_sim::EnvId;
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use pythonize::pythonize;

use crate::error::cli_err;

/// The true system's parameters, a dict (or its JSON text), as JSON text for
/// the CLI's checks (`verify` and `simulate`).
pub(crate) fn params_text(
    py: Python<'_>,
    params: Option<&Bound<'_, PyAny>>,
) -> PyResult<Option<String>> {
    Ok(match params {
        None => None,
        Some(p) if p.is_none() => None,
        Some(p) => match p.extract::<String>() {
            Ok(text) => Some(text),
            Err(_) => {
                if !p.is_instance_of::<PyDict>() {
                    return Err(PyTypeError::new_err(
                        "params must be a dict of the true system's parameters, e.g. {\"dt\": 0.05}",
                    ));
                }
                Some(
                    py.import("json")?
                        .call_method1("dumps", (p,))?
                        .extract::<String>()?,
                )
            }
        },
    })
}

fn env_id(name: &str) -> PyResult<EnvId> {
    name.parse()
        .map_err(|e: lcbc_sim::SimError| crate::error::input_error(e.to_string()))
}

fn cells_dict<'py>(py: Python<'py>, c: &Cells) -> PyResult<Bound<'py, PyDict>> {
    let (n, dim, h) = (c.len(), c.dim, c.history_len);
    let d = PyDict::new(py);
    let nd = c.shape.len();
    let mut idx = Vec::with_capacity(n * nd);
    for i in 0..n {
        idx.extend(grid_index(i, &c.shape).into_iter().map(|v| v as i64));
    }
    d.set_item("shape", c.shape.clone())?;
    d.set_item("index", crate::convert::array(py, &[n, nd], idx)?)?;
    d.set_item(
        "states",
        crate::convert::array(py, &[n, dim], c.states.clone())?,
    )?;
    d.set_item(
        "history",
        crate::convert::array(py, &[n, h, dim], c.history.clone())?,
    )?;
    d.set_item(
        "history_ok",
        crate::convert::array(py, &[n], c.history_ok.clone())?,
    )?;
    d.set_item("in_c", crate::convert::array(py, &[n], c.in_c.clone())?)?;
    d.set_item("in_u", crate::convert::array(py, &[n], c.in_u.clone())?)?;
    d.set_item("b_now", crate::convert::array(py, &[n], c.b_now.clone())?)?;
    d.set_item(
        "action",
        crate::convert::array(py, &[n, 1], c.action.clone())?,
    )?;
    d.set_item(
        "b_next_model",
        crate::convert::array(py, &[n], c.b_next_model.clone())?,
    )?;
    d.set_item(
        "b_next_true",
        crate::convert::array(py, &[n], c.b_next_true.clone())?,
    )?;
    d.set_item(
        "next_states",
        crate::convert::array(py, &[n, dim], c.next_states.clone())?,
    )?;
    d.set_item(
        "margin_model",
        crate::convert::array(py, &[n], c.margin(&c.b_next_model))?,
    )?;
    d.set_item(
        "margin_true",
        crate::convert::array(py, &[n], c.margin(&c.b_next_true))?,
    )?;
    let codes = |s: &[verify_cli::Status]| s.iter().map(|x| x.code()).collect::<Vec<i8>>();
    d.set_item(
        "status_model",
        crate::convert::array(py, &[n], codes(&c.status_model))?,
    )?;
    d.set_item(
        "status_true",
        crate::convert::array(py, &[n], codes(&c.status_true))?,
    )?;
    d.set_item("viable", crate::convert::array(py, &[n], c.viable.clone())?)?;
    let k = c.n_candidates();
    if k > 0 {
        let a = c.action_dim.max(1);
        d.set_item(
            "candidates",
            crate::convert::array(py, &[k, a], c.candidates.clone())?,
        )?;
        d.set_item(
            "cand_b_model",
            crate::convert::array(py, &[n, k], c.cand_b_model.clone())?,
        )?;
        d.set_item(
            "cand_b_true",
            crate::convert::array(py, &[n, k], c.cand_b_true.clone())?,
        )?;
        let flags = |f: &dyn Fn(usize, usize) -> bool| -> Vec<bool> {
            (0..n * k).map(|r| f(r / k, r % k)).collect()
        };
        d.set_item(
            "robust_ok",
            crate::convert::array(py, &[n, k], flags(&|i, j| c.robust_ok(i, j)))?,
        )?;
        d.set_item(
            "true_ok",
            crate::convert::array(py, &[n, k], flags(&|i, j| c.true_ok(i, j)))?,
        )?;
    }
    Ok(d)
}

/// A grid as counts (`(101, 101)`) or as the command line writes it (`"101x101"`).
fn grid_counts(g: &Bound<'_, PyAny>) -> PyResult<Vec<usize>> {
    if let Ok(text) = g.extract::<String>() {
        return text
            .parse::<verify_cli::GridSpec>()
            .map(|s| s.0)
            .map_err(crate::error::input_error);
    }
    let counts: Vec<i64> = g.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "grid must be a sequence of counts such as (101, 101) or a string such as \"101x101\", \
             got {}",
            g.get_type().name().map_or_else(|_| "?".to_string(), |n| n.to_string())
        ))
    })?;
    counts
        .iter()
        .map(|&n| {
            usize::try_from(n)
                .ok()
                .filter(|&n| n >= 1)
                .ok_or_else(|| crate::error::input_error("grid counts must be >= 1"))
        })
        .collect()
}

/// Checks the barrier certificate of a bundle over a state grid (as `lcbc
/// verify`); returns the report dict with `timing`, `files` (with `out`),
/// `cells` (per-cell numpy arrays; statuses 0 pass, 1 violation, 2 error)
/// and `sample_cells` (per sample, only with `samples`). `actions` is `"policy"` or
/// `"grid"`, `grid_points` the candidates per action dim, `samples` the
/// number of seeded random states from D. `params` (a dict) states the true
/// system's parameters (default: lcbc-sim's); a mismatch with the bundle's
/// `env.params` raises `ValueError` unless `allow_params_mismatch`.
#[pyfunction]
#[pyo3(signature = (env, bundle=None, grid=None, seed=0, prev_action=0.0, batch=8, threads=None, out=None, progress=false, actions="policy", grid_points=None, samples=0, params=None, allow_params_mismatch=false, shard=None, provider="cpu"))]
#[allow(clippy::too_many_arguments)]
fn verify<'py>(
    py: Python<'py>,
    env: &str,
    bundle: Option<PathBuf>,
    grid: Option<&Bound<'py, PyAny>>,
    seed: i128,
    prev_action: f64,
    batch: i64,
    threads: Option<i64>,
    out: Option<PathBuf>,
    progress: bool,
    actions: &str,
    grid_points: Option<i64>,
    samples: i64,
    params: Option<&Bound<'py, PyAny>>,
    allow_params_mismatch: bool,
    shard: Option<(i64, i64)>,
    provider: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let provider: lcbc_core::Provider = provider.parse().map_err(crate::error::input_error)?;
    let shard = shard
        .map(|(k, n)| {
            let k = usize::try_from(k)
                .map_err(|_| crate::error::input_error("shard K must be >= 0"))?;
            let n = usize::try_from(n)
                .map_err(|_| crate::error::input_error("shard N must be >= 1"))?;
            Shard::new(k, n).map_err(cli_err)
        })
        .transpose()?;
    let params = params_text(py, params)?;
    let actions: verify_cli::ActionsMode = actions.parse().map_err(crate::error::input_error)?;
    // set with actions="policy" it would be ignored: refused instead
    if let (Some(g), verify_cli::ActionsMode::Policy) = (grid_points, actions) {
        return Err(crate::error::input_error(format!(
            "grid_points={g} sets the candidates of actions=\"grid\"; actions=\"policy\" checks none"
        )));
    }
    let grid_points = grid_points.unwrap_or(verify_cli::DEFAULT_GRID_POINTS as i64);
    let grid_points = usize::try_from(grid_points)
        .ok()
        .filter(|&g| (1..=verify_cli::MAX_GRID_POINTS).contains(&g))
        .ok_or_else(|| {
            crate::error::input_error(format!(
                "grid_points must be in 1..={}, got {grid_points}",
                verify_cli::MAX_GRID_POINTS
            ))
        })?;
    let samples = usize::try_from(samples)
        .ok()
        .filter(|&s| s <= verify_cli::MAX_SAMPLES)
        .ok_or_else(|| {
            crate::error::input_error(format!(
                "samples must be in 0..={}, got {samples}",
                verify_cli::MAX_SAMPLES
            ))
        })?;
    let grid = match grid {
        None => None,
        Some(g) if g.is_none() => None,
        Some(g) => Some(grid_counts(g)?),
    };
    let count = |v: i64, name: &str| {
        usize::try_from(v)
            .ok()
            .filter(|&n| n >= 1)
            .ok_or_else(|| crate::error::input_error(format!("{name} must be >= 1")))
    };
    let opts = verify_cli::Options {
        env: env_id(env)?,
        bundle,
        grid,
        seed: crate::error::seed_arg(seed)?,
        prev_action,
        batch: count(batch, "batch")?,
        threads: match threads {
            Some(t) => count(t, "threads")?,
            None => verify_cli::default_threads(),
        },
        out,
        search: crate::search(),
        provider,
        actions,
        grid_points,
        samples,
        params,
        allow_params_mismatch,
    };
    let bar = crate::progress::Stderr::new(progress);
    if let Some(shard) = shard {
        let p = py
            .detach(|| lcbc_report::verify::run_shard(&opts, shard, &bar))
            .map_err(cli_err)?;
        let d = PyDict::new(py);
        d.set_item("shard", (p.shard.k, p.shard.n))?;
        d.set_item("points", (p.start, p.end))?;
        d.set_item("of_points", p.key.points)?;
        d.set_item(
            "partial_json",
            opts.out.as_ref().map(|o| o.join("partial.json")),
        )?;
        d.set_item("sweep_seconds", p.sweep_seconds)?;
        return Ok(d);
    }
    let o = py
        .detach(|| lcbc_report::verify::run(&opts, &bar))
        .map_err(cli_err)?;
    outcome_dict(py, &o)
}

/// Merges the partial reports of every shard of one verify run (each a
/// shard's `out` folder or its `partial.json`) into the report, files (with
/// `out`) and arrays a single run gives, exactly as `verify` returns them.
/// A missing, repeated or foreign shard raises `ValueError`.
#[pyfunction]
#[pyo3(signature = (dirs, out=None))]
fn verify_merge<'py>(
    py: Python<'py>,
    dirs: Vec<PathBuf>,
    out: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let search = crate::search();
    let o = py
        .detach(|| lcbc_report::verify::merge(&dirs, out.as_deref(), &search))
        .map_err(cli_err)?;
    outcome_dict(py, &o)
}

/// What `verify` and `verify_merge` return: the report with `timing`, `files`
/// and the per-cell (and per-sample) arrays.
fn outcome_dict<'py>(py: Python<'py>, o: &verify_cli::Outcome) -> PyResult<Bound<'py, PyDict>> {
    // the typed report straight to Python objects (pythonize: no JSON text in between)
    let d = pythonize(py, &o.report)?.cast_into::<PyDict>()?;
    d.set_item("timing", pythonize(py, &o.timing)?)?;
    if let Some(f) = &o.files {
        d.set_item("files", pythonize(py, f)?)?;
    }
    d.set_item("cells", cells_dict(py, &o.cells)?)?;
    if let Some(s) = &o.samples {
        d.set_item("sample_cells", cells_dict(py, s)?)?;
    }
    Ok(d)
}

/// Registers `verify`, and the wheel's `lcbc/models` folder as
/// a place to find the shipped bundles.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    if let Ok(pkg) = py
        .import("sys")
        .and_then(|s| s.getattr("modules")?.get_item("lcbc"))
    {
        if let Ok(file) = pkg.getattr("__file__").and_then(|f| f.extract::<PathBuf>()) {
            if let Some(dir) = file.parent() {
                crate::add_search_dir(dir.join("models"));
            }
        }
    }
    m.add_function(wrap_pyfunction!(verify, m)?)?;
    m.add_function(wrap_pyfunction!(verify_merge, m)?)?;
    Ok(())
}
