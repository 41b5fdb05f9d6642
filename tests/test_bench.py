"""`hactvq bench` measures every model; here on the smoke sizes, for the shape of its output.
No figure is asserted: speed targets are for the bench to show, on a quiet machine."""

from __future__ import annotations

import pytest

from hactvq import screening
from hactvq.bench import LEVERS, _cell, _lever_cell, _with_target, bench_params, image_variant
from hactvq.config import ConfigError, compose_profile, validate

from .conftest import REPO

FIGURES = {
    "model",
    "obs",
    "train_samples_per_s",
    "train_s_per_model",
    "peak_mem_mb",
    "infer_ms_per_step",
}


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
        "infer_ms_per_step",
        "train_samples_per_s",
    }
    with pytest.raises(ConfigError, match="unknown profile"):
        bench_params("params.yaml", "no_such_preset")


def test_screen_image_candidates_are_the_preset_with_one_change(monkeypatch) -> None:
    monkeypatch.chdir(REPO)
    preset = validate(compose_profile("image", REPO / "conf")).model_dump(mode="json")
    for c in screening.DEFAULT_CANDIDATES:
        got = screening.candidate_params(c).model_dump(mode="json")
        changed = {s for s in preset if got[s] != preset[s]}
        assert changed <= {"sim", "policy", "high", "train_gcact"}, c
        assert bool(changed) == bool(c), c
    p = screening.candidate_params({"hw": [96, 128], "augment": "crop", "image_encoder": "own"})
    assert (p.sim.image_height, p.policy.augment.kind, p.high.image_encoder) == (96, "crop", "own")


def test_screen_recipe_changes_the_low_level_training_only(params_raw: dict) -> None:
    p0 = validate(params_raw)
    r = {"model": "hact_vq", "bs": 64, "lr": 6e-4, "sched": "cosine", "steps": 1200, "dropout": 0.0}
    p = screening.recipe_params(p0, r)
    t = p.train_gcact
    assert (t.batch_size, t.lr, t.lr_schedule, t.steps, t.val_every) == (
        64,
        6e-4,
        "cosine",
        1200,
        150,
    )
    assert p.policy.dropout == 0.0 and p.models.hact_vq.vq.revive_until == 600
    assert p.train_to == p0.train_to and p.sim == p0.sim


def test_screens_are_bench_subcommands(tmp_path, capsys) -> None:
    from hactvq.cli import build_parser, main

    args = build_parser().parse_args(["bench", "screen-image", "o.jsonl", "[{}]", "--steps", "5"])
    assert (args.screen, args.out, args.candidates, args.steps) == (
        "screen-image",
        "o.jsonl",
        "[{}]",
        5,
    )
    args = build_parser().parse_args(["bench", "screen-recipes", "[]", "o.jsonl"])
    assert (args.params, args.store) == ("params.yaml", "data/labeled/transfer_cube-uniform.zarr")
    assert build_parser().parse_args(["bench", "--levers"]).screen is None  # the bench itself
    out = tmp_path / "rows.jsonl"
    assert main(["bench", "screen-recipes", '{"model": "act"}', str(out)]) == 2
    assert "not a JSON list of objects" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("image_encoder", ["shared", "own"])
def test_screen_image_times_the_high_level(image_encoder: str) -> None:
    raw = compose_profile("image_smoke", REPO / "conf")
    raw["experiment"]["torch_threads"] = 1
    raw["high"]["image_encoder"] = image_encoder
    assert screening.high_rate(validate(raw).model_dump(mode="json"), steps=1) > 0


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
