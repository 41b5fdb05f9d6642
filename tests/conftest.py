from __future__ import annotations

import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one worker per core (pytest -n auto): one OpenMP thread each, in-process
    # and in the stages the worker starts, or the workers' spinning threads starve each other.
    os.environ.setdefault("OMP_NUM_THREADS", "1")


# The files that take minutes go first. `make test` hands whole files to its workers in
# collection order (pytest -n auto --dist loadfile --no-loadscope-reorder: a file's module and
# session fixtures are built once), two to a worker at the start: on 2 workers the longest
# (the paper dry run) is paired with the shortest of these, the next two share the other.
HEAVY_FIRST = ("test_paper_dry_run.py", "test_e2e_smoke.py", "test_e2e_image.py", "test_faults.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable within a file


def doc_block(doc: str, after: str) -> str:
    """The first fenced python block of the repository's `doc` after the heading `after`: a
    documented example that a test runs as written."""
    text = (REPO / doc).read_text()
    assert after in text, f"{doc} has no heading {after!r}"
    found = re.search(r"```python\n(.*?)```", text[text.index(after) :], re.S)
    assert found, f"{doc} has no python block after {after!r}"
    return found[1]


@pytest.fixture
def params_raw() -> dict:
    """The committed params.yaml as a plain dict (a fresh copy per test)."""
    from hactvq.config import load_raw

    return load_raw(REPO / "params.yaml")


@pytest.fixture
def one_torch_thread() -> Iterator[None]:
    """torch on one thread for the test (small networks: threads cost more than they give),
    restored after."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory) -> tuple[Path, dict, str]:
    """A copy of the repository after one `dvc repro` of the smoke profile, shared by the
    end-to-end tests that only read it: (repo, params, repro output)."""
    from .pipeline_utils import copy_repo, dvc, write_profile

    repo = copy_repo(tmp_path_factory.mktemp("smoke") / "repo")
    params = write_profile(repo, "smoke")
    return repo, params, dvc(["repro"], repo).stdout


@pytest.fixture
def smoke_copy(smoke_run, tmp_path) -> Path:
    """A private copy of `smoke_run`'s repository (its git history, DVC cache and MLflow store
    too) for a test that changes it: a forced rerun, a sweep point, a study."""
    return Path(shutil.copytree(smoke_run[0], tmp_path / "repo", symlinks=True))
