#!/usr/bin/env python3
"""The split dynamics against the full graph, side by side in one run (one command).

Builds the release ``lcbc`` binary and the ``latency`` example, writes a format-1 copy of the
bundle (the same files without ``dynamics_context``/``dynamics_step``: the full-graph path,
which is what the code ran before format 2) and alternates the two:

* the monitor (``latency``, one thread): mean and p50 per step of the ``zero`` and ``mixed``
  streams; the p50 is a rejected step (over 90 % of the streams' steps evaluate the
  21-candidate batch), and the share of session time;
* ``lcbc verify --actions grid`` at the default grid (2 threads): wall time and cells/s.

Reports medians over ``--repeats`` alternations and the ratios, and checks that both sides'
verify reports agree on every count. Usage: ``python benches/split.py [--bundle models/pendulum]
[--steps 3000] [--repeats 3] [--json-out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def format1(bundle: Path, out: Path) -> Path:
    """``bundle`` without the split: format version 1, the same other files."""
    shutil.copytree(bundle, out)
    man = json.loads((out / "manifest.json").read_text())
    for role in ("dynamics_context", "dynamics_step"):
        f = man["models"].pop(role)["file"]
        man["files"].pop(f)
        (out / f).unlink()
    man["format_version"] = 1
    (out / "manifest.json").write_text(json.dumps(man, indent=2))
    return out


def latency(binary: Path, bundle: Path, steps: int) -> dict:
    out = subprocess.run([str(binary), str(bundle), str(steps), "1"], capture_output=True, text=True, check=True)
    d = json.loads(out.stdout)
    return {s: {k: d[s][k] for k in ("mean_us", "p50_us", "not_kept_fraction", "session_us_per_step")}
            for s in ("zero", "mixed")}


def verify(binary: Path, bundle: Path, env: str) -> tuple[float, dict]:
    t0 = time.perf_counter()
    out = subprocess.run([str(binary), "verify", "--env", env, "--bundle", str(bundle), "--actions", "grid",
                          "--json"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if out.returncode not in (0, 1):
        raise RuntimeError(out.stderr)
    return wall, json.loads(out.stdout)


def counts(report: dict) -> dict:
    """The report without what names the bundle or the time."""
    return {k: v for k, v in report.items() if k not in ("bundle", "timing", "command")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bundle", type=Path, default=ROOT / "models" / "pendulum")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json-out", type=Path)
    args = ap.parse_args()
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "lcbc-cli", "-p", "lcbc-core", "--bins",
                    "--example", "latency"], cwd=ROOT, check=True)
    target = ROOT / "target" / "release"
    env = json.loads((args.bundle / "manifest.json").read_text())["env"]["id"]
    with tempfile.TemporaryDirectory() as tmp:
        sides = {"full": format1(args.bundle, Path(tmp) / "full"), "split": args.bundle}
        runs = {s: {"monitor": [], "verify_s": [], "report": None} for s in sides}
        for _ in range(args.repeats):
            for side, b in sides.items():
                runs[side]["monitor"].append(latency(target / "examples" / "latency", b, args.steps))
                wall, rep = verify(target / "lcbc", b, env)
                runs[side]["verify_s"].append(wall)
                runs[side]["report"] = counts(rep)
    med = statistics.median
    result = {"bundle": str(args.bundle), "steps": args.steps, "repeats": args.repeats,
              "verify_reports_agree": runs["full"]["report"] == runs["split"]["report"]}
    for side in sides:
        r = runs[side]
        result[side] = {s: {k: med(m[s][k] for m in r["monitor"]) for k in ("mean_us", "p50_us")}
                        for s in ("zero", "mixed")}
        result[side]["verify_s"] = med(r["verify_s"])
        result[side]["verify_cells_per_s"] = r["report"]["grid"]["cells"] / med(r["verify_s"])
    result["ratio"] = {s: {k: result["full"][s][k] / result["split"][s][k] for k in ("mean_us", "p50_us")}
                       for s in ("zero", "mixed")}
    result["ratio"]["verify"] = result["full"]["verify_s"] / result["split"]["verify_s"]
    text = json.dumps(result, indent=2)
    print(text)
    if args.json_out:
        args.json_out.write_text(text + "\n")


if __name__ == "__main__":
    main()
