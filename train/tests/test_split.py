"""The context/candidate split of the dynamics (format version 2): torch, the written step
graph, the export and its proof, lifting d out of a format-1 bundle, and ``lcbc-train
split-bundle``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from lcbc_train import cli, split
from lcbc_train.config import DynamicsConfig
from lcbc_train.dynamics import LatentDynamics
from lcbc_train.export import DYNAMICS_IO, ParityError, export_onnx
from lcbc_train.encoder.common import LayerScale
from lcbc_train.split import SPLIT_FILES, export_split, lift_dynamics, prove_split, run_split
from lcbc_train.graphs import context_graph, step_graph

ROOT = Path(__file__).resolve().parents[2]


def tiny_model(periodic: bool = False, h: int = 3, velocity: bool = False, seed: int = 0, depth: int = 2,
               heads: int = 2, a: int = 1, p: int = 1) -> LatentDynamics:
    torch.manual_seed(seed)
    cfg = DynamicsConfig(history=h, width=8 * heads, depth=depth, heads=heads, action_embed=4,
                         proprio_embed=4, proprio_periodic=periodic, token_velocity=velocity)
    m = LatentDynamics(cfg, 4, 8, a, p, [-2.0] * a, [2.0] * a).eval()
    with torch.no_grad():  # trained-looking weights and statistics (zero heads would hide errors)
        for p in m.parameters():
            p.normal_(0.0, 0.3)
        for name, b in m.named_buffers():
            if name != "mask":
                b.copy_(b + 0.1 * torch.rand(b.shape))
    return m


def manifest_of(m: LatentDynamics) -> dict:
    """The manifest fields the lift reads, for ``tiny_model``'s architecture."""
    return {"history": m.history, "tokens": {"count": 4, "dim": 8}, "action_dim": 1, "proprio_dim": 1,
            "action_box": {"low": [-2.0], "high": [2.0]},
            "training": {"config": {"world_model": {"dynamics": {"model": m.cfg.to_dict()}}}}}


def feeds(m: LatentDynamics, n: int, seed: int = 1) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    h = m.history
    return {"tokens": rng.standard_normal((n, h, m.num_tokens, m.token_dim)).astype(np.float32),
            "actions": rng.uniform(-2, 2, (n, h, m.action_dim)).astype(np.float32),
            "proprio": rng.uniform(-3, 3, (n, h, m.proprio_dim)).astype(np.float32)}


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("h", [2, 3, 4])
def test_context_then_step_is_the_last_frames_prediction(periodic: bool, h: int):
    m = tiny_model(periodic, h)
    f = {k: torch.from_numpy(v) for k, v in feeds(m, 5).items()}
    with torch.no_grad():
        want = m(f["tokens"], f["actions"], f["proprio"])
        cache = m.context(f["tokens"][:, :-1], f["actions"][:, :-1], f["proprio"][:, :-1])
        got = m.step(cache, f["tokens"][:, -1], f["actions"][:, -1], f["proprio"][:, -1])
        # the cache does not see the last frame: another last action changes nothing in it
        f2 = f["actions"].clone()
        f2[:, -1] += 1.0
        again = m.context(f["tokens"][:, :-1], f2[:, :-1], f["proprio"][:, :-1])
    assert cache.shape == (5, 2, 2, 2, (h - 1) * 4, 8)
    assert torch.equal(cache, again)
    for w, g in zip(want, got):
        assert float((w - g).abs().max()) <= 1e-5


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("h", [2, 3])
@pytest.mark.parametrize("n", [1, 3, 8])
@pytest.mark.parametrize("shape", [{}, {"depth": 1}, {"depth": 3, "heads": 3, "a": 2, "p": 3}, {"opset": 17}])
def test_the_written_graphs_are_torchs_context_and_step(periodic: bool, h: int, n: int, shape: dict):
    """graphs' plain-ONNX graphs against torch's context and step, without the export's
    checks around them: one and three blocks, three heads, several action and proprio dims,
    opset 17."""
    shape = dict(shape)
    opset = shape.pop("opset", 18)
    m = tiny_model(periodic, h, **shape)
    f = {k: torch.from_numpy(v) for k, v in feeds(m, n, seed=n).items()}
    first = {k: v[:, :-1].numpy() for k, v in f.items()}
    last = {k: v[:, -1].numpy() for k, v in f.items()}
    with torch.no_grad():
        cache = m.context(*(torch.from_numpy(first[k]) for k in ("tokens", "actions", "proprio")))
        want = m.step(cache, *(torch.from_numpy(last[k]) for k in ("tokens", "actions", "proprio")))

    def run(proto, outs, ins):
        assert [(o.domain, o.version) for o in proto.opset_import] == [("", opset)]
        return ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"]).run(outs, ins)

    (got_cache,) = run(context_graph(m, opset), ["cache"], first)
    assert got_cache.shape == tuple(cache.shape)
    assert float(np.abs(got_cache - cache.numpy()).max()) <= 1e-5
    got = run(step_graph(m, opset), ["next_tokens", "next_proprio"], {"cache": got_cache, **last})
    for w, g in zip(want, got):
        assert g.shape == tuple(w.shape)
        assert float(np.abs(w.numpy() - g).max()) <= 1e-5


@pytest.mark.parametrize("graph", [context_graph, step_graph])
def test_the_split_graphs_refuse_a_block_they_do_not_write(graph):
    m = tiny_model()
    with pytest.raises(ValueError, match="opset 16"):
        graph(m, 16)
    m.blocks[0].ls1 = LayerScale(m.cfg.width)
    with pytest.raises(ValueError, match="layer scale"):
        graph(m, 18)


@pytest.mark.parametrize("h,velocity", [(1, False), (3, True)])
def test_the_split_needs_two_frames_and_no_token_velocity(h: int, velocity: bool):
    m = tiny_model(h=h, velocity=velocity)
    with pytest.raises(ValueError, match="history >= 2 and token_velocity off"):
        m.context(torch.zeros(1, max(h - 1, 1), 4, 8), torch.zeros(1, max(h - 1, 1), 1),
                  torch.zeros(1, max(h - 1, 1), 1))


@pytest.mark.parametrize("periodic", [False, True])
def test_export_and_proof(tmp_path: Path, periodic: bool):
    m = tiny_model(periodic=periodic)
    f = feeds(m, 4)
    export_onnx(m, tuple(torch.from_numpy(v[:2]) for v in f.values()), tmp_path / "dynamics.onnx",
                DYNAMICS_IO, 18, "torchscript")
    res = export_split(m, tmp_path, f, 18, 1e-5)
    assert set(res) == {"dynamics_context", "dynamics_step"}
    assert res["dynamics_context"]["outputs"]["cache"].shape == (4, 2, 2, 2, 8, 8)
    proof = prove_split(tmp_path / "dynamics.onnx", *(tmp_path / f_ for f_ in SPLIT_FILES), feeds(m, 64, seed=2))
    assert proof["rows"] == 64
    assert proof["max_abs_next_tokens"] <= 1e-5 and proof["max_abs_next_proprio"] <= 1e-5


def test_the_proof_fails_on_a_split_of_other_weights(tmp_path: Path):
    m, other = tiny_model(seed=0), tiny_model(seed=5)
    f = feeds(m, 4)
    export_onnx(m, tuple(torch.from_numpy(v[:2]) for v in f.values()), tmp_path / "dynamics.onnx",
                DYNAMICS_IO, 18, "torchscript")
    export_split(other, tmp_path, f, 18, 1e-5)
    with pytest.raises(ParityError, match="split vs full dynamics"):
        prove_split(tmp_path / "dynamics.onnx", *(tmp_path / f_ for f_ in SPLIT_FILES), f)


@pytest.mark.parametrize("periodic", [False, True])
def test_lift_recovers_every_weight(tmp_path: Path, periodic: bool):
    m = tiny_model(periodic)
    f = feeds(m, 2)
    export_onnx(m, tuple(torch.from_numpy(v) for v in f.values()), tmp_path / "dynamics.onnx", DYNAMICS_IO, 18,
                "torchscript")
    manifest = manifest_of(m)
    lifted = lift_dynamics(tmp_path, manifest)
    want, got = m.state_dict(), lifted.state_dict()
    used = [k for k in want if not (periodic and k in ("proprio_mean", "proprio_std"))]
    for k in used:
        assert torch.equal(want[k], got[k]), k


def test_lift_refuses_a_bundle_without_its_architecture(tmp_path: Path):
    with pytest.raises(ValueError, match="only bundles written by lcbc-train"):
        lift_dynamics(tmp_path, {"history": 3, "training": {}})


def test_lift_refuses_merged_statistics(tmp_path: Path):
    """Two equal statistics are merged by the exporter: the lift says so instead of guessing."""
    m = tiny_model()
    with torch.no_grad():
        m.token_delta_std.copy_(m.token_std)
    f = feeds(m, 2)
    export_onnx(m, tuple(torch.from_numpy(v) for v in f.values()), tmp_path / "dynamics.onnx", DYNAMICS_IO, 18,
                "torchscript")
    manifest = manifest_of(m)
    with pytest.raises(ValueError, match="does not hold"):
        lift_dynamics(tmp_path, manifest)


def test_split_bundle_reproduces_the_shipped_split(tmp_path: Path):
    """The shipped pendulum bundle, taken back to format 1, upgrades to the same split files."""
    src = ROOT / "models" / "pendulum"
    v1 = tmp_path / "v1"
    shutil.copytree(src, v1)
    man = json.loads((v1 / "manifest.json").read_text())
    for role in ("dynamics_context", "dynamics_step"):
        (v1 / man["models"].pop(role)["file"]).unlink()
    par = json.loads((v1 / "parity.json").read_text())
    for role in ("dynamics_context", "dynamics_step"):
        par.pop(role)
    (v1 / "parity.json").write_text(json.dumps(par))
    man["format_version"] = 1
    man["training"]["metrics"].pop("split")
    (v1 / "manifest.json").write_text(json.dumps(man))
    from lcbc_train.bundle import rehash
    rehash(v1)
    assert cli.main(["split-bundle", str(v1), "--out", str(tmp_path / "v2")]) == 0
    for f in SPLIT_FILES:
        assert (tmp_path / "v2" / f).read_bytes() == (src / f).read_bytes(), f
    got = json.loads((tmp_path / "v2" / "manifest.json").read_text())
    assert got["format_version"] == 2 and got["models"]["dynamics_context"] == man_models(src)["dynamics_context"]
    # a format-2 bundle gets its split exported again: the shipped one is what this exporter writes
    assert cli.main(["split-bundle", str(src), "--out", str(tmp_path / "v3")]) == 0
    for f in SPLIT_FILES:
        assert (tmp_path / "v3" / f).read_bytes() == (src / f).read_bytes(), f
    # an existing output folder is refused, and so is another format
    assert cli.main(["split-bundle", str(v1), "--out", str(tmp_path / "v2")]) == 1
    man["format_version"] = 4
    (v1 / "manifest.json").write_text(json.dumps(man))
    rehash(v1)
    assert cli.main(["split-bundle", str(v1), "--out", str(tmp_path / "v4")]) == 1


def test_a_failed_split_in_place_leaves_the_bundle_as_it_was(tmp_path: Path, monkeypatch):
    b = tmp_path / "pendulum"
    shutil.copytree(ROOT / "models" / "pendulum", b)
    before = {f.name: f.read_bytes() for f in b.iterdir()}

    def fail(*args, **kwargs):
        raise ParityError("split vs full dynamics: injected")
    monkeypatch.setattr(split, "prove_split", fail)
    assert cli.main(["split-bundle", str(b), "--out", str(b)]) == 1
    assert {f.name: f.read_bytes() for f in b.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pendulum"]  # no temporary folder left


def man_models(bundle: Path) -> dict:
    return json.loads((bundle / "manifest.json").read_text())["models"]


def test_run_split_reads_the_full_inputs(tmp_path: Path):
    m = tiny_model()
    f = feeds(m, 3)
    export_onnx(m, tuple(torch.from_numpy(v[:2]) for v in f.values()), tmp_path / "dynamics.onnx",
                DYNAMICS_IO, 18, "torchscript")
    export_split(m, tmp_path, f, 18, 1e-5)
    nt, npr = run_split(*(tmp_path / f_ for f_ in SPLIT_FILES), f)
    assert nt.shape == (3, 4, 8) and npr.shape == (3, 1)
