"""The budget screen (hactvq/budget_screen.py) on synthetic eval JSON whose answer is known:
which budget each task gets, which (task, budget) `run` trains, and the page it writes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from hactvq import budget_screen as bs
from hactvq.cli import main
from hactvq.config import load_params
from hactvq.reporting import budget

REPO = Path(__file__).resolve().parents[1]


def _land(folder: Path, task: str, steps: int, successes: int) -> None:
    """What `run` leaves for (task, steps): ACT/const's eval JSON on the tuning seeds and the
    training record, `successes` of 50 rollouts (failures stopped at reward stage 1)."""
    from hactvq.reporting.metrics import wilson_interval

    folder.mkdir(parents=True, exist_ok=True)
    per = [{"success": i < successes, "max_reward": 4 if i < successes else 1} for i in range(50)]
    ev = {
        "task": task,
        "successes": successes,
        "success_rate": successes / 50,
        "success_ci95": list(wilson_interval(successes, 50)),
        "strict_success_rate": successes / 50,
        "seeds": list(range(100_000, 100_050)),
        "per_episode": per,
    }
    (folder / f"{task}-{steps}.json").write_text(json.dumps(ev))
    train = {"task": task, "steps": steps, "wall_s": steps / 7.0, "steps_per_s": 7.0}
    train |= {"commit": "c" * 40, "machine": "a 2-core test machine"}
    (folder / f"{task}-{steps}-train.json").write_text(json.dumps(train))


@pytest.fixture
def root(tmp_path: Path) -> Path:
    shutil.copytree(REPO / "conf", tmp_path / "conf")
    return tmp_path


def test_a_task_gets_the_least_budget_that_reaches_the_papers_act(root: Path) -> None:
    out = bs.Screen(root).out
    # the paper's ACT at const: transfer_cube 70%, insertion 70%, cube_stack 100%
    _land(out, "transfer_cube", 3600, 30)  # 60% [46, 72]: reaches 70, learns
    _land(out, "transfer_cube", 7200, 45)
    _land(out, "insertion", 3600, 10)  # 20% [11, 33]: does not reach 70
    _land(out, "insertion", 7200, 28)  # 56% [42, 69]: below, but the best
    _land(out, "cube_stack", 3600, 20)  # never reaches 100: the best, the smaller on a tie
    _land(out, "cube_stack", 7200, 20)
    assert budget.chosen(out) == {"transfer_cube": 3600, "insertion": 7200, "cube_stack": 3600}
    learns = {(pt.task, pt.steps): pt.learns for pt in budget.points(out)}
    assert learns[("transfer_cube", 3600)] and not learns[("insertion", 7200)]


def test_the_page_gives_the_task_steps_and_every_screened_point(root: Path, capsys) -> None:
    out = bs.Screen(root).out
    _land(out, "transfer_cube", 3600, 30)
    _land(out, "insertion", 3600, 10)
    _land(out, "insertion", 7200, 28)
    page = bs.screen_table(root).read_text()
    assert "task_steps: {insertion: 7200, transfer_cube: 3600}" in page
    assert "100000-100049" in page  # the tuning seeds, named
    rows = [line for line in page.splitlines() if line.startswith("| insertion")]
    assert len(rows) == 2 and "**(chosen)**" in rows[1] and "56 [42, 69]" in rows[1]
    assert "1: 22" in rows[1]  # the 22 failures stopped at reward stage 1
    # 24 trainings of a task (4 dists x 4 models + 2 x 2 x 2 more seeds) x 7200 / 7 per s
    assert rows[1].rstrip(" |").endswith(f"{24 * 7200 / 7 / 3600:.1f}")


def test_run_trains_what_is_missing_and_skips_budgets_above_a_learned_one(
    root: Path, monkeypatch
) -> None:
    (root / ".studies" / "image_table_budget").mkdir(parents=True)
    monkeypatch.setattr(bs, "prepare", lambda study: _compose(study))
    out = bs.Screen(root).out
    _land(out, "transfer_cube", 3600, 30)  # already screened, and learned
    trained: list[tuple[str, int]] = []

    def fake(screen: bs.Screen, task: str, steps: int) -> int:
        trained.append((task, steps))
        _land(screen.out, task, steps, 5)  # never learns
        return 0

    monkeypatch.setattr(bs, "_train_and_eval", fake)
    assert bs.run_screen([7200, 3600], ["transfer_cube", "insertion"], root) == 0
    assert trained == [("insertion", 3600), ("insertion", 7200)]
    with pytest.raises(ValueError, match=r"--tasks \['fold'\]"):
        bs.run_screen([3600], ["fold"], root)


def _compose(study) -> str:
    from hactvq.config import compose_profile, dump_params

    dump_params(compose_profile(study.name, study.root / "conf"), study.workspace / "params.yaml")
    return "0" * 40


def test_the_screens_params_are_the_studys_at_one_budget(root: Path) -> None:
    screen = bs.Screen(root)
    (root / ".studies" / "image_table_budget").mkdir(parents=True)
    _compose(screen.study)
    p = load_params(bs._params(screen, 7200))
    assert p.train_gcact.for_task("insertion").steps == 7200 and p.train_gcact.task_steps == {}
    assert p.experiment.models == ["act"] and p.experiment.dists == ["const"]
    assert p.sim.obs_type == "image" and len(p.experiment.tasks) == 4


def test_chosen_without_a_screen_is_one_line_exit_2(root: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(root)
    monkeypatch.setattr("hactvq.study.repo_root", lambda start=None: root)
    assert main(["budget", "chosen"]) == 2
    assert "no budget of image_table screened yet" in capsys.readouterr().err
    _land(bs.Screen(root).out, "insertion", 3600, 10)
    assert main(["budget", "chosen"]) == 0
    assert capsys.readouterr().out.strip() == "{insertion: 3600}"


def test_the_screens_rollouts_run_the_worktrees_code(root: Path, monkeypatch) -> None:
    """The eval subprocess imports the worktree's package (the commit its training record
    names), not the editable install's checkout; a failed rollout leaves no file behind."""
    screen = bs.Screen(root)
    ws = screen.study.workspace
    (ws / "reports" / "runtime" / "train_gcact").mkdir(parents=True)
    _compose(screen.study)
    monkeypatch.setattr(bs, "reproduce", lambda study, targets: 0)
    seen: list[dict[str, str]] = []

    class Done:
        returncode = 3

    def run(cmd, cwd, env):
        seen.append(env)
        return Done()

    monkeypatch.setattr(bs.subprocess, "run", run)
    assert bs._train_and_eval(screen, "insertion", 3600) == 3
    env = seen[0]
    assert env["PYTHONPATH"].split(":")[0] == str(ws / "src") and env["OMP_NUM_THREADS"] == "1"
    assert not screen.out.exists() or not any(screen.out.iterdir())


def test_the_study_report_names_each_tasks_budget_and_whether_act_reaches_the_paper(
    root: Path,
) -> None:
    from hactvq.config import compose_profile
    from hactvq.study import Study, budget_section

    out = bs.Screen(root).out
    _land(out, "transfer_cube", 3600, 30)  # 60% [46, 72]: reaches the paper's 70
    _land(out, "insertion", 3600, 10)  # 20% [11, 33]: does not
    steps = {"transfer_cube": 3600, "insertion": 3600, "cube_stack": 7200}
    md = "\n".join(budget.report_section(out, "../../image_table_budget/README.md", steps))
    assert "| transfer_cube | 3600 | 60% [46, 72] | 70% | yes |" in md
    assert "| insertion | 3600 | 20% [11, 33] | 70% | **no** |" in md
    assert "| cube_stack | 7200 | not screened | - | - |" in md
    assert "[budget screen](../../image_table_budget/README.md)" in md
    assert budget.report_section(root / "nowhere", "x", steps) == []
    # the study's own params decide each task's steps (here: every task at image.yaml's)
    raw = compose_profile("image_table", root / "conf")
    section = "\n".join(budget_section(Study("image_table", root), raw))
    assert section.count("| 3600 |") == 4 and "| cube_drop | 3600 | not screened |" in section
    assert budget_section(Study("table", root), raw) == ()  # no screen: no section
