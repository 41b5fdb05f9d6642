from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def params_raw() -> dict:
    """The committed params.yaml as a plain dict (a fresh copy per test)."""
    from hactvq.config import load_raw

    return load_raw(REPO / "params.yaml")


@pytest.fixture
def one_torch_thread() -> Iterator[None]:
    """torch on one thread for the test (small networks: threads cost more than they give),
    restored after."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
