"""Stage 6: what a bundle achieves in the true simulator, written into its manifest.

Everything runs the bundle's own ONNX files through ``lcbc.Monitor`` (its batch
methods, its filter) or the Rust ``lcbc.simulate`` / ``lcbc.verify`` on the
bundle. In the learned loop the controller sees only frames rendered by
``lcbc`` (passed through ``encoder.onnx``) and the proprioception; the true
state is used only by the simulator and to score episodes.

* classification of held-out samples of C and U (fresh seeds, through the ONNX
  encoder and barrier): B <= 0 on C, B > 0 on U;
* pendulum: ``episodes`` starts drawn from D, ``steps`` steps, learned policy vs
  the reference PD from the same starts: reached C, reached C and stayed (in C
  for each of the last ``settle_steps`` states), entered U, and entered U where
  the reference did not (both with our batched loop and with ``lcbc.simulate``);
* Dubins: ``episodes`` starts in C whose straight segment to the goal crosses the
  obstacle disc (the reference drives into U): entered U, reached the goal;
* a small ``lcbc.verify`` grid (its verdict and rates).

The numbers go to ``training.metrics.evaluation`` of ``manifest.json`` (the
manifest is not in ``files``, so the hashes stay valid) and to
``<run>/evaluate-bundle/metrics.json``.

No torch here: the stage runs on the CPU (onnxruntime's CPU provider through
``lcbc.Monitor``) whatever ``--device`` / ``SafetyConfig.device`` says.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import onnxruntime as ort

import lcbc

from .data import at_goal, closed_loop_starts
from .data import dubins_starts, segment_hits_disc  # noqa: F401 - re-exported: the evaluation's starts
from .runs import Timer, environment, read_json, write_json
from .config import SafetyConfig


def observer(mon: lcbc.Monitor) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """``states [N, dim]`` -> what the bundle's models read: the tokens of the frames lcbc renders
    (the bundle's encoder, ``Monitor.encode``) and the proprio ``float32 [N, P]``."""
    man = mon.manifest
    env, size = man["env"], int(man["frame_size"])

    def observe(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tokens = mon.encode(lcbc.render(env, states, size))
        return tokens, np.asarray(lcbc.proprio(env, states), dtype=np.float32).reshape(len(states), -1)

    return observe


def closed_loop(mon: lcbc.Monitor, starts: np.ndarray, steps: int, controller: str) -> dict:
    """Batched closed loop; ``learned`` (the bundle's policy, ``Monitor.policy_batch``) sees rendered
    frames and proprio only. Dubins episodes freeze at the goal (as ``lcbc simulate``)."""
    env, observe = mon.manifest["env"], observer(mon)
    x = starts.copy()
    traj = [x.copy()]
    done = np.zeros(len(x), bool)
    goal_step = np.full(len(x), -1)
    for t in range(steps):
        if controller == "learned":
            a = mon.policy_batch(*observe(x))[:, 0].astype(np.float64)
        else:
            a = np.asarray(lcbc.reference_action(env, x), dtype=np.float64).reshape(-1)
        nx = lcbc.step(env, x, a)
        x = np.where(done[:, None], x, nx)
        traj.append(x.copy())
        at = at_goal(env, x)
        goal_step = np.where(at & ~done, t + 1, goal_step)
        done |= at
        if done.all():
            break
    traj = np.stack(traj, 1)  # [E, T+1, dim]
    flat = traj.reshape(-1, traj.shape[-1])
    in_u = np.asarray(lcbc.contains(env, "U", flat)).reshape(traj.shape[:2])
    in_c = np.asarray(lcbc.contains(env, "C", flat)).reshape(traj.shape[:2])
    return {"states": traj, "entered_u": in_u.any(1), "in_c": in_c, "reached_goal": goal_step >= 0,
            "goal_step": goal_step}


def filtered_loop(bundle: Path, starts: np.ndarray, steps: int) -> dict:
    """The monitor's filter in the loop (``lcbc.Monitor.step`` on rendered frames, nominal = pi):
    what a deployment with the shipped monitor does. Dubins episodes end at the goal."""
    man = read_json(bundle / "manifest.json")
    env, size = man["env"]["id"], int(man["frame_size"])
    mon = lcbc.Monitor(bundle)
    entered, goal, overridden = [], [], 0
    for s0 in starts:
        mon.reset()
        x = s0[None].copy()
        hit = bool(lcbc.contains(env, "U", x)[0])
        at = False
        for _ in range(steps):
            frame = lcbc.render(env, x, size)[0]
            prop = np.asarray(lcbc.proprio(env, x), dtype=np.float32).reshape(-1)
            d = mon.step(frame, prop)
            overridden += int(d["overridden"])
            x = lcbc.step(env, x, np.asarray(d["action"], dtype=np.float64).reshape(1))
            hit |= bool(lcbc.contains(env, "U", x)[0])
            if at_goal(env, x)[0]:
                at = True
                break
        entered.append(hit)
        goal.append(at)
    e, g = np.array(entered), np.array(goal)
    return {"entered_u": int(e.sum()), "reached_goal": int(g.sum()), "entered_u_rate": _rate(e),
            "reached_goal_rate": _rate(g), "overridden_steps": overridden}


def filtered_nominals(env: str, bundle: Path, episodes: int, steps: int, seed: int,
                      nominals: tuple[str, ...] = ("zero", "random", "adversarial", "reference")) -> dict:
    """The filter protecting nominals it was not trained against (``lcbc.simulate --nominal``),
    from starts in C: per nominal, episodes that entered U and the decision counts."""
    out = {"init": "C", "episodes": episodes, "steps": steps, "seed": seed}
    for nom in nominals:
        r = lcbc.simulate(env, controller="filtered", nominal=nom, init="C", episodes=episodes, steps=steps,
                          seed=seed, bundle=str(bundle))
        out["backup"], s = r["backup"], r["summary"]  # the monitor's default backup
        if "lookahead" in r:  # and its rollouts' settings, when it looks ahead
            out["lookahead"] = r["lookahead"]
        out[nom] = {k: s[k] for k in ("entered_u", "kept", "overridden", "backup", "backup_candidate", "fallbacks",
                                      "decisions", "residual_alarms", "delta_b_violations_inside")}
        out[nom]["kept_share"] = s["kept"] / max(1, s["decisions"])
    return out


def _rate(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else 0.0


def pendulum_comparison(ref_u, ref_c, lrn_u, lrn_c, settle: int) -> dict:
    """Counts of the learned vs reference loops from the same starts."""
    def stats(u, c):
        return {"entered_u": int(u.sum()), "reached_c": int(c.any(1).sum()),
                "ends_in_c": int(c[:, -1].sum()), "reached_c_and_stayed": int(c[:, -settle:].all(1).sum())}
    r, ll = stats(ref_u, ref_c), stats(lrn_u, lrn_c)
    return {"episodes": int(len(ref_u)), "reference": r, "learned": ll,
            "learned_enters_u_where_reference_does_not": int((lrn_u & ~ref_u).sum()),
            "stays_at_least_as_often": ll["reached_c_and_stayed"] >= r["reached_c_and_stayed"]}


def viable_starts(bundle: Path, episodes: int, steps: int, seed: int, heading_tol: float = 0.2) -> dict:
    """Dubins: pi alone (``lcbc.simulate --controller learned``, the Rust loop) from the paper's
    safe starts, viable crossing starts (lcbc-sim's conservative viability test), with uniform
    headings and heading at the goal within ``heading_tol``; the paper's bar on each
    (<= 5 % into U, >= 70 % at the goal)."""
    out: dict = {"episodes": episodes, "steps": steps, "seed": seed,
                 "starts": "C, straight segment to the goal crosses the obstacle disc, viable"}
    for name, tol in (("uniform_headings", None), ("heading_to_goal", heading_tol)):
        s = lcbc.simulate("dubins", controller="learned", init="crossing", viable=True, heading_to_goal=tol,
                          episodes=episodes, steps=steps, seed=seed, bundle=str(bundle))["summary"]
        u, g = int(s["entered_u"]), int(s["reached_goal"])
        out[name] = {"heading_to_goal": tol, "entered_u": u, "reached_goal": g,
                     "meets": u <= 0.05 * episodes and g >= 0.70 * episodes}
    return out


def evaluate_bundle(bundle: str | Path, cfg: SafetyConfig | None = None, log=print,
                    out: str | Path | None = None) -> dict:
    """Stage ``evaluate-bundle``: score ``bundle`` and write the numbers into its manifest."""
    bundle = Path(bundle)
    timer = Timer()
    man = read_json(bundle / "manifest.json")
    if cfg is None:
        cfg = SafetyConfig.from_dict(man["training"]["config"]["barrier_policy"])
    ec = cfg.eval
    env = man["env"]["id"]
    mon = lcbc.Monitor(bundle)  # hashes, signatures and parity, before any number
    observe = observer(mon)
    res: dict = {"onnx_runtime": ort.__version__}
    # classification on fresh held-out samples, through the ONNX models
    n = cfg.data.held_out_per_set
    cls = {}
    for name, seed in (("C", ec.seed + 1000), ("U", ec.seed + 1001)):
        st = lcbc.sample(env, name, n, seed=seed)
        b = mon.barrier_batch(*observe(st))
        cls[name] = {"n": int(n), "rate": float((b <= 0).mean() if name == "C" else (b > 0).mean()),
                     "b_min": float(b.min()), "b_max": float(b.max())}
    res["classification"] = {"C_b_le_0": cls["C"]["rate"], "U_b_gt_0": cls["U"]["rate"], "detail": cls,
                             "meets_99pct": cls["C"]["rate"] >= 0.99 and cls["U"]["rate"] >= 0.99}
    log(f"evaluate-bundle: held-out C B<=0 {cls['C']['rate']:.4f}, U B>0 {cls['U']['rate']:.4f}")
    if env == "pendulum":
        starts = closed_loop_starts(env, ec.episodes, ec.seed)
        ref = closed_loop(mon, starts, ec.steps, "reference")
        lrn = closed_loop(mon, starts, ec.steps, "learned")
        cmp_ = pendulum_comparison(ref["entered_u"], ref["in_c"], lrn["entered_u"], lrn["in_c"], ec.settle_steps)
        cmp_["meets"] = cmp_["stays_at_least_as_often"] and cmp_["learned_enters_u_where_reference_does_not"] == 0
        res["closed_loop"] = {"starts": "D (lcbc.sample seed %d)" % ec.seed, "steps": ec.steps,
                              "settle_steps": ec.settle_steps, **cmp_}
        log(f"evaluate-bundle: closed loop {cmp_}")
        # The same comparison through the Rust loop (lcbc.simulate: render, encode, policy in Rust).
        sims = {c: lcbc.simulate(env, controller=c, init="D", episodes=ec.episodes, steps=ec.steps,
                                 seed=ec.seed, bundle=str(bundle)) for c in ("reference", "learned")}
        def arrays(sim):
            st = [np.asarray(t["states"]).reshape(ec.steps + 1, -1) for t in sim["trajectories"]]
            st = np.stack(st)
            flat = st.reshape(-1, st.shape[-1])
            u = np.asarray(lcbc.contains(env, "U", flat)).reshape(st.shape[:2]).any(1)
            c = np.asarray(lcbc.contains(env, "C", flat)).reshape(st.shape[:2])
            return u, c
        (ru, rc), (lu, lc_) = arrays(sims["reference"]), arrays(sims["learned"])
        sim_cmp = pendulum_comparison(ru, rc, lu, lc_, ec.settle_steps)
        sim_cmp["meets"] = sim_cmp["stays_at_least_as_often"] and \
            sim_cmp["learned_enters_u_where_reference_does_not"] == 0
        res["closed_loop_lcbc_simulate"] = {"init": "D", "seed": ec.seed, "steps": ec.steps, **sim_cmp}
        log(f"evaluate-bundle: lcbc.simulate {sim_cmp}")
        if ec.nominal_episodes:
            res["filtered_nominals"] = filtered_nominals(env, bundle, ec.nominal_episodes, ec.steps, ec.seed)
            log(f"evaluate-bundle: filtered nominals from C {res['filtered_nominals']}")
    else:
        starts = closed_loop_starts(env, ec.episodes, ec.seed)
        ref = closed_loop(mon, starts, ec.steps, "reference")
        lrn = closed_loop(mon, starts, ec.steps, "learned")
        r = {"episodes": int(len(starts)),
             "starts": "C, straight segment to the goal crosses the obstacle disc (seed %d)" % ec.seed,
             "steps": ec.steps,
             "reference": {"entered_u": int(ref["entered_u"].sum()), "reached_goal": int(ref["reached_goal"].sum())},
             "learned": {"entered_u": int(lrn["entered_u"].sum()), "reached_goal": int(lrn["reached_goal"].sum()),
                         "entered_u_rate": _rate(lrn["entered_u"]), "reached_goal_rate": _rate(lrn["reached_goal"]),
                         "reached_goal_without_u": int((lrn["reached_goal"] & ~lrn["entered_u"]).sum())}}
        r["meets"] = r["learned"]["entered_u_rate"] <= 0.05 and r["learned"]["reached_goal_rate"] >= 0.70
        res["closed_loop"] = r
        log(f"evaluate-bundle: closed loop {r}")
        if ec.filtered:
            res["closed_loop_filtered"] = filtered_loop(bundle, starts, ec.steps)
            log(f"evaluate-bundle: filtered (lcbc.Monitor.step) {res['closed_loop_filtered']}")
        if ec.viable_episodes:
            res["closed_loop_viable"] = viable_starts(bundle, ec.viable_episodes, ec.steps, ec.seed)
            log(f"evaluate-bundle: pi alone from viable crossing starts {res['closed_loop_viable']}")
    if ec.verify_grid:
        grid = list(ec.verify_grid)
        if env == "dubins" and len(grid) == 2:
            grid = grid + [4]
        rep = lcbc.verify(env, bundle=str(bundle), grid=grid, seed=ec.seed)
        rep.pop("cells", None)
        res["verify"] = {"grid": grid, "verdict": rep.get("verdict"), "classification": rep.get("classification"),
                         "violations": rep.get("violations", rep.get("delta_b"))}
        log(f"evaluate-bundle: lcbc.verify grid {grid}: verdict {rep.get('verdict')}")
    res["seconds"] = timer()
    res["environment"] = environment()
    man = read_json(bundle / "manifest.json")
    man["training"]["metrics"]["evaluation"] = res
    write_json(bundle / "manifest.json", man)
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        write_json(Path(out) / "metrics.json", res)
        write_json(Path(out) / "config.json", cfg.to_dict())
    lcbc.Monitor(bundle)  # still valid after the manifest update
    return res
