"""Stage ``certify``: a certificate that holds under the true dynamics (ARCHITECTURE.md,
"The certificate"). Our addition to the paper, after its joint B/pi phase:

1. :func:`fine_tune_barrier` - B on **true** transitions under pi's action, in
   counterexample-guided rounds of fresh random states (d and pi frozen); a falling B
   outside C is penalised, so the certified set {B <= 0} shrinks rather than grows
   into U (a penalty, not a constraint: ``lcbc verify`` checks U). With
   ``certify.readout`` instead :func:`fit_readout_barrier`: a new B = g(r(z), p) whose
   read-out r is trained to the state quantities proprio does not carry, and g on the
   true conditions of pi and of the candidate grid, over those few quantities.
1b. with ``certify.policy_states``, :func:`fit_policy` - pi (B frozen) towards the
   true condition: the filter's choice under the true dynamics where pi fails it.
2. :func:`fine_tune_dynamics` - d (B frozen) for B-consistency: latent MSE does not
   weigh the directions B reads, so d's error *in B* is trained down directly.
3. :func:`calibrate` - the run-time margin epsilon, a split-conformal quantile of
   B_true(next) - B_model(next) on windows disjoint from steps 1 and 2, under the
   monitor's candidate actions, inside {B <= 0}.

The order matters: d is tuned to the final B, epsilon to that d; any change to B
repeats the chain. The true state labels and steps the training data only; B, pi
and d still read frames (encoded) and proprio. Configuration:
:class:`lcbc_train.config.CertifyConfig`.

Outputs ``<run>/certify/{barrier,policy,dynamics}.safetensors``, ``robust.json``
(the manifest's ``robust`` section), ``config.json``, ``metrics.json``; the bundle
stage uses them when they exist.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

import lcbc

from .barrier_policy import ReadoutBarrier
from .data import READOUT_NAMES, encode_frames, env_dims, module_device, readout_targets
from .probe import turning_circle_barrier
from .losses import barrier_loss, latent_consistency_loss, proprio_loss
from .runs import Timer, environment, save_checkpoint, seed_everything, setup_torch, stage_dir, write_json
from .config import SafetyConfig

Encode = Callable[[np.ndarray], tuple[torch.Tensor, torch.Tensor]]


def make_encoder(env: str, enc: nn.Module) -> Encode:
    """``states [N, dim]`` -> (tokens ``[N,T,D]``, proprio ``[N,P]``): rendered by lcbc, encoded;
    both on the encoder's device."""
    size = enc.frame_size
    dev = module_device(enc)

    def encode(states: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        states = np.asarray(states, dtype=np.float64)
        tok = encode_frames(enc, lcbc.render(env, states, size), dev, out=dev)
        prop = np.asarray(lcbc.proprio(env, states), dtype=np.float32).reshape(len(states), -1)
        return tok, torch.from_numpy(prop).to(dev)

    return encode


@torch.no_grad()
def _apply(module: nn.Module, tok: torch.Tensor, prop: torch.Tensor, batch: int = 4096) -> torch.Tensor:
    outs = [module(tok[i:i + batch], prop[i:i + batch]) for i in range(0, len(tok), batch)]
    return torch.cat(outs) if outs else torch.zeros(0, 1, device=tok.device)


def _actions(a: torch.Tensor) -> np.ndarray:
    """Actions for the simulator (numpy float64; from any device)."""
    a = a.detach().cpu().numpy().astype(np.float64)
    return a[:, 0] if a.shape[1] == 1 else a


def action_grid(env: str, points: int) -> np.ndarray:
    """The monitor's candidate grid ``[K, A]`` (lcbc-core ``filter::grid``, 1-D boxes)."""
    dims = env_dims(env)
    if dims["action_dim"] != 1:
        raise ValueError(f"the candidate grid here covers 1-D action boxes, {env} has {dims['action_dim']}")
    lo, hi = dims["action_low"][0], dims["action_high"][0]
    if points == 1:
        return np.array([[0.5 * (lo + hi)]])
    t = np.arange(points, dtype=np.float64) / (points - 1)
    return np.asarray((lo + t * (hi - lo)).astype(np.float32), dtype=np.float64)[:, None]


def true_condition(b_now: torch.Tensor, b_next: torch.Tensor, alpha: float) -> torch.Tensor:
    """``b_next <= alpha b_now`` with finite values (the verify criterion)."""
    return torch.isfinite(b_now) & torch.isfinite(b_next) & (b_next <= alpha * b_now)


# ---- 1. B on true transitions ------------------------------------------------------------------


def policy_pairs(env: str, encode: Encode, policy: nn.Module, states: np.ndarray):
    """(z, p, z', p') with x' = step(x, pi(z, p)) in the true dynamics."""
    tok, prop = encode(states)
    a = _actions(_apply(policy, tok, prop))
    nxt = lcbc.step(env, states, a)
    tok1, prop1 = encode(nxt)
    return tok, prop, tok1, prop1


@torch.no_grad()
def policy_violations(env: str, encode: Encode, barrier: nn.Module, policy: nn.Module, states: np.ndarray,
                      alpha: float) -> dict:
    """pi's true condition on ``states``: how many have B <= 0, how many of those violate it."""
    tok, prop, tok1, prop1 = policy_pairs(env, encode, policy, states)
    b0 = _apply(barrier, tok, prop).squeeze(-1)
    b1 = _apply(barrier, tok1, prop1).squeeze(-1)
    inside = b0 <= 0
    bad = inside & ~true_condition(b0, b1, alpha)
    viable = torch.from_numpy(np.asarray(lcbc.viable(env, states), dtype=bool)).to(b0.device)
    in_c = torch.from_numpy(np.asarray(lcbc.contains(env, "C", states), dtype=bool)).to(b0.device) & viable
    in_u = torch.from_numpy(np.asarray(lcbc.contains(env, "U", states), dtype=bool)).to(b0.device)
    return {"states": int(len(states)), "certified": int(inside.sum()), "violations": int(bad.sum()),
            "c_states": int(in_c.sum()), "c_certified": int((in_c & inside).sum()),  # viable C
            "u_certified": int((in_u & inside).sum()),
            "nonviable_certified": int((~viable & inside).sum()), "bad_mask": bad.cpu().numpy(),
            "worst_slack": float((alpha * b0 - b1)[inside].min()) if bool(inside.any()) else None,
            "slack": (alpha * b0 - b1).cpu().numpy()}


def _pool(env: str, n: int, seed: int) -> np.ndarray:
    return np.asarray(lcbc.sample(env, "D", n, seed=seed), dtype=np.float64)


def fine_tune_barrier(cfg: SafetyConfig, encode: Encode, barrier: nn.Module, policy: nn.Module,
                      log=print) -> dict:
    """Step 1 (see the module docs). ``barrier`` is trained in place; returns the rounds' records."""
    cc, lc, env = cfg.certify, cfg.loss, cfg.env
    b0 = _copy_frozen(barrier)
    for prm in policy.parameters():
        prm.requires_grad_(False)
    # Fixed C, U and outside-C samples for the classification and only-rise terms. C is
    # replaced by its viable part (the paper asks that trajectories from the safe set never
    # enter U); its non-viable states join U's side (B > 0).
    sc = lcbc.sample(env, "C", 8000, seed=cc.seed + 1000)
    su = lcbc.sample(env, "U", 8000, seed=cc.seed + 1001)
    viable = np.asarray(lcbc.viable(env, sc), dtype=bool)
    su, sc = np.concatenate([su, sc[~viable]]), sc[viable]
    so = _pool(env, 16000, cc.seed + 1002)
    so = so[~np.asarray(lcbc.contains(env, "C", so), dtype=bool)]
    cz, cp = encode(sc)
    uz, up = encode(su)
    oz, op = encode(so)
    ob0 = _apply(b0, oz, op).squeeze(-1)
    opt = torch.optim.Adam(barrier.parameters(), lr=cc.lr)
    dev = module_device(barrier)
    rng = np.random.default_rng(cc.seed)  # batches and jitter drawn by numpy: the same on every device
    pick = lambda n: torch.from_numpy(rng.integers(0, n, size=cc.batch_size)).to(dev)  # noqa: E731
    carried = np.zeros((0, so.shape[1]))
    buf: list[tuple[torch.Tensor, ...]] = []
    records, timer = [], Timer()
    for r in range(cc.rounds):
        for g in opt.param_groups:
            g["lr"] = cc.lr * cc.final_lr_factor ** (r / max(1, cc.rounds - 1))
        fresh = _pool(env, cc.pool, cc.seed + r)
        barrier.eval()
        ev = policy_violations(env, encode, barrier, policy, fresh, cc.alpha)
        tok, prop = encode(fresh)
        near = (_apply(barrier, tok, prop).squeeze(-1) <= cc.band).cpu().numpy()
        # counterexamples of this fresh pool, worst first, join the carried set
        bad = fresh[ev["bad_mask"]]
        worst = np.argsort(ev["slack"][ev["bad_mask"]])
        carried = np.concatenate([bad[worst], carried])[:cc.keep]
        states = np.concatenate([fresh[near], carried])
        if cc.jitter and len(states) > 1:
            sd = cc.jitter_scale * states.std(0, keepdims=True)
            jit = np.repeat(states, cc.jitter, axis=0)
            jit = jit + rng.standard_normal(jit.shape) * sd
            jit = jit[np.asarray(lcbc.contains(env, "D", jit), dtype=bool)]
            states = np.concatenate([states, jit])
        pairs = policy_pairs(env, encode, policy, states)
        buf.append(pairs)
        buf = buf[-6:]  # the last rounds' pairs (pi is fixed: they stay valid)
        z0, p0, z1, p1 = (torch.cat([b[i] for b in buf]) for i in range(4))
        barrier.train()
        for _ in range(cc.steps_per_round):
            il, ic, iu, io = pick(len(z0)), pick(len(cz)), pick(len(uz)), pick(len(oz))
            bn = barrier(z0[il], p0[il]).squeeze(-1)
            bx = barrier(z1[il], p1[il]).squeeze(-1)
            mask = (bn.detach() <= cc.band).float()
            l_lie = (torch.relu(bx - cc.alpha * bn + cc.margin) * mask).sum() / mask.sum().clamp_min(1.0)
            l_cls = barrier_loss(barrier(cz[ic], cp[ic]).squeeze(-1), barrier(uz[iu], up[iu]).squeeze(-1),
                                 lc.xi1, lc.xi2, lc.margin_c, lc.margin_u)
            l_rise = torch.relu(ob0[io] - barrier(oz[io], op[io]).squeeze(-1)).mean()
            loss = l_lie + cc.w_class * l_cls + cc.w_shrink * l_rise
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(barrier.parameters(), 1.0)
            opt.step()
        rec = {"round": r + 1, "fresh": {k: v for k, v in ev.items() if k not in ("bad_mask", "slack")},
               "pairs": int(len(z0)), "carried": int(len(carried)), "lie": float(l_lie.detach()),
               "class": float(l_cls.detach()), "rise": float(l_rise.detach()), "seconds": timer()}
        records.append(rec)
        f = rec["fresh"]
        log(f"certify: B round {r + 1}/{cc.rounds}: fresh pool {f['states']}: certified {f['certified']} "
            f"(viable C {f['c_certified']}/{f['c_states']}, U {f['u_certified']}, not viable "
            f"{f['nonviable_certified']}), true violations {f['violations']}; "
            f"pairs {rec['pairs']}; L_lie {rec['lie']:.4f} L_bar {rec['class']:.4f} L_rise {rec['rise']:.4f}  "
            f"{timer():.0f}s")
    barrier.eval()
    return {"rounds": records}


# ---- 1, with a read-out: a B over a state estimate -------------------------------------------


def _cosine_lr(opt: torch.optim.Optimizer, base: float, step: int, steps: int, floor: float = 0.0) -> None:
    """The rate at ``step`` of ``steps``: from ``base`` down to ``floor`` x ``base`` by a cosine."""
    for g in opt.param_groups:
        g["lr"] = base * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * step / steps)))


def _update(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def _freeze(module: nn.Module) -> None:
    module.eval()
    for prm in module.parameters():
        prm.requires_grad_(False)


@torch.no_grad()
def _read(rb: ReadoutBarrier, tok: torch.Tensor, batch: int = 4096) -> torch.Tensor:
    return torch.cat([rb.read(tok[i:i + batch]) for i in range(0, len(tok), batch)])


def fit_readout_barrier(cfg: SafetyConfig, encode: Encode, barrier0: nn.Module, policy: nn.Module,
                        log=print) -> tuple[ReadoutBarrier, dict]:
    """Step 1 with ``certify.readout``: a new B = g(r(z), p) (:class:`ReadoutBarrier`; pi and the
    barrier stage's ``barrier0`` frozen, ``barrier0``'s token and proprio normalisation kept).

    On ``readout_states`` uniform states x of D and their true successors under pi: r is
    trained to :func:`readout_targets` (Adam, 1e-3 with a cosine decay, batch ``batch_size``) and
    frozen. Then every candidate of the monitor's grid is stepped in the true dynamics from
    each x, and r reads the successors' frames, so g trains on a few numbers per frame: first
    regressed onto ``head_target``, then on L = L_C + ``w_unsafe`` L_U + ``w_lie_any`` L_any +
    ``w_lie_pi`` L_pi, with L_C = max(0, B + m) on viable C, L_U = max(0, m - B) on U and on
    non-viable states (m = ``head_class_margin``), and, on states with B <= ``band``, the hinges
    L_any = max(0, min_k B(x'_k) - alpha B(x) + margin) (some candidate meets the true
    condition) and L_pi = max(0, B(x'_pi) - alpha B(x) + margin) (pi does)."""
    cc, env = cfg.certify, cfg.env
    dev = module_device(barrier0)
    timer = Timer()
    _freeze(policy)
    k = len(READOUT_NAMES[env])
    torch.manual_seed(cc.seed + 400)  # initialised on the CPU (its generator), then moved
    rb = ReadoutBarrier(cfg.barrier, cc.readout, barrier0.num_tokens, barrier0.token_dim, barrier0.proprio_dim,
                        k, barrier0.periodic)
    rb.load_state_dict({n: getattr(barrier0, n).detach().cpu()
                        for n in ("token_mean", "token_std", "proprio_mean", "proprio_std")}, strict=False)
    rb.to(dev)
    rng = np.random.default_rng(cc.seed + 401)
    s0 = _pool(env, cc.readout_states, cc.seed + 400)
    tok, prop = encode(s0)
    s_pi = np.asarray(lcbc.step(env, s0, _actions(_apply(policy, tok, prop))), dtype=np.float64)
    tok_pi, prop_pi = encode(s_pi)

    # the read-out, on the states and pi's successors; a tenth held out
    x = torch.cat([tok, tok_pi])
    y = torch.from_numpy(readout_targets(env, np.concatenate([s0, s_pi]))).to(dev)
    order = rng.permutation(len(x))
    n_val = max(1, len(x) // 10)
    val, tr = order[:n_val], order[n_val:]
    with torch.no_grad():
        rb.readout_mean.copy_(y[tr].mean(0))
        rb.readout_std.copy_(y[tr].std(0).clamp_min(1e-6))
    yn = (y - rb.readout_mean) / rb.readout_std
    opt = torch.optim.Adam(rb.readout.parameters(), lr=1e-3)
    for step in range(cc.readout_steps):
        _cosine_lr(opt, 1e-3, step, cc.readout_steps)
        i = torch.from_numpy(tr[rng.integers(0, len(tr), size=cc.batch_size)]).to(dev)
        _update(opt, ((rb.read(x[i]) - yn[i]) ** 2).mean())
    _freeze(rb.readout)
    err = (_read(rb, x[torch.from_numpy(val).to(dev)]) * rb.readout_std + rb.readout_mean - y[val]).cpu().numpy()
    rmse = dict(zip(READOUT_NAMES[env], (float(v) for v in np.sqrt((err ** 2).mean(0)))))
    log(f"certify: read-out: held-out RMSE {rmse} ({len(val)} frames, {cc.readout_steps} steps)  {timer():.0f}s")
    r0, r_pi = _read(rb, tok), _read(rb, tok_pi)
    target = (_apply(barrier0, tok, prop).squeeze(-1) if cc.head_target == "barrier" else
              torch.from_numpy((turning_circle_barrier(s0, lcbc.env_info(env)["params"]) + cc.head_margin)
                               .astype(np.float32)).to(dev))
    del x, y, yn, tok, tok_pi

    # every grid candidate's true successor, read
    grid = action_grid(env, cc.grid_points)
    r_k, p_k = [], []
    for a in grid[:, 0]:
        t1, p1 = encode(np.asarray(lcbc.step(env, s0, np.full(len(s0), a)), dtype=np.float64))
        r_k.append(_read(rb, t1))
        p_k.append(p1)
    r1, p1 = torch.stack(r_k), torch.stack(p_k)  # [K, N, k], [K, N, P]
    viable = np.asarray(lcbc.viable(env, s0), dtype=bool)
    in_c = torch.from_numpy(np.asarray(lcbc.contains(env, "C", s0), dtype=bool) & viable).to(dev).float()
    neg = torch.from_numpy(np.asarray(lcbc.contains(env, "U", s0), dtype=bool) | ~viable).to(dev).float()
    log(f"certify: read {len(grid)} candidates' successors of {len(s0)} states  {timer():.0f}s")

    n, kk = len(s0), len(grid)
    pick = lambda: torch.from_numpy(rng.integers(0, n, size=1024)).to(dev)  # noqa: E731
    opt = torch.optim.Adam(rb.head.parameters(), lr=1e-3)
    for step in range(cc.head_init_steps):
        i = pick()
        loss = ((rb.from_reading(r0[i], prop[i]).squeeze(-1) - target[i]) ** 2).mean()
        _update(opt, loss)
    l_init = float(loss.detach()) if cc.head_init_steps else None
    opt = torch.optim.Adam(rb.head.parameters(), lr=cc.lr)
    m, alpha = cc.head_class_margin, cc.alpha

    def conditions(i: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        b0 = rb.from_reading(r0[i], prop[i]).squeeze(-1)
        b_pi = rb.from_reading(r_pi[i], prop_pi[i]).squeeze(-1)
        b_k = rb.from_reading(r1[:, i].reshape(-1, k), p1[:, i].reshape(kk * len(i), -1)).reshape(kk, -1)
        return b0, b_pi, b_k

    for step in range(cc.head_steps):
        _cosine_lr(opt, cc.lr, step, cc.head_steps)
        i = pick()
        b0, b_pi, b_k = conditions(i)
        l_c = (torch.relu(b0 + m) * in_c[i]).mean()
        l_u = (torch.relu(m - b0) * neg[i]).mean()
        mask = (b0.detach() <= cc.band).float()
        denom = mask.sum().clamp_min(1.0)
        l_any = (torch.relu(b_k.min(0).values - alpha * b0 + cc.margin) * mask).sum() / denom
        l_pi = (torch.relu(b_pi - alpha * b0 + cc.margin) * mask).sum() / denom
        _update(opt, l_c + cc.w_unsafe * l_u + cc.w_lie_any * l_any + cc.w_lie_pi * l_pi)
    _freeze(rb)
    with torch.no_grad():
        b0, b_pi, b_k = conditions(torch.arange(n, device=dev))
    inside = b0 <= 0
    in_u = torch.from_numpy(np.asarray(lcbc.contains(env, "U", s0), dtype=bool)).to(dev)
    nonviable = torch.from_numpy(~viable).to(dev)
    seen = {"states": n, "certified": int(inside.sum()),
            "viable_c_certified": int((inside & (in_c > 0)).sum()), "viable_c": int(in_c.sum()),
            "u_certified": int((inside & in_u).sum()), "nonviable_certified": int((inside & nonviable).sum()),
            "no_candidate_meets_true_condition": int((inside & ~(b_k <= alpha * b0).any(0)).sum()),
            "pi_violations": int((inside & ~true_condition(b0, b_pi, alpha)).sum())}
    rec = {"readout": {"width": cc.readout, "quantities": list(READOUT_NAMES[env]), "frames": len(tr),
                       "held_out": len(val), "steps": cc.readout_steps, "rmse": rmse},
           "head": {"target": cc.head_target, "init_mse": l_init, "steps": cc.head_steps,
                    "loss": {"c": float(l_c.detach()), "u": float(l_u.detach()), "any": float(l_any.detach()),
                             "pi": float(l_pi.detach())}},
           "training_states": seen, "seconds": timer()}
    log(f"certify: B = g(r(z), p) on its {n} training states: certified {seen['certified']} (viable C "
        f"{seen['viable_c_certified']}/{seen['viable_c']}, U {seen['u_certified']}, not viable "
        f"{seen['nonviable_certified']}), no candidate meets the true condition in "
        f"{seen['no_candidate_meets_true_condition']}, pi violates it in {seen['pi_violations']}  {timer():.0f}s")
    return rb, rec


# ---- 1b. pi towards the true condition ----------------------------------------------------------


@torch.no_grad()
def true_targets(env: str, encode: Encode, barrier: nn.Module, policy: nn.Module, states: np.ndarray,
                 grid: np.ndarray, alpha: float, margin: float, band: float) -> tuple[torch.Tensor, dict]:
    """pi's action where it meets the true condition with ``margin`` (B(x') <= alpha B(x) - margin)
    or where B(x) > ``band``; else the candidate of ``grid`` nearest pi's action that meets it;
    else the candidate with the lowest true B(x'). Returns the targets ``[N, A]`` and the counts."""
    tok, prop, tb, tp = policy_pairs(env, encode, policy, states)
    a_pi = _apply(policy, tok, prop)
    b0 = _apply(barrier, tok, prop).squeeze(-1)
    b_pi = _apply(barrier, tb, tp).squeeze(-1)
    b_k = []
    for a in grid[:, 0]:
        tb, tp = encode(np.asarray(lcbc.step(env, states, np.full(len(states), a)), dtype=np.float64))
        b_k.append(_apply(barrier, tb, tp).squeeze(-1))
    bk = torch.stack(b_k)  # [K, N]
    g = torch.as_tensor(grid, dtype=torch.float32, device=bk.device)  # [K, A]
    bound = alpha * b0 - margin
    meets = bk <= bound
    dist = torch.where(meets, (g[:, None, 0] - a_pi[None, :, 0]).abs(), torch.full_like(bk, math.inf))
    nearest = g[dist.argmin(0)]
    lowest = g[torch.nan_to_num(bk, nan=math.inf).argmin(0)]
    keep = (b_pi <= bound) | (b0 > band)
    target = torch.where(keep[:, None], a_pi, torch.where(meets.any(0)[:, None], nearest, lowest))
    near = b0 <= band
    counts = {"states": int(len(states)), "near": int(near.sum()), "pi_meets": int((near & (b_pi <= bound)).sum()),
              "candidate": int((near & ~(b_pi <= bound) & meets.any(0)).sum()),
              "none_meets": int((near & ~(b_pi <= bound) & ~meets.any(0)).sum())}
    return target, counts


def fit_policy(cfg: SafetyConfig, encode: Encode, barrier: nn.Module, policy: nn.Module, log=print) -> dict:
    """Step 1b with ``certify.policy_states`` (B frozen): pi regressed (Adam ``lr``, cosine decay,
    batch ``batch_size``, ``policy_steps`` steps; squared error over the half-width of the box) onto
    :func:`true_targets` on ``policy_states`` uniform states of D: near {B <= 0}, pi keeps its action
    where it meets the true condition with the Lie ``margin`` and otherwise learns the filter's
    choice made under the true dynamics; elsewhere it is held to its own action. ``policy`` is
    trained in place."""
    cc, env = cfg.certify, cfg.env
    timer = Timer()
    states = _pool(env, cc.policy_states, cc.seed + 500)
    grid = action_grid(env, cc.grid_points)
    target, before = true_targets(env, encode, barrier, policy, states, grid, cc.alpha, cc.margin, cc.band)
    tok, prop = encode(states)
    dims = env_dims(env)
    half = torch.tensor([(h - lo) / 2 for lo, h in zip(dims["action_low"], dims["action_high"])],
                        device=tok.device)
    for prm in policy.parameters():
        prm.requires_grad_(True)
    opt = torch.optim.Adam(policy.parameters(), lr=cc.lr)
    rng = np.random.default_rng(cc.seed + 501)
    policy.train()
    for step in range(cc.policy_steps):
        _cosine_lr(opt, cc.lr, step, cc.policy_steps)
        i = torch.from_numpy(rng.integers(0, len(states), size=cc.batch_size)).to(tok.device)
        loss = (((policy(tok[i], prop[i]) - target[i]) / half) ** 2).mean()
        _update(opt, loss)
    _freeze(policy)
    _, after = true_targets(env, encode, barrier, policy, states, grid, cc.alpha, cc.margin, cc.band)
    log(f"certify: pi towards the true condition on {len(states)} states ({before['near']} near B <= 0): "
        f"meets it with the margin {before['pi_meets']} -> {after['pi_meets']}, a candidate would "
        f"{before['candidate']} -> {after['candidate']}, none does {before['none_meets']}  {timer():.0f}s")
    return {"before": before, "after": after, "steps": cc.policy_steps, "loss": float(loss.detach()),
            "seconds": timer()}


def _copy_frozen(module: nn.Module) -> nn.Module:
    import copy
    m = copy.deepcopy(module)
    _freeze(m)
    return m


# ---- 2. d for B-consistency --------------------------------------------------------------------


def near_states(env: str, encode: Encode, barrier: nn.Module, n: int, band: float, seed: int,
                max_draws: int = 200) -> np.ndarray:
    """``n`` states of D with B <= ``band`` (uniform draws, rejection; bounded)."""
    out, have = [], 0
    for k in range(max_draws):
        x = _pool(env, max(4 * n, 4096), seed * 1000 + k)
        tok, prop = encode(x)
        keep = (_apply(barrier, tok, prop).squeeze(-1) <= band).cpu().numpy()
        out.append(x[keep]); have += int(keep.sum())
        if have >= n:
            return np.concatenate(out)[:n]
    raise RuntimeError(f"certify: only {have} of {n} states with B <= {band} in {max_draws} draws")


def windows(env: str, encode: Encode, policy: nn.Module, starts: np.ndarray, history: int, seed: int,
            candidates: np.ndarray | None = None) -> dict:
    """H-frame windows started at ``starts`` and their true next frames.

    Frames x_0..x_{H-1} come from stepping the true dynamics forwards from the start
    under the earlier slots' actions (a third each: all 0, one uniform action held, a
    fresh uniform action per slot), so the history obeys the bundle's contract (slot t
    holds the action applied at frame t). The last slot's action, the candidate, is uniform in the box,
    a point of the monitor's grid ``candidates``, or pi's action (a third each)."""
    rng = np.random.default_rng(seed)
    n = len(starts)
    dims = env_dims(env)
    lo, hi = dims["action_low"][0], dims["action_high"][0]
    kind = rng.integers(0, 3, size=n)
    # earlier slots: 0 (verify's default history), one uniform action held, or a fresh
    # uniform action each slot (as a closed loop under a random nominal makes)
    held = rng.uniform(lo, hi, size=n)
    prev = np.stack([np.where(kind == 0, 0.0, np.where(kind == 1, held, rng.uniform(lo, hi, size=n)))
                     for _ in range(history - 1)], axis=1) if history > 1 else np.zeros((n, 0))
    xs = [np.asarray(starts, dtype=np.float64)]
    for j in range(history - 1):
        xs.append(lcbc.step(env, xs[-1], prev[:, j]))
    hist = np.stack(xs, axis=1)
    now = hist[:, -1]
    tok, prop = encode(hist.reshape(-1, hist.shape[-1]))
    tok = tok.reshape(n, history, *tok.shape[1:])
    prop = prop.reshape(n, history, -1)
    pick = rng.integers(0, 3, size=n)
    a_uni = rng.uniform(lo, hi, size=n)
    grid = candidates if candidates is not None else action_grid(env, 21)
    a_grid = grid[rng.integers(0, len(grid), size=n), 0]
    a_pi = _actions(_apply(policy, tok[:, -1], prop[:, -1]))
    cand = np.where(pick == 0, a_uni, np.where(pick == 1, a_grid, a_pi))
    acts = np.concatenate([prev, cand[:, None]], axis=1)
    nxt = lcbc.step(env, now, cand)
    tok1, prop1 = encode(nxt)
    return {"tokens": tok, "proprio": prop,
            "actions": torch.from_numpy(acts.astype(np.float32)[..., None]).to(tok.device),
            "next_tokens": tok1, "next_proprio": prop1, "states": now, "next_states": nxt}


def select(w: dict, keep: np.ndarray) -> dict:
    """The windows where ``keep``."""
    t = torch.from_numpy(keep)
    return {k: (v[t.to(v.device)] if isinstance(v, torch.Tensor) else v[keep]) for k, v in w.items()}


@torch.no_grad()
def b_error(barrier: nn.Module, dyn: nn.Module, w: dict, batch: int = 1024) -> torch.Tensor:
    """B_true(next) - B_model(next) per window (positive: the model is optimistic)."""
    out = []
    for i in range(0, len(w["tokens"]), batch):
        s = slice(i, i + batch)
        z1, p1 = dyn(w["tokens"][s], w["actions"][s], w["proprio"][s])
        out.append((barrier(w["next_tokens"][s], w["next_proprio"][s]) - barrier(z1, p1)).squeeze(-1))
    return torch.cat(out)


def error_stats(r: torch.Tensor) -> dict:
    a = r.abs().cpu().numpy()
    return {"n": int(len(a)), "mean_signed": float(r.mean()), "mean_abs": float(a.mean()),
            "p50_abs": float(np.quantile(a, 0.5)), "p95_abs": float(np.quantile(a, 0.95)),
            "p99_abs": float(np.quantile(a, 0.99)), "max_abs": float(a.max()),
            "optimistic_share": float((r > 0).float().mean())}


def fine_tune_dynamics(cfg: SafetyConfig, encode: Encode, barrier: nn.Module, policy: nn.Module,
                       dyn: nn.Module, log=print) -> dict:
    """Step 2 (see the module docs). ``dyn`` is trained in place."""
    cc, env = cfg.certify, cfg.env
    timer = Timer()
    for prm in barrier.parameters():
        prm.requires_grad_(False)
    now = near_states(env, encode, barrier, cc.dyn_windows, cc.dyn_band, cc.seed + 100)
    w = windows(env, encode, policy, now, dyn.history, cc.seed + 101)
    n = len(w["tokens"])
    n_val = max(1, n // 10)
    val = {k: v[:n_val] for k, v in w.items()}
    tr = {k: v[n_val:] for k, v in w.items()}
    before = error_stats(b_error(barrier, dyn, val))
    log(f"certify: d before: error in B on {n_val} held-out windows: mean {before['mean_signed']:+.4f}, "
        f"p99 |.| {before['p99_abs']:.4f}, max {before['max_abs']:.4f}  ({n} windows, {timer():.0f}s)")
    if cc.dyn_steps == 0:
        return {"before": before, "after": before, "windows": n}
    for prm in dyn.parameters():
        prm.requires_grad_(True)
    opt = torch.optim.AdamW(dyn.parameters(), lr=cc.lr, weight_decay=0.0)
    scale = (dyn.token_delta_std ** 2).mean()
    pscale = dyn.proprio_delta_std
    rng = np.random.default_rng(cc.seed + 102)
    m = len(tr["tokens"])
    dev = tr["tokens"].device
    dyn.train()
    for step in range(cc.dyn_steps):
        _cosine_lr(opt, cc.lr, step, cc.dyn_steps, cc.dyn_final_lr_factor)  # factor 1: lr exactly
        i = torch.from_numpy(rng.integers(0, m, size=cc.dyn_batch)).to(dev)
        z1, p1 = dyn(tr["tokens"][i], tr["actions"][i], tr["proprio"][i])
        l_lat = latent_consistency_loss(z1, tr["next_tokens"][i], scale)
        l_prop = proprio_loss(p1, tr["next_proprio"][i], pscale, dyn.cfg.proprio_periodic)
        with torch.no_grad():
            b_true = barrier(tr["next_tokens"][i], tr["next_proprio"][i]).squeeze(-1)
        l_b = ((barrier(z1, p1).squeeze(-1) - b_true) ** 2).mean()
        loss = l_lat + l_prop + cc.dyn_w_barrier * l_b
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(dyn.parameters(), 1.0)
        opt.step()
        if (step + 1) % 250 == 0:
            log(f"certify: d step {step + 1}/{cc.dyn_steps}: latent {float(l_lat.detach()):.4f} "
                f"proprio {float(l_prop.detach()):.4f} B {float(l_b.detach()):.2e}  {timer():.0f}s")
    dyn.eval()
    for prm in dyn.parameters():
        prm.requires_grad_(False)
    after = error_stats(b_error(barrier, dyn, val))
    log(f"certify: d after: error in B: mean {after['mean_signed']:+.4f}, p99 |.| {after['p99_abs']:.4f}, "
        f"max {after['max_abs']:.4f}  {timer():.0f}s")
    return {"before": before, "after": after, "windows": n, "held_out": n_val,
            "lr_last": float(opt.param_groups[0]["lr"]), "seconds": timer()}


# ---- 3. epsilon --------------------------------------------------------------------------------


def conformal_quantile(r: np.ndarray, delta: float) -> float:
    """Split-conformal upper (1 - delta) bound on a new residual: the ceil((n+1)(1-delta))-th
    smallest of ``r`` (inf when n is too small for that delta)."""
    r = np.sort(np.asarray(r, dtype=np.float64))
    k = math.ceil((len(r) + 1) * (1 - delta))
    return float(r[k - 1]) if k <= len(r) else math.inf


def calibrate(cfg: SafetyConfig, encode: Encode, barrier: nn.Module, policy: nn.Module, dyn: nn.Module,
              log=print) -> dict:
    """Step 3: the manifest's ``robust`` section (epsilon, delta, n, calibration)."""
    cc, env = cfg.certify, cfg.env
    grid = action_grid(env, cc.grid_points)
    starts = near_states(env, encode, barrier, 2 * cc.calib_windows, cc.dyn_band, cc.seed + 200)
    w = windows(env, encode, policy, starts, dyn.history, cc.seed + 201, candidates=grid)
    inside = (_apply(barrier, w["tokens"][:, -1], w["proprio"][:, -1]).squeeze(-1) <= 0).cpu().numpy()
    w = select(w, inside)
    if len(w["states"]) > cc.calib_windows:
        w = select(w, np.arange(len(w["states"])) < cc.calib_windows)
    r = b_error(barrier, dyn, w)
    if not bool(torch.isfinite(r).all()):
        raise RuntimeError(f"certify: {int((~torch.isfinite(r)).sum())} of {len(r)} calibration residuals are not "
                           "finite (B or d returns NaN/Inf): no margin can be calibrated")
    q = conformal_quantile(r.cpu().numpy(), cc.delta)
    if not math.isfinite(q):
        raise RuntimeError(f"certify: {len(r)} calibration windows are too few for delta = {cc.delta}")
    eps = max(0.0, q)
    stats = error_stats(r)
    log(f"certify: epsilon {eps:.4f} (delta {cc.delta}, n {len(r)}); error in B inside {{B <= 0}}: "
        f"mean {stats['mean_signed']:+.4f}, p99 |.| {stats['p99_abs']:.4f}, max {stats['max_abs']:.4f}")
    return {"epsilon": eps, "delta": cc.delta, "n": int(len(r)),
            "calibration": {"method": "split conformal, one-sided: B_true(next) - B_model(next)",
                            "states": "windows started uniformly in D near {B <= 0} (B <= %g), kept where "
                                      "B(now) <= 0; seed %d" % (cc.dyn_band, cc.seed + 200),
                            "history": "true steps under the earlier slots' actions: all 0, one uniform "
                                       "action held, or fresh uniform actions (a third each)",
                            "candidates": "a third each: uniform in the box, the monitor's %d-point grid, pi" %
                                          cc.grid_points,
                            "error_in_b": stats}}


def certify_run(cfg: SafetyConfig, run: str | Path, log=print) -> dict:
    """Stage ``certify`` on ``run`` (encoder/, dynamics/, safety/): see the module docs. On
    ``cfg.device``: B, pi, d, the encoder and every tensor there; rendering and the simulator
    on numpy (CPU); the weights saved from CPU copies."""
    from .barrier_policy import load_safety
    from .evaluate import load_dynamics
    from .pretrain_encoder import load_encoder

    device = setup_torch(cfg)
    seed_everything(cfg.seed)
    out = stage_dir(run, "certify")
    timer = Timer()
    log(f"certify: on {device} (--device {cfg.device})")
    enc = load_encoder(run).to(device).eval()
    dyn = load_dynamics(run).to(device).eval()
    barrier, policy, _ = load_safety(run)
    barrier.to(device)
    policy.to(device)
    encode = make_encoder(cfg.env, enc)
    cc = cfg.certify
    held = _pool(cfg.env, cc.check_states, cc.seed + 300)
    before = policy_violations(cfg.env, encode, barrier, policy, held, cc.alpha)
    if cc.readout:
        barrier, b_rec = fit_readout_barrier(cfg, encode, barrier, policy, log=log)
    else:
        b_rec = fine_tune_barrier(cfg, encode, barrier, policy, log=log)
    p_rec = fit_policy(cfg, encode, barrier, policy, log=log) if cc.policy_states else None
    after = policy_violations(cfg.env, encode, barrier, policy, held, cc.alpha)
    strip = lambda d: {k: v for k, v in d.items() if k not in ("bad_mask", "slack")}  # noqa: E731
    log(f"certify: held-out pool {after['states']}: certified {after['certified']} "
        f"(C {after['c_certified']}/{after['c_states']}, U {after['u_certified']}), "
        f"true violations of pi {after['violations']} (before: {before['violations']} of {before['certified']})")
    d_rec = fine_tune_dynamics(cfg, encode, barrier, policy, dyn, log=log)
    robust = calibrate(cfg, encode, barrier, policy, dyn, log=log)
    meta_b = {"config": cfg.to_dict(), "dims": {"num_tokens": enc.num_tokens, "token_dim": enc.dim}}
    save_checkpoint(out / "barrier.safetensors", barrier, meta_b)  # CPU copies of the weights
    save_checkpoint(out / "policy.safetensors", policy, meta_b)
    from .evaluate import save_dynamics
    save_dynamics(run, dyn, out / "dynamics.safetensors")
    metrics = {"alpha": cc.alpha, "barrier": b_rec, "policy": p_rec, "held_out_before": strip(before),
               "held_out_after": strip(after), "dynamics": d_rec, "robust": robust, "seconds": timer(),
               "device": str(device), "environment": environment()}
    write_json(out / "robust.json", robust)
    write_json(out / "config.json", cfg.to_dict())
    write_json(out / "metrics.json", metrics)
    log(f"certify: done in {timer():.0f}s -> {out}")
    return metrics
