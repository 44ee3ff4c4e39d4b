//! `lcbc.verify(...)` and `lcbc.simulate(...)`: the CLI's commands as Python
//! functions returning the same report as a dict, plus numpy arrays.
//!
//! A thin layer over [`lcbc_cli::verify::verify`] and
//! [`lcbc_cli::simulate::simulate`] (run with the GIL released). The report
//! dict is exactly what `report.json` / `summary.json` hold; `verify` adds
//! `timing` (and `files` with `out`) and `cells`, a dict of per-cell arrays;
//! `simulate` adds `trajectories`, one dict of arrays per episode. Errors map
//! in one place ([`cli_err`]): a bad bundle is `lcbc.BundleError`, a missing
//! ONNX Runtime `lcbc.RuntimeLoadError`, any other core error the class the
//! Monitor would raise for it (a failing model `lcbc.InferenceError`, ...),
//! anything else (bad arguments, a missing shipped bundle, I/O) `ValueError`.

use std::path::PathBuf;

use lcbc_cli::simulate::{self as sim_cli, ControllerKind};
use lcbc_cli::verify::{self as verify_cli, Cells};
use lcbc_sim::{EnvId, SetKind};
use numpy::ndarray::{ArrayD, IxDyn};
use numpy::IntoPyArray;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::monitor::{core_err_with, BundleError, RuntimeLoadError};

/// The one place CLI errors become Python exceptions.
fn cli_err(e: lcbc_cli::Error) -> PyErr {
    let msg = format!("{e:#}");
    for cause in e.chain() {
        if cause.downcast_ref::<lcbc_core::BundleError>().is_some() {
            return BundleError::new_err(msg);
        }
        if cause.downcast_ref::<lcbc_core::RuntimeError>().is_some() {
            return RuntimeLoadError::new_err(msg);
        }
        if let Some(core) = cause.downcast_ref::<lcbc_core::Error>() {
            return core_err_with(core, msg);
        }
    }
    PyValueError::new_err(msg)
}

fn json_to_py<'py>(py: Python<'py>, v: &lcbc_cli::Json) -> PyResult<Bound<'py, PyAny>> {
    let text = v.to_string();
    py.import("json")?.call_method1("loads", (text,))
}

fn arr<'py, T: numpy::Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let a = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py).into_any())
}

fn env_id(name: &str) -> PyResult<EnvId> {
    name.parse()
        .map_err(|e: lcbc_sim::SimError| PyValueError::new_err(e.to_string()))
}

fn cells_dict<'py>(py: Python<'py>, c: &Cells) -> PyResult<Bound<'py, PyDict>> {
    let (n, dim, h) = (c.len(), c.dim, c.history_len);
    let d = PyDict::new(py);
    let nd = c.shape.len();
    let mut idx = Vec::with_capacity(n * nd);
    for i in 0..n {
        let mut rem = i;
        let mut v = vec![0i64; nd];
        for (k, s) in c.shape.iter().enumerate().rev() {
            v[k] = (rem % s) as i64;
            rem /= s;
        }
        idx.extend(v);
    }
    d.set_item("shape", c.shape.clone())?;
    d.set_item("index", arr(py, idx, &[n, nd])?)?;
    d.set_item("states", arr(py, c.states.clone(), &[n, dim])?)?;
    d.set_item("history", arr(py, c.history.clone(), &[n, h, dim])?)?;
    d.set_item("history_ok", arr(py, c.history_ok.clone(), &[n])?)?;
    d.set_item("in_c", arr(py, c.in_c.clone(), &[n])?)?;
    d.set_item("in_u", arr(py, c.in_u.clone(), &[n])?)?;
    d.set_item("b_now", arr(py, c.b_now.clone(), &[n])?)?;
    d.set_item("action", arr(py, c.action.clone(), &[n, 1])?)?;
    d.set_item("b_next_model", arr(py, c.b_next_model.clone(), &[n])?)?;
    d.set_item("b_next_true", arr(py, c.b_next_true.clone(), &[n])?)?;
    d.set_item("next_states", arr(py, c.next_states.clone(), &[n, dim])?)?;
    d.set_item("margin_model", arr(py, c.margin(&c.b_next_model), &[n])?)?;
    d.set_item("margin_true", arr(py, c.margin(&c.b_next_true), &[n])?)?;
    let codes = |s: &[verify_cli::Status]| s.iter().map(|x| x.code()).collect::<Vec<i8>>();
    d.set_item("status_model", arr(py, codes(&c.status_model), &[n])?)?;
    d.set_item("status_true", arr(py, codes(&c.status_true), &[n])?)?;
    Ok(d)
}

/// A grid as counts (`(101, 101)`) or as the command line writes it (`"101x101"`).
fn grid_counts(g: &Bound<'_, PyAny>) -> PyResult<Vec<usize>> {
    if let Ok(text) = g.extract::<String>() {
        return text
            .parse::<verify_cli::GridSpec>()
            .map(|s| s.0)
            .map_err(PyValueError::new_err);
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
                .ok_or_else(|| PyValueError::new_err("grid counts must be >= 1"))
        })
        .collect()
}

/// Checks the barrier certificate of a bundle over a state grid (as `lcbc
/// verify`); returns the report dict with `timing`, `files` (with `out`) and
/// `cells` (per-cell numpy arrays; statuses 0 pass, 1 violation, 2 error).
#[pyfunction]
#[pyo3(signature = (env, bundle=None, grid=None, seed=0, prev_action=0.0, batch=8, threads=None, out=None, progress=false))]
#[allow(clippy::too_many_arguments)]
fn verify<'py>(
    py: Python<'py>,
    env: &str,
    bundle: Option<PathBuf>,
    grid: Option<&Bound<'py, PyAny>>,
    seed: u64,
    prev_action: f64,
    batch: i64,
    threads: Option<i64>,
    out: Option<PathBuf>,
    progress: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let grid = match grid {
        None => None,
        Some(g) if g.is_none() => None,
        Some(g) => Some(grid_counts(g)?),
    };
    let count = |v: i64, name: &str| {
        usize::try_from(v)
            .ok()
            .filter(|&n| n >= 1)
            .ok_or_else(|| PyValueError::new_err(format!("{name} must be >= 1")))
    };
    let opts = verify_cli::Options {
        env: env_id(env)?,
        bundle,
        grid,
        seed,
        prev_action,
        batch: count(batch, "batch")?,
        threads: match threads {
            Some(t) => count(t, "threads")?,
            None => verify_cli::default_threads(),
        },
        out,
        progress,
    };
    let o = py.detach(|| verify_cli::verify(&opts)).map_err(cli_err)?;
    let d = json_to_py(py, &o.report)?.cast_into::<PyDict>()?;
    d.set_item("timing", json_to_py(py, &o.timing)?)?;
    if let Some(f) = &o.files {
        d.set_item("files", json_to_py(py, f)?)?;
    }
    d.set_item("cells", cells_dict(py, &o.cells)?)?;
    Ok(d)
}

/// Runs closed-loop episodes (as `lcbc simulate`); returns the summary dict
/// with `trajectories`: per episode `states (T+1, dim)`, `actions (T,)`,
/// `b (T+1,)` (NaN without a bundle), `overridden (T,)`, `reasons`.
#[pyfunction]
#[pyo3(signature = (env, controller="filtered", init="D", episodes=10, steps=200, seed=0, bundle=None, out=None, gif_size=128, progress=false))]
#[allow(clippy::too_many_arguments)]
fn simulate<'py>(
    py: Python<'py>,
    env: &str,
    controller: &str,
    init: &str,
    episodes: i64,
    steps: i64,
    seed: u64,
    bundle: Option<PathBuf>,
    out: Option<PathBuf>,
    gif_size: i64,
    progress: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let controller = match controller.to_ascii_lowercase().as_str() {
        "learned" => ControllerKind::Learned,
        "filtered" => ControllerKind::Filtered,
        "reference" => ControllerKind::Reference,
        other => {
            return Err(PyValueError::new_err(format!(
                "unknown controller {other:?}: expected learned, filtered or reference"
            )))
        }
    };
    let init: SetKind = init
        .parse()
        .map_err(|e: lcbc_sim::SimError| PyValueError::new_err(e.to_string()))?;
    let range = |v: i64, name: &str, lo: i64, hi: i64| {
        if (lo..=hi).contains(&v) {
            Ok(v as usize)
        } else {
            Err(PyValueError::new_err(format!(
                "{name} must be in {lo}..={hi}"
            )))
        }
    };
    let opts = sim_cli::Options {
        env: env_id(env)?,
        controller,
        init,
        episodes: range(episodes, "episodes", 1, 100_000)?,
        steps: range(steps, "steps", 1, 100_000)?,
        seed,
        bundle,
        out,
        gif_size: range(gif_size, "gif_size", 16, 1024)?,
        progress,
    };
    let o = py.detach(|| sim_cli::simulate(&opts)).map_err(cli_err)?;
    let d = json_to_py(py, &o.report)?.cast_into::<PyDict>()?;
    let trajs = PyList::empty(py);
    let dim = lcbc_sim::Env::new(opts.env).state_dim();
    for ep in &o.episodes {
        let t = PyDict::new(py);
        let n = ep.states.len() / dim;
        t.set_item("states", arr(py, ep.states.clone(), &[n, dim])?)?;
        t.set_item("actions", arr(py, ep.actions.clone(), &[ep.actions.len()])?)?;
        t.set_item("b", arr(py, ep.b.clone(), &[ep.b.len()])?)?;
        t.set_item(
            "overridden",
            arr(py, ep.overridden.clone(), &[ep.overridden.len()])?,
        )?;
        t.set_item("reasons", ep.reasons.clone())?;
        trajs.append(t)?;
    }
    d.set_item("trajectories", trajs)?;
    Ok(d)
}

/// Registers `verify` and `simulate`, and the wheel's `lcbc/models` folder as
/// a place to find the shipped bundles.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    if let Ok(pkg) = py
        .import("sys")
        .and_then(|s| s.getattr("modules")?.get_item("lcbc"))
    {
        if let Ok(file) = pkg.getattr("__file__").and_then(|f| f.extract::<PathBuf>()) {
            if let Some(dir) = file.parent() {
                lcbc_cli::bundles::add_search_dir(dir.join("models"));
            }
        }
    }
    m.add_function(wrap_pyfunction!(verify, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    Ok(())
}
