"""`hactvq exp-show`: DVC experiments side by side, readable in a terminal.

`dvc exp show --only-changed` puts every metric of `reports/summary.json` first, each named
`<task>.<dist>.<variant>.<key>` (30-55 characters), and the params after them, so the table is
cut before the one param an experiment changed. This prints the same rows (DVC's own
`dvc exp show --csv --only-changed`, any of its options passed on) as a markdown table: the
changed params first, then each cell's success rate and time cost, named by what differs
between the columns (the task and dist left out when there is one of each)."""

from __future__ import annotations

import csv
import io
import subprocess
import sys
from collections.abc import Sequence

# summary_metrics' keys (reporting/summary.py) shown here; the interval and the seed count
# stay in `dvc exp show`.
SHOWN = ("success", "time_cost")
SUMMARY_KEYS = {"success", "success_ci95_low", "success_ci95_high", "time_cost", "seeds"}


def exp_table(csv_text: str) -> str:
    """The markdown table of `dvc exp show --csv` output (see the module docstring)."""
    rows = list(csv.DictReader(io.StringIO(csv_text)))
    if not rows:
        raise ValueError("dvc exp show printed no experiments")
    columns = list(rows[0])
    metrics = [c for c in columns if _is_summary_metric(c)]
    params = [
        c
        for c in columns
        if c not in metrics and c not in ("rev", "Experiment", "Created", "State")
    ]
    shown = [c for c in metrics if c.split(".")[-1] in SHOWN]
    names = dict(zip(shown, _short_names(shown), strict=True))
    head = ["experiment", *params, *names.values()]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [
            r.get("Experiment") or r.get("rev") or "",
            *(r[c] for c in params),
            *(r[c] for c in shown),
        ]
        lines.append("| " + " | ".join(v or "-" for v in cells) + " |")
    return "\n".join(lines)


def _is_summary_metric(column: str) -> bool:
    parts = column.split(".")
    return len(parts) == 4 and parts[-1] in SUMMARY_KEYS


def _short_names(columns: Sequence[str]) -> list[str]:
    """`transfer_cube.uniform.act.success` -> `act success` when every column shares the task
    and dist: the dotted parts that all columns have in common are left out."""
    split = [c.split(".") for c in columns]
    keep = [i for i in range(4) if len({p[i] for p in split}) > 1 or i >= 2]
    return [" ".join(p[i] for i in keep) for p in split]


def main_exp_show(dvc_args: Sequence[str]) -> int:
    """Run `dvc exp show --csv --only-changed [dvc_args]` here and print its table."""
    # DVC of this interpreter: the venv's, on PATH or not
    cmd = [sys.executable, "-m", "dvc", "exp", "show", "--csv", "--only-changed", *dvc_args]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise ValueError(f"dvc exp show failed: {' '.join(res.stderr.split())[:300]}")
    print(exp_table(res.stdout))
    return 0
