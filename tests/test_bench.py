"""`hactvq bench` measures every model; here on the smoke sizes, for the shape of its output."""

from __future__ import annotations

import pytest

from hactvq.bench import _cell, image_variant
from hactvq.config import compose_profile, validate

from .conftest import REPO


@pytest.mark.parametrize("model", ["act", "hact_vq"])
@pytest.mark.parametrize("image", [False, True])
def test_bench_cell_reports_positive_figures(model: str, image: bool) -> None:
    p = validate(compose_profile("smoke", REPO / "conf"))
    if image:
        p = image_variant(p)
    row = _cell(p, model, steps=1, queries=2)
    assert set(row) == {"model", "obs", "train_samples_per_s", "train_s_per_model",
                        "peak_mem_mb", "infer_ms_per_step"}
    assert row["model"] == model
    assert row["obs"] == ("image 120x160 x1" if image else "state")
    assert row["train_samples_per_s"] > 0 and row["peak_mem_mb"] > 0
    assert row["train_s_per_model"] > 0
    assert row["infer_ms_per_step"] > 0
