"""report: reports/README.md (Table I, paired comparisons, Fig. 3-5, codebook usage) rebuilt
from artifacts only."""

from __future__ import annotations

from hactvq.evaluation.paired import Bootstrap
from hactvq.evaluation.report import build_report, sweep_cells
from hactvq.paths import (
    CODES_DIR,
    EVAL_DIR,
    FIGURES_DIR,
    METRICS_DIR,
    REPORT_FIGURES,
    REPORT_MD,
    RUNTIME_DIR,
)
from hactvq.stage import StageContext, main


def report(ctx: StageContext) -> dict[str, float]:
    exp, rep = ctx.params.experiment, ctx.params.report
    cells = sweep_cells(exp)  # the sweep's files only: no file of another enters the report
    build_report(
        eval_dir=EVAL_DIR,
        metrics_dir=METRICS_DIR,
        figures_dir=FIGURES_DIR,
        codes_dir=CODES_DIR,
        out_md=REPORT_MD,
        out_figures_dir=REPORT_FIGURES,
        tsne_points=rep.tsne_points,
        runtime_dir=RUNTIME_DIR,
        cells=cells,
        bootstrap=Bootstrap(rep.bootstrap_resamples, rep.bootstrap_seed, rep.bootstrap_method),
    )
    ctx.tracker.log_artifact(REPORT_MD)
    return {"report": str(REPORT_MD)}


if __name__ == "__main__":
    main("report", report, keys=())
