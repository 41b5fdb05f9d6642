"""`reports/README.md`: the paper's Table I and Figs. 3-5, rebuilt from artifacts on disk only.

A :class:`ReportSpec` says what a report reads (eval JSON, stage metrics and runtime records,
code stores, label_time's Fig. 3 PNGs: loading.py) and where it writes; `build_report` writes
the markdown file, section by section:

* the protocol (protocol.py: seeds, choices made on them, departures from the paper);
* Table I and the success-rate figure (tables.py, report_figures.py);
* given a counterpart study, each cell beside its and the paper's (beside.py);
* the paired comparisons (comparisons.py) and the paper's claim read task by task (claim.py);
* Figs. 3, 4 and 5 (report_figures.py: ``tsne-<task>-<dist>.png``, ``time-cost.png``);
* codebook usage, every evaluation's details, the stages' wall times (tables.py);

and, given the paths, the compact metrics and learning curves DVC shows (summary.py). Every
file is written atomically.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import KW_ONLY, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hactvq.io import atomic_path
from hactvq.paths import (
    CODES_DIR,
    CURVES_DIR,
    EVAL_DIR,
    FIGURES_DIR,
    METRICS_DIR,
    REPORT_FIGURES,
    REPORT_MD,
    REPORT_PLOTS,
    REPORT_SUMMARY,
    RUNTIME_DIR,
)
from hactvq.reporting.beside import Counterpart, beside_section
from hactvq.reporting.claim import claim_cells, claim_section
from hactvq.reporting.comparisons import paired_comparisons, paired_section
from hactvq.reporting.loading import (
    TSNE_MAX_FRAMES,
    load_eval_results,
    load_stage_metrics,
    seed_means,
    sweep_cells,
)
from hactvq.reporting.paired import Bootstrap
from hactvq.reporting.protocol import protocol_lines
from hactvq.reporting.report_figures import fig3, fig4, fig5, success_figure
from hactvq.reporting.summary import write_sweep_views
from hactvq.reporting.tables import codebook_usage, eval_details, table_one, wall_times

if TYPE_CHECKING:
    from hactvq.config import Params

_PATHS = (
    "eval_dir",
    "metrics_dir",
    "figures_dir",
    "codes_dir",
    "out_md",
    "out_figures_dir",
    "runtime_dir",
    "curves_dir",
    "out_summary",
    "out_plots",
)


@dataclass(frozen=True)
class ReportSpec:
    """What one report reads and writes (paths are made `Path`).

    ``figures_dir`` holds the label_time stage's Fig. 3 PNGs; the report's own figures go to
    ``out_figures_dir``, a directory of their own, so that the DVC stage's inputs and outputs
    do not overlap. ``tsne_points``: frames per model in Fig. 4. ``cells`` (`sweep_cells`):
    read only the files of these datasets, runs and evaluations; None reads every file.
    ``bootstrap``: the paired comparisons' (`report.bootstrap_*`). ``generator``: what wrote
    the report, named in its header. ``out_summary`` and ``out_plots``, if given with
    ``curves_dir``: the compact metrics and the overlaid learning curves of the runs in
    ``curves_dir`` that DVC shows (summary.py). ``settings``: the params dict the numbers were
    made under, for the seeds and departures they stand on (protocol.py). ``beside``: a
    study whose cells Table I's are shown beside (beside.py), None for none. ``sections``:
    markdown lines a study adds after the protocol (its training budget per task).
    """

    eval_dir: Path
    metrics_dir: Path
    figures_dir: Path
    codes_dir: Path
    out_md: Path
    out_figures_dir: Path
    tsne_points: int = TSNE_MAX_FRAMES
    runtime_dir: Path | None = None
    cells: set[str] | None = None
    _: KW_ONLY
    bootstrap: Bootstrap
    generator: str = "the `report` stage"
    curves_dir: Path | None = None
    out_summary: Path | None = None
    out_plots: Path | None = None
    settings: Mapping[str, Any] | None = None
    beside: Counterpart | None = None
    sections: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in _PATHS:
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, Path(value))

    @classmethod
    def from_params(
        cls,
        root: str | Path,
        raw: Mapping[str, Any],
        *,
        codes_dir: str | Path | None = None,
        generator: str = "the `report` stage",
    ) -> ReportSpec:
        """The report of a params dict's matrix from a results folder laid out as the
        pipeline's (`root`/reports/..., paths.py). Only its `experiment` and `report` sections
        are validated, so a committed study's params.yaml, written under an older schema, is
        read as it was run (the protocol section reads the rest raw, protocol.py).
        ``codes_dir``: the code stores for the t-SNE figures, where they are not under `root`."""
        from hactvq.config import ReportConfig, experiment_as_run

        root = Path(root)
        exp = experiment_as_run(raw["experiment"])
        rep = ReportConfig.model_validate(raw["report"])
        return cls(
            eval_dir=root / EVAL_DIR,
            metrics_dir=root / METRICS_DIR,
            figures_dir=root / FIGURES_DIR,
            codes_dir=Path(codes_dir or root / CODES_DIR),
            out_md=root / REPORT_MD,
            out_figures_dir=root / REPORT_FIGURES,
            tsne_points=rep.tsne_points,
            runtime_dir=root / RUNTIME_DIR,
            cells=sweep_cells(exp),
            settings=raw,
            generator=generator,
            curves_dir=root / CURVES_DIR,
            bootstrap=Bootstrap(rep.bootstrap_resamples, rep.bootstrap_seed, rep.bootstrap_method),
            out_summary=root / REPORT_SUMMARY,  # what `dvc metrics show` shows
            out_plots=root / REPORT_PLOTS,  # what `dvc plots show` shows
        )


def report_of(
    root: str | Path,
    p: Params,
    *,
    codes_dir: str | Path | None = None,
    generator: str = "the `report` stage",
    beside: Counterpart | None = None,
    sections: tuple[str, ...] = (),
) -> None:
    """The report of `p`'s matrix from a results folder laid out as the pipeline's
    (`root`/reports/..., paths.py): the `report` stage's (root ".") and a study's partial one.
    ``codes_dir``: the code stores for the t-SNE figures, where they are not under `root`;
    ``beside``, ``sections``: as `ReportSpec`'s."""
    raw = p.model_dump(mode="json")
    report_of_raw(
        root, raw, codes_dir=codes_dir, generator=generator, beside=beside, sections=sections
    )


def report_of_raw(
    root: str | Path,
    raw: Mapping[str, Any],
    *,
    codes_dir: str | Path | None = None,
    generator: str = "the `report` stage",
    beside: Counterpart | None = None,
    sections: tuple[str, ...] = (),
) -> None:
    """`report_of` from a params dict, read as it was run (`ReportSpec.from_params`)."""
    spec = ReportSpec.from_params(root, raw, codes_dir=codes_dir, generator=generator)
    build_report(replace(spec, beside=beside, sections=sections))


def build_report(spec: ReportSpec) -> None:
    """Write ``spec.out_md`` and its PNGs (success rate, Fig. 4/5, into
    ``spec.out_figures_dir``) from what is on disk; the DVC views too, where `spec` names
    them."""
    s, cells = spec, spec.cells
    base = s.out_md.parent
    base.mkdir(parents=True, exist_ok=True)
    evals = load_eval_results(s.eval_dir, cells) if s.eval_dir.exists() else []
    metrics = load_stage_metrics(s.metrics_dir, cells)
    runtime = load_stage_metrics(s.runtime_dir, cells) if s.runtime_dir is not None else []
    means = seed_means(evals, s.bootstrap)
    compared, missing = paired_comparisons(evals, s.bootstrap)
    seeds = sorted({int(e["seed"]) for r in evals for e in r["per_episode"]})
    md = [
        "# HACT-Vq reproduction: results",
        "",
        f"Generated by {s.generator} from the artifacts on disk (eval JSON, stage metrics, "
        "code stores); do not edit by hand. Times are seconds at the 50 Hz control rate.",
        "",
        *protocol_lines(s.settings, seeds),
        *s.sections,
        *table_one(means),
        *success_figure(means, s.out_figures_dir, base),
        *_beside(s, means, evals),
        *paired_section(compared, missing, s.bootstrap),
        *claim_section(claim_cells(means, compared, evals, s.curves_dir)),
        *fig3(s.figures_dir, base, cells),
        *fig4(s.codes_dir, s.out_figures_dir, base, s.tsne_points, cells),
        *fig5(means, compared, s.out_figures_dir, base),
        *codebook_usage(evals, metrics),
        *eval_details(evals, runtime),
        *wall_times(runtime),
    ]
    with atomic_path(s.out_md) as tmp:
        tmp.write_text("\n".join(md).rstrip() + "\n")
    if s.out_summary is not None and s.out_plots is not None and s.curves_dir is not None:
        write_sweep_views(means, s.curves_dir, s.out_summary, s.out_plots, cells)


def _beside(s: ReportSpec, means: list[dict[str, Any]], evals: list[dict[str, Any]]) -> list[str]:
    """The counterpart study's cells beside ours, if the spec names one."""
    if s.beside is None:
        return []
    other = load_eval_results(s.beside.eval_dir)
    return beside_section(means, evals, seed_means(other, s.bootstrap), other, s.beside)
