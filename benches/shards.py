"""Sharded verify against one process, side by side on this machine.

    python benches/shards.py [--grid 101x101] [--repeats 3]

Times `lcbc verify` as one process (`--threads` = the cores) and as N shards
of one thread each run at once (N = 1, 2, 4, ...), the merge included, and
prints the medians, the overhead of N = cores against the single run, and the
points/s of each. The binary is target/release/lcbc (cargo build --release -p
lcbc-cli); every merged report is checked to be the single run's bytes.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LCBC = ROOT / "target" / "release" / "lcbc"


def run(args: list[str]) -> None:
    subprocess.run([str(LCBC), *args], check=True, stdout=subprocess.DEVNULL)


def single(common: list[str], out: Path, threads: int) -> float:
    t = time.perf_counter()
    run([*common, "--threads", str(threads), "--out", str(out)])
    return time.perf_counter() - t


def sharded(common: list[str], out: Path, n: int) -> float:
    t = time.perf_counter()
    procs = [
        subprocess.Popen([str(LCBC), *common, "--threads", "1", "--shard", f"{k}/{n}", "--out", str(out / f"s{k}")],
                         stdout=subprocess.DEVNULL)
        for k in range(n)
    ]
    if any(p.wait() != 0 for p in procs):
        raise SystemExit("a shard failed")
    run(["verify", "merge", *[str(out / f"s{k}") for k in range(n)], "--out", str(out / "merged")])
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="pendulum")
    ap.add_argument("--grid", default="101x101")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--shards", default="1,2,4")
    a = ap.parse_args()
    cores = os.cpu_count() or 1
    common = ["verify", "--env", a.env, "--grid", a.grid]
    points = 1
    for c in a.grid.lower().split("x"):
        points *= int(c)
    tmp = Path(tempfile.mkdtemp(prefix="lcbc-shards-bench-"))
    try:
        times: dict[str, list[float]] = {}
        for r in range(a.repeats):  # alternate the variants within each repeat
            times.setdefault("single", []).append(single(common, tmp / f"single{r}", cores))
            for n in map(int, a.shards.split(",")):
                d = tmp / f"n{n}-{r}"
                times.setdefault(f"{n} shards", []).append(sharded(common, d, n))
                want = (tmp / f"single{r}" / "report.json").read_bytes()
                if (d / "merged" / "report.json").read_bytes() != want:
                    raise SystemExit(f"{n} shards: the merged report is not the single run's")
        base = statistics.median(times["single"])
        print(f"{a.env} {a.grid} ({points} points), {cores} cores, median of {a.repeats}")
        for k, v in times.items():
            m = statistics.median(v)
            print(f"  {k:>10}: {m:7.2f} s  {points / m:8.0f} points/s  {m / base:5.2f}x the single run")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
