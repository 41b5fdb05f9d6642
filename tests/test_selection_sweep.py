"""The selection study's runner and table (hactvq/selection_sweep.py) on synthetic eval JSON
whose answer is known; the rules themselves are tested in test_models.py."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hactvq import selection_sweep as sweep
from hactvq.config import load_params

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def root(tmp_path: Path) -> Path:
    """A repository root with this repository's presets and the sweep's params file."""
    shutil.copytree(REPO / "conf", tmp_path / "conf")
    sweep._eval_params(sweep.Sweep(tmp_path))
    return tmp_path


def test_jobs_are_the_missing_evaluations_dataset_by_dataset(root: Path) -> None:
    todo = sweep.jobs(sweep.Sweep(root), ["act", "paper"], ["bimodal10", "uniform"])
    assert [j.name for j in todo[:3]] == [
        "act-bimodal10-s0",
        "paper-bimodal10-s0",
        "act-bimodal10-s1",
    ]
    assert len(todo) == 2 * 2 * 3  # settings x dists x the preset's three training seeds
    (root / "studies/selection/tuning").mkdir(parents=True)
    (root / "studies/selection/tuning/paper-bimodal10-s0.json").write_text("{}")
    assert "paper-bimodal10-s0" not in [
        j.name for j in sweep.jobs(sweep.Sweep(root), ["paper"], None)
    ]
    with pytest.raises(ValueError, match=r"--settings \['best'\]"):
        sweep.jobs(sweep.Sweep(root), ["best"], None)
    with pytest.raises(ValueError, match=r"--dists \['const'\]"):
        sweep.jobs(sweep.Sweep(root), ["act"], ["const"])


def test_a_job_is_a_hactvq_eval_of_its_variant_and_rule(root: Path) -> None:
    params, out = root / "p.yaml", root / "o.json"
    cmd = sweep._command(sweep.Job("rel25", "bimodal", 2), "transfer_cube", params, out)
    assert cmd[1:4] == ["-m", "hactvq.cli", "eval"] and "--seed" not in cmd  # the tuning seeds
    assert (
        cmd[cmd.index("--variant") + 1] == "hact_vq" and cmd[cmd.index("--train-seed") + 1] == "2"
    )
    assert cmd[-2:] == ["evaluate.selection=relative", "evaluate.relative_floor=0.25"]
    argmax = sweep._command(sweep.Job("argmax", "bimodal", 0), "transfer_cube", params, out)
    assert argmax[argmax.index("--variant") + 1] == "hact_vq_argmax"
    report = sweep._command(sweep.Job("paper", "bimodal", 0), "transfer_cube", params, out, 10**6)
    assert report[report.index("--seed") + 1] == "1000000"  # the report seeds, when asked
    act = sweep._command(sweep.Job("act", "bimodal", 0), "transfer_cube", params, out)
    assert act[act.index("--model") + 1] == "act" and act[-1] == str(out)
    for s in sweep.SETTINGS.values():  # every override is a valid evaluate setting
        load_params(root / "studies/selection/params.yaml", list(s.overrides))


def _eval(train_seed: int, costs: dict[int, int | None], seed_range: str = "tuning") -> dict:
    """An eval JSON of rollout seeds -> time cost (None: a failure that stopped at stage 2)."""
    ok = [c for c in costs.values() if c is not None]
    return {
        "train_seed": train_seed,
        "seed_range": seed_range,
        "horizon": 600,
        "success_rate": len(ok) / len(costs),
        "strict_success_rate": len(ok) / len(costs),
        "time_cost_mean": sum(ok) / len(ok) if ok else None,
        "demo_duration_fastest10": 150.0,
        "pair_prob_mean": 0.5,
        "failure_max_reward": {"2": len(costs) - len(ok)},
        "per_episode": [
            {"seed": s, "success": c is not None, "strict_success": c is not None, "time_cost": c}
            for s, c in costs.items()
        ],
    }


def test_table_compares_each_rule_with_act_and_argmax_on_matched_rollouts(root: Path) -> None:
    """argmax solves every rollout in 160 steps, ACT in 170; `paper` solves the even seeds
    in 130 and fails the odd ones: on the rollouts both solve it is 30 steps faster than argmax
    and 40 than ACT, and 50 points less successful than argmax."""
    seeds = range(100_000, 100_020)
    tuning = root / "studies/selection/tuning"
    tuning.mkdir(parents=True)
    for k in (0, 1):
        for name, cost in (("act", 170), ("argmax", 160)):
            ev = _eval(k, {s: cost for s in seeds})
            (tuning / f"{name}-bimodal10-s{k}.json").write_text(json.dumps(ev))
        paper = _eval(k, {s: 130 if s % 2 == 0 else None for s in seeds})
        (tuning / f"paper-bimodal10-s{k}.json").write_text(json.dumps(paper))
        floor = _eval(k, {s: 150 for s in seeds})  # argmax's success, faster: every goal
        (tuning / f"floor20-bimodal10-s{k}.json").write_text(json.dumps(floor))
    text = sweep.sweep_table(root).read_text()
    rows = {
        line.split(" | ")[1]: line.split(" | ")
        for line in text.splitlines()
        if "| bimodal10 |" in line
    }
    assert list(rows) == ["act", "argmax", "paper", "floor20"]  # SETTINGS' order
    paper = rows["paper"]
    assert paper[2:5] == ["50.0% (50/50)", "50.0%", "0.87"]  # 130 / 150
    assert paper[5] == "-40.0 ⟨-40.0, -40.0⟩ (20)"  # both seeds' 10 rollouts both solve
    assert paper[6] == "-30.0 ⟨-30.0, -30.0⟩ (20)"
    assert paper[7].startswith("-50 ⟨") and paper[9] == "0/0/20/0"
    # goals: success below argmax's / 0.87x the fastest demos / faster than ACT, resolved
    assert paper[10] == "✗ ✓ ✓ |" and rows["argmax"][10] == "✓ ✗ ✓ |"  # 160 / 150 = 1.07
    assert "| paper | 50.0% | 0 / 1 / 1 / 0 of 1 | 0.87 |" in text  # the summary over dists
    assert rows["floor20"][10] == "✓ ✓ ✓ |"
    assert "**Chosen on these seeds: `floor20`**" in text  # all three goals beat paper's two
    assert sweep.chosen(root) == "floor20"
    image = sweep.Sweep(root, "image")  # another study's models are chosen on their own:
    sweep._eval_params(image)  # there `paper` solves every rollout, the fastest
    (image.out / "tuning").mkdir()
    for f in tuning.glob("*.json"):
        ev = json.loads(f.read_text())
        if f.name.startswith("paper"):
            ev = _eval(ev["train_seed"], {s: 130 for s in seeds})
        (image.out / "tuning" / f.name.replace("bimodal10", "uniform")).write_text(json.dumps(ev))
    assert sweep.chosen(root, "image") == "paper" and sweep.chosen(root) == "floor20"
    text = sweep.sweep_table(root).read_text()  # floor20 meets every goal on both inputs
    assert "`selection`'s models (state) `floor20`, `image`'s models (image) `paper`" in text
    assert "over all 2 datasets at once: **`floor20`**" in text
    assert rows["argmax"][5] == "-10.0 ⟨-10.0, -10.0⟩ (40)" and rows["argmax"][6] == "-"
    assert rows["act"][5] == "-"


def test_table_refuses_evaluations_on_the_report_seeds(root: Path) -> None:
    tuning = root / "studies/selection/tuning"
    tuning.mkdir(parents=True)
    ev = _eval(0, {1_000_000: 150}, seed_range="report")
    (tuning / "paper-bimodal10-s0.json").write_text(json.dumps(ev))
    with pytest.raises(ValueError, match="report seeds, not the tuning seeds"):
        sweep.load(tuning)
    (tuning / "paper-bimodal10-s0.json").rename(tuning.parent / "report.json")
    (tuning.parent / "report").mkdir()
    (tuning.parent / "report.json").rename(tuning.parent / "report/paper-bimodal10-s0.json")
    assert list(sweep.load(tuning.parent / "report")) == [("paper", "bimodal10")]
    image = sweep.Sweep(root, "image")  # another study's models: a section of their own
    sweep._eval_params(image)
    (image.out / "report").mkdir()
    shutil.copy(tuning.parent / "report/paper-bimodal10-s0.json", image.out / "report")
    text = sweep.sweep_table(root).read_text()
    assert "## Tuning seeds (100000..)\n" in text and "## Report seeds (1000000..)\n" in text
    assert "## Report seeds (1000000..), the `image` study's models (conf/image.yaml)" in text


def test_sweep_json_keeps_each_datasets_models_commit(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = sweep.Sweep(root)
    monkeypatch.setattr(sweep, "git", lambda *a: "aaa\n")
    sweep._record(s, ["bimodal", "uniform"])
    monkeypatch.setattr(sweep, "git", lambda *a: "bbb\n")  # a later commit trains normal
    sweep._record(s, ["normal"])
    record = json.loads((s.out / "sweep.json").read_text())
    assert record["models_commit"] == {"bimodal": "aaa", "uniform": "aaa", "normal": "bbb"}


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--settings", "x"], "--settings ['x']"),
        (["--seeds", "report"], "--seeds report: name the chosen rule"),
    ],
)
def test_cli_bad_run_is_one_line_exit_2(args: list[str], needle: str) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "hactvq.cli", "selection", "run", "--no-train", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert needle in res.stderr
