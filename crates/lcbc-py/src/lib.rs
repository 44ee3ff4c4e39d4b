//! # lcbc-py
//!
//! The `lcbc._lcbc` extension module: a thin layer that converts numpy
//! arrays, calls `lcbc-sim` (or the CLI) with the GIL released, and maps
//! errors to Python exceptions in one place ([`sim_err`]). Shapes are checked
//! here only to turn them into clear messages; every rule lives in Rust.

mod convert;
mod error;
mod monitor;
mod progress;
mod simulate;
mod verify;

use lcbc_sim::data::{
    generate as gen_episodes, EpisodeSpec, EpisodeStream as SimStream, Episodes, Policy,
};
use lcbc_sim::{Env, EnvId, SetKind, SimError};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::error::sim_err;

/// Builds an env from its name and optional parameter overrides: the dict
/// becomes the JSON object lcbc-sim's one strict mapping reads
/// ([`Env::from_params_json`]: unknown keys refused, every value checked).
fn make_env(name: &str, params: Option<&Bound<'_, PyDict>>) -> PyResult<Env> {
    let id: EnvId = name.parse().map_err(sim_err)?;
    let Some(params) = params else {
        return Ok(Env::new(id));
    };
    let mut obj = serde_json::Map::new();
    for (key, value) in params.iter() {
        let key: String = key
            .extract()
            .map_err(|_| PyTypeError::new_err("params keys must be strings"))?;
        let number = |x: f64| {
            serde_json::Number::from_f64(x)
                .map(serde_json::Value::Number)
                .ok_or_else(|| {
                    crate::error::input_error(format!("params[{key:?}] must be finite, got {x}"))
                })
        };
        let v = if key == "goal" {
            let (x, y): (f64, f64) = value
                .extract()
                .map_err(|_| PyTypeError::new_err("params[\"goal\"] must be a pair of numbers"))?;
            serde_json::Value::Array(vec![number(x)?, number(y)?])
        } else {
            match value.extract::<f64>() {
                Ok(x) => number(x)?,
                Err(_) => {
                    return Err(PyTypeError::new_err(format!(
                        "params[{key:?}] must be a number"
                    )))
                }
            }
        };
        obj.insert(key, v);
    }
    Env::from_params_json(id, &serde_json::Value::Object(obj)).map_err(|e| match e {
        SimError::ParamType { .. } => PyTypeError::new_err(e.to_string()),
        other => sim_err(other),
    })
}

/// A float64 copy of `obj` with its shape. Float and integer arrays (and
/// sequences of numbers) are accepted; anything else is a `TypeError`.
fn f64_input(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Vec<f64>, Vec<usize>)> {
    convert::numeric_copy(
        obj,
        what,
        "float64",
        false,
        "a float or integer array",
        PyTypeError::new_err,
    )
}

/// States as a flat `(N, d)` buffer; `single` when a 1-D state was passed.
struct States {
    data: Vec<f64>,
    n: usize,
    single: bool,
}

fn states_input(env: &Env, obj: &Bound<'_, PyAny>) -> PyResult<States> {
    let (data, shape) = f64_input(obj, "states")?;
    let d = env.state_dim();
    let (n, single) = match shape.as_slice() {
        [k] if *k == d => (1, true),
        [n, k] if *k == d => (*n, false),
        _ => {
            return Err(crate::error::input_error(format!(
                "states: expected shape (N, {d}) or ({d},) for {}, got {shape:?}",
                env.id()
            )))
        }
    };
    Ok(States { data, n, single })
}

fn actions_input(obj: &Bound<'_, PyAny>, states: &States) -> PyResult<Vec<f64>> {
    let (data, shape) = f64_input(obj, "actions")?;
    let ok = match shape.as_slice() {
        [] => states.single,
        [n] | [n, 1] => *n == states.n,
        _ => false,
    };
    if !ok {
        let expected = if states.single {
            "a scalar or (1,)".to_string()
        } else {
            format!("({0},) or ({0}, 1)", states.n)
        };
        return Err(crate::error::input_error(format!(
            "actions: expected shape {expected}, got {shape:?}"
        )));
    }
    Ok(data)
}

use crate::convert::array;

fn to_count(value: i64, name: &str, min: i64) -> PyResult<usize> {
    if value < min {
        return Err(crate::error::input_error(format!(
            "{name} must be >= {min}, got {value}"
        )));
    }
    usize::try_from(value)
        .map_err(|_| crate::error::input_error(format!("{name} is too large: {value}")))
}

fn to_seed(seed: i64) -> PyResult<u64> {
    u64::try_from(seed)
        .map_err(|_| crate::error::input_error(format!("seed must be >= 0, got {seed}")))
}

fn parse_set(name: &str) -> PyResult<SetKind> {
    name.parse().map_err(sim_err)
}

/// Steps states `(N, d)` (or one state `(d,)`) under actions `(N,)`: explicit
/// Euler, actions clipped to the action box, angles wrapped to [-π, π).
#[pyfunction]
#[pyo3(signature = (env, states, actions, params=None))]
fn step<'py>(
    py: Python<'py>,
    env: &str,
    states: &Bound<'py, PyAny>,
    actions: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let env = make_env(env, params)?;
    let s = states_input(&env, states)?;
    let a = actions_input(actions, &s)?;
    let mut out = vec![0.0; s.data.len()];
    py.detach(|| env.step_batch(&s.data, &a, &mut out))
        .map_err(sim_err)?;
    let shape = if s.single {
        vec![env.state_dim()]
    } else {
        vec![s.n, env.state_dim()]
    };
    array(py, &shape, out)
}

/// Renders states `(N, d)` to frames `(N, size, size, 3)` uint8 (or one state
/// to `(size, size, 3)`).
#[pyfunction]
#[pyo3(signature = (env, states, size=64, params=None))]
fn render<'py>(
    py: Python<'py>,
    env: &str,
    states: &Bound<'py, PyAny>,
    size: i64,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let env = make_env(env, params)?;
    let s = states_input(&env, states)?;
    let size = to_count(size, "size", 0)?;
    let out = py
        .detach(|| env.render_frames(&s.data, size))
        .map_err(sim_err)?;
    let shape = if s.single {
        vec![size, size, 3]
    } else {
        vec![s.n, size, size, 3]
    };
    array(py, &shape, out)
}

/// A renderer for one env and frame size: builds the scene (for Dubins, its
/// static layer) once, for loops that render one frame at a time.
#[pyclass(module = "lcbc._lcbc", frozen)]
struct Renderer {
    env: Env,
    scene: lcbc_sim::Scene,
}

#[pymethods]
impl Renderer {
    #[new]
    #[pyo3(signature = (env, size=64, params=None))]
    fn new(env: &str, size: i64, params: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let env = make_env(env, params)?;
        let scene = env.scene(to_count(size, "size", 0)?).map_err(sim_err)?;
        Ok(Renderer { env, scene })
    }

    /// Frame side in pixels.
    #[getter]
    fn size(&self) -> usize {
        self.scene.size()
    }

    /// Frames of states `(N, d)` → `(N, S, S, 3)` uint8, or one state → `(S, S, 3)`.
    fn render<'py>(
        &self,
        py: Python<'py>,
        states: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let s = states_input(&self.env, states)?;
        lcbc_sim::error::ensure_finite("states", &s.data).map_err(sim_err)?;
        let out = py
            .detach(|| self.scene.render_frames(&s.data))
            .map_err(sim_err)?;
        let size = self.scene.size();
        let shape = if s.single {
            vec![size, size, 3]
        } else {
            vec![s.n, size, size, 3]
        };
        array(py, &shape, out)
    }
}

/// Membership of states in set "C", "U" or "D": bool `(N,)` (or one bool).
#[pyfunction]
#[pyo3(signature = (env, set, states, params=None))]
fn contains<'py>(
    py: Python<'py>,
    env: &str,
    set: &str,
    states: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let env = make_env(env, params)?;
    let kind = parse_set(set)?;
    let s = states_input(&env, states)?;
    let mut out = vec![false; s.n];
    env.contains_batch(kind, &s.data, &mut out)
        .map_err(sim_err)?;
    per_state_bool(py, &s, out)
}

/// Whether each state is at the env's goal (`Env::at_goal`; the pendulum has
/// none): bool `(N,)` (or one bool). Private: the Gymnasium env's and the
/// training loop's goal test, so both are the simulator's.
#[pyfunction]
#[pyo3(name = "_at_goal", signature = (env, states, params=None))]
fn at_goal<'py>(
    py: Python<'py>,
    env: &str,
    states: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let env = make_env(env, params)?;
    let s = states_input(&env, states)?;
    let out = s
        .data
        .chunks_exact(env.state_dim())
        .map(|x| env.at_goal(x))
        .collect();
    per_state_bool(py, &s, out)
}

/// Whether some control keeps each state out of U for all time under the true
/// dynamics, by the conservative test of `lcbc_sim::sets::viability` (a state
/// called viable is viable): bool `(N,)` (or one bool).
#[pyfunction]
#[pyo3(signature = (env, states, params=None))]
fn viable<'py>(
    py: Python<'py>,
    env: &str,
    states: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let env = make_env(env, params)?;
    let s = states_input(&env, states)?;
    let d = env.state_dim();
    let out: Vec<bool> = py.detach(|| {
        s.data
            .chunks(d)
            .map(|x| lcbc_sim::sets::viability::viable(&env, x))
            .collect()
    });
    per_state_bool(py, &s, out)
}

/// `n` states drawn uniformly from set "C", "U" or "D", seeded: `(n, d)`.
#[pyfunction]
#[pyo3(signature = (env, set, n, seed=0, params=None))]
fn sample<'py>(
    py: Python<'py>,
    env: &str,
    set: &str,
    n: i64,
    seed: i64,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let env = make_env(env, params)?;
    let kind = parse_set(set)?;
    let n = to_count(n, "n", 0)?;
    let seed = to_seed(seed)?;
    if n > lcbc_sim::data::MAX_STATES {
        // the count limit first (ValueError), as `Env::sample` words it
        return Err(sim_err(env.sample(kind, n, seed).err().unwrap_or(
            SimError::InvalidCount {
                name: "n",
                value: n,
                reason: "at most 2^28 states per call",
            },
        )));
    }
    // the buffer is reserved fallibly: too little memory is a MemoryError,
    // not an abort; then the draw `Env::sample` makes, state by state
    let len = n.saturating_mul(env.state_dim());
    let mut out: Vec<f64> = Vec::new();
    out.try_reserve_exact(len).map_err(|_| {
        pyo3::exceptions::PyMemoryError::new_err(format!(
            "cannot allocate {n} states ({} MiB)",
            len.saturating_mul(8) >> 20
        ))
    })?;
    let out = py
        .detach(|| -> Result<Vec<f64>, SimError> {
            env.validate()?;
            let mut rng = lcbc_sim::rng::Rng::new(seed);
            for _ in 0..n {
                env.sample_one(kind, &mut rng, &mut out)?;
            }
            Ok(out)
        })
        .map_err(sim_err)?;
    array(py, &[n, env.state_dim()], out)
}

/// One value per state: a float for one state, else an `(N,)` array.
/// `out` as one bool for a single state, else a bool array `(N,)`.
fn per_state_bool<'py>(py: Python<'py>, s: &States, out: Vec<bool>) -> PyResult<Bound<'py, PyAny>> {
    match (s.single, out.first()) {
        (true, Some(&v)) => Ok(pyo3::types::PyBool::new(py, v).to_owned().into_any()),
        _ => array(py, &[s.n], out),
    }
}

fn per_state<'py>(py: Python<'py>, s: &States, out: Vec<f64>) -> PyResult<Bound<'py, PyAny>> {
    match (s.single, out.first()) {
        (true, Some(&v)) => Ok(pyo3::types::PyFloat::new(py, v).into_any()),
        _ => array(py, &[s.n], out),
    }
}

/// Reference-controller actions `(N,)` (or one float), clipped to the box.
#[pyfunction]
#[pyo3(signature = (env, states, params=None))]
fn reference_action<'py>(
    py: Python<'py>,
    env: &str,
    states: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let env = make_env(env, params)?;
    let s = states_input(&env, states)?;
    let mut out = vec![0.0; s.n];
    env.reference_batch(&s.data, &mut out).map_err(sim_err)?;
    per_state(py, &s, out)
}

/// Proprioception `(N,)` (or one float): θ̇ for the pendulum, θ for Dubins.
#[pyfunction]
#[pyo3(signature = (env, states, params=None))]
fn proprio<'py>(
    py: Python<'py>,
    env: &str,
    states: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let env = make_env(env, params)?;
    let s = states_input(&env, states)?;
    lcbc_sim::error::ensure_finite("states", &s.data).map_err(sim_err)?;
    let out: Vec<f64> = s
        .data
        .chunks_exact(env.state_dim())
        .map(|x| env.proprio_one(x))
        .collect();
    per_state(py, &s, out)
}

/// The env's dimensions, action box, state names and parameters.
#[pyfunction]
#[pyo3(signature = (env, params=None))]
fn env_info<'py>(
    py: Python<'py>,
    env: &str,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let env = make_env(env, params)?;
    let d = PyDict::new(py);
    d.set_item("env", env.id().as_str())?;
    d.set_item("state_dim", env.state_dim())?;
    d.set_item("action_dim", lcbc_sim::env::ACTION_DIM)?;
    d.set_item("proprio_dim", lcbc_sim::env::PROPRIO_DIM)?;
    d.set_item("action_low", -env.action_limit())?;
    d.set_item("action_high", env.action_limit())?;
    d.set_item("state_names", PyList::new(py, env.state_names())?)?;
    // lcbc-sim's mapping, in field order; the goal as a tuple, as it is given
    let text = match &env {
        Env::Pendulum(p) => serde_json::to_string(p),
        Env::Dubins(p) => serde_json::to_string(p),
    }
    .map_err(|e| crate::error::input_error(e.to_string()))?;
    let p = py
        .import("json")?
        .call_method1("loads", (text,))?
        .cast_into::<PyDict>()?;
    if let Env::Dubins(dp) = &env {
        p.set_item("goal", (dp.goal[0], dp.goal[1]))?;
    }
    d.set_item("params", p)?;
    Ok(d)
}

fn parse_policy(name: &str) -> PyResult<Policy> {
    match name {
        "random" => Ok(Policy::RandomUniform),
        "reference" => Ok(Policy::Reference),
        other => Err(crate::error::input_error(format!(
            "unknown policy {other:?}: expected \"random\" or \"reference\""
        ))),
    }
}

#[allow(clippy::too_many_arguments)]
fn make_spec(
    policy: &str,
    episodes: i64,
    steps: i64,
    frame_size: Option<i64>,
    seed: i64,
    init: &str,
) -> PyResult<EpisodeSpec> {
    let spec = EpisodeSpec {
        episodes: to_count(episodes, "episodes", 0)?,
        steps: to_count(steps, "steps", 1)?,
        frame_size: frame_size
            .map(|s| to_count(s, "frame_size", 0))
            .transpose()?,
        seed: to_seed(seed)?,
        init: parse_set(init)?,
        policy: parse_policy(policy)?,
    };
    spec.validate().map_err(sim_err)?;
    Ok(spec)
}

fn episodes_dict<'py>(
    py: Python<'py>,
    e: Episodes,
    frame_size: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (n, t) = (e.count, e.steps);
    d.set_item("first_episode", e.first)?;
    d.set_item("states", array(py, &[n, t + 1, e.state_dim], e.states)?)?;
    d.set_item("actions", array(py, &[n, t], e.actions)?)?;
    d.set_item("proprio", array(py, &[n, t + 1], e.proprio)?)?;
    match (e.frames, frame_size) {
        (Some(f), Some(s)) => d.set_item("frames", array(py, &[n, t + 1, s, s, 3], f)?)?,
        _ => d.set_item("frames", py.None())?,
    }
    d.set_item("in_c", array(py, &[n, t + 1], e.in_c)?)?;
    d.set_item("in_u", array(py, &[n, t + 1], e.in_u)?)?;
    d.set_item("in_d", array(py, &[n, t + 1], e.in_d)?)?;
    Ok(d)
}

/// Generates episodes `[start, stop)` of a seeded data set (policy "random":
/// uniform actions, for the world model; "reference": the reference
/// controller, for the barrier and policy). Returns a dict of arrays:
/// states (E, T+1, d), actions (E, T), proprio (E, T+1), frames
/// (E, T+1, S, S, 3) uint8 or None, in_c / in_u / in_d (E, T+1) bool.
#[pyfunction]
#[pyo3(signature = (env, policy="random", episodes=1000, steps=50, frame_size=Some(64), seed=0, init="D", params=None, start=0, stop=None))]
#[allow(clippy::too_many_arguments)]
fn generate<'py>(
    py: Python<'py>,
    env: &str,
    policy: &str,
    episodes: i64,
    steps: i64,
    frame_size: Option<i64>,
    seed: i64,
    init: &str,
    params: Option<&Bound<'py, PyDict>>,
    start: i64,
    stop: Option<i64>,
) -> PyResult<Bound<'py, PyDict>> {
    let env = make_env(env, params)?;
    let spec = make_spec(policy, episodes, steps, frame_size, seed, init)?;
    let start = to_count(start, "start", 0)?;
    let stop = match stop {
        Some(s) => to_count(s, "stop", 0)?,
        None => spec.episodes,
    };
    let data = py
        .detach(|| gen_episodes(&env, &spec, start..stop))
        .map_err(sim_err)?;
    episodes_dict(py, data, spec.frame_size)
}

/// Iterates over a data set in chunks of `chunk` episodes; each item is the
/// dict `generate` returns, and together they equal one `generate` call.
#[pyclass(module = "lcbc._lcbc")]
struct EpisodeStream {
    inner: SimStream,
    frame_size: Option<usize>,
    chunks: usize,
}

#[pymethods]
impl EpisodeStream {
    #[new]
    #[pyo3(signature = (env, policy="random", episodes=1000, steps=50, frame_size=Some(64), seed=0, init="D", params=None, chunk=100))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        env: &str,
        policy: &str,
        episodes: i64,
        steps: i64,
        frame_size: Option<i64>,
        seed: i64,
        init: &str,
        params: Option<&Bound<'_, PyDict>>,
        chunk: i64,
    ) -> PyResult<Self> {
        let env = make_env(env, params)?;
        let spec = make_spec(policy, episodes, steps, frame_size, seed, init)?;
        let chunk = to_count(chunk, "chunk", 1)?;
        Ok(EpisodeStream {
            inner: SimStream::new(env, spec, chunk).map_err(sim_err)?,
            frame_size: spec.frame_size,
            chunks: spec.episodes.div_ceil(chunk),
        })
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(&mut self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let inner = &mut self.inner;
        match py.detach(|| inner.next()) {
            None => Ok(None),
            Some(chunk) => Ok(Some(episodes_dict(
                py,
                chunk.map_err(sim_err)?,
                self.frame_size,
            )?)),
        }
    }

    fn __len__(&self) -> usize {
        self.chunks
    }
}

/// The shipped bundles: name → folder (each name can be passed wherever a
/// bundle is taken: `Monitor("pendulum")`, `verify(env, bundle="pendulum")`).
/// `LCBC_MODELS` set to something that is not a folder is a `BundleError`.
#[pyfunction]
fn bundles(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    if let Some(problem) = lcbc_eval::bundles::Search::models_var_problem() {
        return Err(crate::error::BundleError::new_err(problem));
    }
    let d = PyDict::new(py);
    for (name, path) in search().shipped() {
        d.set_item(name, path.display().to_string())?;
    }
    Ok(d)
}

/// States `(N, d)` (or one state `(d,)`) with the angle wrapped to [-π, π),
/// as a step wraps it (the Gymnasium envs' `reset(options={"state": ...})`).
#[pyfunction]
#[pyo3(name = "_wrap_states", signature = (env, states, params=None))]
fn wrap_states<'py>(
    py: Python<'py>,
    env: &str,
    states: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let env = make_env(env, params)?;
    let mut s = states_input(&env, states)?;
    env.wrap_states(&mut s.data).map_err(sim_err)?;
    let shape = if s.single {
        vec![env.state_dim()]
    } else {
        vec![s.n, env.state_dim()]
    };
    array(py, &shape, s.data)
}

/// Runs the `lcbc` command line with `argv` (argv[0] is the program name)
/// and returns its exit code. Arguments are OS strings: a `str` holding
/// undecodable bytes as surrogates (what `sys.argv` holds for non-UTF-8
/// arguments) is passed as those bytes, so clap reports it (exit 2).
#[cfg(feature = "console")]
#[pyfunction]
fn run_cli(py: Python<'_>, argv: Vec<std::ffi::OsString>) -> u8 {
    let search = search();
    py.detach(|| lcbc_cli::run_with(argv, &search))
}

static SEARCH: std::sync::Mutex<Vec<std::path::PathBuf>> = std::sync::Mutex::new(Vec::new());

/// Adds a folder of shipped bundles to every later lookup of this process
/// (the wheel's `lcbc/models`, at import).
fn add_search_dir(dir: std::path::PathBuf) {
    let mut g = SEARCH
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if !g.contains(&dir) {
        g.push(dir);
    }
}

/// Where this process looks up shipped bundles by name.
fn search() -> lcbc_eval::bundles::Search {
    SEARCH
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .iter()
        .fold(lcbc_eval::bundles::Search::new(), |s, d| {
            s.with_dir(d.clone())
        })
}

/// The latest lines ONNX Runtime logged in this process (warnings and above,
/// oldest first, at most 64). lcbc never prints them: every failure also comes
/// back as an `LcbcError` carrying ONNX Runtime's message.
#[pyfunction]
fn onnx_runtime_log() -> Vec<String> {
    lcbc_core::onnx_runtime_log()
}

/// The `lcbc._lcbc` module.
#[pymodule]
fn _lcbc(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // every command of this process (simulate, verify, the console script) looks
    // for ONNX Runtime in the onnxruntime package this interpreter would import
    lcbc_core::runtime::register_hints(&monitor::onnxruntime_hint(m.py()));
    monitor::register(m)?;
    verify::register(m)?;
    simulate::register(m)?;
    m.add_function(wrap_pyfunction!(step, m)?)?;
    m.add_function(wrap_pyfunction!(render, m)?)?;
    m.add_function(wrap_pyfunction!(contains, m)?)?;
    m.add_function(wrap_pyfunction!(at_goal, m)?)?;
    m.add_function(wrap_pyfunction!(viable, m)?)?;
    m.add_function(wrap_pyfunction!(sample, m)?)?;
    m.add_function(wrap_pyfunction!(reference_action, m)?)?;
    m.add_function(wrap_pyfunction!(proprio, m)?)?;
    m.add_function(wrap_pyfunction!(env_info, m)?)?;
    m.add_function(wrap_pyfunction!(generate, m)?)?;
    #[cfg(feature = "console")]
    m.add_function(wrap_pyfunction!(run_cli, m)?)?;
    m.add_function(wrap_pyfunction!(onnx_runtime_log, m)?)?;
    m.add_function(wrap_pyfunction!(bundles, m)?)?;
    m.add_function(wrap_pyfunction!(wrap_states, m)?)?;
    m.add_class::<EpisodeStream>()?;
    m.add_class::<Renderer>()?;
    Ok(())
}
