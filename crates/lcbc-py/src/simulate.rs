//! `lcbc.simulate(...)`: `lcbc simulate` as a Python function, with the
//! nominal fed to the filter (`nominal=`) and the Dubins crossing starts
//! (`init="crossing"`, `heading_to_goal=`, `viable=`).
//!
//! A thin layer over [`lcbc_report::simulate::run`] (run with the GIL
//! released): the report dict is what `summary.json` holds, plus
//! `trajectories`, one dict of arrays per episode.

use std::path::PathBuf;

use lcbc_eval::simulate::{self as sim_cli, ControllerKind, Crossing, Nominal, Scenario};
use lcbc_sim::{EnvId, SetKind};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::error::cli_err;
use crate::verify::params_text;

fn value_err(msg: String) -> PyErr {
    crate::error::input_error(msg)
}

fn parse_controller(name: &str) -> PyResult<ControllerKind> {
    match name.to_ascii_lowercase().as_str() {
        "learned" => Ok(ControllerKind::Learned),
        "filtered" => Ok(ControllerKind::Filtered),
        "reference" => Ok(ControllerKind::Reference),
        other => Err(value_err(format!(
            "unknown controller {other:?}: expected learned, filtered or reference"
        ))),
    }
}

fn parse_nominal(name: &str) -> PyResult<Nominal> {
    match name.to_ascii_lowercase().as_str() {
        "zero" => Ok(Nominal::Zero),
        "random" => Ok(Nominal::Random),
        "adversarial" => Ok(Nominal::Adversarial),
        "reference" => Ok(Nominal::Reference),
        "policy" => Ok(Nominal::Policy),
        other => Err(value_err(format!(
            "unknown nominal {other:?}: expected zero, random, adversarial, reference or policy"
        ))),
    }
}

/// `v` as a count, a negative one refused with the argument's name.
fn nonnegative(v: Option<i64>, name: &str) -> PyResult<Option<usize>> {
    v.map(|v| usize::try_from(v).map_err(|_| value_err(format!("{name} must be >= 1, got {v}"))))
        .transpose()
}

/// Runs closed-loop episodes (as `lcbc simulate`); returns the summary dict
/// with `trajectories`: per episode `states (T+1, dim)`, `actions (T,)`,
/// `b (T+1,)` (NaN without a bundle), `overridden (T,)`, `reasons`,
/// `residual (T,)` (NaN where none) and `residual_alarm (T,)`.
#[pyfunction]
#[pyo3(signature = (env, controller="filtered", init="D", episodes=10, steps=200, seed=0, bundle=None, out=None, gif_size=128, progress=false, nominal=None, heading_to_goal=None, viable=false, params=None, allow_params_mismatch=false, provider="cpu", backup=None, lookahead_horizon=None, lookahead_hysteresis=None, lookahead_points=None, maneuver_values=true))]
#[allow(clippy::too_many_arguments)]
fn simulate<'py>(
    py: Python<'py>,
    env: &str,
    controller: &str,
    init: &str,
    episodes: i64,
    steps: i64,
    seed: i128,
    bundle: Option<PathBuf>,
    out: Option<PathBuf>,
    gif_size: i64,
    progress: bool,
    nominal: Option<&str>,
    heading_to_goal: Option<f64>,
    viable: bool,
    params: Option<&Bound<'py, PyAny>>,
    allow_params_mismatch: bool,
    provider: &str,
    backup: Option<&str>,
    lookahead_horizon: Option<i64>,
    lookahead_hysteresis: Option<f32>,
    lookahead_points: Option<i64>,
    maneuver_values: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let provider: lcbc_core::Provider = provider.parse().map_err(value_err)?;
    let controller = parse_controller(controller)?;
    let env: EnvId = env
        .parse()
        .map_err(|e: lcbc_sim::SimError| value_err(e.to_string()))?;
    let (init, crossing) = if init.eq_ignore_ascii_case("crossing") {
        (
            SetKind::C,
            Some(Crossing {
                heading_to_goal,
                viable,
            }),
        )
    } else {
        if heading_to_goal.is_some() {
            return Err(value_err("heading_to_goal needs init=\"crossing\"".into()));
        }
        if viable {
            return Err(value_err("viable needs init=\"crossing\"".into()));
        }
        let kind: SetKind = init
            .parse()
            .map_err(|e: lcbc_sim::SimError| value_err(format!("{e}, or \"crossing\" (Dubins)")))?;
        (kind, None)
    };
    let range = |v: i64, name: &str, lo: i64, hi: i64| {
        if (lo..=hi).contains(&v) {
            Ok(v as usize)
        } else {
            Err(value_err(format!("{name} must be in {lo}..={hi}")))
        }
    };
    let opts = sim_cli::Options {
        env,
        controller,
        init,
        episodes: range(episodes, "episodes", 1, 100_000)?,
        steps: range(steps, "steps", 1, 100_000)?,
        seed: crate::error::seed_arg(seed)?,
        bundle,
        out,
        gif_size: range(gif_size, "gif_size", 16, 1024)?,
        search: crate::search(),
        provider,
    };
    let sc = Scenario {
        nominal: nominal.map(parse_nominal).transpose()?,
        backup: backup.map(str::parse).transpose().map_err(value_err)?,
        lookahead: sim_cli::lookahead_settings(
            nonnegative(lookahead_horizon, "lookahead_horizon")?,
            lookahead_hysteresis,
            nonnegative(lookahead_points, "lookahead_points")?,
        ),
        crossing,
        params: params_text(py, params)?,
        allow_params_mismatch,
        no_maneuver_values: !maneuver_values,
    };
    let o = py
        .detach(|| lcbc_report::simulate::run(&opts, &sc, &crate::progress::Stderr::new(progress)))
        .map_err(cli_err)?;
    let d = pythonize::pythonize(py, &o.report)?.cast_into::<PyDict>()?;
    let trajs = PyList::empty(py);
    let dim = lcbc_sim::Env::new(opts.env).state_dim();
    for ep in &o.episodes {
        let t = PyDict::new(py);
        let n = ep.states.len() / dim;
        let len = ep.actions.len();
        t.set_item("states", crate::array(py, &[n, dim], ep.states.clone())?)?;
        t.set_item("actions", crate::array(py, &[len], ep.actions.clone())?)?;
        t.set_item("b", crate::array(py, &[ep.b.len()], ep.b.clone())?)?;
        let k = ep.overridden.len();
        t.set_item("overridden", crate::array(py, &[k], ep.overridden.clone())?)?;
        t.set_item("reasons", ep.reasons.clone())?;
        let k = ep.residual.len();
        t.set_item("residual", crate::array(py, &[k], ep.residual.clone())?)?;
        let k = ep.residual_alarm.len();
        t.set_item(
            "residual_alarm",
            crate::array(py, &[k], ep.residual_alarm.clone())?,
        )?;
        trajs.append(t)?;
    }
    d.set_item("trajectories", trajs)?;
    Ok(d)
}

/// Registers `simulate`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    Ok(())
}
