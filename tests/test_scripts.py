"""scripts/: one-off tools run by path; here imported by name (their folder on sys.path, as
when run), their argument parsers read, and the import-layer tool run on the package."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))

import import_layers
import probe_image


def test_the_package_imports_one_way() -> None:
    """Issue 28: no import cycle in src/hactvq (function-local imports included), the layers
    of what was a cycle in order, and nothing of the package importing scripts/ or reports/."""
    files = import_layers.module_files(REPO / "src" / "hactvq")
    graph = import_layers.import_graph(files)
    assert import_layers.cycles(graph) == []
    layer = import_layers.layers(graph)
    models = "hactvq.models."
    assert layer[models + "networks"] < layer[models + "pretrained"] < layer[models + "policy"]
    assert "hactvq.models.pretrained" in graph["hactvq.models.policy"]
    assert "hactvq.models.policy" not in graph["hactvq.models.pretrained"]
    assert "hactvq.screening" in graph["hactvq.cli"] and "hactvq.bench" in graph["hactvq.screening"]
    assert all(d.startswith("hactvq") for deps in graph.values() for d in deps)


def test_import_layers_finds_cycles_and_layers(tmp_path: Path, capsys) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "base.py").write_text("import os\n")
    (pkg / "sub" / "__init__.py").write_text("from . import a\n")
    (pkg / "sub" / "a.py").write_text("from ..base import x\ndef f():\n    from pkg.sub import b\n")
    (pkg / "sub" / "b.py").write_text(
        "from typing import TYPE_CHECKING\nimport pkg.sub.a\n"
        "if TYPE_CHECKING:\n    import pkg.top\n"
    )
    (pkg / "top.py").write_text("from pkg.sub.b import g\n")
    graph = import_layers.import_graph(import_layers.module_files(pkg))
    assert graph["pkg.sub.a"] == {"pkg.base", "pkg.sub.b"}  # relative, and inside a function
    assert graph["pkg.sub.b"] == {"pkg.sub.a"}  # not the TYPE_CHECKING import
    assert graph["pkg.sub"] == {"pkg.sub.a"}
    assert import_layers.cycles(graph) == [["pkg.sub.a", "pkg.sub.b"]]
    assert import_layers.layers(graph) == {
        "pkg": 0,
        "pkg.base": 0,
        "pkg.sub.a": 1,
        "pkg.sub.b": 1,
        "pkg.sub": 2,
        "pkg.top": 2,
    }
    assert import_layers.main(["--package", str(pkg), "--check"]) == 1
    out = capsys.readouterr().out
    assert "cycle: pkg.sub.a <-> pkg.sub.b" in out and "layer  2 (2): pkg.sub pkg.top" in out


def test_probe_image_reads_its_arguments() -> None:
    args = probe_image.build_parser().parse_args(["/tmp/fovy50"])
    assert (args.workdir, args.frame) == (Path("/tmp/fovy50"), 40)
    assert probe_image.build_parser().parse_args(["w", "12"]).frame == 12


def test_closed_loop_image_needs_its_two_arguments() -> None:
    script = REPO / "scripts" / "closed_loop_image.sh"
    assert subprocess.run(["bash", "-n", str(script)]).returncode == 0
    run = subprocess.run(["bash", str(script), "/tmp/nowhere"], capture_output=True, text=True)
    assert run.returncode == 2 and "usage:" in run.stderr


@pytest.mark.parametrize("name", ["precision_parity", "rollout_ab", "engine_overhead"])
def test_other_bench_scripts_import(name: str) -> None:
    __import__(name)  # by name, as the other scripts: nothing of theirs loads by path
