"""The small encoder's graph written node by node (lcbc_train/graphs.py): against torch's
forward, its inverse, lifting the encoder out of a bundle, and ``lcbc-train encoder-graph``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import lcbc
from lcbc_train import cli, split
from lcbc_train.config import SmallEncoderConfig
from lcbc_train.encoder import SmallViT
from lcbc_train.encoder.common import LayerScale
from lcbc_train.export import ENCODER_IO, ParityError, export_onnx, session
from lcbc_train.graphs import encoder_from_graph, encoder_graph
from lcbc_train.split import lift_encoder

ROOT = Path(__file__).resolve().parents[2]


def tiny_encoder(seed: int = 0, **kw) -> SmallViT:
    torch.manual_seed(seed)
    enc = SmallViT(SmallEncoderConfig(**{"frame_size": 32, "patch": 8, "dim": 16, "depth": 2, "heads": 2, **kw}))
    with torch.no_grad():  # trained-looking weights (zero biases would hide a misplaced one)
        for p in enc.parameters():
            p.add_(0.1 * torch.randn(p.shape))
    return enc.eval()


def frames(n: int, s: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, s, s, 3), dtype=np.uint8)


def run(proto: onnx.ModelProto, x: np.ndarray, tmp: Path) -> np.ndarray:
    onnx.save(proto, str(tmp / "encoder.onnx"))
    return session(tmp / "encoder.onnx").run(ENCODER_IO[1], {"frames": x})[0]


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("shape", [{}, {"patch": 16, "frame_size": 64, "heads": 4, "dim": 32}, {"depth": 1},
                                   {"depth": 3, "heads": 4, "mlp_ratio": 3.0}, {"opset": 17}])
def test_the_written_graph_is_torchs_forward(tmp_path: Path, n: int, shape: dict):
    shape = dict(shape)
    opset = shape.pop("opset", 18)
    enc = tiny_encoder(**shape)
    x = frames(n, enc.frame_size)
    with torch.no_grad():
        want = enc(torch.from_numpy(x)).numpy()
    got = run(encoder_graph(enc, opset), x, tmp_path)
    assert got.shape == want.shape
    assert float(np.abs(got - want).max()) <= 1e-5
    # the patches are cut in the kernel's order: a transposed frame gives other tokens
    got_t = run(encoder_graph(enc, opset), np.ascontiguousarray(x.transpose(0, 2, 1, 3)), tmp_path)
    assert float(np.abs(got_t - want).max()) > 1e-2


def test_the_graph_refuses_what_it_does_not_write():
    enc = tiny_encoder()
    with pytest.raises(ValueError, match="opset 16"):
        encoder_graph(enc, 16)
    enc.blocks[0].ls1 = LayerScale(16)
    with pytest.raises(ValueError, match="layer scale"):
        encoder_graph(enc, 18)


@pytest.mark.parametrize("shape", [{}, {"heads": 4}, {"depth": 3, "mlp_ratio": 2.5, "dim": 24, "heads": 3},
                                   {"patch": 16, "frame_size": 64}])
def test_the_inverse_recovers_every_weight(shape: dict):
    enc = tiny_encoder(seed=3, **shape)
    back = encoder_from_graph(encoder_graph(enc, 18).graph, tiny_encoder(seed=4, **shape))
    for k, v in enc.state_dict().items():
        assert float((back.state_dict()[k] - v).abs().max()) <= 1e-6, k


def test_the_inverse_refuses_another_architecture():
    graph = encoder_graph(tiny_encoder(seed=3), 18).graph
    with pytest.raises(ValueError, match="block 0 splits 2 heads, the architecture 4"):
        encoder_from_graph(graph, tiny_encoder(heads=4))
    with pytest.raises(ValueError, match="blocks are not the architecture's 1"):
        encoder_from_graph(graph, tiny_encoder(depth=1))
    with pytest.raises(ValueError, match="blocks are not the architecture's 3"):
        encoder_from_graph(graph, tiny_encoder(depth=3))
    with pytest.raises(ValueError, match="patch.c: \\[16, 16\\], expected \\[64, 16\\]"):
        encoder_from_graph(encoder_graph(tiny_encoder(patch=16, frame_size=64), 18).graph, tiny_encoder(frame_size=64))
    graph.initializer.remove(next(i for i in graph.initializer if i.name == "b1.fc2.w"))
    with pytest.raises(ValueError, match="b1.fc2.w: missing"):
        encoder_from_graph(graph, tiny_encoder())


def manifest_of(enc: SmallViT) -> dict:
    return {"training": {"config": {"world_model": {"encoder": {"kind": "small", "small": enc.cfg.to_dict()}}}}}


def test_lift_reads_the_exporters_graph_and_the_written_one(tmp_path: Path):
    enc = tiny_encoder(seed=5)
    export_onnx(enc, (torch.from_numpy(frames(2, 32)),), tmp_path / "encoder.onnx", ENCODER_IO, 18, "torchscript")
    lifted = lift_encoder(tmp_path, manifest_of(enc))
    for k, v in enc.state_dict().items():
        assert torch.equal(lifted.state_dict()[k], v), k
    onnx.save(encoder_graph(enc, 18), str(tmp_path / "encoder.onnx"))
    again = lift_encoder(tmp_path, manifest_of(enc))
    for k, v in enc.state_dict().items():
        assert float((again.state_dict()[k] - v).abs().max()) <= 1e-6, k
    with pytest.raises(ValueError, match="only the small encoder"):
        lift_encoder(tmp_path, {"training": {"config": {"world_model": {"encoder": {"kind": "dinov2"}}}}})
    with pytest.raises(ValueError, match="no training.config.world_model.encoder"):
        lift_encoder(tmp_path, {})


def test_encoder_graph_rewrites_a_bundle_with_its_proof(tmp_path: Path):
    src = ROOT / "models" / "pendulum"
    assert cli.main(["encoder-graph", str(src), "--out", str(tmp_path / "new")]) == 0
    out = tmp_path / "new"
    man = json.loads((out / "manifest.json").read_text())
    proof = man["training"]["metrics"]["encoder_graph"]
    assert proof["max_abs_tokens"] <= split.SPLIT_ATOL and proof["max_abs_barrier"] <= split.ENCODER_B_ATOL
    assert proof["frames"] == split.ENCODER_PROOF_FRAMES and proof["nodes"] == len(onnx.load(str(out / "encoder.onnx")).graph.node)
    assert man["training"]["metrics"]["bytes"]["encoder.onnx"] == (out / "encoder.onnx").stat().st_size
    # every other file is the source's; the monitor loads the result (hashes, parity)
    for f in src.iterdir():
        if f.name not in ("encoder.onnx", "manifest.json"):
            assert (out / f.name).read_bytes() == f.read_bytes(), f.name
    lcbc.Monitor(out)
    # the shipped graph is what the writer makes of the weights lifted out of it (to the
    # inverse's float rounding)
    x = np.ascontiguousarray(lcbc.render("pendulum", lcbc.sample("pendulum", "D", 64, seed=9), 64), dtype=np.uint8)
    want = session(src / "encoder.onnx").run(ENCODER_IO[1], {"frames": x})[0]
    got = run(encoder_graph(lift_encoder(src, json.loads((src / "manifest.json").read_text())), 18), x, tmp_path)
    assert float(np.abs(got - want).max()) <= 1e-5
    assert cli.main(["encoder-graph", str(src), "--out", str(out)]) == 1  # an existing folder is refused


def test_a_failed_rewrite_in_place_leaves_the_bundle_as_it_was(tmp_path: Path, monkeypatch, capsys):
    b = tmp_path / "pendulum"
    shutil.copytree(ROOT / "models" / "pendulum", b)
    before = {f.name: f.read_bytes() for f in b.iterdir()}
    real = split.encoder_graph

    def off(enc, opset):  # a graph of other weights: the proof must catch it
        with torch.no_grad():  # (a bias equal in every dim would vanish in the last norm)
            enc.blocks[0].mlp.fc2.bias.add_(1e-3 * torch.randn(enc.dim))
        return real(enc, opset)
    monkeypatch.setattr(split, "encoder_graph", off)
    assert cli.main(["encoder-graph", str(b), "--out", str(b)]) == 1
    assert "encoder graph vs the bundle's: max_abs_tokens" in capsys.readouterr().err
    assert {f.name: f.read_bytes() for f in b.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pendulum"]  # no temporary folder left
    # the bound in B on its own (the real graph, a bound it cannot meet)
    monkeypatch.setattr(split, "encoder_graph", real)
    monkeypatch.setattr(split, "ENCODER_B_ATOL", 1e-12)
    with pytest.raises(ParityError, match="max_abs_barrier"):
        split.encoder_bundle(b, tmp_path / "other")
    assert {f.name: f.read_bytes() for f in b.iterdir()} == before
    # an output inside the bundle is refused before anything is written
    assert cli.main(["encoder-graph", str(b), "--out", str(b / "inner")]) == 1
    assert "inside the bundle" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pendulum"]
    # so is a damaged bundle, with the loader's message (both tools)
    with open(b / "policy.onnx", "ab") as f:
        f.write(b"x")
    for tool in ("encoder-graph", "split-bundle"):
        assert cli.main([tool, str(b), "--out", str(tmp_path / "other")]) == 1
        assert "does not match manifest field `files.policy.onnx`" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pendulum"]


def test_a_rewrite_in_place_and_the_export_write_the_same_graph(tmp_path: Path):
    b = tmp_path / "pendulum"
    shutil.copytree(ROOT / "models" / "pendulum", b)
    assert cli.main(["encoder-graph", str(b), "--out", str(b)]) == 0
    lcbc.Monitor(b)
    man = json.loads((b / "manifest.json").read_text())
    assert man["training"]["metrics"]["encoder_graph"]["max_abs_tokens"] <= split.SPLIT_ATOL
    # the export stage writes the small encoder's graph the same way
    from lcbc_train.config import preset
    from lcbc_train.export import export_encoder
    enc = lift_encoder(b, man)
    export_encoder(enc, tmp_path / "exported.onnx", preset("pendulum"), frames=frames(4, 64))
    proto = onnx.load(str(tmp_path / "exported.onnx"))
    assert proto.producer_name == "lcbc-train" and proto.graph.name == "encoder"
    assert proto.SerializeToString() == encoder_graph(enc, 18).SerializeToString()
