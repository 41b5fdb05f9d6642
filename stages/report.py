"""report: reports/README.md (Table I, paired comparisons, Fig. 3-5, codebook usage) rebuilt
from artifacts only, with the sweep's summary metrics and overlaid learning curves for DVC."""

from __future__ import annotations

from hactvq.paths import REPORT_FIGURES, REPORT_MD, REPORT_SUMMARY
from hactvq.reporting.report import report_of
from hactvq.stage import StageContext, main


def report(ctx: StageContext) -> dict[str, float]:
    report_of(".", ctx.params)  # the sweep's files only: no file of another enters the report
    ctx.tracker.log_artifact(REPORT_MD)
    # the study's success-rate chart (Table I as bars) and the rest, beside the report in MLflow
    for figure in sorted(REPORT_FIGURES.glob("*.png")):
        ctx.tracker.log_artifact(figure, artifact_path="figures")
    ctx.tracker.log_artifact(REPORT_SUMMARY)
    return {"report": str(REPORT_MD)}


if __name__ == "__main__":
    main("report", report, keys=())
