"""The `hactvq` command's tools, as a user calls them."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from .conftest import REPO
from .pipeline_utils import cell_argv


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hactvq.cli", *args], cwd=REPO, capture_output=True, text=True
    )


def test_experts_json_table() -> None:
    res = _cli(
        "experts", "--tasks", "transfer_cube", "--speeds", "0.75,2.0", "--episodes", "1", "--json"
    )
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)
    assert [(r["task"], r["speed"]) for r in rows] == [
        ("transfer_cube", 0.75),
        ("transfer_cube", 2.0),
    ]
    for r in rows:
        assert {"task", "speed", "episodes", "successes"} <= set(r)
        assert r["episodes"] == 1 and r["successes"] == 1


def test_experts_unknown_task_is_one_line_exit_2() -> None:
    res = _cli("experts", "--tasks", "fold_laundry", "--speeds", "1.0", "--episodes", "1")
    assert res.returncode == 2
    assert "fold_laundry" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_unknown_flag_of_a_plain_command_is_refused() -> None:
    assert _cli("config", "check", "--bogus").returncode == 2


def test_eval_refuses_other_than_evaluate_settings_and_missing_models(tmp_path) -> None:
    cell = cell_argv()
    res = _cli("eval", *cell, "train_gcact.steps=5")
    assert res.returncode == 2 and "only evaluate.* settings" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    res = _cli("eval", *cell, "--variant", "act")
    assert res.returncode == 2 and "not an evaluation of model 'hact_vq'" in res.stderr
    out = tmp_path / "e.json"
    res = _cli(
        "eval",
        "--task",
        "transfer_cube",
        "--dist",
        "uniform",
        "--model",
        "act",
        "--train-seed",
        "0",
        "--params",
        str(tmp_path / "none.yaml"),
        "-o",
        str(out),
    )
    assert res.returncode == 2 and "none.yaml: no such params file" in res.stderr
    assert not out.exists()  # nothing written
    # the report seeds are not a tool's to pick silently: its seeds are --seed's
    res = _cli("eval", *cell, "evaluate.seed=200000")
    assert res.returncode == 2 and res.stderr.strip() == (
        "error: evaluate.seed=200000: hactvq eval rolls out from --seed (default "
        "evaluate.tuning_seed, the tuning seeds); give --seed S"
    )


def _eval_json(rate: float, cost: float | None, fails: dict[str, int], **extra) -> str:
    return json.dumps(
        {
            "success_rate": rate,
            "time_cost_mean": cost,
            "demo_duration_fastest10": 150.0,
            "failure_max_reward": fails,
            **extra,
        }
    )


def test_stability_table_rows_are_means_over_training_seeds(tmp_path) -> None:
    """One row per (dist, recipe, setting), uniform first: the mean over seeds, each seed by
    its number (s10 after s2), the spread, time against the fastest demos, and failure stages."""
    runs = {
        "episode/floor20-uniform-s0.json": _eval_json(
            1.0, 150.0, {}, code_switch_rate=0.1, pair_prob_mean=0.5
        ),
        "episode/floor20-uniform-s10.json": _eval_json(
            0.5, 120.0, {"1": 25}, code_switch_rate=0.3, pair_prob_mean=0.7
        ),
        "episode/floor20-uniform-s2.json": _eval_json(
            0.9, 180.0, {"0": 1, "2": 4}, code_switch_rate=0.2, pair_prob_mean=0.6
        ),
        "frame/act-normal-s0.json": _eval_json(0.0, None, {"3": 50}),
    }
    for name, text in runs.items():
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text(text)
    res = _cli("stability-table", str(tmp_path))
    assert res.returncode == 0, res.stderr
    header, _, uniform, normal = res.stdout.strip().splitlines()
    assert "spread" in header
    assert uniform == (
        "| uniform | episode | floor20 | 80.0% | 100/90/50 | 50 | 150 (150/180/120) "
        "| 1.00 | 0.20 | 0.60 | 1/25/4/0 |"
    )
    assert normal == "| normal | frame | act | 0.0% | 0 | 0 | - | - | - | - | 0/0/0/50 |"


def test_stability_table_misnamed_file_is_one_line_exit_2(tmp_path) -> None:
    (tmp_path / "frame").mkdir()
    (tmp_path / "frame" / "floor20_uniform_s0.json").write_text(_eval_json(1.0, 150.0, {}))
    res = _cli("stability-table", str(tmp_path))
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and "floor20_uniform_s0.json: not named" in res.stderr


def test_eval_summary_lines_read_the_eval_json() -> None:
    """`hactvq eval` prints the figures summarize() wrote, with the success branch's times."""
    import numpy as np

    from hactvq.cli import summary_lines
    from hactvq.reporting.episode import EpisodeResult
    from hactvq.reporting.metrics import summarize

    def result(seed: int, cost: int | None) -> EpisodeResult:
        return EpisodeResult(
            seed,
            cost is not None,
            cost == 100,
            cost,
            4 if cost else 2,
            cost or 600,
            {},
            1.0,
            1.0,
            0.1,
        )

    s = summarize(
        [result(5, 100), result(6, 150), result(7, None)],
        "transfer_cube",
        "uniform",
        "act",
        np.array([120, 200]),
        horizon=600,
        fps=50.0,
    )
    lines = summary_lines("cell", s)
    assert lines[0] == "cell: 3 rollouts from seed 5, horizon 600 steps"
    assert lines[1] == (
        "success 67% [21%, 94%] (2/3) (95% Wilson); strict success 33% [6%, 79%] (1/3)"
    )
    assert lines[2] == (
        "time cost 125.0 steps (2.50 s) mean, 125 median over successes; "
        "283.3 steps with failures at the horizon"
    )


def test_make_ui_takes_its_port() -> None:
    """`make ui PORT=5001` where 5000 is taken (the venv's stamp assumed built: nothing runs)."""
    # Under `make test` the suite inherits MAKELEVEL and MAKEFLAGS: a make started from it is a
    # sub-make, which prints "Entering/Leaving directory" lines around its commands.
    env = {k: v for k, v in os.environ.items() if k not in ("MAKELEVEL", "MAKEFLAGS", "MFLAGS")}

    def ui(*args: str) -> str:
        res = subprocess.run(
            ["make", "-n", "--no-print-directory", "-o", ".venv/.installed", "ui", *args],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        return res.stdout.strip().splitlines()[-1]

    assert ui("PORT=5001").endswith("--host 127.0.0.1 --port 5001")
    assert ui().endswith("--port 5000")


def test_eval_says_which_rollouts_a_nonfinite_action_ended() -> None:
    from hactvq.cli import summary_lines

    s = {
        "episodes": 2,
        "fps": 50.0,
        "seeds": [7, 8],
        "horizon": 30,
        "success_rate": 0.0,
        "success_ci95": [0.0, 0.66],
        "successes": 0,
        "strict_success_rate": 0.0,
        "strict_success_ci95": [0.0, 0.66],
        "strict_successes": 0,
        "time_cost_mean": None,
        "time_cost_horizon_mean": 30.0,
        "nonfinite_action_seeds": [8],
    }
    assert (
        summary_lines("p", s)[-1] == "1 rollouts ended, failed, on a NaN or infinite action "
        "(seeds 8)"
    )
    assert len(summary_lines("p", {**s, "nonfinite_action_seeds": []})) == 3
