"""Shared paths for the Python tests."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def sim_parity() -> dict:
    return json.loads((ROOT / "tests" / "fixtures" / "sim_parity.json").read_text())
