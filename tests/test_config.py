"""params.yaml validation: every bad input names its key, in one line."""

from __future__ import annotations

import copy
import math
import re
import subprocess
import sys
from typing import get_args

import pytest
import yaml
from pydantic import BaseModel

from hactvq import config
from hactvq.config import (
    BimodalSpeed,
    ConfigError,
    ConstSpeed,
    NormalSpeed,
    ObsSpec,
    Params,
    Section,
    SpeedMode,
    UniformSpeed,
    compose_profile,
    dumps_params,
    load_params,
    validate,
)

from .conftest import REPO


def _error(raw: dict) -> str:
    with pytest.raises(ConfigError) as e:
        validate(raw)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_committed_params_are_valid() -> None:
    p = load_params(REPO / "params.yaml")
    assert p.experiment.tasks


def test_params_yaml_is_the_composed_default_profile(params_raw: dict) -> None:
    assert compose_profile("default", REPO / "conf") == params_raw


@pytest.mark.parametrize("profile", ["smoke", "default", "paper", "image", "image_smoke"])
def test_every_profile_validates(profile: str) -> None:
    validate(compose_profile(profile, REPO / "conf"))


def test_unknown_key_is_named(params_raw: dict) -> None:
    params_raw["generate_demos"]["n_episode"] = 3
    assert "generate_demos.n_episode: unknown key" in _error(params_raw)


def test_unknown_section_is_named(params_raw: dict) -> None:
    params_raw["trian"] = {}
    assert "trian: unknown key" in _error(params_raw)


def test_wrong_type_is_named(params_raw: dict) -> None:
    params_raw["generate_demos"]["n_episodes"]["transfer_cube"] = "many"
    msg = _error(params_raw)
    assert "generate_demos.n_episodes" in msg and "'many'" in msg


def test_missing_key_is_named(params_raw: dict) -> None:
    del params_raw["label_time"]["bin_size"]
    assert "label_time.bin_size: missing key" in _error(params_raw)


@pytest.mark.parametrize(
    ("section", "key"), [("sim", "settle_steps"), ("evaluate", "success_hold")]
)
def test_settle_and_hold_have_no_default(params_raw: dict, section: str, key: str) -> None:
    del params_raw[section][key]
    assert f"{section}.{key}: missing key" in _error(params_raw)


def test_missing_section_is_named(params_raw: dict) -> None:
    del params_raw["sim"]
    assert "sim: missing key" in _error(params_raw)


@pytest.mark.parametrize(
    ("dist", "needle"),
    [
        ({"kind": "uniform", "low": 2.0, "high": 1.0}, "speed_dists.bad: low=2.0 must not exceed"),
        ({"kind": "const", "speed": 0.0}, "speed_dists.bad.speed"),
        ({"kind": "uniform", "low": -1.0, "high": 1.0}, "speed_dists.bad.low"),
        (
            {"kind": "normal", "mean": 1.0, "std": 0.0, "low": 0.5, "high": 2.0},
            "speed_dists.bad.std",
        ),
        ({"kind": "gamma", "speed": 1.0}, "speed_dists.bad"),
    ],
)
def test_bad_speed_distribution_is_named(params_raw: dict, dist: dict, needle: str) -> None:
    params_raw["speed_dists"]["bad"] = dist
    assert needle in _error(params_raw)


def test_bimodal_weights_must_sum_to_one(params_raw: dict) -> None:
    params_raw["speed_dists"]["bimodal"]["weights"] = [0.5, 0.6]
    assert "speed_dists.bimodal: weights (fast, slow) must sum to 1" in _error(params_raw)


def test_experiment_dists_must_exist(params_raw: dict) -> None:
    params_raw["experiment"]["dists"] = ["uniform", "lognormal"]
    assert "experiment.dists names ['lognormal']" in _error(params_raw)


def test_model_lists_follow_the_registry(params_raw: dict) -> None:
    exp = params_raw["experiment"]
    exp["models"] = ["act", "hact_vq"]
    exp["high_models"] = []
    assert "experiment.high_models must list the hierarchical models" in _error(params_raw)
    exp["high_models"], exp["argmax_models"] = ["hact_vq"], ["act"]
    assert "experiment.argmax_models ['act'] have no argmax variant" in _error(params_raw)
    exp["argmax_models"] = []
    exp["paper_rule_models"] = ["act"]  # the paper's rule picks among the TO's samples
    assert "experiment.paper_rule_models ['act'] have no TO-Transformer high level" in _error(
        params_raw
    )
    exp["paper_rule_models"] = ["hact"]
    assert "experiment.paper_rule_models ['hact'] are not in experiment.models" in _error(
        params_raw
    )
    exp["models"], exp["high_models"] = ["act", "hact", "hact_vq"], ["hact", "hact_vq"]
    assert "paper_rule_models ['hact'] have no TO-Transformer" in _error(params_raw)
    exp["models"] = ["act", "diffusion"]
    assert "experiment.models.1" in _error(params_raw)


def test_unknown_task_is_named(params_raw: dict) -> None:
    params_raw["experiment"]["tasks"] = ["transfer_cube", "fold_laundry"]
    msg = _error(params_raw)
    assert "experiment.tasks.1" in msg and "fold_laundry" in msg


def test_a_tasks_budget_overrides_the_steps_for_that_task_only(params_raw: dict) -> None:
    params_raw["train_gcact"].update(steps=1800, task_steps={"insertion": 5400})
    low = validate(params_raw).train_gcact
    assert low.for_task("insertion").steps == 5400
    assert low.for_task("transfer_cube").steps == 1800
    shared = low.model_dump(exclude={"task_steps", "steps"})
    assert low.for_task("insertion").model_dump(exclude={"steps"}) == shared


@pytest.mark.parametrize(
    ("task_steps", "needle"),
    [
        ({"fold_laundry": 10}, "train_gcact.task_steps.fold_laundry"),
        ({"insertion": 0}, "insertion"),
    ],
    ids=["unknown-task", "zero-steps"],
)
def test_bad_task_budget_is_named(params_raw: dict, task_steps: dict, needle: str) -> None:
    params_raw["train_gcact"]["task_steps"] = task_steps
    msg = _error(params_raw)
    assert "train_gcact.task_steps" in msg and needle in msg


def test_zero_episodes_is_named(params_raw: dict) -> None:
    params_raw["generate_demos"]["n_episodes"]["transfer_cube"] = 0
    assert "generate_demos.n_episodes" in _error(params_raw)


def _set(raw: dict, dotted: str, value: object) -> None:
    *parents, leaf = dotted.split(".")
    for key in parents:
        raw = raw[key]
    raw[leaf] = value


SHORTEST = "the shortest transfer_cube episode at speed 2.0 of speed_dists.uniform (220 steps)"
BAD_PARAMS = [  # (settings, the key the message must start with, a fragment of the reason)
    pytest.param(
        {"generate_demos.n_episodes.transfer_cube": True},
        "generate_demos.n_episodes.transfer_cube",
        "valid integer (got True)",
        id="bool-as-int",
    ),
    pytest.param(
        {"generate_demos.n_episodes.transfer_cube": "4"},
        "generate_demos.n_episodes.transfer_cube",
        "valid integer (got '4')",
        id="str-as-int",
    ),
    pytest.param(
        {"train_gcact.batch_size": 1e9},
        "train_gcact.batch_size",
        "valid integer (got 1000000000.0)",
        id="float-as-int",
    ),
    pytest.param(
        {"train_gcact.batch_size": 10**9},
        "train_gcact.batch_size",
        "less than or equal to 65536",
        id="batch-size-bound",
    ),
    pytest.param({"train_gcact.lr": math.inf}, "train_gcact.lr", "finite number", id="lr-inf"),
    pytest.param({"train_gcact.lr": math.nan}, "train_gcact.lr", "finite number", id="lr-nan"),
    pytest.param({"train_gcact.lr": True}, "train_gcact.lr", "valid number", id="bool-as-float"),
    pytest.param(
        {"policy.subgoal_offset": 100000},
        "policy.subgoal_offset",
        f"must be shorter than {SHORTEST}",
        id="subgoal-offset-past-episode",
    ),
    pytest.param(
        {"policy.chunk_size": 600},
        "policy.chunk_size",
        f"is longer than {SHORTEST}",
        id="chunk-longer-than-episode",
    ),
    pytest.param(
        {"sim.obs_type": "state", "sim.cameras": ["top", "nocam"]},
        "sim.cameras",
        "['nocam'], not cameras of the transfer_cube scene",
        id="camera-state-mode",
    ),
    pytest.param(
        {"sim.obs_type": "image", "sim.cameras": ["nocam"]},
        "sim.cameras",
        "['nocam'], not cameras of the transfer_cube scene",
        id="camera-image-mode",
    ),
    pytest.param(
        {"evaluate.video_camera": "nocam"},
        "evaluate.video_camera",
        "'nocam' is not a camera of the transfer_cube scene",
        id="video-camera",
    ),
    *(
        pytest.param({key: -1}, key, "greater than or equal to 0 (got -1)", id=key)
        for key in ("generate_demos.seed", "evaluate.seed")
    ),
    pytest.param(
        {"experiment.train_seeds": [0, -1]},
        "experiment.train_seeds.1",
        "greater than or equal to 0 (got -1)",
        id="train-seed",
    ),
    pytest.param(
        {"experiment.train_seeds": [1, 1]},
        "experiment",
        "experiment.train_seeds has duplicates",
        id="train-seed-twice",
    ),
    pytest.param(
        {"sim.settle_steps": -1},
        "sim.settle_steps",
        "greater than or equal to 0 (got -1)",
        id="settle-negative",
    ),
    pytest.param(
        {"sim.settle_steps": 2.5}, "sim.settle_steps", "valid integer (got 2.5)", id="settle-float"
    ),
    pytest.param(
        {"sim.settle_steps": 10**6},
        "sim.settle_steps",
        "less than or equal to 100000",
        id="settle-bound",
    ),
    pytest.param(
        {"evaluate.success_hold": 0},
        "evaluate.success_hold",
        "greater than or equal to 1 (got 0)",
        id="hold-zero",
    ),
    pytest.param(
        {"evaluate.success_hold": True},
        "evaluate.success_hold",
        "valid integer (got True)",
        id="hold-bool",
    ),
    pytest.param(
        {"sim.render.mesh_detail": 0},
        "sim.render.mesh_detail",
        "greater than 0 (got 0)",
        id="mesh-detail-zero",
    ),
    pytest.param(
        {"sim.render.mesh_detail": 1.5},
        "sim.render.mesh_detail",
        "less than or equal to 1 (got 1.5)",
        id="mesh-detail-above-one",
    ),
    *(
        pytest.param(
            {f"{section}.precision": "fp16"},
            f"{section}.precision",
            "'fp32', 'bf16' or 'auto'",
            id=f"{section}-precision-fp16",
        )
        for section in ("train_gcact", "train_to")
    ),
    # the named seed ranges: demonstrations [0, 450), tuning and report seeds 50 wide
    pytest.param(
        {"evaluate.tuning_seed": 1_000_049},
        "evaluate.tuning_seed",
        "=1000049: the tuning seeds [1000049, 1000099) overlap the report seeds "
        "[1000000, 1000050) (evaluate.seed)",
        id="tuning-on-report-seeds",
    ),
    pytest.param(
        {"evaluate.tuning_seed": 449},
        "evaluate.tuning_seed",
        "overlap the demonstration seeds [0, 450)",
        id="tuning-on-demo-seeds",
    ),
    pytest.param(
        {"evaluate.seed": 400},
        "evaluate.seed",
        "=400: the report seeds [400, 450) overlap the demonstration seeds [0, 450)",
        id="report-on-demo-seeds",
    ),
]


@pytest.mark.parametrize(("settings", "key", "reason"), BAD_PARAMS)
def test_bad_param_is_one_line_naming_the_key(
    params_raw: dict, settings: dict, key: str, reason: str
) -> None:
    for dotted, value in settings.items():
        _set(params_raw, dotted, value)
    msg = _error(params_raw)
    assert msg.startswith(f"params.yaml: {key}") and reason in msg, msg


def test_chunk_and_subgoal_may_reach_the_shortest_episode(params_raw: dict) -> None:
    _set(params_raw, "policy.chunk_size", 220)
    _set(params_raw, "policy.subgoal_offset", 219)
    _set(params_raw, "train_gcact.lr", 1)  # a float setting takes an int
    validate(params_raw)


def test_config_imports_no_simulation() -> None:
    """Every stage imports config; its task and model checks must not pull in MuJoCo,
    gymnasium or torch (the model registry names classes, it does not import them)."""
    heavy = "{'mujoco', 'dm_control', 'gymnasium', 'hactvq.envs', 'torch'}"
    code = f"import sys, hactvq.config; print(sorted({heavy} & set(sys.modules)))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]"


def test_overrides_use_hydra_grammar() -> None:
    p = load_params(
        REPO / "params.yaml", ["generate_demos.n_episodes.transfer_cube=3", "sim.cameras=[top]"]
    )
    assert p.generate_demos.n_episodes["transfer_cube"] == 3


def test_override_of_unknown_key_is_named() -> None:
    with pytest.raises(ConfigError, match=r"generate_demos\.n_epis"):
        load_params(REPO / "params.yaml", ["generate_demos.n_epis=3"])


def test_params_dump_has_no_exponents_or_interpolations() -> None:
    text = dumps_params({"a": {"lr": 1e-5, "wd": 0.0001, "tasks": ["x", "y"]}})
    assert "e-" not in text and "0.00001" in text and "[x, y]" in text
    assert "#" not in text  # keys the models do not know get no comment
    assert yaml.safe_load(text) == {"a": {"lr": 1e-5, "wd": 0.0001, "tasks": ["x", "y"]}}
    assert "${" not in (REPO / "params.yaml").read_text()


def _models_in(annotation: object) -> list[type[BaseModel]]:
    """The models an annotation names: itself, or inside dict[...], unions and Annotated."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in get_args(annotation) for m in _models_in(arg)]


def _sections() -> list[type[BaseModel]]:
    """Params and every model reachable from its fields, speed distributions included."""
    seen: list[type[BaseModel]] = []
    todo: list[type[BaseModel]] = [Params]
    while todo:
        model = todo.pop()
        if model not in seen:
            seen.append(model)
            todo.extend(m for f in model.model_fields.values() for m in _models_in(f.annotation))
    return seen


def _subclasses(cls: type) -> set[type]:
    """Every subclass of `cls`, theirs included (LowTrainConfig is a TrainConfig)."""
    return {s for c in cls.__subclasses__() for s in {c, *_subclasses(c)}}


def test_every_setting_has_a_one_line_description() -> None:
    sections = _sections()
    # every section is reached (ObsSpec is derived from a dataset, not a params section)
    assert set(sections) == _subclasses(Section) - {ObsSpec}
    sections.append(ObsSpec)
    assert {ConstSpeed, UniformSpeed, NormalSpeed, BimodalSpeed, SpeedMode} <= set(sections)
    for model in sections:
        for name, field in model.model_fields.items():
            text = field.description or ""
            assert text.strip() and "\n" not in text, f"{model.__name__}.{name}: {text!r}"
            assert field.is_required(), f"{model.__name__}.{name} has a default"


def _key_line(lines: list[str], dotted: str) -> int:
    """Index of the line of the key `dotted` (a.b.c) in block-style YAML."""
    path: list[str] = []
    for i, line in enumerate(lines):
        m = re.match(r"( *)([A-Za-z_]\w*):", line)
        if m:
            path = [*path[: len(m.group(1)) // 2], m.group(2)]
            if ".".join(path) == dotted:
                return i
    raise AssertionError(f"{dotted} not found")


@pytest.mark.parametrize(
    ("dotted", "model", "name"),
    [
        ("policy", Params, "policy"),
        ("policy.chunk_size", config.PolicyConfig, "chunk_size"),
        ("sim.render.shadows", config.RenderConfig, "shadows"),
        ("train_gcact.lr", config.TrainConfig, "lr"),
        ("train_to.lr", config.TrainConfig, "lr"),
        ("models.hact_vq.subgoal_weight", config.HactVqConfig, "subgoal_weight"),
        ("speed_dists.uniform.low", UniformSpeed, "low"),
        ("speed_dists.normal.kind", NormalSpeed, "kind"),
        ("speed_dists.bimodal.weights", BimodalSpeed, "weights"),
        ("speed_dists.bimodal.fast.mean", SpeedMode, "mean"),
    ],
)
def test_dumped_params_describe_each_key(
    params_raw: dict, dotted: str, model: type[BaseModel], name: str
) -> None:
    lines = dumps_params(params_raw).splitlines()
    i = _key_line(lines, dotted)
    indent = " " * (2 * dotted.count("."))
    assert lines[i - 1] == f"{indent}# {model.model_fields[name].description}"


def test_dumped_comments_leave_the_values_as_they_were(params_raw: dict) -> None:
    text = dumps_params(params_raw)
    plain = yaml.dump(params_raw, Dumper=config._ParamsDumper, sort_keys=False, width=100)
    assert yaml.safe_load(text) == yaml.safe_load(plain) == params_raw
    values = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert values == plain.splitlines()  # the same lines, comments and blank lines aside
    assert text.count("\n\n") == len(params_raw) - 1  # a blank line between sections
    assert "speed_dists:\n  const:\n    # const: " in text  # an entry named by the user: no comment


@pytest.mark.parametrize("profile", ["smoke", "default", "paper", "image", "image_smoke"])
def test_dumped_lines_fit_the_width(profile: str) -> None:
    text = dumps_params(compose_profile(profile, REPO / "conf"))
    assert max(len(line) for line in text.splitlines()) <= config.DUMP_WIDTH


def test_long_descriptions_wrap_and_unknown_kinds_dump_plainly(params_raw: dict) -> None:
    words = "a long description " * 12
    assert all(len(line) <= 100 for line in config._comment(words, 8))
    assert len(config._comment(words, 8)) > 1
    params_raw["speed_dists"]["bad"] = {"kind": "gamma", "shape": 2.0}
    text = dumps_params(params_raw)
    assert "  bad:\n    kind: gamma\n    shape: 2.0\n" in text
    assert yaml.safe_load(text) == params_raw


def test_params_yaml_comments_are_the_current_descriptions() -> None:
    res = _cli("config", "compose", "default")
    assert res.returncode == 0, res.stderr
    assert (REPO / "params.yaml").read_text() == res.stdout, (
        "params.yaml is stale: run `hactvq config compose default -o params.yaml`"
    )


def _cli(*args: str, cwd=REPO) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hactvq.cli", *args], cwd=cwd, capture_output=True, text=True
    )


def test_cli_config_check_ok_and_error(tmp_path, params_raw: dict) -> None:
    ok = _cli("config", "check", str(REPO / "params.yaml"))
    assert ok.returncode == 0 and ok.stdout.strip() == "ok"
    bad = copy.deepcopy(params_raw)
    bad["label_time"]["n_bins"] = -1
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    res = _cli("config", "check", str(path))
    assert res.returncode == 2
    assert "label_time.n_bins" in res.stderr and len(res.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("line", "bad", "key"),
    [
        (
            "    transfer_cube: 100",
            "    transfer_cube: true",
            "generate_demos.n_episodes.transfer_cube",
        ),
        ("  batch_size: 32", "  batch_size: 1e9", "train_gcact.batch_size"),
        ("  lr: 0.001", "  lr: .inf", "train_gcact.lr"),
        ("  seed: 1000000", "  seed: -5", "evaluate.seed"),
    ],
    ids=["bool-as-int", "float-as-int", "inf", "negative-seed"],
)
def test_cli_config_check_rejects_a_bad_value(tmp_path, line: str, bad: str, key: str) -> None:
    text = (REPO / "params.yaml").read_text()
    assert line in text
    path = tmp_path / "bad.yaml"
    path.write_text(text.replace(line, bad, 1))  # the first one: train_gcact before train_to
    res = _cli("config", "check", str(path))
    assert res.returncode == 2 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}: {key}: "), res.stderr


def test_cli_compose_writes_a_valid_file(tmp_path) -> None:
    out = tmp_path / "smoke.yaml"
    res = _cli("config", "compose", "smoke", "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert (
        load_params(out).generate_demos.n_episodes["transfer_cube"]
        < load_params(REPO / "params.yaml").generate_demos.n_episodes["transfer_cube"]
    )
    assert _cli("config", "compose", "huge").returncode == 2


def _more_seeds(raw: dict, **block: list) -> dict:
    raw["experiment"]["more_seeds"] = {
        "train_seeds": [],
        "dists": [],
        "models": [],
        "high_models": [],
        "argmax_models": [],
        "paper_rule_models": [],
        **block,
    }
    return raw


def test_more_seeds_add_seeds_to_their_cells_only(params_raw: dict) -> None:
    raw = _more_seeds(
        params_raw,
        train_seeds=[7, 8],
        dists=["normal"],
        models=["hact_vq"],
        high_models=["hact_vq"],
        argmax_models=["hact_vq"],
    )
    exp = validate(raw).experiment
    base = raw["experiment"]["train_seeds"]
    assert exp.seeds_of("normal", "hact_vq") == [*base, 7, 8]
    assert exp.seeds_of("normal", "act") == base
    assert exp.seeds_of("uniform", "hact_vq") == base


@pytest.mark.parametrize(
    ("block", "fragment"),
    [
        ({"train_seeds": [0]}, "experiment.more_seeds.train_seeds [0] are already in"),
        ({"dists": ["bimodal"]}, "experiment.more_seeds.dists ['bimodal'] are not in"),
        ({"models": ["hact_vq"], "high_models": []}, "experiment.more_seeds.high_models must"),
        ({"train_seeds": [5, 5]}, "experiment.more_seeds.train_seeds has duplicates"),
        (  # the default profile evaluates no paper-rule variant: its more seeds neither
            {"models": ["hact_vq"], "high_models": ["hact_vq"], "paper_rule_models": ["hact_vq"]},
            "experiment.more_seeds.paper_rule_models ['hact_vq'] are not in "
            "experiment.paper_rule_models",
        ),
        (
            {"models": ["act"], "paper_rule_models": ["act"]},
            "experiment.more_seeds.paper_rule_models ['act'] have no TO-Transformer",
        ),
    ],
    ids=[
        "seed-twice",
        "dist-outside",
        "high-models",
        "duplicate-seed",
        "paper-outside",
        "paper-act",
    ],
)
def test_bad_more_seeds_are_named(params_raw: dict, block: dict, fragment: str) -> None:
    assert fragment in _error(_more_seeds(params_raw, **block))


def test_every_task_of_the_sweep_needs_a_demo_count(params_raw: dict) -> None:
    params_raw["experiment"]["tasks"] = ["transfer_cube", "insertion"]
    del params_raw["generate_demos"]["n_episodes"]["insertion"]
    assert "generate_demos.n_episodes has no count for the tasks ['insertion']" in _error(
        params_raw
    )


def test_study_matrix_lists_every_evaluation_once() -> None:
    from hactvq.study import expected_evals

    p = validate(compose_profile("table", REPO / "conf"))
    evals = expected_evals(p)
    assert len(evals) == len(set(evals))
    # 4 tasks x 4 dists x 5 variants, and 2 more seeds for ACT, HACT-Vq and its argmax variant
    # on uniform and normal
    assert len(evals) == 4 * 4 * 5 + 4 * 2 * 3 * 2
    assert "cube_drop-normal-hact_vq_argmax-s2" in evals
    assert "cube_drop-const-hact_vq-s1" not in evals and "insertion-uniform-hact-s1" not in evals


def _dvc_evaluations(p: dict) -> set[str]:
    """The eval JSON that dvc.yaml's `evaluate*` stages write for the params `p`: each stage's
    matrix expanded as DVC does (its `${...}` lists read from `p`) into its first output."""
    import itertools
    import re

    import yaml

    from hactvq.carryover import declared_outs

    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    out = set()
    for name, stage in stages.items():
        if not name.startswith("evaluate"):
            continue
        axes = {}
        for key, ref in stage["matrix"].items():
            value = p
            for part in re.fullmatch(r"\$\{(.+)\}", ref).group(1).split("."):
                value = value[part]
            axes[key] = value
        path = declared_outs(stage)[0]  # the eval JSON
        for combo in itertools.product(*axes.values()):
            item = dict(zip(axes, combo, strict=True))
            out.add(re.sub(r"\$\{item\.(\w+)\}", lambda m, i=item: str(i[m.group(1)]), path))
    return {
        o.removeprefix("reports/eval/").removesuffix(".json")
        for o in out
        if o.startswith("reports/eval/")
    }


@pytest.mark.parametrize(
    ("more_argmax", "paper", "more_paper"),
    [(["hact_vq"], [], []), ([], [], []), ([], ["hact_vq"], ["hact_vq"]), ([], ["hact_vq"], [])],
    ids=["argmax", "no-argmax", "paper-rule", "paper-rule-not-more"],
)
def test_the_study_expects_exactly_what_dvc_yaml_evaluates(
    params_raw: dict, more_argmax, paper, more_paper
) -> None:
    # the more seeds' own argmax (paper-rule) list decides their argmax (paper-rule)
    # evaluations, as dvc.yaml's evaluate_argmax_more_seeds (evaluate_paper_rule_more_seeds)
    # does (a study counting its outer list would wait forever)
    from hactvq.study import dataset_evals, expected_evals

    params_raw["experiment"].update(
        dists=["uniform", "normal"],
        models=["act", "hact_vq"],
        high_models=["hact_vq"],
        argmax_models=["hact_vq"],
        paper_rule_models=paper,
    )
    raw = _more_seeds(
        params_raw,
        train_seeds=[7],
        dists=["normal"],
        models=["hact_vq"],
        high_models=["hact_vq"],
        argmax_models=more_argmax,
        paper_rule_models=more_paper,
    )
    p = validate(raw)
    evals = expected_evals(p)
    assert len(evals) == len(set(evals))
    assert set(evals) == _dvc_evaluations(p.model_dump())
    assert ("transfer_cube-normal-hact_vq_argmax-s7" in evals) == bool(more_argmax)
    assert ("transfer_cube-uniform-hact_vq_paper-s0" in evals) == bool(paper)
    assert ("transfer_cube-normal-hact_vq_paper-s7" in evals) == bool(more_paper)
    paper_cells = {e for e in dataset_evals(p, "transfer_cube-uniform") if "_paper-" in e}
    seeds = p.experiment.train_seeds if paper else []
    assert paper_cells == {f"transfer_cube-uniform-hact_vq_paper-s{s}" for s in seeds}


def test_a_stage_takes_the_more_seeds_of_its_cell_only(params_raw: dict) -> None:
    from hactvq.stage import StageContext, _check_keys

    p = validate(
        _more_seeds(
            params_raw,
            train_seeds=[7],
            dists=["normal"],
            models=["act"],
            high_models=[],
            argmax_models=[],
        )
    )
    cell = {"task": "transfer_cube", "dist": "normal", "model": "act"}
    _check_keys(StageContext("train_gcact", p, {**cell, "train_seed": 7}))
    with pytest.raises(ValueError, match=r"--train_seed 7 is not a training seed of uniform/act"):
        _check_keys(StageContext("train_gcact", p, {**cell, "dist": "uniform", "train_seed": 7}))
    with pytest.raises(ValueError, match=r"--train_seed 9 is not in experiment.train_seeds"):
        _check_keys(StageContext("train_gcact", p, {**cell, "train_seed": 9}))


def test_the_paper_preset_keeps_the_papers_rules() -> None:
    """conf/paper.yaml: TO's least expected time with no probability floor (Sec. IV-B), a
    plain VQ-VAE (eq. 2-5: both terms weighted 1, no dead-code revival), image observations
    with the TO's own image encoder (Sec. V-A); no departure from reporting/protocol.py's
    rules. The default profile departs from each of them."""
    from hactvq.reporting.protocol import departures

    raw = compose_profile("paper", REPO / "conf")
    p = validate(raw)
    assert p.evaluate.selection == "floor" and p.evaluate.min_pair_prob == 0
    for vq in (p.models.act_vq.vq, p.models.hact_vq.vq):
        assert vq.commitment_weight == 1.0
        assert vq.revive_dead_codes is False and vq.revive_until is None
    assert p.sim.obs_type == "image" and p.high.image_encoder == "own"
    assert departures(raw) == []
    # its rule is the paper's: a paper-rule variant would roll out what hact_vq does
    assert p.experiment.paper_rule_models == [] == p.experiment.more_seeds.paper_rule_models
    default = {d.key for d in departures(compose_profile("default", REPO / "conf"))}
    assert default == {
        "sim.obs_type",
        "evaluate.selection",  # risk; the floor it leaves unused is no departure
        "models.hact_vq.vq.commitment_weight",
        "models.hact_vq.vq.revive_dead_codes",
    }  # act_vq is not in its sweep
    # another selection rule departs by its kind; the floor it leaves unused is no departure
    relative = _with(compose_profile("default", REPO / "conf"), "evaluate.selection", "relative")
    found = {d.key: d.value for d in departures(relative)}
    assert found.get("evaluate.selection") == "relative" and "evaluate.min_pair_prob" not in found


def test_the_paper_rule_variant_is_no_departure_of_its_own_rows() -> None:
    """The protocol's departures table: a sweep with HACT-Vq (paper's rule) names it beside
    the selection rule's departures (which hold for every other row), and beside no other."""
    from hactvq.reporting.protocol import protocol_lines

    raw = compose_profile("default", REPO / "conf")
    seeds = list(range(1_000_000, 1_000_010))
    before = "\n".join(protocol_lines(raw, seeds))
    assert "not for HACT-Vq" not in before and "except where a row" not in before
    raw["experiment"]["paper_rule_models"] = ["hact_vq"]
    rows = [ln for ln in protocol_lines(raw, seeds) if ln.startswith("| `")]
    exempt = [ln for ln in rows if "not for HACT-Vq (paper's rule)" in ln]
    assert [ln.split("`")[1] for ln in exempt] == ["evaluate.selection"]
    assert len(rows) == 4  # the default's four departures, still listed
    assert "every number below, except where a row names a variant" in "\n".join(
        protocol_lines(raw, seeds)
    )
    floor = _with(raw, "evaluate.selection", "floor")  # the 0.2 floor departs by its value
    exempt = [ln for ln in protocol_lines(floor, seeds) if "not for HACT-Vq" in ln]
    assert [ln.split("`")[1] for ln in exempt] == ["evaluate.min_pair_prob"]


def test_committed_studies_predating_paper_rule_models_read_as_none(tmp_path) -> None:
    """A committed study's params.yaml, written before experiment.paper_rule_models, is read
    as it was run (report.ReportSpec.from_params: `hactvq study report`): no paper-rule
    evaluation; a params file itself must name the key."""
    from hactvq.reporting.report import ReportSpec

    studies = sorted((REPO / "studies").glob("*/params.yaml"))
    asks = {
        p: bool(yaml.safe_load(p.read_text())["experiment"].get("paper_rule_models"))
        for p in studies
    }
    older = [p for p in studies if "paper_rule_models" not in p.read_text()]
    assert older and any(asks.values())  # image_table asks for the paper's rule
    for path in studies:
        raw = yaml.safe_load(path.read_text())
        cells = ReportSpec.from_params(tmp_path, raw).cells
        assert cells and any("_paper-" in c for c in cells) == asks[path], path
    raw = compose_profile("default", REPO / "conf")
    del raw["experiment"]["paper_rule_models"]
    assert "experiment.paper_rule_models" in _error(raw)


def _with(raw: dict, dotted: str, value) -> dict:
    node = raw
    *parents, leaf = dotted.split(".")
    for part in parents:
        node = node[part]
    node[leaf] = value
    return raw


@pytest.mark.parametrize(
    ("dotted", "value", "needle"),
    [
        ("train_gcact.lr", 1e6, "train_gcact.lr: Input should be less than or equal to 1"),
        ("train_to.backbone_lr", 5.0, "train_to.backbone_lr"),
        ("label_time.n_bins", 1, "label_time.n_bins: Input should be greater than or equal to 2"),
        (
            "generate_demos.n_episodes.transfer_cube",
            1,
            "train_gcact.val_fraction=0.1 leaves no training episode of the 1",
        ),
        (
            "evaluate.max_steps",
            450,
            "evaluate.max_steps=450 is shorter than the slowest "
            "demonstration (520 steps: transfer_cube at speed 0.8",
        ),
        (
            "train_gcact.backbone_weights",
            "resnet18.pth",
            "train_gcact.backbone_weights: sim.obs_type=state has no image backbone",
        ),
        (
            "train_gcact.batch_size",
            60000,
            "train_gcact.batch_size=60000 exceeds the training "
            "frames of transfer_cube (90 episodes of at most 520",
        ),
        ("experiment.device", "cuda", "experiment.device: cuda, but torch"),
    ],
    ids=[
        "lr",
        "backbone-lr",
        "one-bin",
        "val-split",
        "horizon",
        "weights-without-images",
        "batch-over-dataset",
        "cuda-without-gpu",
    ],
)
def test_config_check_catches_what_would_fail_after_work(
    tmp_path, params_raw: dict, monkeypatch, capsys, dotted: str, value, needle: str
) -> None:
    """Faults that used to surface stages in (a NaN loss at step 1, a horizon refused after
    every training, 300 s towards 17 GB) or never (one time bin): one line from `config
    check`, before anything runs. Every stage runs the same checks at its start."""
    import torch

    from hactvq.cli import main

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # this CPU machine, or not
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_with(params_raw, dotted, value)))
    assert main(["config", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_compose_refuses_to_replace_the_tracked_params_file(tmp_path, capsys) -> None:
    from hactvq.cli import main

    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    (tmp_path / "params.yaml").write_text("committed: true\n")
    subprocess.run(["git", "add", "params.yaml"], cwd=tmp_path, check=True)
    argv = [
        "config",
        "compose",
        "smoke",
        "--conf-dir",
        str(REPO / "conf"),
        "-o",
        str(tmp_path / "params.yaml"),
    ]
    assert main(argv) == 2
    assert "tracked by git" in capsys.readouterr().err
    assert (tmp_path / "params.yaml").read_text() == "committed: true\n"
    (tmp_path / "afile").write_text("")
    assert main([*argv[:-1], str(tmp_path / "afile" / "p.yaml")]) == 2  # not a folder
    assert "Not a directory" in capsys.readouterr().err
    assert main([*argv, "--force"]) == 0
    assert load_params(tmp_path / "params.yaml").generate_demos.n_episodes["transfer_cube"] == 4
