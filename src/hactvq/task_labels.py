"""What the report calls each task, and what the paper's Table I reports for it.

Beside `task_registry.py` (the tasks' names, code and static facts), in a module of its own:
the registry is a dependency of every DVC stage, this module only of the report's, so that a
label or a paper number changed reruns the report and nothing upstream of it. Plain Python, no
MuJoCo. tests/test_reporting.py checks that it names every registered task.
"""

from __future__ import annotations

TASK_LABELS: dict[str, str] = {
    "transfer_cube": "Cube Transfer",
    "insertion": "Bimanual Insertion",
    "cube_stack": "Cube Stack",
    "cube_drop": "Cube Drop",
}
"""Each registered task's display name (the report's headings and figure panels)."""

PAPER_DISTS = ("const", "uniform", "normal")
"""Table I's columns (Const., Unif., Norm.); the paper has no Bimodal dataset."""

PAPER_TABLE_I: dict[str, dict[str, tuple[int, int, int]]] = {
    "transfer_cube": {
        "act": (70, 20, 60),
        "act_vq": (30, 20, 70),
        "hact": (40, 30, 30),
        "hact_vq_argmax": (100, 30, 70),
        "hact_vq": (100, 80, 90),
    },
    "insertion": {
        "act": (70, 40, 60),
        "act_vq": (50, 0, 30),
        "hact": (0, 0, 0),
        "hact_vq_argmax": (50, 40, 30),
        "hact_vq": (80, 80, 80),
    },
    "cube_stack": {
        "act": (100, 60, 80),
        "act_vq": (90, 80, 80),
        "hact": (90, 90, 70),
        "hact_vq_argmax": (90, 70, 20),
        "hact_vq": (90, 100, 100),
    },
    "cube_drop": {
        "act": (90, 60, 20),
        "act_vq": (80, 60, 20),
        "hact": (80, 20, 20),
        "hact_vq_argmax": (30, 10, 20),
        "hact_vq": (90, 70, 50),
    },
}
"""The paper's Table I: success rates in % per task and variant, in `PAPER_DISTS`' order."""


PAPER_ROW_OF = {"hact_vq_paper": "hact_vq"}
"""Variants whose paper number is another variant's row: the paper's HACT-Vq ran the paper's
own selection rule, which is what `hact_vq_paper` runs."""


def paper_success(task: str, dist: str, variant: str) -> int | None:
    """The paper's Table I success rate in %, or None where the paper has no such cell."""
    row = PAPER_TABLE_I.get(task, {}).get(PAPER_ROW_OF.get(variant, variant))
    if row is None or dist not in PAPER_DISTS:
        return None
    return row[PAPER_DISTS.index(dist)]
