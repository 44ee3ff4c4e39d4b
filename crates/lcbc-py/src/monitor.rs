//! `lcbc.Monitor` and the exception hierarchy of lcbc-core.
//!
//! A thin layer: convert numpy arrays, call [`lcbc_core::Monitor`] with the GIL
//! released; errors map in `crate::error`. Decisions are plain dicts; every
//! rule lives in Rust.

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Duration;

use crate::error::{core_err, input_error, BundleError, ConfigError};
use lcbc_core::{
    Backup, Decision, Error as CoreError, Manifest, Monitor as CoreMonitor, MonitorConfig, Runtime,
    SessionOptions, Verdict, WarmUp,
};
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArray};
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn untyped<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Bound<'py, PyUntypedArray>> {
    crate::convert::untyped(obj, what, input_error)
}

/// A float32 copy of `obj` and its shape.
fn f32_input(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Vec<f32>, Vec<usize>)> {
    crate::convert::numeric_copy(obj, what, "float32", true, "a numeric array", input_error)
}

enum Frames {
    U8(Vec<u8>),
    F32(Vec<f32>),
}

/// Frames as uint8 bytes, or numbers (checked for NaN/range in Rust); not booleans.
fn frames_input(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Frames, Vec<usize>)> {
    let a = untyped(obj, what)?;
    if a.is_instance_of::<PyArrayDyn<u8>>() {
        let t = a
            .cast_into::<PyArrayDyn<u8>>()
            .map_err(|_| input_error(format!("{what}: could not read uint8 array")))?;
        let ro = t.readonly();
        let v = ro.as_array();
        return Ok((Frames::U8(v.iter().copied().collect()), v.shape().to_vec()));
    }
    // a boolean mask is not a frame (read as 0/1 pixel values it would give a
    // confident, meaningless B)
    let (d, s) = crate::convert::numeric_copy(
        &a.into_any(),
        what,
        "float32",
        false,
        "uint8 pixels (or whole numbers in [0, 255])",
        input_error,
    )?;
    Ok((Frames::F32(d), s))
}

use crate::convert::array;

fn expect_shape(what: &str, got: &[usize], want: &[usize]) -> PyResult<()> {
    if got != want {
        return Err(input_error(format!(
            "{what}: expected shape {want:?}, got {got:?}"
        )));
    }
    Ok(())
}

fn verdict_dict<'py>(py: Python<'py>, v: &Verdict) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("b_now", v.b_now)?;
    d.set_item("b_next", v.b_next)?;
    d.set_item("delta", v.delta)?;
    d.set_item("ok", v.ok)?;
    d.set_item("epsilon", v.epsilon)?;
    d.set_item("recovery", v.recovery)?;
    Ok(d)
}

fn decision_dict<'py>(py: Python<'py>, dec: Decision) -> PyResult<Bound<'py, PyDict>> {
    let r = dec.record();
    let d = PyDict::new(py);
    d.set_item("step", dec.step)?;
    let n = dec.action.len();
    d.set_item("action", array(py, &[n], dec.action)?)?;
    d.set_item("overridden", dec.overridden)?;
    d.set_item("reason", dec.reason.as_str())?;
    d.set_item("kind", dec.kind.as_str())?;
    d.set_item("fallback", dec.reason.is_fallback())?;
    match &dec.verdict {
        Some(v) => d.set_item("verdict", verdict_dict(py, v)?)?,
        None => d.set_item("verdict", py.None())?,
    }
    d.set_item("b_now", r.b_now)?;
    d.set_item("b_next", r.b_next)?;
    d.set_item("delta", r.delta)?;
    d.set_item("nominal_clipped", dec.nominal_clipped)?;
    d.set_item("warming_up", dec.warming_up)?;
    d.set_item("residual", dec.residual)?;
    d.set_item("residual_alarm", dec.residual_alarm)?;
    d.set_item("detail", dec.detail)?;
    Ok(d)
}

/// Folder of the `onnxruntime` package this interpreter would import (without importing it).
pub(crate) fn onnxruntime_hint(py: Python<'_>) -> Vec<PathBuf> {
    let find = || -> PyResult<Option<PathBuf>> {
        let spec = py
            .import("importlib.util")?
            .call_method1("find_spec", ("onnxruntime",))?;
        if spec.is_none() {
            return Ok(None);
        }
        let origin: Option<String> = spec.getattr("origin")?.extract()?;
        Ok(origin.and_then(|o| PathBuf::from(o).parent().map(|p| p.to_path_buf())))
    };
    find().ok().flatten().into_iter().collect()
}

/// The run-time safety monitor of one bundle: it checks each action against
/// the bundle's barrier certificate and replaces the ones it cannot certify
/// (lcbc-core's `Monitor`; ARCHITECTURE.md, "The certificate").
///
/// Per control step: `d = mon.step(frame, proprio, nominal)` (a uint8
/// S×S×3 frame, the proprio vector, your controller's action; None = the
/// bundle's policy) and apply `d["action"]`. `d` also holds `reason`
/// (`nominal_ok`, `nominal_unsafe` = the nearest passing candidate,
/// `backup_lookahead` / `backup_policy` / `backup_candidate`, or a fallback
/// reason such as `invalid_input` with `fallback` True), `kind`,
/// `overridden`, `b_now`, `b_next`, `delta`, `verdict`, `warming_up` (fewer
/// than H observations), `residual`, `residual_alarm`, `step` and `detail`.
/// `step` and `filter` never raise for bad values; `observe`, `check`,
/// `predict` and the batch methods raise `InputError`.
///
/// `Monitor(bundle, *, ...)` loads and checks a bundle (a folder, or the name
/// of a shipped bundle: `lcbc.bundles()`; a path that exists wins); sessions
/// are built once here. `epsilon`: the margin of the robust check (None = the
/// bundle's). `backup`: what to apply when no candidate passes: "lookahead"
/// (default; each of a grid of `lookahead_points` maneuvers per action dim
/// (default 5) held for `lookahead_horizon` world-model steps (default 6),
/// the one with the lowest highest B applied, the previous maneuver kept
/// unless another is lower by more than `lookahead_hysteresis` (default
/// 0.05); the three are refused with any other backup; inside the certified
/// set, outside it only to finish a manoeuvre begun inside, for at most
/// `lookahead_horizon` steps, else π's action), "least_violating" (inside the
/// certified set the lowest predicted B(next) among π's action and the
/// candidates, outside it π's) or "policy" (π's action). `grid_points`: the
/// candidates per action dim (21); `deadline_ms`: a step's budget, the
/// fallback action when missed; `warm_up`: "pad" or "fallback". `provider`:
/// "cpu" (default) or "cuda" (needs onnxruntime-gpu; a RuntimeLoadError
/// otherwise, never a silent fallback). `maneuver_values` (default True): a
/// bundle with maneuver values has the lookahead rank its maneuvers by value
/// (the rollouts' three settings then do nothing; hysteresis
/// `lcbc_core::VALUE_HYSTERESIS`, 0.01, and a manoeuvre begun inside the
/// certified set runs on outside it while it ranks best), and an action
/// passes only where the best value at its prediction (the verdict's
/// `recovery`) is at least the bundle's margin κ; False leaves them unused.
/// Bad settings raise `ConfigError`.
///
/// One monitor may be called from several Python threads: calls are
/// serialised (each waits, with the GIL released, for the one before it), so
/// a call never fails because another is running. Interleaving the steps of
/// several control loops on one monitor still mixes their histories: give
/// each loop its own monitor.
#[pyclass(module = "lcbc")]
pub struct Monitor {
    inner: Mutex<CoreMonitor>,
    /// The bundle's manifest (fixed at load; read without the lock).
    manifest: Manifest,
    /// The margin in force, the fallback action and the candidates (fixed at load).
    epsilon: f32,
    fallback: Vec<f32>,
    candidates: Vec<f32>,
}

impl Monitor {
    fn frame_shape(&self) -> [usize; 3] {
        let s = self.manifest.frame_size;
        [s, s, 3]
    }

    /// Runs `f` on the core monitor with the GIL released, one call at a
    /// time (the lock is only taken and held without the GIL, so two
    /// threads cannot deadlock on it and the GIL).
    fn with<R: Send>(&self, py: Python<'_>, f: impl FnOnce(&mut CoreMonitor) -> R + Send) -> R {
        py.detach(|| {
            let mut g = self.inner.lock().unwrap_or_else(|p| p.into_inner());
            f(&mut g)
        })
    }
}

#[pymethods]
impl Monitor {
    /// Load and check a bundle (the settings: the class docstring).
    #[new]
    #[pyo3(signature = (bundle, *, grid_points=21, fallback_action=None, warm_up="pad", deadline_ms=None, intra_threads=1, library=None, epsilon=None, residual_alarm_steps=3, provider="cpu", backup="lookahead", lookahead_horizon=None, lookahead_hysteresis=None, lookahead_points=None, maneuver_values=true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        bundle: PathBuf,
        grid_points: i64,
        fallback_action: Option<Bound<'_, PyAny>>,
        warm_up: &str,
        deadline_ms: Option<f64>,
        intra_threads: i64,
        library: Option<PathBuf>,
        epsilon: Option<f64>,
        residual_alarm_steps: i64,
        provider: &str,
        backup: &str,
        lookahead_horizon: Option<i64>,
        lookahead_hysteresis: Option<f64>,
        lookahead_points: Option<i64>,
        maneuver_values: bool,
    ) -> PyResult<Self> {
        // a negative count is a ConfigError naming it, as 0 is (not an OverflowError);
        // the ranges themselves are checked in Rust
        let count = |v: i64, name: &str| {
            usize::try_from(v)
                .map_err(|_| ConfigError::new_err(format!("{name} must be >= 1, got {v}")))
        };
        let grid_points = count(grid_points, "grid_points")?;
        let intra_threads = count(intra_threads, "intra_threads")?;
        let residual_alarm_steps = count(residual_alarm_steps, "residual_alarm_steps")?;
        let backup: Backup = backup.parse().map_err(ConfigError::new_err)?;
        // the settings given, the others at their defaults (as `lcbc.simulate` fills them)
        let lookahead = lcbc_eval::simulate::lookahead_settings(
            lookahead_horizon
                .map(|v| count(v, "lookahead_horizon"))
                .transpose()?,
            lookahead_hysteresis.map(|h| h as f32),
            lookahead_points
                .map(|v| count(v, "lookahead_points"))
                .transpose()?,
        );
        if lookahead.is_some() && backup != Backup::Lookahead {
            return Err(ConfigError::new_err(format!(
                "lookahead_horizon, lookahead_hysteresis and lookahead_points set the lookahead \
                 backup's rollouts; backup is {:?}, which has none",
                backup.as_str()
            )));
        }
        let provider: lcbc_core::Provider = provider.parse().map_err(ConfigError::new_err)?;
        let warm_up = match warm_up {
            "pad" => WarmUp::Pad,
            "fallback" => WarmUp::Fallback,
            other => {
                return Err(ConfigError::new_err(format!(
                    "warm_up must be \"pad\" or \"fallback\", got {other:?}"
                )))
            }
        };
        // a positive number of milliseconds a Duration can hold (1e23 ms cannot:
        // refused with ConfigError, never a panic)
        let deadline = match deadline_ms {
            None => None,
            Some(ms) => match Duration::try_from_secs_f64(ms / 1000.0) {
                Ok(d) if ms > 0.0 && d <= lcbc_core::MAX_DEADLINE => Some(d),
                _ => {
                    return Err(ConfigError::new_err(format!(
                        "deadline_ms must be a positive number of milliseconds, at most {} (one day), got {ms}",
                        lcbc_core::MAX_DEADLINE.as_millis()
                    )))
                }
            },
        };
        let fallback_action = match fallback_action {
            None => None,
            Some(o) => Some(f32_input(&o, "fallback_action")?.0),
        };
        let cfg = MonitorConfig {
            session: SessionOptions {
                intra_threads,
                provider,
                ..Default::default()
            },
            grid_points,
            fallback_action,
            warm_up,
            backup,
            // checked in Rust (1..=1000 steps; finite, >= 0; a grid of at most
            // MAX_LOOKAHEAD_MANEUVERS points)
            lookahead: lookahead.unwrap_or_default(),
            deadline,
            // checked in Rust (finite, >= 0); a value beyond f32 becomes Inf and is refused
            epsilon: epsilon.map(|e| e as f32),
            residual_alarm_steps,
            maneuver_values,
        };
        // a folder, or a shipped bundle's name, resolved as the CLI resolves `--bundle`
        let bundle = crate::search()
            .locate(&bundle)
            .map_err(|e| BundleError::new_err(e.to_string()))?;
        let hints = onnxruntime_hint(py);
        let inner = py
            .detach(move || -> Result<CoreMonitor, CoreError> {
                let b = lcbc_core::Bundle::open(&bundle)?;
                let rt = match library {
                    Some(p) => Runtime::from_path(&p)?,
                    None => Runtime::get_with_hints(&hints)?,
                };
                CoreMonitor::from_bundle(&rt, &b, cfg)
            })
            .map_err(core_err)?;
        Ok(Monitor {
            manifest: inner.manifest().clone(),
            epsilon: inner.epsilon(),
            fallback: inner.fallback_action().to_vec(),
            candidates: inner.candidates().to_vec(),
            inner: Mutex::new(inner),
        })
    }

    /// The bundle's key facts as a dict (env, dims, action box, H, alpha, files, training).
    #[getter]
    fn manifest<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = &self.manifest;
        let d = PyDict::new(py);
        d.set_item("format_version", m.format_version)?;
        d.set_item("name", m.name.clone())?;
        d.set_item("env", m.env.as_str())?;
        d.set_item("env_params", m.env_params.to_string())?;
        d.set_item("frame_size", m.frame_size)?;
        d.set_item("token_count", m.token_count)?;
        d.set_item("token_dim", m.token_dim)?;
        d.set_item("proprio_dim", m.proprio_dim)?;
        d.set_item("action_dim", m.action_dim)?;
        d.set_item("action_low", m.action_low.clone())?;
        d.set_item("action_high", m.action_high.clone())?;
        d.set_item("history", m.history)?;
        d.set_item("alpha", m.alpha)?;
        d.set_item("files", m.files.clone().into_iter().collect::<Vec<_>>())?;
        d.set_item("training", m.training.to_string())?;
        Ok(d)
    }

    /// The margin ε of the robust check in force (the configured one, else the bundle's).
    #[getter]
    fn epsilon(&self) -> f32 {
        self.epsilon
    }

    /// The fallback action, shape (A,).
    #[getter]
    fn fallback_action<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let f = self.fallback.clone();
        array(py, &[f.len()], f)
    }

    /// The candidate grid, shape (K, A).
    #[getter]
    fn candidates<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let c = self.candidates.clone();
        let a = self.manifest.action_dim;
        array(py, &[c.len() / a.max(1), a], c)
    }

    /// Number of observations held (at most H).
    #[getter]
    fn observations(&self, py: Python<'_>) -> usize {
        self.with(py, |m| m.observations())
    }

    /// Forget the history and the residual state (episode boundary); the step
    /// counter keeps running.
    fn reset(&self, py: Python<'_>) {
        self.with(py, |m| m.reset());
    }

    /// Observe one frame (S, S, 3) — uint8, or floats holding whole numbers in [0, 255] — and proprio (P,).
    fn observe(
        &self,
        py: Python<'_>,
        frame: &Bound<'_, PyAny>,
        proprio: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        // a refused input is recorded in the core (the next filter falls back), so a
        // filter after a failed observe never judges the previous observation
        let (f, fs) = match frames_input(frame, "frame") {
            Ok(x) => x,
            Err(e) => {
                let msg = e.to_string();
                self.with(py, |m| m.reject_observation("frame", msg));
                return Err(e);
            }
        };
        let (p, _) = match f32_input(proprio, "proprio") {
            Ok(x) => x,
            Err(e) => {
                let msg = e.to_string();
                self.with(py, |m| m.reject_observation("proprio", msg));
                return Err(e);
            }
        };
        let want = self.frame_shape();
        if fs != want {
            // the core records the refused observation (the next filter falls back)
            let e = self.with(py, |m| {
                m.reject_observation("frame", format!("expected shape {want:?}, got {fs:?}"))
            });
            return Err(core_err(e));
        }
        self.with(py, |m| match &f {
            Frames::U8(b) => m.observe(b, &p),
            Frames::F32(x) => m.observe_f32(x, &p),
        })
        .map_err(core_err)
    }

    /// B(z_t, p_t) of the latest observation.
    fn barrier(&self, py: Python<'_>) -> PyResult<f32> {
        self.with(py, |m| m.barrier()).map_err(core_err)
    }

    /// π(z_t, p_t), shape (A,).
    fn policy_action<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let a = self.with(py, |m| m.policy_action()).map_err(core_err)?;
        array(py, &[a.len()], a)
    }

    /// The world model's prediction for `action`: (tokens (T, D), proprio (P,)).
    fn predict<'py>(
        &self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (a, _) = f32_input(action, "action")?;
        let (t, d) = (self.manifest.token_count, self.manifest.token_dim);
        let p = self.with(py, |m| m.predict(&a)).map_err(core_err)?;
        let np_ = p.proprio.len();
        Ok((array(py, &[t, d], p.tokens)?, array(py, &[np_], p.proprio)?))
    }

    /// Verdict of one action: {b_now, b_next, delta, ok, epsilon}; `ok` is the robust check.
    fn check<'py>(
        &self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (a, _) = f32_input(action, "action")?;
        let v = self.with(py, |m| m.check(&a)).map_err(core_err)?;
        verdict_dict(py, &v)
    }

    /// Verdicts of K actions (K, A) in one batched call: {b_now, b_next (K,), delta (K,), ok (K,), epsilon}.
    fn check_many<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (a, shape) = f32_input(actions, "actions")?;
        let ad = self.manifest.action_dim;
        let k = match shape.as_slice() {
            [k, x] if *x == ad => *k,
            [k] if ad == 1 => *k,
            _ => {
                return Err(input_error(format!(
                    "actions: expected shape (K, {ad}), got {shape:?}"
                )))
            }
        };
        let (vs, b) = self
            .with(py, |m| m.check_many(&a, k).map(|vs| (vs, m.barrier())))
            .map_err(core_err)?;
        let d = PyDict::new(py);
        let b_now = match vs.first() {
            Some(v) => v.b_now,
            None => b.unwrap_or(f32::NAN),
        };
        d.set_item("b_now", b_now)?;
        d.set_item(
            "b_next",
            array(py, &[k], vs.iter().map(|v| v.b_next).collect())?,
        )?;
        d.set_item(
            "delta",
            array(py, &[k], vs.iter().map(|v| v.delta).collect())?,
        )?;
        d.set_item("ok", array(py, &[k], vs.iter().map(|v| v.ok).collect())?)?;
        d.set_item("epsilon", self.epsilon)?;
        Ok(d)
    }

    /// Record the action applied after the latest observation.
    fn commit(&self, py: Python<'_>, action: &Bound<'_, PyAny>) -> PyResult<()> {
        let (a, _) = f32_input(action, "action")?;
        self.with(py, |m| m.commit(&a)).map_err(core_err)
    }

    /// Filter a nominal action; never raises for bad values (falls back with a reason).
    fn filter<'py>(
        &self,
        py: Python<'py>,
        nominal: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        // a nominal that cannot be read is the core's invalid_input, with why
        let d = match f32_input(nominal, "nominal") {
            Ok((a, _)) => self.with(py, |m| m.filter(&a)),
            Err(e) => {
                let why = e.value(py).to_string();
                self.with(py, |m| m.refuse_nominal(why))
            }
        };
        decision_dict(py, d)
    }

    /// One step: observe, then filter `nominal` (the policy action when None). Never raises for bad values.
    #[pyo3(signature = (frame, proprio, nominal=None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        proprio: &Bound<'py, PyAny>,
        nominal: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        if self.observe(py, frame, proprio).is_err() {
            let d = self.with(py, |m| m.filter(&[]));
            return decision_dict(py, d);
        }
        match nominal {
            Some(n) => self.filter(py, n),
            None => {
                let d = self.with(py, |m| m.filter_policy());
                decision_dict(py, d)
            }
        }
    }

    /// Encode frames (N, S, S, 3) uint8 -> tokens (N, T, D), one call.
    fn encode<'py>(
        &self,
        py: Python<'py>,
        frames: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (f, shape) = frames_input(frames, "frames")?;
        let Frames::U8(f) = f else {
            return Err(input_error("frames: expected dtype uint8"));
        };
        let [s0, s1, _] = self.frame_shape();
        let n = match shape.as_slice() {
            [n, a, b, 3] if *a == s0 && *b == s1 => *n,
            _ => {
                return Err(input_error(format!(
                    "frames: expected shape (N, {s0}, {s1}, 3), got {shape:?}"
                )))
            }
        };
        let (t, d) = (self.manifest.token_count, self.manifest.token_dim);
        let z = self
            .with(py, |m| m.models_mut().encode(&f, n))
            .map_err(core_err)?;
        array(py, &[n, t, d], z)
    }

    /// Latent dynamics for N rows: tokens (N, H, T, D), actions (N, H, A), proprio (N, H, P)
    /// -> (next_tokens (N, T, D), next_proprio (N, P)).
    fn dynamics<'py>(
        &self,
        py: Python<'py>,
        tokens: &Bound<'py, PyAny>,
        actions: &Bound<'py, PyAny>,
        proprio: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let m = &self.manifest;
        let (h, t, d, a, p) = (
            m.history,
            m.token_count,
            m.token_dim,
            m.action_dim,
            m.proprio_dim,
        );
        let (z, zs) = f32_input(tokens, "tokens")?;
        let n = zs.first().copied().unwrap_or(0);
        expect_shape("tokens", &zs, &[n, h, t, d])?;
        let (ac, as_) = f32_input(actions, "actions")?;
        expect_shape("actions", &as_, &[n, h, a])?;
        let (pr, ps) = f32_input(proprio, "proprio")?;
        expect_shape("proprio", &ps, &[n, h, p])?;
        let (zn, pn) = self
            .with(py, |m| m.models_mut().dynamics(&z, &ac, &pr, n))
            .map_err(core_err)?;
        Ok((array(py, &[n, t, d], zn)?, array(py, &[n, p], pn)?))
    }

    /// Barrier values for N rows: tokens (N, T, D), proprio (N, P) -> (N,).
    fn barrier_batch<'py>(
        &self,
        py: Python<'py>,
        tokens: &Bound<'py, PyAny>,
        proprio: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (z, p, n) = self.head_inputs(tokens, proprio)?;
        let b = self
            .with(py, |m| m.models_mut().barrier(&z, &p, n))
            .map_err(core_err)?;
        array(py, &[n], b)
    }

    /// Policy actions for N rows: tokens (N, T, D), proprio (N, P) -> (N, A).
    fn policy_batch<'py>(
        &self,
        py: Python<'py>,
        tokens: &Bound<'py, PyAny>,
        proprio: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (z, p, n) = self.head_inputs(tokens, proprio)?;
        let a = self.manifest.action_dim;
        let out = self
            .with(py, |m| m.models_mut().policy(&z, &p, n))
            .map_err(core_err)?;
        array(py, &[n, a], out)
    }

    fn __repr__(&self) -> String {
        let m = &self.manifest;
        format!(
            "Monitor(env={:?}, frame_size={}, tokens=({}, {}), history={}, alpha={})",
            m.env.as_str(),
            m.frame_size,
            m.token_count,
            m.token_dim,
            m.history,
            m.alpha
        )
    }
}

impl Monitor {
    fn head_inputs(
        &self,
        tokens: &Bound<'_, PyAny>,
        proprio: &Bound<'_, PyAny>,
    ) -> PyResult<(Vec<f32>, Vec<f32>, usize)> {
        let m = &self.manifest;
        let (t, d, p) = (m.token_count, m.token_dim, m.proprio_dim);
        let (z, zs) = f32_input(tokens, "tokens")?;
        let n = zs.first().copied().unwrap_or(0);
        expect_shape("tokens", &zs, &[n, t, d])?;
        let (pr, ps) = f32_input(proprio, "proprio")?;
        expect_shape("proprio", &ps, &[n, p])?;
        Ok((z, pr, n))
    }
}

/// Add `Monitor` and the exception classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Monitor>()?;
    crate::error::register(m)?;
    Ok(())
}
