"""`mlflow ui` shows the runs as docs/results.md says: checked in headless Chromium (slow)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pytest

from hactvq import tracking

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("chromium") is None, reason="needs Debian's chromium"),
]


# The metric names a study's runs log (as in `.studies/image`'s database): the charts page
# lays out the train/ and val/ sections before the evaluation metrics, and so many charts
# that success_rate is out of view (and not drawn) unless searched for.
TRAINING = [
    f"{split}/{k}"
    for split in ("train", "val")
    for k in (
        "loss",
        "l1",
        "kl",
        "ce_h",
        "ce_z",
        "ce_time",
        "grad_norm",
        "subgoal/perplexity",
        "subgoal/usage_frac",
        "subgoal/dead_frac",
        "subgoal/vq_loss",
        "style/perplexity",
        "style/usage_frac",
        "style/dead_frac",
        "style/vq_loss",
    )
]
EVALUATION = [
    "attempts",
    "code_switch_rate",
    "duration_fastest10",
    "duration_max",
    "duration_mean",
    "duration_min",
    "episodes",
    "latency_ms_max",
    "latency_ms_mean",
    "pair_prob_mean",
    "rollout_wall_s",
    "strict_success_ci95_high",
    "strict_success_ci95_low",
    "strict_success_rate",
    "strict_successes",
    "style_codes_used",
    "style_perplexity",
    "subgoal_codes_used",
    "subgoal_perplexity",
    "success_ci95_high",
    "success_ci95_low",
    "success_step_fastest10",
    "success_step_mean",
    "successes",
    "time_cost_defined",
    "time_cost_horizon_mean",
    "time_cost_mean",
    "time_cost_median",
    "time_cost_std",
]


def _log_study(root: Path, monkeypatch) -> None:
    """A study's runs as the stages log them: trainings, evaluations, the report's figure."""
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{root / 'mlflow.db'}")
    monkeypatch.setenv("DVC_ROOT", str(root / ".studies" / "table"))
    monkeypatch.setenv("HACTVQ_STUDY", "table")
    monkeypatch.delenv("HACTVQ_TRACKING", raising=False)
    cell = {"hactvq.task": "transfer_cube", "hactvq.dist": "uniform", "hactvq.train_seed": "0"}
    for model, rate in (("act", 0.9), ("hact_vq", 0.96)):
        monkeypatch.setenv("DVC_STAGE", f"train_gcact@transfer_cube-uniform-{model}-0")
        with tracking.stage_run(
            "train_gcact", "hactvq", {"lr": 1e-4}, True, {**cell, "hactvq.model": model}
        ) as t:
            t.log_metrics({name: 0.1 for name in TRAINING})
        monkeypatch.setenv("DVC_STAGE", f"evaluate@transfer_cube-uniform-{model}-0")
        with tracking.stage_run(
            "evaluate", "hactvq", {}, True, {**cell, "hactvq.model": model, "hactvq.variant": model}
        ) as t:
            t.log_metrics({**{name: 1.0 for name in EVALUATION}, "success_rate": rate})
    figures = root / "report_figures"
    figures.mkdir()
    fig, ax = plt.subplots()
    ax.bar(["act", "hact_vq"], [0.9, 0.96])
    fig.savefig(figures / "success-rate.png")
    monkeypatch.setenv("DVC_STAGE", "report")
    with tracking.stage_run("report", "hactvq", {}, True) as t:
        t.log_artifact(figures / "success-rate.png", artifact_path="figures")


def test_the_runs_page_shows_each_run_by_what_differs(tmp_path, monkeypatch) -> None:
    import check_mlflow_ui

    _log_study(tmp_path, monkeypatch)
    out = tmp_path / "shots"
    status = check_mlflow_ui.main(
        ["--db", str(tmp_path / "mlflow.db"), "--study", "table", "--out", str(out)]
    )
    assert status == 0
    assert {p.name for p in out.glob("*.png")} == {"runs.png", "charts.png", "report.png"}
