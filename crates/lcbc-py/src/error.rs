//! The one place errors become Python exceptions: the lcbc exception
//! hierarchy and the mappings of lcbc-core's, lcbc-sim's and the engine's
//! errors onto it.
//!
//! ```text
//! LcbcError(Exception)
//! ├── BundleError               a wrong or damaged bundle (names file and field)
//! ├── RuntimeLoadError          ONNX Runtime not found / not loadable (says how to fix)
//! ├── InputError(ValueError)    an input of the wrong size or value: a frame,
//! │                             proprio, action, batch, state, parameter or option
//! ├── InferenceError            ONNX Runtime failed, or a model returned a wrong shape
//! ├── ConfigError               an invalid Monitor option
//! └── SamplingError(RuntimeError)  a set sampler found too few members
//! ```
//!
//! `InputError` and `SamplingError` also derive from the built-in class a
//! Python caller would catch (`except ValueError` keeps working). A wrong
//! argument *type* stays a plain `TypeError`, as everywhere in Python.

use lcbc_core::Error as CoreError;
use lcbc_sim::SimError;
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

create_exception!(
    lcbc,
    LcbcError,
    PyException,
    "Base class of every lcbc error."
);
create_exception!(
    lcbc,
    BundleError,
    LcbcError,
    "A wrong or damaged bundle; the message names the file and the field."
);
create_exception!(
    lcbc,
    RuntimeLoadError,
    LcbcError,
    "ONNX Runtime could not be found or loaded; the message says how to fix it."
);
create_exception!(
    lcbc,
    InferenceError,
    LcbcError,
    "ONNX Runtime failed while running a model."
);
create_exception!(lcbc, ConfigError, LcbcError, "An invalid Monitor option.");

static INPUT_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static SAMPLING_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();

/// A class `lcbc.<name>(LcbcError, <builtin>)`.
fn class_with(
    py: Python<'_>,
    name: &str,
    builtin: Bound<'_, PyType>,
    doc: &str,
) -> PyResult<Py<PyType>> {
    let bases = PyTuple::new(py, [py.get_type::<LcbcError>(), builtin])?;
    let ns = PyDict::new(py);
    ns.set_item("__module__", "lcbc")?;
    ns.set_item("__doc__", doc)?;
    let ty = py
        .import("builtins")?
        .getattr("type")?
        .call1((name, bases, ns))?
        .cast_into::<PyType>()?;
    Ok(ty.unbind())
}

fn py_input(py: Python<'_>) -> PyResult<&Py<PyType>> {
    INPUT_ERROR.get_or_try_init(py, || {
        class_with(
            py,
            "InputError",
            py.get_type::<PyValueError>(),
            "An input has the wrong shape, dtype or value (e.g. NaN): a frame, proprio, action, batch, state, parameter or option.",
        )
    })
}

fn py_sampling(py: Python<'_>) -> PyResult<&Py<PyType>> {
    SAMPLING_ERROR.get_or_try_init(py, || {
        class_with(
            py,
            "SamplingError",
            py.get_type::<PyRuntimeError>(),
            "A set sampler found too few members of the set (rejection sampling gave up).",
        )
    })
}

/// An exception of the class `class` returns, carrying `msg`.
fn typed(class: for<'py> fn(Python<'py>) -> PyResult<&'py Py<PyType>>, msg: String) -> PyErr {
    Python::attach(|py| match class(py) {
        Ok(ty) => PyErr::from_type(ty.bind(py).clone(), msg),
        Err(e) => e,
    })
}

/// A `seed=` argument as the u64 the engine takes: a negative or too large
/// one is an `InputError` naming it (not an `OverflowError`).
pub(crate) fn seed_arg(seed: i128) -> PyResult<u64> {
    u64::try_from(seed)
        .map_err(|_| input_error(format!("seed must be in 0..={}, got {seed}", u64::MAX)))
}

/// An `lcbc.InputError` (an `LcbcError` and a `ValueError`) carrying `msg`.
pub(crate) fn input_error(msg: impl Into<String>) -> PyErr {
    typed(py_input, msg.into())
}

/// The one place core errors become Python exceptions.
pub(crate) fn core_err(e: CoreError) -> PyErr {
    let msg = e.to_string();
    core_err_with(&e, msg)
}

/// The exception class of a core error, carrying `msg` (the verify and
/// simulate functions pass the message with its context chain).
pub(crate) fn core_err_with(e: &CoreError, msg: String) -> PyErr {
    match e {
        CoreError::Runtime(_) => RuntimeLoadError::new_err(msg),
        CoreError::Bundle(_) => BundleError::new_err(msg),
        CoreError::InvalidInput { .. } => input_error(msg),
        CoreError::Inference { .. } | CoreError::OutputShape { .. } => InferenceError::new_err(msg),
        CoreError::Config { .. } => ConfigError::new_err(msg),
        // the core's errors are non-exhaustive: a variant added later is
        // still an lcbc error until it gets its own class here
        _ => LcbcError::new_err(msg),
    }
}

/// A simulation error as its Python exception: bad input is an
/// [`input_error`] (an `lcbc.InputError`, also a `ValueError`); a sampler
/// that cannot find members is an `lcbc.SamplingError` (also a `RuntimeError`).
pub(crate) fn sim_err(e: SimError) -> PyErr {
    match e {
        SimError::SamplingFailed { .. } => typed(py_sampling, e.to_string()),
        other => input_error(other.to_string()),
    }
}

/// The one place engine errors become Python exceptions (`verify` and `simulate`).
pub(crate) fn cli_err(e: lcbc_eval::Error) -> PyErr {
    let msg = format!("{e:#}");
    for cause in e.chain() {
        if cause.downcast_ref::<lcbc_core::BundleError>().is_some()
            || cause
                .downcast_ref::<lcbc_eval::bundles::UnknownBundle>()
                .is_some()
        {
            return BundleError::new_err(msg);
        }
        if cause.downcast_ref::<lcbc_core::RuntimeError>().is_some() {
            return RuntimeLoadError::new_err(msg);
        }
        if let Some(core) = cause.downcast_ref::<lcbc_core::Error>() {
            return core_err_with(core, msg);
        }
    }
    input_error(msg)
}

/// Adds the exception classes to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("LcbcError", py.get_type::<LcbcError>())?;
    m.add("BundleError", py.get_type::<BundleError>())?;
    m.add("RuntimeLoadError", py.get_type::<RuntimeLoadError>())?;
    m.add("InputError", py_input(py)?.bind(py))?;
    m.add("InferenceError", py.get_type::<InferenceError>())?;
    m.add("ConfigError", py.get_type::<ConfigError>())?;
    m.add("SamplingError", py_sampling(py)?.bind(py))?;
    Ok(())
}
