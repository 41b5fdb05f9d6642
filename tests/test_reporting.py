"""hactvq.reporting is numbers only: none of its modules brings torch, the simulator or a model
(the rollouts import it, never the other way); the report's task names cover the registry."""

from __future__ import annotations

import ast
import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import hactvq.reporting
from hactvq.task_labels import PAPER_TABLE_I, TASK_LABELS
from hactvq.task_registry import TASK_REGISTRY

from .conftest import REPO

HEAVY = (
    "torch",
    "mujoco",
    "dm_control",
    "gymnasium",
    "hactvq.envs",
    "hactvq.models",
    "hactvq.evaluation",
    "hactvq.training",
)


def test_reporting_imports_no_torch_no_simulator_no_model() -> None:
    modules = sorted(
        f"hactvq.reporting.{m.name}" for m in pkgutil.iter_modules(hactvq.reporting.__path__)
    )
    assert "hactvq.reporting.report" in modules and "hactvq.reporting.metrics" in modules
    code = (
        "import importlib, json, sys\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module(m)\n"
        f"heavy = {HEAVY!r}\n"
        "print(json.dumps(sorted(k for k in sys.modules\n"
        "                        if any(k == h or k.startswith(h + '.') for h in heavy))))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env
    ).stdout
    assert json.loads(out.splitlines()[-1]) == []


def test_no_reporting_module_imports_them_inside_a_function_either() -> None:
    for path in sorted(Path(hactvq.reporting.__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            bad = [n for n in names if any(n == h or n.startswith(h + ".") for h in HEAVY)]
            assert not bad, f"{path.name}:{node.lineno} imports {bad}"


def test_every_registered_task_has_a_report_name() -> None:
    assert list(TASK_LABELS) == list(TASK_REGISTRY)
    assert set(PAPER_TABLE_I) <= set(TASK_REGISTRY)
