"""Sharded ``verify`` on Ray (``pip install lcbc[ray]``).

:func:`verify` cuts a verify run into ``shards`` deterministic slices of its
points (grid cells, then samples), runs each as a Ray task (every worker opens
its own ONNX Runtime sessions), and merges the partial reports into the report
one process gives, bit for bit (``lcbc.verify_merge``). A task that fails (an
exception, or its worker killed) is retried up to ``retries`` times; a shard
that still fails fails the run: no shard is ever dropped.

Partial reports travel through Ray's object store, so the workers need no
shared file system. ``address=None`` starts (or joins) a local Ray instance;
``address="auto"`` or ``"ray://host:10001"`` joins a cluster.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from . import _lcbc

__all__ = ["verify"]

_FAIL_ONCE = "LCBC_DISTRIBUTED_FAIL_ONCE"
"""Fault injection for the tests: a path, set in the driver's environment and
passed on to the tasks; the first task to find it absent creates it and kills
its own worker (as a lost node would)."""


def _shard(env: str, k: int, n: int, kwargs: dict[str, Any]) -> bytes:
    """One shard, on a worker: its partial report's bytes."""
    marker = os.environ.get(_FAIL_ONCE)
    if marker:
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pass
        else:
            os.close(fd)
            os._exit(137)
    with tempfile.TemporaryDirectory(prefix="lcbc-shard-") as tmp:
        _lcbc.verify(env, shard=(k, n), out=tmp, **kwargs)
        return (Path(tmp) / "partial.json").read_bytes()


def verify(
    env: str,
    *,
    shards: int | None = None,
    address: str | None = None,
    out: str | os.PathLike[str] | None = None,
    retries: int = 3,
    progress: bool = True,
    **kwargs: Any,
) -> dict[str, Any]:
    """``lcbc.verify(env, **kwargs)`` as ``shards`` Ray tasks, merged.

    ``shards`` defaults to the cluster's CPU count; each task runs one
    thread. ``out``: the merged report's folder (as ``lcbc.verify``'s ``out``);
    the partial reports are kept in ``<out>/shards/``. Returns what
    ``lcbc.verify`` returns.
    """
    try:
        import ray
    except ImportError as e:  # pragma: no cover - exercised only without ray
        raise ImportError("lcbc.distributed needs Ray: pip install 'lcbc[ray]'") from e
    for bad in ("shard", "threads", "progress"):
        if bad in kwargs:
            raise TypeError(f"lcbc.distributed.verify sets {bad!r} itself")
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    n = shards if shards is not None else max(1, int(ray.cluster_resources().get("CPU", 1)))
    if n < 1:
        raise ValueError(f"shards must be >= 1, got {n}")
    task = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=True)(_shard)
    if os.environ.get(_FAIL_ONCE):
        task = task.options(runtime_env={"env_vars": {_FAIL_ONCE: os.environ[_FAIL_ONCE]}})
    args = dict(kwargs, threads=1)
    pending = {task.remote(env, k, n, args): k for k in range(n)}
    keep = Path(out) / "shards" if out is not None else None
    work = keep if keep is not None else Path(tempfile.mkdtemp(prefix="lcbc-shards-"))
    work.mkdir(parents=True, exist_ok=True)
    dirs: list[str] = [""] * n
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                k = pending.pop(ref)
                data = ray.get(ref)  # raises once the retries are spent
                d = work / f"shard-{k:05d}-of-{n:05d}"
                d.mkdir(exist_ok=True)
                (d / "partial.json").write_bytes(data)
                dirs[k] = str(d)
                if progress:
                    print(f"\rverify shards {n - len(pending)}/{n}", end="", file=sys.stderr, flush=True)
        if progress:
            print(file=sys.stderr)
        return _lcbc.verify_merge(dirs, out=None if out is None else str(out))
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if keep is None:
            import shutil

            shutil.rmtree(work, ignore_errors=True)
