"""`hactvq bench` measures every model; here on the smoke sizes, for the shape of its output.
No figure is asserted: speed targets are for the bench to show, on a quiet machine."""

from __future__ import annotations

import pytest

from hactvq.bench import LEVERS, _cell, _lever_cell, _with_target, bench_params, image_variant
from hactvq.config import ConfigError, compose_profile, validate

from .conftest import REPO

FIGURES = {"model", "obs", "train_samples_per_s", "train_s_per_model", "peak_mem_mb",
           "infer_ms_per_step"}  # fmt: skip


@pytest.mark.parametrize("model", ["act", "hact_vq"])
@pytest.mark.parametrize("image", [False, True])
def test_bench_cell_reports_positive_figures(model: str, image: bool) -> None:
    p = validate(compose_profile("smoke", REPO / "conf"))
    if image:
        p = image_variant(p)
    row = _cell(p, model, steps=1, queries=2)
    targets = image and model == "hact_vq"  # issue 12's, beside the image HACT-Vq figures
    assert set(row) == FIGURES | ({"targets"} if targets else set())
    assert row["model"] == model
    assert row["obs"] == ("image 120x160 x1" if image else "state")
    assert row["train_samples_per_s"] > 0 and row["peak_mem_mb"] > 0
    assert row["train_s_per_model"] > 0
    assert row["infer_ms_per_step"] > 0
    if targets:
        t = row["targets"]
        assert t["infer_ms_per_step"]["max"] == 20.0 and t["train_samples_per_s"]["min"] == 100.0
        assert t["infer_ms_per_step"]["met"] == (row["infer_ms_per_step"] <= 20.0)
        shown = _with_target(row, "infer_ms_per_step", "12.00")
        assert shown == f"12.00 (<= 20: {'met' if t['infer_ms_per_step']['met'] else 'missed'})"


def test_bench_times_an_image_preset_as_it_is(monkeypatch) -> None:
    monkeypatch.chdir(REPO)
    p, source = bench_params("params.yaml", "image_smoke")
    assert source == "conf/image_smoke" and p.sim.obs_type == "image"
    assert (p.sim.image_height, p.sim.image_width) == (32, 40)
    row = _cell(p, "hact_vq", steps=1, queries=2)
    assert row["obs"] == "image 32x40 x1" and set(row["targets"]) == {
        "infer_ms_per_step", "train_samples_per_s"}
    with pytest.raises(ConfigError, match="unknown profile"):
        bench_params("params.yaml", "no_such_preset")


def _screen_image():  # reports/throughput/screen_image.py, a script outside the package
    import importlib.util

    path = REPO / "reports" / "throughput" / "screen_image.py"
    spec = importlib.util.spec_from_file_location("screen_image", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_screen_image_candidates_are_the_preset_with_one_change(monkeypatch) -> None:
    monkeypatch.chdir(REPO)
    screen = _screen_image()
    preset = validate(compose_profile("image", REPO / "conf")).model_dump(mode="json")
    for c in screen.DEFAULT_CANDIDATES:
        got = screen.candidate_params(c).model_dump(mode="json")
        changed = {s for s in preset if got[s] != preset[s]}
        assert changed <= {"sim", "policy", "high", "train_gcact"}, c
        assert bool(changed) == bool(c), c
    p = screen.candidate_params({"hw": [96, 128], "augment": "crop", "image_encoder": "own"})
    assert (p.sim.image_height, p.policy.augment.kind, p.high.image_encoder) == (96, "crop", "own")


@pytest.mark.parametrize("image_encoder", ["shared", "own"])
def test_screen_image_times_the_high_level(image_encoder: str) -> None:
    raw = compose_profile("image_smoke", REPO / "conf")
    raw["experiment"]["torch_threads"] = 1
    raw["high"]["image_encoder"] = image_encoder
    assert _screen_image().high_rate(validate(raw).model_dump(mode="json"), steps=1) > 0


def test_rollout_bench_times_one_at_a_time_and_batched() -> None:
    from hactvq.rollout_bench import run_rollout_bench

    p = validate(compose_profile("smoke", REPO / "conf"))  # 2 episodes, a batch of 2
    rows = run_rollout_bench(p, ["hact_vq"], max_steps=3)
    assert [(r["batch_size"], r["vector_env"]) for r in rows] == [(1, "sync"), (2, "sync")]
    assert all(r["episodes"] == 2 and r["episode_steps"] == 6 and r["wall_s"] > 0 for r in rows)
    assert "speedup" not in rows[0] and rows[1]["speedup"] > 0


def test_lever_table_times_each_lever_against_the_fp32_baseline() -> None:
    p = validate(compose_profile("image_smoke", REPO / "conf"))
    levers = (LEVERS[0], LEVERS[1], LEVERS[2])  # fp32, bf16, channels_last
    rows = _lever_cell(p, "hact_vq", rounds=1, levers=levers)
    assert [r["lever"] for r in rows] == [lever.name for lever in levers]
    assert rows[0]["speedup"] == 1.0 and all(r["train_samples_per_s"] > 0 for r in rows)
    assert {r["obs"] for r in rows} == {"image 32x40 x1"}
