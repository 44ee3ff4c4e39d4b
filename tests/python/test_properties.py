"""Property tests over the public Python functions' arguments.

Whatever a caller passes — any shape, dtype, size or value — a function either
returns a well-formed result or raises one of the documented exceptions
(``ValueError``, ``TypeError``, ``OverflowError`` for an integer beyond 64 bits,
``MemoryError`` or ``lcbc.LcbcError``): never a
panic, an abort or another exception. Bounded runs (a fixed example count, no
deadline: speed is not what is tested).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import lcbc

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

ALLOWED = (ValueError, TypeError, OverflowError, MemoryError, lcbc.LcbcError)
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

envs = st.sampled_from(["pendulum", "dubins", "Pendulum", "cartpole", ""])
dtypes = st.sampled_from([np.float64, np.float32, np.int64, np.uint8, np.bool_, np.complex128, object])
values = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.integers(-10**6, 10**6))


@st.composite
def arrays(draw):
    dtype = draw(dtypes)
    shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5))
    if dtype is object:
        return np.full(shape, draw(st.sampled_from([None, "x", 1.0])), dtype=object)
    if dtype is np.complex128:
        return np.zeros(shape, dtype=dtype)
    if dtype is np.bool_:
        return np.zeros(shape, dtype=dtype)
    fill = draw(values)
    try:
        with warnings.catch_warnings():  # a NaN or huge fill cast to an integer dtype is fine here
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.full(shape, fill, dtype=dtype)
    except (OverflowError, ValueError):
        return np.zeros(shape, dtype=dtype)


def _call(fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except ALLOWED:
        return None


@SETTINGS
@given(env=envs, states=arrays(), actions=arrays())
def test_step(env, states, actions):
    out = _call(lcbc.step, env, states, actions)
    if out is not None:
        assert np.asarray(out).dtype == np.float64


@SETTINGS
@given(env=envs, states=arrays(), size=st.integers(-5, 70))
def test_render(env, states, size):
    out = _call(lcbc.render, env, states, size)
    if out is not None:
        assert np.asarray(out).dtype == np.uint8


@SETTINGS
@given(env=envs, set_=st.sampled_from(["C", "U", "D", "c", "X", ""]), states=arrays())
def test_contains_and_viable(env, set_, states):
    out = _call(lcbc.contains, env, set_, states)
    if out is not None and not isinstance(out, bool):
        assert np.asarray(out).dtype == np.bool_
    out = _call(lcbc.viable, env, states)
    if out is not None and not isinstance(out, bool):
        assert np.asarray(out).dtype == np.bool_


@SETTINGS
@given(env=envs, states=arrays())
def test_reference_action_and_proprio(env, states):
    _call(lcbc.reference_action, env, states)
    _call(lcbc.proprio, env, states)


@SETTINGS
@given(env=envs, set_=st.sampled_from(["C", "U", "D", "Q"]), n=st.integers(-3, 50), seed=st.integers(-3, 2**70))
def test_sample(env, set_, n, seed):
    out = _call(lcbc.sample, env, set_, n, seed=seed)
    if out is not None:
        assert len(out) == n


@pytest.fixture(scope="module")
def monitor():
    return lcbc.Monitor("pendulum")


@SETTINGS
@given(frame=arrays(), proprio=arrays(), nominal=st.one_of(st.none(), arrays()))
def test_monitor_step_never_raises_and_always_acts(monitor, frame, proprio, nominal):
    d = monitor.step(frame, proprio, nominal)
    a = np.asarray(d["action"], dtype=np.float64)
    assert a.shape == (1,) and np.isfinite(a).all() and -6.0 <= a[0] <= 6.0
    assert isinstance(d["reason"], str)


@SETTINGS
@given(frame=arrays(), proprio=arrays(), actions=arrays())
def test_monitor_methods(monitor, frame, proprio, actions):
    _call(monitor.observe, frame, proprio)
    _call(monitor.check, actions)
    _call(monitor.check_many, actions)
    _call(monitor.commit, actions)
    d = monitor.filter(np.zeros(1))
    assert np.isfinite(np.asarray(d["action"], dtype=np.float64)).all()


@SETTINGS
@given(kwargs=st.fixed_dictionaries({}, optional={
    "epsilon": values, "deadline_ms": values, "grid_points": st.integers(-2, 10**6),
    "residual_alarm_steps": st.integers(-2, 5), "intra_threads": st.integers(-2, 300),
    "fallback_action": st.one_of(st.none(), st.lists(values, max_size=3)),
}))
def test_monitor_config(kwargs):
    _call(lcbc.Monitor, "pendulum", **kwargs)
