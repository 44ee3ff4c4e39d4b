"""Maneuver values (ARCHITECTURE.md, "Maneuver values"): which constant action, held, keeps
the system clear of U, read from one observation.

For each maneuver m (a constant action of a small grid over the action box; Dubins: the two
full turns) the *value* V_m(x) is the worst signed clearance from U along the true
trajectory that holds m for ``hold_steps`` steps (:func:`hold_values`, the simulator's own
dynamics; :func:`clearance` per env). A small MLP reads what B reads (the tokens of the
latest frame, the proprio) and is fitted to V on rendered, encoded states: uniform in D and
as many near the edge of viability (best value within ``edge_band`` of 0). The run-time
monitor ranks the lookahead's maneuvers by it, and accepts an action only where the best
value at the world model's prediction (its *recovery*) is at least κ, calibrated here: the
split-conformal (1 - δ) quantile of the recovery's optimism, ``max_m V_m(d(h, a)) -
max_m V_true(next)``, on fresh windows near the edge under uniform candidate actions.

:func:`add_maneuver_values` (stage ``maneuver-values``) adds the model to a bundle (format
version 3: ``maneuver_value.onnx``, ``models.maneuver_value``, ``maneuver_values``, its
parity case and ``training.metrics.maneuver_values``) through :func:`split.rewrite_bundle`,
so a failed fit or export changes nothing. The true state labels the training frames only;
the encoder, d, B and π are not changed.
"""

from __future__ import annotations

import copy
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .config import ManeuverValuesConfig

FILE = "maneuver_value.onnx"
IO = (["tokens", "proprio"], ["value"])
UNITS = {"dubins": "m (distance from U's square; negative: depth inside)",
         "pendulum": "share of the safe box's half-width (the smaller of theta's and theta-dot's)"}
BINS = [(0.0, 0.03), (0.03, 0.06), (0.06, 0.1), (0.1, float("inf"))]


def clearance(env: str, states: np.ndarray, params: dict) -> np.ndarray:
    """Signed clearance of each state from U (positive outside U, negative inside).

    Dubins: the distance from the car's position to U's square (``probe.DUBINS_U_HALF``),
    minus the depth inside it. Pendulum: the smaller of θ's and θ̇'s distances to the edge
    of the safe box, each as a share of its half-width (U is the box's complement)."""
    s = np.asarray(states, dtype=np.float64)
    if env == "dubins":
        from .probe import DUBINS_U_HALF
        ax, ay = np.abs(s[:, 0]) - DUBINS_U_HALF, np.abs(s[:, 1]) - DUBINS_U_HALF
        outside = np.hypot(np.maximum(ax, 0.0), np.maximum(ay, 0.0))
        return np.where((ax < 0) & (ay < 0), np.maximum(ax, ay), outside)
    if env == "pendulum":
        theta = (s[:, 0] + np.pi) % (2 * np.pi) - np.pi
        half_t, half_w = np.pi / 2, 1.5
        return np.minimum((half_t - np.abs(theta)) / half_t, (half_w - np.abs(s[:, 1])) / half_w)
    raise ValueError(f"maneuver values: no clearance is defined for env {env!r}")


def maneuver_actions(low: list[float], high: list[float], points: int) -> np.ndarray:
    """The maneuvers ``[K, A]``: ``points`` per action dim over the box, first dim slowest
    (lcbc-core's ``filter::grid``; 1 point is the centre)."""
    if points < 1:
        raise ValueError(f"maneuver values: points must be >= 1, got {points}")
    axes = [np.array([0.5 * (lo + hi)]) if points == 1 else lo + (hi - lo) * np.arange(points) / (points - 1)
            for lo, hi in zip(low, high)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1).astype(np.float32)


def hold_values(env: str, states: np.ndarray, actions: np.ndarray, hold_steps: int) -> np.ndarray:
    """V ``[N, K]``: for each maneuver, the worst :func:`clearance` over the states 0 ..
    ``hold_steps`` of the true trajectory that holds it."""
    import lcbc
    if actions.shape[1] != 1:
        raise ValueError(f"maneuver values: action_dim {actions.shape[1]}, only 1 is supported")
    params = lcbc.env_info(env)["params"]
    s0 = np.asarray(states, dtype=np.float64)
    out = np.empty((len(s0), len(actions)))
    for k, a in enumerate(actions):
        x, u = s0.copy(), np.full(len(s0), float(a[0]))
        v = clearance(env, x, params)
        for _ in range(hold_steps):
            x = np.asarray(lcbc.step(env, x, u), dtype=np.float64)
            v = np.minimum(v, clearance(env, x, params))
        out[:, k] = v
    return out


class ValueNet(nn.Module):
    """V(tokens, proprio) -> ``[N, K]``: the inputs normalised (the proprio as sin and cos for
    a periodic env), a GELU MLP, the outputs scaled back."""

    def __init__(self, t: int, d: int, p: int, k: int, hidden: int, layers: int, periodic: bool):
        super().__init__()
        self.periodic = periodic
        width = t * d + (2 * p if periodic else p)
        dims = [width] + [hidden] * layers
        mods: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            mods += [nn.Linear(a, b), nn.GELU()]
        self.net = nn.Sequential(*mods, nn.Linear(dims[-1], k))
        for name, n in (("mu", width), ("sd", width), ("ymu", k), ("ysd", k)):
            self.register_buffer(name, torch.zeros(n) if name.endswith("mu") else torch.ones(n))

    def features(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        p = torch.cat([torch.sin(proprio), torch.cos(proprio)], dim=1) if self.periodic else proprio
        return torch.cat([tokens.flatten(1), p], dim=1)

    def forward(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        x = (self.features(tokens, proprio) - self.mu) / self.sd
        return self.net(x) * self.ysd + self.ymu


def _encode(mon, env: str, states: np.ndarray, size: int, chunk: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    import lcbc
    tok, pro = [], []
    for i in range(0, len(states), chunk):
        s = states[i:i + chunk]
        tok.append(np.asarray(mon.encode(lcbc.render(env, s, size)), dtype=np.float32))
        pro.append(np.asarray(lcbc.proprio(env, s), dtype=np.float32).reshape(len(s), -1))
    return np.concatenate(tok), np.concatenate(pro)


def _draw(env: str, n_uniform: int, n_edge: int, band: float, actions: np.ndarray, hold: int,
          seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States (uniform in D, then near the edge) and their values."""
    import lcbc
    s = np.asarray(lcbc.sample(env, "D", n_uniform, seed=seed), dtype=np.float64)
    parts, vals = [s], [hold_values(env, s, actions, hold)]
    got, k = 0, 1
    while got < n_edge:
        c = np.asarray(lcbc.sample(env, "D", max(4 * (n_edge - got), 1000), seed=seed + 1000 * k), dtype=np.float64)
        v = hold_values(env, c, actions, hold)
        near = np.abs(v.max(axis=1)) < band
        take = min(int(near.sum()), n_edge - got)
        parts.append(c[near][:take])
        vals.append(v[near][:take])
        got, k = got + take, k + 1
        if k > 50:
            raise ValueError(f"maneuver values: found {got} of {n_edge} states within {band} of the edge")
    return np.concatenate(parts), np.concatenate(vals)


def _fit(cfg: ManeuverValuesConfig, tok: np.ndarray, pro: np.ndarray, y: np.ndarray, periodic: bool,
         log) -> ValueNet:
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    t, d, p, k = tok.shape[1], tok.shape[2], pro.shape[1], y.shape[1]
    net = ValueNet(t, d, p, k, cfg.hidden, cfg.layers, periodic)
    xt, xp, yt = torch.from_numpy(tok), torch.from_numpy(pro), torch.from_numpy(y.astype(np.float32))
    with torch.no_grad():
        f = net.features(xt, xp)
        net.mu.copy_(f.mean(0))
        net.sd.copy_(f.std(0) + 1e-6)
        net.ymu.copy_(yt.mean(0))
        net.ysd.copy_(yt.std(0) + 1e-6)
        fn = (f - net.mu) / net.sd
    yn = (yt - net.ymu) / net.ysd
    opt = torch.optim.Adam(net.net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    for step in range(cfg.steps):
        idx = torch.randint(0, len(fn), (cfg.batch,), generator=gen)
        loss = (net.net(fn[idx]) - yn[idx]).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if log and (step + 1) % max(cfg.steps // 4, 1) == 0:
            log(f"maneuver-values: step {step + 1}/{cfg.steps}, loss {loss.item():.4g}")
    return net.eval()


@torch.no_grad()
def _predict(net: ValueNet, tok: np.ndarray, pro: np.ndarray) -> np.ndarray:
    return net(torch.from_numpy(tok), torch.from_numpy(pro)).numpy().astype(np.float64)


def _scores(pred: np.ndarray, true: np.ndarray) -> dict:
    """RMSE per maneuver, and how often the maneuver ranked best saves where some does but
    not all do (by the best maneuver's clearance)."""
    err = pred - true
    best = true.max(axis=1)
    decisive = (best > 0) & (true.min(axis=1) <= 0)
    picked = true[np.arange(len(true)), pred.argmax(axis=1)] > 0
    rows = []
    for lo, hi in BINS:
        sel = decisive & (best >= lo) & (best < hi)
        rows.append({"best_m": [lo, None if math.isinf(hi) else hi], "states": int(sel.sum()),
                     "saving_pick": int((picked & sel).sum())})
    return {"states": int(len(true)), "rmse": [float(x) for x in np.sqrt((err ** 2).mean(axis=0))],
            "p90_abs": float(np.quantile(np.abs(err), 0.9)),
            "decisive": int(decisive.sum()), "saving_pick": int((picked & decisive).sum()), "by_best": rows}


def _calibrate(mon, net: ValueNet, env: str, cfg: ManeuverValuesConfig, actions: np.ndarray,
               low: np.ndarray, high: np.ndarray, h: int, size: int) -> dict:
    """κ: the recovery's optimism on fresh windows near the edge (see the module's doc)."""
    import lcbc
    rng = np.random.default_rng(cfg.seed + 77)
    n = cfg.calib_windows
    s0, _ = _draw(env, 0, n, cfg.edge_band, actions, cfg.hold_steps, cfg.seed + 50_000)
    hist = [s0]
    acts = rng.uniform(low, high, size=(n, h, len(low))).astype(np.float32)
    for j in range(h - 1):  # h - 1 true steps under random actions: the history
        hist.append(np.asarray(lcbc.step(env, hist[-1], acts[:, j, 0].astype(np.float64)), dtype=np.float64))
    now = hist[-1]
    nxt = np.asarray(lcbc.step(env, now, acts[:, -1, 0].astype(np.float64)), dtype=np.float64)
    toks, pros = zip(*(_encode(mon, env, s, size) for s in hist))
    tok, pro = np.stack(toks, axis=1), np.stack(pros, axis=1)
    zn, pn = [], []
    for i in range(0, n, 512):
        z, p = mon.dynamics(tok[i:i + 512], acts[i:i + 512], pro[i:i + 512])
        zn.append(np.asarray(z, dtype=np.float32))
        pn.append(np.asarray(p, dtype=np.float32).reshape(len(z), -1))
    zn, pn = np.concatenate(zn), np.concatenate(pn)
    true = hold_values(env, nxt, actions, cfg.hold_steps).max(axis=1)
    pred = _predict(net, zn, pn).max(axis=1)
    tn, tp = _encode(mon, env, nxt, size)
    framed = _predict(net, tn, tp).max(axis=1)
    r = pred - true
    k = min(int(math.ceil((n + 1) * (1 - cfg.delta))), n)
    kappa = max(float(np.sort(r)[k - 1]), 0.0)
    return {"windows": n, "delta": cfg.delta, "margin": kappa,
            "optimism": {"mean": float(r.mean()), "p50": float(np.quantile(r, 0.5)),
                         "p95": float(np.quantile(r, 0.95)), "p99": float(np.quantile(r, 0.99)),
                         "max": float(r.max())},
            "recovery_rmse": {"at_prediction": float(np.sqrt((r ** 2).mean())),
                              "at_true_next_frame": float(np.sqrt(((framed - true) ** 2).mean()))},
            "true_recoverable_share": float((true > 0).mean())}


def require_default_params(manifest: dict, stage: str, user: str) -> None:
    """A ``ValueError`` unless the bundle's env.params are lcbc's defaults, which ``user`` (a
    stage's true-system rollouts) runs on."""
    import lcbc
    defaults = json.loads(json.dumps(lcbc.env_info(manifest["env"]["id"])["params"]))  # tuples as lists
    if manifest["env"]["params"] != defaults:
        raise ValueError(f"{stage}: the bundle's env.params {manifest['env']['params']} are not lcbc's "
                         f"defaults {defaults}, which {user} use")


def fit_maneuver_values(bundle: Path, manifest: dict, cfg: ManeuverValuesConfig, log=print
                        ) -> tuple[ValueNet, np.ndarray, dict]:
    """Fit V to ``bundle``'s encoder and calibrate κ; returns the model, the maneuvers and
    the metrics (``training.metrics.maneuver_values``)."""
    import lcbc
    env = manifest["env"]["id"]
    require_default_params(manifest, "maneuver values", "the values' true trajectories")
    if manifest["history"] < 1:
        raise ValueError("maneuver values: the bundle's history must be >= 1")
    t0 = time.perf_counter()
    low, high = np.asarray(manifest["action_box"]["low"]), np.asarray(manifest["action_box"]["high"])
    actions = maneuver_actions(list(low), list(high), cfg.points)
    mon = lcbc.Monitor(bundle, maneuver_values=False)
    size = manifest["frame_size"]
    s, y = _draw(env, cfg.states, cfg.edge_states, cfg.edge_band, actions, cfg.hold_steps, cfg.seed)
    tok, pro = _encode(mon, env, s, size)
    log(f"maneuver-values: {len(s)} states ({cfg.edge_states} near the edge), {len(actions)} maneuvers held "
        f"{cfg.hold_steps} steps, encoded in {time.perf_counter() - t0:.0f}s")
    net = _fit(cfg, tok, pro, y, periodic=env == "dubins", log=log)
    hs, hy = _draw(env, cfg.held_out, cfg.held_out, cfg.edge_band, actions, cfg.hold_steps, cfg.seed + 10_000)
    ht, hp = _encode(mon, env, hs, size)
    held = _scores(_predict(net, ht, hp), hy)
    cal = _calibrate(mon, net, env, cfg, actions, low, high, manifest["history"], size)
    metrics = {"config": cfg.to_dict(), "maneuvers": actions.tolist(), "units": UNITS[env],
               "train_states": int(len(s)), "held_out": held, "calibration": cal,
               "seconds": time.perf_counter() - t0}
    return net, actions, metrics


def add_maneuver_values(bundle: str | Path, out: str | Path, cfg: ManeuverValuesConfig, log=print) -> dict:
    """Stage ``maneuver-values``: ``bundle`` with maneuver values, in ``out`` (a new folder or
    ``bundle`` itself; :func:`split.rewrite_bundle`). Returns the new manifest."""
    from .export import export_onnx, parity_batch_and_row
    from .split import _export_config, rewrite_bundle

    def change(work: Path, manifest: dict, par: dict) -> tuple[dict, tuple[str, ...]]:
        if manifest.get("format_version") == 1:
            raise ValueError(f"{bundle}: format_version 1; run lcbc-train split-bundle first")
        net, actions, metrics = fit_maneuver_values(work, manifest, cfg, log=log)
        exporter, opset = _export_config(manifest)
        ptok = np.asarray(par["barrier"]["inputs"]["tokens"]["data"], dtype=np.float32).reshape(
            par["barrier"]["inputs"]["tokens"]["shape"])
        ppro = np.asarray(par["barrier"]["inputs"]["proprio"]["data"], dtype=np.float32).reshape(
            par["barrier"]["inputs"]["proprio"]["shape"])
        export_onnx(net, (torch.from_numpy(ptok), torch.from_numpy(ppro)), work / FILE, IO, opset, exporter)
        feeds = {"tokens": ptok, "proprio": ppro}
        atol = float(par.get("atol", 1e-5))
        worst, outs = parity_batch_and_row(net, work / FILE, feeds, IO[1], atol)
        from .export import _tensor
        par["maneuver_value"] = {"inputs": {k: _tensor(v) for k, v in feeds.items()},
                                 "outputs": {k: _tensor(v) for k, v in outs.items()}}
        man = copy.deepcopy(manifest)
        man["format_version"] = 3
        t, d, p = man["tokens"]["count"], man["tokens"]["dim"], man["proprio_dim"]
        man["models"]["maneuver_value"] = {
            "file": FILE,
            "inputs": [{"name": "tokens", "dtype": "float32", "shape": ["N", t, d]},
                       {"name": "proprio", "dtype": "float32", "shape": ["N", p]}],
            "outputs": [{"name": "value", "dtype": "float32", "shape": ["N", len(actions)]}]}
        cal = metrics["calibration"]
        man["maneuver_values"] = {
            "actions": actions.astype(np.float64).tolist(), "hold_steps": cfg.hold_steps, "margin": cal["margin"],
            "definition": {"value": f"worst signed clearance from U over {cfg.hold_steps} held steps of the true "
                                    f"system, {UNITS[man['env']['id']]}",
                           "margin": f"split-conformal (1 - delta) quantile of max_m V_m(d(h, a)) - max_m V_true(next), "
                                     f"delta {cfg.delta}, {cal['windows']} windows near the edge (best value within "
                                     f"{cfg.edge_band} of 0), H-1 random true steps of history, uniform candidate "
                                     f"actions"}}
        metrics["parity_max_abs"] = worst
        man.setdefault("training", {}).setdefault("metrics", {})["maneuver_values"] = metrics
        return man, (FILE,)

    man = rewrite_bundle(bundle, out, "maneuver-values", change)
    m = man["training"]["metrics"]["maneuver_values"]
    h, c = m["held_out"], m["calibration"]
    log(f"maneuver-values: {out}: held-out RMSE {['%.4f' % x for x in h['rmse']]}, the maneuver ranked best saves "
        f"in {h['saving_pick']} of {h['decisive']} decisive states; margin kappa {c['margin']:.4f} (delta "
        f"{c['delta']}, {c['windows']} windows; optimism p50 {c['optimism']['p50']:.4f}, p99 "
        f"{c['optimism']['p99']:.4f})")
    return man
