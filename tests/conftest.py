from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")


def doc_block(doc: str, after: str) -> str:
    """The first fenced python block of the repository's `doc` after the heading `after`: a
    documented example that a test runs as written."""
    text = (REPO / doc).read_text()
    assert after in text, f"{doc} has no heading {after!r}"
    found = re.search(r"```python\n(.*?)```", text[text.index(after):], re.S)
    assert found, f"{doc} has no python block after {after!r}"
    return found[1]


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
