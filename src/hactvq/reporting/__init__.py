"""Results as numbers, tables and figures: pure Python, numpy, scipy and matplotlib; no torch,
no simulator, no model (tests/test_reporting.py imports every module and checks).

```
episode.py         EpisodeResult (what one rollout did) and the strict-success rule
metrics.py         rollouts -> the eval JSON (summarize), its schema, MLflow scalars
paired.py          paired comparisons of two variants: bootstrap, clustered differences, McNemar
protocol.py        the seeds, the choices made on them and the departures from the paper
stability.py       `hactvq stability`: the seed-stability table
summary.py         what `dvc metrics show` / `dvc plots show` read
figures.py         matplotlib drawing (success rate, t-SNE, time cost, speed histograms)
report.py          `reports/README.md`: ReportSpec, build_report, report_of
  loading.py       what the report reads from disk: eval JSON by seed, stage metrics, code stores
  markdown.py      display names, number, cell and table formatting
  tables.py        Table I, codebook usage, evaluation details, stage wall times
  comparisons.py   the paired comparisons' section
  report_figures.py  success-rate figure, Figs. 3-5 and their sections
```

The rollouts (hactvq.evaluation) import this package's pure helpers (EpisodeResult,
summarize), never the other way. Import the module you need: this file imports nothing.
"""
