"""README.md and studies/README.md type no result: every number there that reads as one
(a percentage, a signed difference, seconds) is in a generated report (issue 26: one home
for every result, the report stage's tables)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from tests.conftest import REPO

DOCS = ("README.md", "studies/README.md")
# a rate (97%, 9.3%), a signed difference (+2.0, -0.30, −12) or a time (1.51 s); compared by
# magnitude, as a report writes a time as a signed difference that prose calls "faster"
RESULT = re.compile(r"\d+(?:\.\d+)?%|(?<![\w.\-−])[+\-−]\d+(?:\.\d+)?(?![\w.])|\d+\.\d+(?= s\b)")


def generated_reports(root: Path) -> list[Path]:
    """The reports the `report` stage, `hactvq study report` and `hactvq selection table`
    write."""
    return [
        root / "reports" / "README.md",
        *sorted(root.glob("studies/*/reports/README.md")),
        *sorted(root.glob("studies/selection/README.md")),
    ]


def results_in(text: str) -> set[str]:
    """The result-like numbers of `text`, by magnitude, in one spelling (+6 = -6.0 = 6)."""
    return {
        f"{float(m.lstrip('+-−').rstrip('%')):g}" + "%" * m.endswith("%")
        for m in RESULT.findall(text)
    }


def stray_results(root: Path) -> dict[str, list[str]]:
    """{doc: its result-like numbers that no generated report holds}."""
    known = set().union(*(results_in(p.read_text()) for p in generated_reports(root)))
    return {
        doc: sorted(results_in((root / doc).read_text()) - known)
        for doc in DOCS
        if results_in((root / doc).read_text()) - known
    }


def test_readmes_hold_no_result_that_the_reports_do_not() -> None:
    stray = stray_results(REPO)
    assert not stray, f"hand-typed results (not in any generated report): {stray}"


def test_a_planted_number_is_caught(tmp_path: Path) -> None:
    """The check fails on a number no report has, and passes on one a report has."""
    for rel in ("reports/README.md", "studies/image/reports/README.md"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text((REPO / rel).read_text())
    (tmp_path / "studies" / "README.md").write_text("No result here.\n")
    (tmp_path / "README.md").write_text("HACT-Vq is ahead by +16.0 points, 0.07 s faster.\n")
    assert stray_results(tmp_path) == {}  # both are in the image study's report
    (tmp_path / "README.md").write_text("HACT-Vq is ahead by +17.3 points [+6, +28].\n")
    assert stray_results(tmp_path) == {"README.md": ["17.3"]}


@pytest.mark.parametrize(
    ("text", "found"),
    [
        ("74% [60, 84], -1.51 s [-2.65, -0.63]", {"74%", "1.51", "2.65", "0.63"}),
        ("--episodes 50 -o eval.json seed=100000 0.8..2.0 x-1", set()),
        ("0.07 s faster, −0.25 [−0.250, +0.30], 9.0%", {"0.07", "0.25", "0.3", "9%"}),
    ],
)
def test_what_reads_as_a_result(text: str, found: set[str]) -> None:
    assert results_in(text) == found


def rebuilt_reports(studies: Path) -> list[str]:
    """The committed studies whose study.json says `hactvq study report NAME` built their
    report (a study collected and not rebuilt says `hactvq study collect`)."""
    return sorted(
        p.parent.name
        for p in studies.glob("*/study.json")
        if json.loads(p.read_text()).get("report") == f"hactvq study report {p.parent.name}"
    )


def test_committed_study_reports_are_what_the_report_code_writes(tmp_path: Path) -> None:
    """A committed study report that study.json says `hactvq study report NAME` built is what
    that command writes today from the committed files, so a change of the report code
    (statistics, sections, captions) cannot leave a committed study's numbers or prose behind;
    rebuilt in a copy, never in the repository."""
    from hactvq.study import Study, rereport

    shutil.copytree(REPO / "studies", tmp_path / "studies")
    names = rebuilt_reports(tmp_path / "studies")
    assert {"table", "image", "image_table"} <= set(names)
    behind = []
    for name in names:
        rereport(Study(name, tmp_path))
        for rel in ("reports/README.md", "reports/summary.json"):
            new, old = tmp_path / "studies" / name / rel, REPO / "studies" / name / rel
            if new.read_bytes() != old.read_bytes():
                behind.append(f"studies/{name}/{rel}")
    assert not behind, f"behind the report code (hactvq study report NAME, commit): {behind}"
