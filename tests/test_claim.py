"""The report's reading of the paper's claim task by task (reporting/claim.py) and its cells
beside another study's (reporting/beside.py), on synthetic eval JSON whose answer is known."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from hactvq.reporting.beside import Counterpart, beside_section, short_cell
from hactvq.reporting.claim import against, claim_cells, claim_section, late_drop, verdict
from hactvq.reporting.comparisons import paired_comparisons
from hactvq.reporting.loading import seed_means
from hactvq.reporting.paired import Bootstrap

BOOT = Bootstrap(400, 0, "percentile")
N = 50


def _ev(task: str, dist: str, model: str, seed: int, wins: int, first: int = 1_000_000) -> dict:
    """An eval JSON: the first `wins` of N rollouts succeed (in 200 steps, HACT-Vq's in 190),
    the failures stop at reward stage 1."""
    cost = 190 if model == "hact_vq" else 200
    per = [
        {"seed": first + i, "success": i < wins, "time_cost": cost if i < wins else None}
        | {"steps": cost + 10 if i < wins else 600}
        for i in range(N)
    ]
    return {
        "task": task,
        "dist": dist,
        "model": model,
        "train_seed": seed,
        "episodes": N,
        "successes": wins,
        "success_rate": wins / N,
        "success_ci95": [max(0.0, wins / N - 0.1), min(1.0, wins / N + 0.1)],
        "strict_success_rate": wins / N,
        "strict_success_ci95": [max(0.0, wins / N - 0.1), min(1.0, wins / N + 0.1)],
        "time_cost_mean": float(cost) if wins else None,
        "time_cost_median": float(cost) if wins else None,
        "stage_reached": {"1": 1.0, "2": wins / N},
        "demo_duration_mean": 300.0,
        "demo_duration_fastest10": 200.0,
        "code_usage": None,
        "horizon": 600,
        "per_episode": per,
        "failure_max_reward": {"1": N - wins},
        "code_switch_rate": {"hact_vq": 0.25, "hact_vq_argmax": 0.05}.get(model),
        "pair_prob_mean": {"hact_vq": 0.5, "hact_vq_argmax": 0.75}.get(model),
    }


def _cells(evals: list[dict], curves: Path | None = None):
    means = seed_means(evals, BOOT)
    compared, _ = paired_comparisons(evals, BOOT)
    return claim_cells(means, compared, evals, curves)


def _matrix() -> list[dict]:
    """transfer_cube: ahead of ACT on uniform (3 seeds), level on normal (3 seeds);
    insertion: behind ACT on uniform and normal (3 seeds), ACT failing at const."""
    evals = [_ev("transfer_cube", "const", m, 0, w) for m, w in (("act", 45), ("hact_vq", 50))]
    for s in range(3):
        evals += [_ev("transfer_cube", "uniform", "act", s, 20 + s)]
        evals += [_ev("transfer_cube", "uniform", "hact_vq", s, 42 + s)]
        evals += [_ev("transfer_cube", "normal", m, s, 30 + s) for m in ("act", "hact_vq")]
        evals += [_ev("insertion", d, "act", s, 30) for d in ("uniform", "normal")]
        evals += [_ev("insertion", d, "hact_vq", s, 5) for d in ("uniform", "normal")]
    evals += [_ev("insertion", "const", m, 0, w) for m, w in (("act", 2), ("hact_vq", 3))]
    return evals


def test_each_task_gets_the_verdict_its_cells_give() -> None:
    cells = _cells(_matrix())
    cube = [c for c in cells if c.task == "transfer_cube"]
    assert [c.dist for c in cube] == ["const", "uniform", "normal"]  # Table I's order
    assert [c.ahead for c in cube] == [
        "ahead over rollouts (1 training seed)",  # 50 vs 45 of 50, one seed: not resolved
        "ahead",
        "not resolved",
    ]
    words = verdict(cube)
    assert words.startswith("The claim holds in part: HACT-Vq ahead of ACT, resolved, on Unif.")
    assert "not resolved on Norm." in words
    # paper's HACT-Vq on transfer_cube: 100 / 80 / 90; ours 100 / 86 / 62
    assert "at or above the paper's number on 2 of 3 columns" in words
    insertion = verdict([c for c in cells if c.task == "insertion"])
    assert insertion.startswith("The runs go against the claim: HACT-Vq behind ACT, resolved")
    assert "the TO's choice" not in insertion  # no HACT-Vq (w/o TO) on disk
    # its most probable (h, z) wins 30 of 50 on uniform, three seeds: TO's choice costs, resolved
    codes = [_ev("insertion", "uniform", "hact_vq_argmax", s, 30) for s in range(3)]
    with_codes = [c for c in _cells(_matrix() + codes) if c.task == "insertion"]
    uniform = next(c for c in with_codes if c.dist == "uniform")
    assert uniform.row()[9] == "0.25 / 0.50 (0.05 / 0.75)"  # HACT-Vq's switching beside w/o TO's
    assert next(c for c in with_codes if c.dist == "normal").row()[9] == "0.25 / 0.50"
    assert verdict(with_codes).endswith(
        "; the TO's choice of (h, z) costs success against its most probable pair, resolved, "
        "on Unif."
    )
    # ACT/const has one training seed here: below the paper's 70% on its rollouts, not resolved
    assert (
        "(ACT at constant speed, 4%, is below the paper's 70%, on one training seed's" in insertion
    )


def test_a_task_with_one_mixed_column_says_which_is_missing() -> None:
    evals = []
    for s in range(2):
        evals += [
            _ev("cube_drop", "uniform", "act", s, 10),
            _ev("cube_drop", "uniform", "hact_vq", s, 40),
        ]
    words = verdict(_cells(evals))
    assert words.startswith("The claim holds: HACT-Vq ahead of ACT, resolved, on Unif.")
    assert "(Norm. not run yet)" in words
    assert verdict([]).startswith("The claim cannot be read yet")


def test_a_rate_against_the_papers_number() -> None:
    r = {"success_rate": 0.6, "success_ci95": [0.46, 0.72]}
    assert against(r, 60) == "at or above" and against(r, None) == "-"
    assert against(r, 70) == "below (within our interval)"
    # one training seed: Wilson's interval holds the rollout noise only, so not "resolved"
    assert against(r, 80) == "below over rollouts (1 training seed)"
    # with two or more seeds the training-seed-aware interval decides
    seeds = {**r, "success_ci95_seeds": [0.3, 0.85]}
    assert against(seeds, 80) == "below (within our interval)"
    assert against(seeds, 90) == "below, resolved"


def test_the_learning_curve_says_how_much_the_loss_still_fell(tmp_path: Path) -> None:
    val = tmp_path / "train_gcact" / "val"
    val.mkdir(parents=True)
    points = [{"step": s, "val_loss": 1.0 if s <= 300 else 0.5} for s in (100, 200, 300, 400)]
    (val / "transfer_cube-uniform-hact_vq-s0.json").write_text(json.dumps(points))
    # at 75% of 400 steps (step 300) the loss was 1.0, at the end 0.5: it fell by half
    assert late_drop(tmp_path, "transfer_cube-uniform-hact_vq-s0") == pytest.approx(0.5)
    assert late_drop(tmp_path, "absent") is None and late_drop(None, "x") is None
    flat = [{"step": s, "train_loss": 2.0 if s <= 300 else 1.5} for s in (100, 200, 300, 400)]
    (val.parent / "old-run.json").write_text(json.dumps(flat))  # the older layout: train loss
    assert late_drop(tmp_path, "old-run") == pytest.approx(0.25)
    evals = [_ev("transfer_cube", "uniform", m, 0, 30) for m in ("act", "hact_vq")]
    to = tmp_path / "train_to" / "val"
    to.mkdir(parents=True)
    points = [{"step": s, "val_loss": 4.0 if s <= 300 else 3.0} for s in (100, 200, 300, 400)]
    (to / "transfer_cube-uniform-hact_vq-s0.json").write_text(json.dumps(points))
    assert late_drop(tmp_path, "transfer_cube-uniform-hact_vq-s0", "train_to") == 0.25
    (cell,) = _cells(evals, tmp_path)
    assert cell.late_drop == pytest.approx(0.5) and cell.to_late_drop == pytest.approx(0.25)
    assert cell.vs_codes is None  # no HACT-Vq (w/o TO) on disk: its column says "-"
    md = "\n".join(claim_section([cell]))
    row = next(ln for ln in md.splitlines() if ln.startswith("| Unif."))
    assert row.endswith("| 0/20/0/0 | - | 0.25 / 0.50 | 50% | 25% |")  # failures, codes, curves
    # the same models with the TO's most probable pair won 45 of 50, HACT-Vq 30: -30 points
    (cell,) = _cells([*evals, _ev("transfer_cube", "uniform", "hact_vq_argmax", 0, 45)], tmp_path)
    md = "\n".join(claim_section([cell]))
    row = next(ln for ln in md.splitlines() if ln.startswith("| Unif."))
    assert "| 0/20/0/0 | -30 ⟨" in row and "⟩: behind over rollouts (1 training seed) |" in row
    assert "| 60% ×1 | 80% | below over rollouts (1 training seed) | 60% |" in row


def test_cells_beside_another_studys_and_the_papers() -> None:
    ours = [_ev("transfer_cube", "uniform", "act", s, 20 + 5 * s) for s in range(2)]
    ours += [_ev("transfer_cube", "uniform", "hact_vq", 0, 40)]
    theirs = [_ev("transfer_cube", "uniform", "act", 0, 45, first=100_000)]
    other = Counterpart("table", Path("unused"), "object poses in place of camera images", "x.md")
    md = "\n".join(
        beside_section(seed_means(ours, BOOT), ours, seed_means(theirs, BOOT), theirs, other)
    )
    assert "Rollout seeds: 1000000-1000049 here, 100000-100049 in `table`." in md
    assert "| model | Unif. here | table | paper |" in md
    act = next(ln for ln in md.splitlines() if ln.startswith("| ACT |"))
    assert act.startswith("| ACT | 45% ⟨") and act.endswith(
        "×2 | 90% [79, 96] ×1 | 20% |"
    )  # Wilson of 45/50
    assert "| HACT-Vq | 80% [67, 89] ×1 | not run | 80% |" in md
    assert short_cell(None) == "not run"


def test_a_study_with_a_counterpart_reports_beside_it(tmp_path: Path) -> None:
    """`hactvq study report image_table` shows the committed `table` study beside its cells
    and reads the claim; without the other study the section is left out."""
    import yaml

    from hactvq.study import Study, counterpart, rereport

    repo = Path(__file__).resolve().parents[1]
    study = Study("image_table", tmp_path)
    assert counterpart(study) is None  # no studies/table/ committed here
    res = study.results
    (res / "reports" / "eval").mkdir(parents=True)
    shutil.copy(repo / "params.yaml", res / "params.yaml")
    with pytest.raises(ValueError, match="reports/eval: no committed eval JSON"):
        rereport(study)  # a params.yaml alone (a sweep's folder) is no study to report
    assert not (res / "reports" / "README.md").exists()
    raw = yaml.safe_load((res / "params.yaml").read_text())
    task, dist = raw["experiment"]["tasks"][0], raw["experiment"]["dists"][0]
    for m in ("act", "hact_vq"):
        ev = _ev(task, dist, m, 0, 30)
        (res / "reports" / "eval" / f"{task}-{dist}-{m}-s0.json").write_text(json.dumps(ev))
    other = Study("table", tmp_path).results / "reports" / "eval"
    other.mkdir(parents=True)
    ev = _ev(task, dist, "act", 0, 45)
    (other / f"{task}-{dist}-act-s0.json").write_text(json.dumps(ev))
    assert counterpart(study).link == "../../table/reports/README.md"
    md = rereport(study).read_text()
    assert "## Beside the `table` study and the paper" in md
    assert "](../../table/reports/README.md)" in md
    assert md.index("## Table I") < md.index("## Beside") < md.index("## The paper's claim")
