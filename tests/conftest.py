from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def params_raw() -> dict:
    """The committed params.yaml as a plain dict (a fresh copy per test)."""
    from hactvq.config import load_raw

    return load_raw(REPO / "params.yaml")
