"""The encoder's resolution probe: it tells an encoder that shows the car's position
from one that does not, and its reference barrier means what it says."""

import numpy as np
import pytest
import torch
from torch import nn

import lcbc
from lcbc_train.probe import DUBINS_U_HALF, resolution_probe, turning_circle_barrier, turning_circle_clearances

class _Centroid(nn.Module):
    """An encoder that reads the car's centroid off the frame: one token ``[x, y, area, 0]``
    of the car's coverage, taken from blue minus red (lcbc-sim's Dubins colours: the car
    (40, 80, 200) gives 160, the arena (240, 240, 240) and the goal (60, 170, 60) 0)."""

    frame_size = 64

    def __init__(self) -> None:
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(1))

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        c = ((frames[..., 2].float() - frames[..., 0].float()) / 160.0).clamp_min(0.0)
        ax = torch.arange(64, dtype=torch.float32)
        m = c.sum((1, 2)).clamp_min(1e-3)
        x = (c * ax[None, None, :]).sum((1, 2)) / m
        y = (c * ax[None, :, None]).sum((1, 2)) / m
        return torch.stack([x, y, m, torch.zeros_like(m)], dim=1)[:, None, :]


class _Blind(_Centroid):
    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return torch.zeros(len(frames), 1, 4)


def test_the_reference_barriers_u_is_the_simulators():
    inside = np.array([[DUBINS_U_HALF - 1e-3, 0.0, 0.0], [0.0, -(DUBINS_U_HALF - 1e-3), 1.0],
                       [DUBINS_U_HALF - 1e-3, DUBINS_U_HALF - 1e-3, 2.0]])
    outside = inside.copy()
    outside[:, :2] = np.sign(inside[:, :2]) * (DUBINS_U_HALF + 1e-3)
    assert np.asarray(lcbc.contains("dubins", "U", inside)).all()
    assert not np.asarray(lcbc.contains("dubins", "U", outside)).any()


def test_the_reference_barrier_certifies_viable_states_only():
    s = np.asarray(lcbc.sample("dubins", "D", 4000, seed=3))
    b = turning_circle_barrier(s, lcbc.env_info("dubins")["params"])
    safe = b < -1e-6
    assert 500 < safe.sum() < 3900  # neither side is empty
    assert np.asarray(lcbc.viable("dubins", s[safe])).all()
    assert not np.asarray(lcbc.contains("dubins", "U", s[safe])).any()
    assert (b[np.asarray(lcbc.contains("dubins", "U", s))] > 0).all()


def _enters_u_under_a_full_turn(states: np.ndarray, turn: float, steps: int = 130) -> np.ndarray:
    x, hit = states.copy(), np.zeros(len(states), bool)
    for _ in range(steps):  # 130 steps of 0.05 rad x 2 turn more than a whole circle
        x = np.asarray(lcbc.step("dubins", x, np.full(len(x), turn)))
        hit |= np.asarray(lcbc.contains("dubins", "U", x))
    return hit


def test_the_reference_barriers_circles_are_the_simulated_ones():
    # just inside B <= 0 one full turn misses U; well outside, both turns enter it
    params = lcbc.env_info("dubins")["params"]
    s = np.asarray(lcbc.sample("dubins", "D", 20000, seed=4))
    b = turning_circle_barrier(s, params)
    edge, deep = s[(b > -0.01) & (b < 0)], s[(b > 0.06) & (b < 0.2)]
    assert len(edge) > 50 and len(deep) > 50
    assert not (_enters_u_under_a_full_turn(edge, 2.0) & _enters_u_under_a_full_turn(edge, -2.0)).any()
    assert (_enters_u_under_a_full_turn(deep, 2.0) & _enters_u_under_a_full_turn(deep, -2.0)).all()


def test_each_clearance_is_its_own_turns():
    # a clearance just above 0 keeps its own turn out of U, one well below 0 does not,
    # whatever the other turn's; the barrier is minus the larger one
    params = lcbc.env_info("dubins")["params"]
    s = np.asarray(lcbc.sample("dubins", "D", 20000, seed=5))
    left, right = turning_circle_clearances(s, params)
    assert np.array_equal(turning_circle_barrier(s, params), -np.maximum(left, right))
    for c, turn in ((left, 2.0), (right, -2.0)):
        edge, deep = s[(c > 0) & (c < 0.01)], s[(c < -0.06) & (c > -0.2)]
        assert len(edge) > 20 and len(deep) > 20
        assert not _enters_u_under_a_full_turn(edge, turn).any()
        assert _enters_u_under_a_full_turn(deep, turn).all()


def test_the_probe_tells_a_resolving_encoder_from_a_blind_one():
    kw = dict(states=4000, held_out=800, steps=800, moves=300, seed=1)
    good = resolution_probe(_Centroid(), "dubins", **kw)
    blind = resolution_probe(_Blind(), "dubins", **kw)
    assert good["rmse"]["x_m"] < 0.1 < 0.5 < blind["rmse"]["x_m"]
    assert good["move"]["error_p50"] < 0.005 < blind["move"]["error_p50"]
    assert good["turning_circle_barrier_move"]["error_p50"] < blind["turning_circle_barrier_move"]["error_p50"]
    assert good["move"] == {**good["move"], "along": "x_m", "by": 0.01, "states": 300}


def test_the_probe_on_the_pendulum_and_its_refusals():
    enc = _Blind()
    enc.frame_size = 64
    out = resolution_probe(enc, "pendulum", states=400, held_out=100, steps=20, moves=50)
    assert set(out["rmse"]) == {"theta_rad", "theta_dot"} and "turning_circle_barrier_move" not in out
    assert out["move"]["along"] == "theta_rad"
    with pytest.raises(ValueError, match="held_out"):
        resolution_probe(enc, "pendulum", states=100, held_out=95)
