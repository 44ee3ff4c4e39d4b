"""The shipped bundles by name: lcbc.bundles(), Monitor("pendulum"),
verify/simulate(bundle="pendulum"), `lcbc bundles`, and the rules (a path that
exists wins; an unknown name is a BundleError listing the shipped bundles)."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

import lcbc
from _commands import console_script

ROOT = Path(__file__).resolve().parents[2]
FIX = ROOT / "crates" / "lcbc-core" / "tests" / "fixtures"


@pytest.fixture(autouse=True)
def _no_models_override(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("LCBC_MODELS", raising=False)


def shipped_or_skip(name: str) -> str:
    path = lcbc.bundles().get(name)
    if path is None:
        pytest.skip(f"the shipped bundle {name} is not there (being rebuilt?)")
    return path


def test_bundles_lists_the_shipped_ones_with_their_folders():
    found = lcbc.bundles()
    assert isinstance(found, dict)
    for name in ("pendulum", "dubins"):
        if (ROOT / "models" / name / "manifest.json").is_file():
            assert name in found
    for name, path in found.items():
        assert (Path(path) / "manifest.json").is_file(), (name, path)
        # the wheel's copy: lcbc/models/<name> inside the package
        assert Path(path).parent == Path(lcbc.__file__).parent / "models"


@pytest.mark.parametrize("name", ["pendulum", "dubins"])
def test_monitor_takes_a_name(name):
    path = shipped_or_skip(name)
    by_name = lcbc.Monitor(name)
    by_path = lcbc.Monitor(path)
    assert by_name.manifest == by_path.manifest
    assert by_name.manifest["env"] == name


def test_an_existing_path_wins_over_a_name(tmp_path, monkeypatch):
    shipped_or_skip("pendulum")
    shutil.copytree(FIX / "tiny", tmp_path / "pendulum")
    monkeypatch.chdir(tmp_path)
    assert lcbc.Monitor("pendulum").manifest["name"] == "tiny"
    assert lcbc.Monitor(Path("pendulum")).manifest["name"] == "tiny"


def test_an_unknown_name_is_a_bundle_error_listing_the_shipped_ones():
    with pytest.raises(lcbc.BundleError, match="neither a folder nor the name of a shipped bundle") as e:
        lcbc.Monitor("no-such-bundle")
    for name in lcbc.bundles():
        assert f"{name} (" in str(e.value)
    with pytest.raises(lcbc.BundleError, match="does not exist"):
        lcbc.Monitor("no/such/folder")
    for call in (
        lambda: lcbc.verify("pendulum", bundle="no-such-bundle", grid=(3, 3)),
        lambda: lcbc.simulate("pendulum", bundle="no-such-bundle", episodes=1, steps=2),
    ):
        with pytest.raises(lcbc.BundleError, match="no-such-bundle"):
            call()


def test_verify_and_simulate_take_a_name():
    path = shipped_or_skip("pendulum")
    r = lcbc.verify("pendulum", bundle="pendulum", grid=(5, 5))
    assert os.path.realpath(r["bundle"]["path"]) == os.path.realpath(path)
    s = lcbc.simulate("pendulum", bundle="pendulum", episodes=1, steps=5)
    t = lcbc.simulate("pendulum", bundle=path, episodes=1, steps=5)
    assert s["summary"] == t["summary"]


def test_cli_bundles_lists_the_same_as_python():
    out = subprocess.run([console_script(), "bundles", "--json"], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == lcbc.bundles()
    text = subprocess.run([console_script(), "bundles"], capture_output=True, text=True, check=True).stdout
    for name, path in lcbc.bundles().items():
        assert any(line.split() == [name, path] for line in text.splitlines()), text


def test_cli_simulate_takes_a_name_and_refuses_an_unknown_one():
    shipped_or_skip("pendulum")
    args = ["simulate", "--env", "pendulum", "--episodes", "1", "--steps", "5", "--json"]
    ok = subprocess.run([console_script(), *args, "--bundle", "pendulum"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([console_script(), *args, "--bundle", "no-such-bundle"], capture_output=True, text=True)
    assert bad.returncode == 2
    assert "no bundle `no-such-bundle`" in bad.stderr and "pendulum (" in bad.stderr, bad.stderr


def test_lcbc_models_replaces_the_shipped_folder(tmp_path):
    shutil.copytree(FIX / "tiny", tmp_path / "mine")
    env = {**os.environ, "LCBC_MODELS": str(tmp_path)}
    out = subprocess.run([console_script(), "bundles", "--json"], capture_output=True, text=True, env=env, check=True)
    assert json.loads(out.stdout) == {"mine": str(tmp_path / "mine")}


def test_lcbc_models_that_is_not_a_folder_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setenv("LCBC_MODELS", str(tmp_path / "absent"))
    with pytest.raises(lcbc.BundleError, match="not a folder"):
        lcbc.bundles()
