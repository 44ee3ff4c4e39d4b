"""Training tests: the real stages on tiny budgets (seconds each)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from safetensors.torch import load_file, save_file

import lcbc
from lcbc_train import cli
from lcbc_train.config import (DataConfig, DynamicsConfig, RunConfig, SmallEncoderConfig, apply_overrides,
                               describe, preset)
from lcbc_train.dynamics import LatentDynamics
from lcbc_train.encoder.dinov2 import (DinoV2ViTS14, official_random_state, read_state_dict,
                                       resample_pos_embed)
from lcbc_train.config import Dinov2Config, ExportConfig
from lcbc_train.export import export_encoder, session
from lcbc_train.losses import world_model_loss

TINY = ["--set", "pretrain.steps=6", "--set", "pretrain.batch_size=16", "--set", "pretrain.data.episodes=4",
        "--set", "pretrain.data.steps=10", "--set", "pretrain.warmup_steps=2",
        "--set", "pretrain.probe_states=140", "--set", "pretrain.probe_steps=5",
        "--set", "dynamics.data.episodes=8", "--set", "dynamics.data.steps=12", "--set", "dynamics.steps=6",
        "--set", "dynamics.batch_size=8", "--set", "dynamics.warmup_steps=2", "--set", "dynamics.eval_windows=32",
        "--set", "dynamics.model.depth=1"]


def run_cli(*argv: str) -> int:
    return cli.main(list(argv))


# ---- configuration -------------------------------------------------------------------------------

def test_presets_valid_and_documented():
    for env in ("pendulum", "dubins"):
        for name in ("cpu", "paper"):
            cfg = preset(env, name)
            assert RunConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    paper = preset("pendulum", "paper")
    assert paper.encoder.kind == "dinov2" and paper.encoder.frame_size == 224
    assert paper.dynamics.data.episodes * paper.dynamics.data.steps == 50_000
    assert preset("dubins").dynamics.model.proprio_periodic
    lines = describe()
    assert all(": " in ln and not ln.endswith(": ") for ln in lines), [ln for ln in lines if ln.endswith(": ")]


@pytest.mark.parametrize("make, field", [
    (lambda: DataConfig(episodes=0), "DataConfig.episodes"),
    (lambda: DataConfig(env="cartpole"), "DataConfig.env"),
    (lambda: SmallEncoderConfig(patch=7), "SmallEncoderConfig.patch"),
    (lambda: SmallEncoderConfig(dim=30, heads=4), "SmallEncoderConfig.heads"),
    (lambda: DynamicsConfig(width=0), "DynamicsConfig.width"),
    (lambda: Dinov2Config(frame_size=100), "Dinov2Config.frame_size"),
    (lambda: ExportConfig(atol=-1.0), "ExportConfig.atol"),
    (lambda: apply_overrides(preset("pendulum"), ["dynamics.lr=-1"]), "TrainDynamicsConfig.lr"),
    (lambda: apply_overrides(preset("pendulum"), ["dynamics.nope=1"]), "RunConfig.dynamics.nope"),
    (lambda: apply_overrides(preset("pendulum"), ["dynamics.data.frame_size=32"]),
     "RunConfig.dynamics.data.frame_size"),
    (lambda: apply_overrides(preset("pendulum"), ["threads=x"]), "RunConfig.threads"),
])
def test_bad_values_name_the_field(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()


def test_cli_rejects_bad_config(capsys):
    assert run_cli("config", "--set", "dynamics.horizon=0") == 2
    assert "TrainDynamicsConfig.horizon" in capsys.readouterr().err


# ---- the pipeline on a tiny budget ------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    assert run_cli("world-model", "--env", "dubins", "--run", str(run), "--threads", "1", *TINY) == 0
    return run


def test_pipeline_outputs(tiny_run: Path):
    for stage in ("encoder", "dynamics", "evaluate", "export"):
        assert (tiny_run / stage / "config.json").is_file()
        assert (tiny_run / stage / "metrics.json").is_file()
    enc = load_file(str(tiny_run / "encoder" / "encoder.safetensors"))
    assert "patch_embed.weight" in enc
    probe = json.loads((tiny_run / "encoder" / "metrics.json").read_text())["resolution_probe"]
    assert probe["states"] == 120 and probe["held_out"] == 20 and probe["move"]["states"] == 20
    assert set(probe["rmse"]) == {"x_m", "y_m", "theta_rad", "turning_circle_barrier"}
    assert all(np.isfinite(v) for v in probe["rmse"].values())
    m = json.loads((tiny_run / "dynamics" / "metrics.json").read_text())["held_out"]
    for key in ("latent_mse", "copy_last_mse", "ratio_to_copy", "proprio_rmse"):
        assert set(m[key]) == {"1_step", "2_step", "3_step"}
    assert m["proprio_std"] > 0
    assert not list(tiny_run.rglob("*.pt")) and not list(tiny_run.rglob("*.pth")) and not list(tiny_run.rglob("*.data"))


def _io(model: onnx.ModelProto, which: str) -> list[tuple[str, int, list]]:
    out = []
    for v in getattr(model.graph, which):
        t = v.type.tensor_type
        dims = [d.dim_param if d.dim_param else d.dim_value for d in t.shape.dim]
        out.append((v.name, t.elem_type, dims))
    return out


def test_onnx_contract_and_parity(tiny_run: Path):
    ex = tiny_run / "export"
    metrics = json.loads((ex / "metrics.json").read_text())
    assert metrics["parity_max_abs"]["encoder"] <= 1e-4
    assert metrics["parity_max_abs"]["dynamics"] <= 1e-4
    e = onnx.load(str(ex / "encoder.onnx"))
    (name, dtype, shape), = _io(e, "input")
    assert (name, dtype, shape[1:]) == ("frames", onnx.TensorProto.UINT8, [64, 64, 3])
    assert isinstance(shape[0], str)
    (name, dtype, shape), = _io(e, "output")
    assert (name, dtype, shape[1:]) == ("tokens", onnx.TensorProto.FLOAT, [16, 64])
    d = onnx.load(str(ex / "dynamics.onnx"))
    assert [(n, s[1:]) for n, _, s in _io(d, "input")] == [("tokens", [3, 16, 64]), ("actions", [3, 1]),
                                                           ("proprio", [3, 1])]
    assert [(n, s[1:]) for n, _, s in _io(d, "output")] == [("next_tokens", [16, 64]), ("next_proprio", [1])]
    # dynamic batch: run at a batch size never seen at export
    s = session(ex / "encoder.onnx")
    out = s.run(None, {"frames": np.zeros((5, 64, 64, 3), np.uint8)})[0]
    assert out.shape == (5, 16, 64)
    par = json.loads((ex / "parity.json").read_text())
    assert par["encoder"]["inputs"]["frames"]["dtype"] == "uint8"
    feeds = {k: np.array(v["data"], dtype=v["dtype"]).reshape(v["shape"])
             for k, v in par["dynamics"]["inputs"].items()}
    got = session(ex / "dynamics.onnx").run(["next_tokens"], feeds)[0]
    ref = np.array(par["dynamics"]["outputs"]["next_tokens"]["data"], np.float32).reshape(got.shape)
    assert np.abs(got - ref).max() <= 1e-4


def test_plain_auto_encoding_reconstructs_every_patch(tmp_path: Path):
    from lcbc_train.encoder import MaskedAutoencoder, SmallViT
    torch.manual_seed(0)
    mae = MaskedAutoencoder(SmallViT(SmallEncoderConfig()), 16, 1)
    frames = torch.from_numpy(np.asarray(lcbc.render("dubins", lcbc.sample("dubins", "D", 3, seed=0), 64)))
    pred, mask = mae(frames, 0.0)
    assert pred.shape == (3, 16, 16 * 16 * 3) and bool((mask == 1).all())
    assert torch.equal(pred, mae.decode(mae.encoder(frames)))  # nothing hidden: the whole frame's tokens
    _, masked = mae(frames, 0.75)
    assert int(masked.sum()) == 3 * 12
    run = tmp_path / "ae"
    args = ["--env", "dubins", "--threads", "1", *TINY, "--set", "pretrain.mask_ratio=0", "--set", "pretrain.probe_weight=1"]
    assert run_cli("pretrain-encoder", "--run", str(run), *args) == 0
    m = json.loads((run / "encoder" / "metrics.json").read_text())
    assert m["objective"] == "auto-encoding + state probe" and np.isfinite(m["held_out_loss"])


def test_same_seed_same_weights(tmp_path: Path):
    args = ["--env", "pendulum", "--threads", "1", *TINY]
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for run, seed in ((a, "0"), (b, "0"), (c, "1")):
        assert run_cli("pretrain-encoder", "--run", str(run), "--seed", seed, *args) == 0
        assert run_cli("train-dynamics", "--run", str(run), "--seed", seed, *args) == 0
    for stage, f in (("encoder", "encoder.safetensors"), ("dynamics", "dynamics.safetensors")):
        wa, wb, wc = (load_file(str(r / stage / f)) for r in (a, b, c))
        assert wa.keys() == wb.keys()
        assert all(torch.equal(wa[k], wb[k]) for k in wa), stage
        assert any(not torch.equal(wa[k], wc[k]) for k in wa), stage


# ---- the dynamics model ------------------------------------------------------------------------------

def _model(periodic: bool = False) -> LatentDynamics:
    torch.manual_seed(0)
    m = LatentDynamics(DynamicsConfig(width=32, depth=2, heads=4, proprio_periodic=periodic), 4, 8, 1, 1,
                       [-2.0], [2.0])
    for p in m.parameters():  # non-zero heads, so that every input matters
        torch.nn.init.normal_(p, std=0.1)
    return m.eval()


def test_frame_block_causal_mask():
    m = _model()
    z, a, p = torch.randn(2, 3, 4, 8), torch.randn(2, 3, 1), torch.randn(2, 3, 1)
    nz, np_ = m.forward_all(z, a, p)
    z2, a2, p2 = z.clone(), a.clone(), p.clone()
    z2[:, 2] += 1.0
    a2[:, 2] += 1.0
    p2[:, 2] += 1.0
    nz2, np2 = m.forward_all(z2, a2, p2)
    assert torch.allclose(nz[:, :2], nz2[:, :2], atol=1e-6) and torch.allclose(np_[:, :2], np2[:, :2], atol=1e-6)
    assert not torch.allclose(nz[:, 2], nz2[:, 2])
    assert nz.shape == (2, 3, 4, 8) and np_.shape == (2, 3, 1)


@pytest.mark.parametrize("periodic,velocity,h", [(False, False, 3), (True, True, 3), (False, True, 2)])
def test_next_step_is_forward(periodic: bool, velocity: bool, h: int, tmp_path: Path):
    """next_step (the exported graph: block-wise frame-causal attention, the last block for
    the last frame only) gives forward's numbers, in torch and through onnxruntime, at
    batch 1 and many."""
    torch.manual_seed(1)
    m = LatentDynamics(DynamicsConfig(width=32, depth=3, heads=4, proprio_periodic=periodic,
                                      token_velocity=velocity), 4, 8, 1, 1, [-2.0], [2.0])
    for p in m.parameters():
        torch.nn.init.normal_(p, std=0.1)
    m.eval()
    z, a, p = torch.randn(21, h, 4, 8), torch.randn(21, h, 1), torch.randn(21, h, 1)
    with torch.no_grad():
        full, last = m(z, a, p), m.next_step(z, a, p)
        full_all = m.forward_all(z, a, p)
        other = m.next_step(z, a, p * 0)[0]
    for f, l, fa in zip(full, last, full_all):
        assert l.shape == f.shape and torch.equal(f, fa[:, -1])
        assert torch.allclose(f, l, rtol=0, atol=1e-6)
    assert float((last[0] - other).abs().max()) > 1e-3  # the inputs matter
    if h == 3:
        from lcbc_train.export import DYNAMICS_IO, export_onnx

        ec = ExportConfig()
        calls = []
        inner = m.next_step
        m.next_step = lambda *x: calls.append(1) or inner(*x)  # the export must trace next_step
        export_onnx(m, (z[:2], a[:2], p[:2]), tmp_path / "d.onnx", DYNAMICS_IO, ec.opset, ec.exporter)
        del m.next_step
        assert calls
        feeds = {"tokens": z.numpy(), "actions": a.numpy(), "proprio": p.numpy()}
        for n in (1, 21):
            got = session(tmp_path / "d.onnx").run(None, {k: v[:n] for k, v in feeds.items()})
            for x, y in zip(got, full):
                assert np.allclose(x, y[:n].numpy(), rtol=0, atol=1e-5)


def test_frame_block_attention_needs_whole_frames_and_no_mask():
    from lcbc_train.encoder.common import Attention

    att, x = Attention(8, 2), torch.randn(2, 12, 8)
    for kw in ({"frame_tokens": 5}, {"frame_tokens": 4, "last": 4}, {"frame_tokens": 4, "mask": torch.zeros(12, 12)}):
        with pytest.raises(ValueError, match="frame_tokens"):
            att(x, **kw)


def test_frames_to_float_same_values_as_channel_last_normalisation():
    from lcbc_train.encoder.common import frames_to_float

    frames = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (3, 8, 8, 3), dtype=np.uint8))
    mean, std = torch.tensor([0.485, 0.456, 0.406]), torch.tensor([0.229, 0.224, 0.225])
    old = ((frames.to(torch.float32) * (1.0 / 255.0) - mean) / std).permute(0, 3, 1, 2)
    new = frames_to_float(frames, mean, std)
    assert new.shape == (3, 3, 8, 8) and torch.equal(new, old)


def test_periodic_proprio_is_wrapped():
    m = _model(periodic=True)
    with torch.no_grad():
        _, p = m(torch.randn(64, 3, 4, 8), torch.randn(64, 3, 1), torch.full((64, 3, 1), 3.1))
    assert float(p.min()) >= -np.pi and float(p.max()) < np.pi


def test_untrained_model_is_the_copy_baseline():
    m = LatentDynamics(DynamicsConfig(width=32, depth=1, heads=4), 4, 8, 1, 1, [-2.0], [2.0])
    z = torch.randn(3, 6, 4, 8)
    nz, _ = m(z[:, :3], torch.randn(3, 3, 1), torch.randn(3, 3, 1))
    assert torch.equal(nz, z[:, 2])  # zero-initialised residual head
    loss, parts = world_model_loss(m, z, torch.randn(3, 6, 1), torch.randn(3, 6, 1), horizon=3)
    assert torch.isfinite(loss) and parts["latent"] > 0


# ---- DINOv2 ViT-S/14 ---------------------------------------------------------------------------------

def test_dinov2_loader_maps_official_keys(tmp_path: Path):
    sd = official_random_state(seed=3)
    assert sd["pos_embed"].shape == (1, 1370, 384)
    save_file(sd, str(tmp_path / "w.safetensors"))
    torch.save({"module." + k: v for k, v in sd.items()}, str(tmp_path / "w.pth"))
    enc = DinoV2ViTS14(Dinov2Config(weights=str(tmp_path / "w.safetensors")))
    enc.load_official(read_state_dict(tmp_path / "w.safetensors"))
    enc2 = DinoV2ViTS14(Dinov2Config())
    enc2.load_official(read_state_dict(tmp_path / "w.pth"))
    assert torch.equal(enc.blocks[11].mlp.fc2.weight, sd["blocks.11.mlp.fc2.weight"])
    assert torch.equal(enc.pos_embed, enc2.pos_embed) and enc.pos_embed.shape == (1, 257, 384)
    # the table is DINOv2's runtime interpolation, done once (CLS row untouched)
    assert torch.equal(enc.pos_embed[:, 0], sd["pos_embed"][:, 0])
    ref = torch.nn.functional.interpolate(sd["pos_embed"][:, 1:].reshape(1, 37, 37, 384).permute(0, 3, 1, 2),
                                          scale_factor=(16.1 / 37, 16.1 / 37), mode="bicubic", antialias=False)
    assert torch.allclose(enc.pos_embed[:, 1:], ref.permute(0, 2, 3, 1).reshape(1, 256, 384))
    bad = dict(sd)
    bad["register_tokens"] = torch.zeros(1, 4, 384)
    with pytest.raises(ValueError, match="register"):
        enc.load_official(bad)
    bad = dict(sd)
    del bad["blocks.3.ls1.gamma"]
    with pytest.raises(ValueError, match="missing"):
        enc.load_official(bad)
    with pytest.raises(FileNotFoundError):
        read_state_dict(tmp_path / "nope.pth")


def test_dinov2_export_parity(tmp_path: Path):
    enc = DinoV2ViTS14(Dinov2Config())
    enc.load_official(official_random_state(seed=1))
    enc.eval()
    cfg = apply_overrides(preset("pendulum", "paper"), ["export.parity_batch=2"])
    r = export_encoder(enc, tmp_path / "encoder.onnx", cfg)
    assert r["max_abs"] <= 1e-4
    assert r["outputs"]["tokens"].shape == (2, 256, 384)
    assert not list(tmp_path.glob("*.data"))


def test_resample_identity_and_shape():
    pe = torch.randn(1, 1 + 16 * 16, 8)
    assert torch.equal(resample_pos_embed(pe, 16, False, 0.1), pe)
    assert resample_pos_embed(pe, 7, True, 0.0).shape == (1, 50, 8)


def test_dynamo_exporter_also_passes(tiny_run: Path, tmp_path: Path):
    """The torch.export-based exporter gives the same contract (slower; one model)."""
    from lcbc_train.evaluate import load_dynamics
    from lcbc_train.export import export_dynamics
    cfg = apply_overrides(preset("dubins"), ["export.exporter=dynamo", "export.parity_batch=3"])
    r = export_dynamics(load_dynamics(tiny_run), tmp_path / "dynamics.onnx", cfg)
    assert r["max_abs"] <= 1e-4
    assert [i.name for i in session(tmp_path / "dynamics.onnx").get_inputs()] == ["tokens", "actions", "proprio"]
    assert not list(tmp_path.glob("*.data"))


def test_linear_probe_reads_a_linear_code_and_not_noise():
    import lcbc
    from lcbc_train.data import linear_probe, state_features
    rng = np.random.default_rng(0)
    s_tr, s_te = lcbc.sample("dubins", "D", 600, seed=1), lcbc.sample("dubins", "D", 200, seed=2)
    mix = rng.standard_normal((4, 32))
    code = lambda s: (state_features("dubins", s) @ mix).reshape(len(s), 2, 16)  # noqa: E731
    good = linear_probe(code(s_tr), s_tr, code(s_te), s_te, "dubins")
    assert good["x_m"] < 0.01 and good["y_m"] < 0.01 and good["theta_rad"] < 0.01
    noise = lambda s: rng.standard_normal((len(s), 2, 16))  # noqa: E731
    bad = linear_probe(noise(s_tr), s_tr, noise(s_te), s_te, "dubins")
    assert bad["x_m"] > 0.5 * s_te[:, 0].std()
