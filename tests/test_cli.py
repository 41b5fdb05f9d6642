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
