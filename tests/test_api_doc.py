"""docs/API.md's example runs as written, on a tiny policy saved the way the training stages
save theirs, and `hactvq eval --policy` prints the pipeline's figures of the same rollouts."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hactvq.cli import main
from hactvq.config import dump_params
from tests.conftest import REPO
from tests.model_utils import save_trained
from tests.test_models import make, tiny_params

RUN = "models/transfer_cube-uniform-hact_vq-s0"  # the directory the example loads
HORIZON = 30  # evaluate.max_steps of the test's params: a tiny policy fails, in 30 steps


def example_code(doc: Path = REPO / "docs" / "API.md") -> str:
    """The first fenced python block of the page."""
    found = re.search(r"```python\n(.*?)```", doc.read_text(), re.S)
    assert found, f"{doc} has no python example"
    return found[1]


@pytest.fixture
def repo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working directory like the repository's after `make repro`, with tiny models."""
    save_trained(tmp_path / RUN, make("hact_vq"), make("to"))
    raw = tiny_params({"evaluate.max_steps": HORIZON, "evaluate.vector_env": "sync"}).model_dump(
        mode="json"
    )
    dump_params(raw, tmp_path / "params.yaml")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_api_example_runs_as_written(repo: Path, capsys: pytest.CaptureFixture) -> None:
    from hactvq.evaluation.video import read_video

    code = example_code()
    assert len([line for line in code.splitlines() if line.strip()]) <= 10  # ten lines
    exec(compile(code, "docs/API.md", "exec"), {})
    out = capsys.readouterr().out
    assert "hact_vq state 10" in out  # variant, observations, TO's samples from params.yaml
    # What an untrained policy does in 30 steps is not the page's promise (it failed on this
    # machine and succeeded once in CI's fresh venv): the printed line and the video are.
    line = re.search(r"success (True|False), time cost (None|\d+) steps, video episode.mp4", out)
    assert line, out
    assert (line[1] == "True") == (line[2] != "None")  # a time cost exactly when it succeeded
    frames = read_video(repo / "episode.mp4")  # the first observation and one per step
    assert frames.shape[-1] == 3
    if line[2] == "None":  # a failure runs to the horizon
        assert frames.shape[0] == HORIZON + 1
    else:  # a success may run on past its time cost (evaluate.post_success_steps)
        assert int(line[2]) + 1 <= frames.shape[0] <= HORIZON + 1
    assert sorted(p.name for p in repo.iterdir()) == ["episode.mp4", "models", "params.yaml"]


def test_eval_policy_prints_the_pipelines_figures(repo: Path, capsys) -> None:
    """Seeded rollouts of a policy directory: the summary the pipeline writes (metrics.py
    summarize), a kept video, and the episode hactvq.rollout gives for the same seed."""
    import hactvq

    rc = main(
        [
            "eval",
            "--policy",
            RUN,
            "--task",
            "transfer_cube",
            "--episodes",
            "2",
            "--seed",
            "7",
            "--video",
            "out/first.mp4",
            "-o",
            "eval.json",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    assert (
        f"{RUN} on transfer_cube: 2 rollouts from seed 7 (unnamed seeds), horizon {HORIZON} "
        "steps" in out
    )  # seeds 7-8: neither the tuning nor the report seeds
    assert "success 0% [0%, 66%] (0/2) (95% Wilson); strict success 0% [0%, 66%] (0/2)" in out
    assert f"time cost none (no success); {HORIZON:.1f} steps with failures at the" in out
    record = json.loads((repo / "eval.json").read_text())
    assert record["seeds"] == [7, 8] and record["success_ci95"][1] == pytest.approx(0.658, 1e-3)
    assert record["seed_range"] == "unnamed"
    assert record["video"] == "out/first.mp4" and (repo / "out" / "first.mp4").stat().st_size
    assert record["time_cost_mean"] is None and record["demo_duration_mean"] is None
    policy = hactvq.load_policy(RUN)
    one = hactvq.rollout(policy, "transfer_cube", seed=8)
    assert one.to_dict() == record["per_episode"][1]  # one rollout path for both


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--policy", "nowhere"], "nowhere: no such policy directory"),
        (["--policy", RUN, "--task", "stack_cups"], "unknown task 'stack_cups'"),
        (
            ["--policy", RUN, "--task", "insertion"],
            "observes 7 object coordinates, task 'insertion' has 14",
        ),
        (["--policy", RUN, "--episodes", "0"], "evaluate.episodes"),
        (["--policy", RUN, "train_to.steps=3"], "only evaluate.* settings"),
    ],
)
def test_eval_policy_bad_input_is_one_line_exit_2(repo: Path, capsys, args, needle) -> None:
    argv = ["eval", "--task", "transfer_cube", "--episodes", "1", *args, "-o", "e.json"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not (repo / "e.json").exists()


# ---------------------------------------------------------------------------- outputs of eval


@pytest.mark.parametrize("flag", ["-o", "--video"])
def test_an_unwritable_output_stops_eval_before_the_rollouts(
    repo: Path, capsys, monkeypatch, flag: str
) -> None:
    import hactvq.experiment.evaluate as ev

    (repo / "afile").write_text("a file, not a folder")
    monkeypatch.setattr(ev, "evaluate_pretrained", lambda *a, **k: pytest.fail("rolled out"))
    out = "afile/e.json" if flag == "-o" else "afile/x.mp4"
    argv = ["eval", "--policy", RUN, "--task", "transfer_cube", "--episodes", "1", flag, out]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and out in err[0] and "Not a directory" in err[0], err


def test_eval_prints_its_figures_before_a_write_that_fails(repo: Path, capsys, monkeypatch):
    import hactvq.cli as cli

    def disk_full(path, obj) -> None:
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(cli, "write_json", disk_full)
    argv = ["eval", "--policy", RUN, "--task", "transfer_cube", "--episodes", "1", "-o", "e.json"]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert "success 0% [0%" in captured.out  # the rollouts' results are not lost
    assert captured.err.strip() == "error: e.json: No space left on device"


def test_a_policy_directory_runs_without_params_yaml(repo: Path, capsys) -> None:
    """Its policy.json (what download_model brings from MLflow) holds the inference settings
    and the scene: `hactvq eval --policy` and hactvq.rollout need no checkout."""
    import hactvq
    from hactvq.config import load_params
    from hactvq.experiment.evaluate import sim_scene
    from hactvq.io import write_json
    from hactvq.models.pretrained import policy_record

    p = load_params("params.yaml")
    argv = ["eval", "--policy", RUN, "--task", "transfer_cube", "--episodes", "1"]
    (repo / "params.yaml").unlink()
    assert main(argv) == 2 and "no policy.json" in capsys.readouterr().err
    ev = p.evaluate.model_copy(update={"max_steps": 12})
    write_json(repo / RUN / "policy.json", policy_record("hact_vq", ev, sim_scene(p)))
    assert main([*argv, "evaluate.n_samples=3"]) == 0
    assert "1 rollouts from seed 100000 (tuning seeds), horizon 12 steps" in capsys.readouterr().out
    policy = hactvq.load_policy(RUN)
    assert policy.config.evaluate.max_steps == 12 and policy.config.scene == sim_scene(p)
    assert hactvq.rollout(policy, "transfer_cube", seed=3).steps == 12
    assert main([*argv, "sim.settle_steps=3"]) == 2  # a scene setting needs a params file
