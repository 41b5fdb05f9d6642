"""dvc.yaml's dependencies cannot drift from the code: every `hactvq` module a stage can run
(its script's imports, followed through every module, imports inside functions included) is
covered by a declared dependency of that stage."""

from __future__ import annotations

import ast
import contextlib
from pathlib import Path

import pytest
import yaml

from hactvq.carryover import declared_outs

from .conftest import REPO

SRC = REPO / "src"
# Logging, provenance and progress display only: changing them changes no output, so they are
# not declared (a change to them would rerun the whole pipeline for nothing).
NOT_DECLARED = {"src/hactvq/tracking.py", "src/hactvq/provenance.py", "src/hactvq/progress.py"}
STAGES = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]


def module_file(module: str) -> Path | None:
    base = SRC / Path(*module.split("."))
    for candidate in (base / "__init__.py", base.with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


def imported_modules(path: Path) -> set[str]:
    """Every hactvq module `path` imports, at module level or inside a function."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("hactvq")}
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("hactvq"):
            found.add(node.module)
            found |= {
                f"{node.module}.{a.name}"
                for a in node.names
                if module_file(f"{node.module}.{a.name}")
            }
    return found


def reachable(script: Path) -> set[Path]:
    """The files a script can execute: imports followed transitively, with the __init__ of
    every package on the way (importing a.b runs a/__init__.py first)."""
    seen: set[Path] = set()
    todo = [script]
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for module in imported_modules(path):
            parts = module.split(".")
            todo += [
                f
                for i in range(1, len(parts) + 1)
                if (f := module_file(".".join(parts[:i]))) is not None
            ]
    return seen


def is_docstring_only(path: Path) -> bool:
    body = ast.parse(path.read_text()).body
    return all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)


@pytest.mark.parametrize("name", sorted(STAGES))
def test_every_module_a_stage_runs_is_a_declared_dependency(name: str) -> None:
    stage = STAGES[name]
    script = REPO / stage["cmd"].split()[1]
    deps = [str(d).rstrip("/") for d in stage["deps"]]
    assert str(script.relative_to(REPO)) in deps, f"{name}: its script is not a dependency"
    undeclared = sorted(
        rel
        for f in reachable(script)
        if (rel := str(f.relative_to(REPO))) not in NOT_DECLARED
        and not (f.name == "__init__.py" and is_docstring_only(f))
        and not any(rel == d or rel.startswith(f"{d}/") for d in deps)
    )
    assert not undeclared, f"{name} runs {undeclared} but dvc.yaml does not declare them"


def test_no_dependency_is_listed_twice() -> None:
    for name, stage in STAGES.items():
        deps = [str(d) for d in stage["deps"]]
        assert len(deps) == len(set(deps)), f"{name} lists a dependency twice"


def test_the_walk_sees_imports_inside_functions(tmp_path: Path) -> None:
    script = tmp_path / "s.py"
    script.write_text("def f():\n    from hactvq.io import write_json\n")
    assert SRC / "hactvq" / "io.py" in reachable(script)


# ---------------------------------------------------------------------------- outputs


SEED = 7  # the training seed of the matrix cell the test fills in


def _known_paths(name: str, keys: dict[str, str]) -> set[str]:
    """Every path `Paths` (and the report's constants) gives for this stage's matrix cell."""
    import hactvq.paths as paths_mod
    from hactvq.paths import Paths

    model = keys.get("model")
    suffix = {"evaluate_argmax": "_argmax", "evaluate_paper_rule": "_paper"}.get(
        name.removesuffix("_more_seeds"), ""
    )
    variant = None if model is None else model + suffix
    seed = SEED if "seed" in keys else None
    cell = Paths(keys.get("task", "T"), keys.get("dist", "D"), model, variant, seed)
    script = STAGES[name]["cmd"].split()[1].removeprefix("stages/").removesuffix(".py")
    found = set()
    for a in dir(Paths):
        if isinstance(getattr(Paths, a, None), property):
            with contextlib.suppress(ValueError):  # a model's path of a cell without a seed
                found.add(getattr(cell, a))
    found.add(cell.runtime(script))
    if seed is not None:
        found |= {cell.train_curve(script), cell.val_curve(script), cell.train_metrics(script)}
    found |= {v for v in vars(paths_mod).values() if isinstance(v, Path)}
    return {str(p) for p in found if p is not None}


@pytest.mark.parametrize("name", sorted(STAGES))
def test_every_declared_output_is_a_paths_property(name: str) -> None:
    """dvc.yaml, the stages and the report agree on where outputs are: paths.py."""
    keys = {k: k[0].upper() for k in STAGES[name].get("matrix", {})}  # task -> "T", ...
    known = _known_paths(name, keys)
    for out in declared_outs(STAGES[name]):
        path = out.replace("${item.task}", "T").replace("${item.dist}", "D")
        path = path.replace("${item.model}", "M").replace("${item.seed}", str(SEED))
        assert path in known, f"{name}: {out} is not a hactvq.paths.Paths path"


def test_the_committed_lock_holds_only_stages_the_pipeline_defines() -> None:
    """dvc.lock keeps an entry of every stage that ever ran until it is pruned; one of another
    profile's matrix (or an older stage name) is a stale record beside the committed results
    (issue 27)."""
    import subprocess
    import sys

    dvc = Path(sys.executable).with_name("dvc")
    names = subprocess.run(
        [str(dvc), "stage", "list", "--name-only"],
        cwd=REPO,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    locked = yaml.safe_load((REPO / "dvc.lock").read_text())["stages"]
    assert names and sorted(set(locked) - set(names)) == []


@pytest.mark.parametrize("paper", [["hact_vq"], []], ids=["paper-rule", "none"])
def test_dvc_renders_a_paper_rule_stage_per_cell_of_the_models_that_ask(
    tmp_path: Path, params_raw: dict, paper: list[str]
) -> None:
    """`dvc stage list` of dvc.yaml under params naming experiment.paper_rule_models (and its
    more seeds'): an evaluate_paper_rule stage for each evaluation the study expects of those
    models (config.ExperimentConfig.evaluations), none for []."""
    import subprocess
    import sys

    from hactvq.config import dumps_params, validate

    exp = params_raw["experiment"]
    exp["paper_rule_models"] = paper
    exp["more_seeds"] |= {
        "train_seeds": [7],
        "dists": ["normal"],
        "models": ["hact_vq"],
        "high_models": ["hact_vq"],
        "paper_rule_models": paper,
    }
    more = validate(params_raw).experiment.more_seeds
    (tmp_path / "dvc.yaml").write_text((REPO / "dvc.yaml").read_text())
    (tmp_path / "params.yaml").write_text(dumps_params(params_raw))
    dvc = Path(sys.executable).with_name("dvc")
    subprocess.run([str(dvc), "init", "--no-scm", "-q"], cwd=tmp_path, check=True)
    names = subprocess.run(
        [str(dvc), "stage", "list", "--name-only"],
        cwd=tmp_path,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    rendered = {n for n in names if n.startswith("evaluate_paper_rule")}
    want = {
        f"evaluate_paper_rule{'_more_seeds' * (e.train_seed in more.train_seeds)}"
        f"@{e.task}-{e.dist}-{e.model}-{e.train_seed}"
        for e in validate(params_raw).experiment.evaluations()
        if e.variant == f"{e.model}_paper"
    }
    assert rendered == want and bool(rendered) == bool(paper)
    assert "evaluate_paper_rule_more_seeds@transfer_cube-normal-hact_vq-7" in want or not paper
