"""What DVC shows of a sweep: `dvc plots show` one plot per level and loss with every run a line
and labelled axes, `dvc metrics show` the compact summary only. Runs DVC's own commands (never
`dvc repro`) in a copy of the repository with hand-made curves and results."""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
from pathlib import Path

import pytest

from hactvq.paths import CURVES_DIR, REPORT_PLOTS, REPORT_SUMMARY, Paths
from hactvq.reporting.summary import summary_metrics, sweep_curves, write_sweep_views

from .conftest import REPO
from .pipeline_utils import copy_repo, dvc

RUNS = {"train_gcact": ["act", "hact_vq"], "train_to": ["hact_vq"]}


def _means(model: str, rate: float, cost: float | None) -> dict:
    return {
        "task": "transfer_cube",
        "dist": "uniform",
        "model": model,
        "success_rate": rate,
        "success_ci95": [rate - 0.05, min(rate + 0.03, 1.0)],
        "time_cost_mean": cost,
        "seed_rates": [rate] * 3,
    }


MEANS = [
    _means("act", 0.93, 178.4),
    _means("hact_vq", 0.98, 144.1),
    _means("hact_vq_argmax", 0.0, None),
]


def write_curves(root: Path) -> None:
    """Each run's train (every 50 steps) and val (every 300) curve files, as training writes."""
    for stage, models in RUNS.items():
        for k, model in enumerate(models, start=1):
            run = Paths("transfer_cube", "uniform", model, train_seed=0, root=root)
            for path, key, every in (
                (run.train_curve(stage), "train_loss", 50),
                (run.val_curve(stage), "val_loss", 300),
            ):
                path.parent.mkdir(parents=True, exist_ok=True)
                rows = [
                    {"step": s, key: 10 * math.exp(-s / (300 * k))}
                    for s in range(every, 1801, every)
                ]
                path.write_text(json.dumps(rows))


@pytest.fixture(scope="module")
def repo(tmp_path_factory) -> Path:
    dst = copy_repo(tmp_path_factory.mktemp("views"))
    write_curves(dst)
    # the detail files a sweep leaves, which metrics show must not list
    for rel in (
        "reports/eval/transfer_cube-uniform-act-s0.json",
        "reports/metrics/train_gcact/transfer_cube-uniform-act-s0.json",
        "reports/runtime/evaluate/transfer_cube-uniform-act-s0.json",
    ):
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        (dst / rel).write_text(json.dumps({"success_rate": 0.9, "wall_s": 3.0}))
    write_sweep_views(MEANS, dst / CURVES_DIR, dst / REPORT_SUMMARY, dst / REPORT_PLOTS, None)
    return dst


def test_summary_is_one_small_record_per_cell() -> None:
    s = summary_metrics(MEANS)
    assert list(s["transfer_cube"]["uniform"]) == ["act", "hact_vq", "hact_vq_argmax"]
    assert s["transfer_cube"]["uniform"]["hact_vq"] == {
        "success": 0.98,
        "success_ci95_low": 0.93,
        "success_ci95_high": 1.0,
        "time_cost": 144.1,
        "seeds": 3,
    }
    assert s["transfer_cube"]["uniform"]["hact_vq_argmax"]["time_cost"] is None
    # with the training-seed-aware interval (two or more seeds), its two columns as well
    aware = summary_metrics([{**MEANS[1], "success_ci95_seeds": (0.9012345, 1.0)}])
    assert aware["transfer_cube"]["uniform"]["hact_vq"] == {
        "success": 0.98,
        "success_ci95_low": 0.93,
        "success_ci95_high": 1.0,
        "success_seeds_ci95_low": 0.9012,
        "success_seeds_ci95_high": 1.0,
        "time_cost": 144.1,
        "seeds": 3,
    }


def test_sweep_curves_keep_only_the_sweeps_runs(tmp_path) -> None:
    write_curves(tmp_path)
    curves = sweep_curves(tmp_path / CURVES_DIR, {"transfer_cube-uniform-hact_vq-s0"})
    assert {r["run"] for r in curves["train_gcact-train_loss"]} == {
        "transfer_cube-uniform-hact_vq-s0"
    }
    assert len(curves["train_gcact-val_loss"]) == 6 and len(curves["train_to-train_loss"]) == 36
    (tmp_path / CURVES_DIR / "train_to" / "val" / "bad.json").write_text("{")
    with pytest.raises(ValueError, match=r"bad\.json"):
        sweep_curves(tmp_path / CURVES_DIR, None)


def test_plots_show_one_labelled_plot_per_metric_with_runs_overlaid(repo) -> None:
    shown = json.loads(dvc(["plots", "show", "--json"], repo).stdout)
    assert not shown.get("errors"), shown["errors"]
    titles = {}
    for plot_id, (plot,) in shown["data"].items():
        spec = plot["content"]
        enc = spec["encoding"]
        assert enc["x"]["title"] == "optimizer step" and "loss" in enc["y"]["title"]
        assert enc["color"]["field"] == "run"
        titles[plot_id] = (spec["title"], {r["run"] for r in spec["data"]["values"]})
    runs = {m: f"transfer_cube-uniform-{m}-s0" for m in ("act", "hact_vq")}
    assert titles == {
        "reports/plots/train_gcact-train_loss.json": (
            "Low level (train_gcact): training loss",
            set(runs.values()),
        ),
        "reports/plots/train_gcact-val_loss.json": (
            "Low level (train_gcact): validation loss",
            set(runs.values()),
        ),
        "reports/plots/train_to-train_loss.json": (
            "High level (train_to): training loss",
            {runs["hact_vq"]},
        ),
        "reports/plots/train_to-val_loss.json": (
            "High level (train_to): validation loss",
            {runs["hact_vq"]},
        ),
    }


def test_metrics_show_lists_the_summary_only(repo) -> None:
    shown = json.loads(dvc(["metrics", "show", "--json"], repo).stdout)
    files = {path for rev in shown.values() for path in rev["data"]}
    assert files == {str(REPORT_SUMMARY)}


def _check_script():
    spec = importlib.util.spec_from_file_location(
        "check_dvc_plots", REPO / "scripts" / "check_dvc_plots.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.skipif(
    not (shutil.which("chromium") and shutil.which("npm")),
    reason="needs Debian's chromium (apt-get install -y chromium) and npm",
)
def test_plots_page_draws_in_headless_chromium(repo, tmp_path) -> None:
    """scripts/check_dvc_plots.py: the page `dvc plots show` writes, drawn by Chromium."""
    check = _check_script()
    assert check.main([str(repo), "--out", str(tmp_path), "--js-dir", str(tmp_path / "vega")]) == 0
    assert (tmp_path / "plots.png").stat().st_size > 10_000


def test_exp_show_puts_the_changed_param_beside_short_metric_names(
    repo, tmp_path, monkeypatch, capsys
) -> None:
    """`dvc exp show --only-changed` cut its table before the one param an experiment changed
    (metric names of 30-55 characters come first); `hactvq exp-show` prints it first."""
    import copy
    import subprocess

    from hactvq.cli import main

    exp = Path(shutil.copytree(repo, tmp_path / "exp", symlinks=True))
    subprocess.run(["git", "add", "-A"], cwd=exp, check=True)
    subprocess.run(["git", "commit", "-qm", "results"], cwd=exp, check=True)
    params = exp / "params.yaml"
    params.write_text(params.read_text().replace("  seed: 1000000", "  seed: 2000000", 1))
    changed = copy.deepcopy(MEANS)
    changed[1]["success_rate"], changed[1]["time_cost_mean"] = 0.7, 150.0
    write_sweep_views(changed, exp / CURVES_DIR, exp / REPORT_SUMMARY, exp / REPORT_PLOTS, None)
    monkeypatch.chdir(exp)
    assert main(["exp-show"]) == 0
    head, _, *rows = capsys.readouterr().out.strip().splitlines()
    assert head == "| experiment | evaluate.seed | hact_vq success | hact_vq time_cost |"
    assert rows[0] == "| workspace | 2000000 | 0.7 | 150.0 |"
    assert rows[1].endswith("| 1000000 | 0.98 | 144.1 |")
