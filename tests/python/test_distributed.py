"""Sharded verify: the partial reports merge into the single run's report,
bit for bit (directly and through Ray), merging refuses partials that do
not belong together, and a Ray task killed mid-run is retried."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

import lcbc

ROOT = Path(__file__).resolve().parents[2]
TINY = str(ROOT / "crates" / "lcbc-core" / "tests" / "fixtures" / "tiny")
KW = dict(bundle=TINY, grid=(7, 5), samples=6, seed=3, actions="grid", grid_points=3)


def _strip(r):
    """The report without what may differ between runs (timing, file paths)."""
    return {k: v for k, v in r.items() if k not in ("timing", "files", "cells", "sample_cells")}


def _shards(tmp_path, n, **kw):
    dirs = []
    for k in range(n):
        d = tmp_path / f"s{k}"
        lcbc.verify("pendulum", shard=(k, n), out=str(d), **{**KW, **kw})
        dirs.append(str(d))
    return dirs


@pytest.mark.parametrize("n", [1, 2, 3, 50])
def test_merged_shards_equal_the_single_run(tmp_path, n):
    single = lcbc.verify("pendulum", out=str(tmp_path / "single"), **KW)
    merged = lcbc.verify_merge(_shards(tmp_path, n), out=str(tmp_path / "merged"))
    assert _strip(merged) == _strip(single)
    for f in ("report.json", "cells.csv", "samples.csv", "b.png", "margin_model.png", "margin_true.png"):
        assert (tmp_path / "merged" / f).read_bytes() == (tmp_path / "single" / f).read_bytes(), f


def test_merge_refuses_what_does_not_belong_together(tmp_path):
    dirs = _shards(tmp_path, 3)
    with pytest.raises(ValueError, match="missing"):
        lcbc.verify_merge(dirs[:2])
    with pytest.raises(ValueError, match="more than once"):
        lcbc.verify_merge(dirs + [dirs[1]])
    other_seed = _shards(tmp_path / "seed", 3, seed=4)
    with pytest.raises(ValueError, match="seed"):
        lcbc.verify_merge([dirs[0], other_seed[1], dirs[2]])
    other_grid = _shards(tmp_path / "grid", 3, grid=(5, 5))
    with pytest.raises(ValueError, match="grid"):
        lcbc.verify_merge([dirs[0], other_grid[1], dirs[2]])
    other_n = _shards(tmp_path / "n", 2)
    with pytest.raises(ValueError, match="shards"):
        lcbc.verify_merge([dirs[0], other_n[1], dirs[2]])
    tampered = tmp_path / "tampered"
    shutil.copytree(dirs[1], tampered)
    p = json.loads((tampered / "partial.json").read_text())
    p["key"]["lcbc_version"] = "0.0.0"
    (tampered / "partial.json").write_text(json.dumps(p))
    with pytest.raises(ValueError, match="version"):
        lcbc.verify_merge([dirs[0], str(tampered), dirs[2]])


ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ray_gives_the_single_runs_report_and_retries_a_killed_task(local_ray, tmp_path, monkeypatch):
    from lcbc import distributed

    single = lcbc.verify("pendulum", out=str(tmp_path / "single"), **KW)
    merged = distributed.verify("pendulum", shards=4, out=str(tmp_path / "ray"), progress=False, **KW)
    assert _strip(merged) == _strip(single)
    assert (tmp_path / "ray" / "report.json").read_bytes() == (tmp_path / "single" / "report.json").read_bytes()
    # the first task to start kills its own worker: Ray retries it, nothing is dropped
    marker = tmp_path / "killed-once"
    monkeypatch.setenv("LCBC_DISTRIBUTED_FAIL_ONCE", str(marker))
    again = distributed.verify("pendulum", shards=3, progress=False, **KW)
    assert marker.exists(), "no task was killed"
    assert _strip(again) == _strip(single)
