"""report: reports/README.md (Table I, Fig. 3-5, codebook usage) rebuilt from artifacts only."""

from __future__ import annotations

from pathlib import Path

from hactvq.evaluation.report import build_report
from hactvq.stage import StageContext, main


def report(ctx: StageContext) -> dict[str, float]:
    out = Path("reports/README.md")
    build_report(
        eval_dir="reports/eval",
        metrics_dir="reports/metrics",
        figures_dir="reports/figures",
        codes_dir="data/codes",
        out_md=out,
        out_figures_dir="reports/report_figures",
        tsne_points=ctx.params.report.tsne_points,
        runtime_dir="reports/runtime",
    )
    ctx.tracker.log_artifact(out)
    return {"report": str(out)}


if __name__ == "__main__":
    main("report", report, keys=())
