//! numpy ↔ Rust conversions shared by the bindings: one place that turns an
//! array-like into a flat copy of a given element type, with the caller's
//! exception class for bad input, and one that turns a flat vector into an
//! array ([`array`]).

use numpy::{
    Element, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

/// Builds the exception raised for a bad argument.
pub(crate) type ErrFn = fn(String) -> PyErr;

/// `obj` as a numpy array (sequences go through `numpy.asarray`).
pub(crate) fn untyped<'py>(
    obj: &Bound<'py, PyAny>,
    what: &str,
    err: ErrFn,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        return Ok(a.clone());
    }
    let np = obj.py().import("numpy")?;
    let bad = || err(format!("{what}: expected a numpy array of numbers"));
    let converted = np.call_method1("asarray", (obj,)).map_err(|_| bad())?;
    converted.cast_into::<PyUntypedArray>().map_err(|_| bad())
}

/// A flat copy of `obj` as `T` (`dtype` is T's numpy name) and its shape.
/// Float and integer arrays are accepted, booleans only when `allow_bool`;
/// anything else raises `err` naming `what` and the dtype, described to the
/// user as `expected`.
pub(crate) fn numeric_copy<T: Element + Copy>(
    obj: &Bound<'_, PyAny>,
    what: &str,
    dtype: &str,
    allow_bool: bool,
    expected: &str,
    err: ErrFn,
) -> PyResult<(Vec<T>, Vec<usize>)> {
    let array = untyped(obj, what, err)?;
    let kind = array.dtype().kind();
    if !(matches!(kind, b'f' | b'i' | b'u') || (allow_bool && kind == b'b')) {
        return Err(err(format!(
            "{what}: expected {expected}, got dtype {}",
            array.dtype()
        )));
    }
    let converted = if array.is_instance_of::<PyArrayDyn<T>>() {
        array.into_any()
    } else {
        array.call_method1("astype", (dtype,))?
    };
    let typed = converted
        .cast_into::<PyArrayDyn<T>>()
        .map_err(|_| err(format!("{what}: could not convert to {dtype}")))?;
    let ro = typed.readonly();
    let view = ro.as_array();
    Ok((view.iter().copied().collect(), view.shape().to_vec()))
}

/// `data` as a numpy array of `shape` (a length that does not match the
/// shape is an internal error: `RuntimeError`).
pub(crate) fn array<'py, T: Element>(
    py: Python<'py>,
    shape: &[usize],
    data: Vec<T>,
) -> PyResult<Bound<'py, PyAny>> {
    use numpy::IntoPyArray;
    let a = numpy::ndarray::ArrayD::from_shape_vec(numpy::ndarray::IxDyn(shape), data)
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py).into_any())
}
