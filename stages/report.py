"""report: reports/README.md (Table I, Fig. 3-5, codebook usage) rebuilt from artifacts only."""

from __future__ import annotations

from hactvq.evaluation.report import build_report, matrix_cells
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
    exp, more = ctx.params.experiment, ctx.params.experiment.more_seeds
    # the sweep's files only: no file of another sweep enters the report
    cells = matrix_cells(exp.tasks, exp.dists, exp.models, exp.argmax_models, exp.train_seeds)
    cells |= matrix_cells(exp.tasks, more.dists, more.models, more.argmax_models, more.train_seeds)
    build_report(
        eval_dir=EVAL_DIR,
        metrics_dir=METRICS_DIR,
        figures_dir=FIGURES_DIR,
        codes_dir=CODES_DIR,
        out_md=REPORT_MD,
        out_figures_dir=REPORT_FIGURES,
        tsne_points=ctx.params.report.tsne_points,
        runtime_dir=RUNTIME_DIR,
        cells=cells,
    )
    ctx.tracker.log_artifact(REPORT_MD)
    return {"report": str(REPORT_MD)}


if __name__ == "__main__":
    main("report", report, keys=())
