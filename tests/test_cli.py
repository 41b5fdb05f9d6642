"""The `hactvq` command's tools, as a user calls them."""

from __future__ import annotations

import json
import subprocess
import sys

from .conftest import REPO


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hactvq.cli", *args], cwd=REPO,
                          capture_output=True, text=True)


def test_experts_json_table() -> None:
    res = _cli("experts", "--tasks", "transfer_cube", "--speeds", "0.75,2.0", "--episodes", "1",
               "--json")
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)
    assert [(r["task"], r["speed"]) for r in rows] == [("transfer_cube", 0.75),
                                                        ("transfer_cube", 2.0)]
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
    cell = ["--task", "transfer_cube", "--dist", "uniform", "--model", "hact_vq",
            "--train-seed", "0"]  # fmt: skip
    res = _cli("eval", *cell, "train_gcact.steps=5")
    assert res.returncode == 2 and "only evaluate.* settings" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    res = _cli("eval", *cell, "--variant", "act")
    assert res.returncode == 2 and "not an evaluation of model 'hact_vq'" in res.stderr
    out = tmp_path / "e.json"
    res = _cli("eval", "--task", "transfer_cube", "--dist", "uniform", "--model", "act",
               "--train-seed", "0", "--params", str(tmp_path / "none.yaml"), "-o", str(out))
    assert res.returncode == 2 and "none.yaml: no such params file" in res.stderr
    assert not out.exists()  # nothing written
