"""Open `mlflow ui` on a tracking database and check its pages in headless Chromium.

    python scripts/check_mlflow_ui.py [--db mlflow.db] [--experiment hactvq] [--study NAME]
                                      [--out DIR]

1. `mlflow server` serves the database on a free local port (this interpreter's mlflow);
2. Chromium (Debian's: `apt-get install -y chromium`), headless and driven over the DevTools
   protocol (scripts/devtools.py), visits three pages as a person does, waiting for each to
   fill, and takes a screenshot of each (`<out>/{runs,charts,report}.png`):
   - the runs table of the experiment (of one study with `--study`: the search
     ``tags.`hactvq.study` = 'NAME'``), newest first;
   - the same runs as charts, with `success_rate` typed into the chart search box: the UI
     draws a chart only once it is in view, and a study's train/ and val/ charts come first;
   - the artifacts of the newest `report` run, where the study's success-rate chart is;
3. the newest runs' names (as many as the table shows without scrolling) must be in the table,
   each evaluation's name must lead with its variant (`hact_vq · transfer_cube · ...`, what the
   UI's cut-off run column shows first), the chart page must draw a chart titled
   `success_rate`, the report's artifacts must list its success-rate figure, and no
   screenshot may be blank.

Exit status 0 when all hold; 1 with each failure on a line.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from check_dvc_plots import _read_png
from devtools import Tab, shows

BIN = Path(sys.executable).parent
ROWS_SHOWN = 10  # rows of the runs table a 1100-pixel window shows without scrolling
SUCCESS_FIGURE = "success-rate.png"  # the report's Table I as bars (reporting.report_figures)


def serve(db: Path, port: int) -> subprocess.Popen:
    """`mlflow server` on 127.0.0.1:`port`, once it answers /health (within 90 s)."""
    mlflow = str(BIN / "mlflow") if (BIN / "mlflow").is_file() else "mlflow"
    server = subprocess.Popen(
        [
            mlflow,
            "server",
            "--backend-store-uri",
            f"sqlite:///{db.resolve()}",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2):
                return server
        except OSError as e:
            if server.poll() is not None:
                raise SystemExit(f"mlflow server exited with status {server.returncode}") from e
            time.sleep(1)
    server.terminate()
    raise SystemExit("mlflow server did not answer within 90 s")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def expected(uri: str, experiment: str, study: str | None) -> dict:
    """What the pages should show, read through mlflow's client: the experiment id, the
    newest runs (newest first) and the newest report run."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise SystemExit(f"{uri}: no experiment {experiment!r}")
    query = study_filter(study)
    runs = client.search_runs(
        [exp.experiment_id], query, order_by=["attributes.start_time DESC"], max_results=ROWS_SHOWN
    )
    if not runs:
        raise SystemExit(f"{uri}: experiment {experiment!r} has no run matching {query!r}")
    report_query = " and ".join(filter(None, [query, "tags.`hactvq.stage` = 'report'"]))
    reports = client.search_runs(
        [exp.experiment_id], report_query, order_by=["attributes.start_time DESC"], max_results=1
    )
    return {"id": exp.experiment_id, "runs": runs, "report": reports[0] if reports else None}


def study_filter(study: str | None) -> str:
    return f"tags.`hactvq.study` = '{study}'" if study else ""


def page(port: int, exp_id: str, view: str, study: str | None) -> str:
    base = f"http://127.0.0.1:{port}/#/experiments/{exp_id}"
    if view == "report":
        return base  # replaced by the report run's page in main()
    query = {"searchFilter": study_filter(study)} if study else {}
    if view == "charts":
        query["compareRunsMode"] = "CHART"
    return f"{base}/runs?{urllib.parse.urlencode(query, quote_via=urllib.parse.quote)}"


# The charts page's search box, and whether a chart titled success_rate is drawn: the UI draws
# a chart card (a plotly SVG) only once it is scrolled into view, so a real study's charts page
# (its train/ and val/ sections first) shows none of its evaluation charts unless searched for.
SEARCH = 'input[placeholder="Search metric charts"]'
CHART_DRAWN = """[...document.querySelectorAll('.js-plotly-plot')].some(plot => {
    for (let card = plot; card; card = card.parentElement)
        if ([...card.querySelectorAll('*')].some(e => e.childElementCount === 0
                && e.textContent.trim() === 'success_rate' && !plot.contains(e)))
            return true;
    return false;
})"""


def visit(
    tab: Tab, url: str, shot: Path, ready: str, search: str | None = None
) -> tuple[str, bool]:
    """The visible text of `url`, and whether `ready` (a JavaScript expression) came to hold,
    after typing `search` into the chart search box; its screenshot goes to `shot`. The UI
    fills its pages after further requests to the server, so the page is polled rather than
    dumped once."""
    tab.goto(url)
    if search is not None and tab.wait_for(f"document.querySelector({SEARCH!r})"):
        tab.type_into(SEARCH, search)
    held = tab.wait_for(ready)
    time.sleep(1.0)  # the charts' drawing transition
    tab.screenshot(shot)
    return tab.text(), held


def evaluated(want: dict) -> bool:
    """Whether an evaluation is among the newest runs (then success_rate must be charted)."""
    return any("success_rate" in r.data.metrics for r in want["runs"])


def check(want: dict, texts: dict[str, str], shots: dict[str, Path], charted: bool) -> list[str]:
    """The failures, each on a line: `texts` are the pages' visible text, `charted` whether
    the charts page drew a chart of success_rate."""
    failures = []
    for run in want["runs"]:
        name = run.info.run_name
        if name not in texts["runs"]:
            failures.append(f"runs table: run {name!r} is not shown")
        variant = run.data.tags.get("hactvq.variant")
        if (
            run.data.tags.get("hactvq.stage", "").startswith("evaluate")
            and variant
            and not name.startswith(f"{variant} · ")
        ):
            failures.append(f"runs table: {name!r} does not lead with its variant {variant}")
    if evaluated(want) and not charted:
        failures.append("charts: no chart of success_rate drawn (searched for)")
    if want["report"] is None:
        failures.append("no report run to show the success-rate chart")
    elif SUCCESS_FIGURE not in texts["report"]:
        failures.append(f"report run: its artifacts do not list {SUCCESS_FIGURE}")
    for shot in shots.values():
        if (_read_png(shot) < 250).any(axis=-1).mean() < 0.01:
            failures.append(f"{shot}: the screenshot is blank")
    return failures


def browse_pages(port: int, want: dict, study: str | None, out: Path) -> tuple:
    """Visit the runs, charts and report pages in one headless tab: their visible texts, their
    screenshots and whether a success_rate chart was drawn."""
    urls = {v: page(port, want["id"], v, study) for v in ("runs", "charts")}
    if want["report"] is not None:
        urls["report"] = (
            f"{page(port, want['id'], 'report', None)}/runs/"
            f"{want['report'].info.run_id}/artifacts/figures/{SUCCESS_FIGURE}"
        )
    shots = {v: out / f"{v}.png" for v in urls}
    texts = {"report": ""}
    with Tab(width=1600, height=1100, timeout=120) as tab:
        names = [r.info.run_name for r in want["runs"]]
        texts["runs"], _ = visit(tab, urls["runs"], shots["runs"], shows(*names))
        if evaluated(want):
            texts["charts"], charted = visit(
                tab, urls["charts"], shots["charts"], CHART_DRAWN, search="success_rate"
            )
        else:
            texts["charts"], _ = visit(tab, urls["charts"], shots["charts"], shows("metrics"))
            charted = False
        if "report" in urls:
            texts["report"], _ = visit(tab, urls["report"], shots["report"], shows(SUCCESS_FIGURE))
    return texts, shots, charted


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--db", type=Path, default=Path("mlflow.db"))
    ap.add_argument("--experiment", default="hactvq")
    ap.add_argument("--study", help="only the runs of this study (tag hactvq.study)")
    ap.add_argument("--out", type=Path, help="keep the screenshots here")
    args = ap.parse_args(argv)
    if not args.db.is_file():
        print(f"{args.db}: no such tracking database", file=sys.stderr)
        return 2
    want = expected(f"sqlite:///{args.db.resolve()}", args.experiment, args.study)
    port = free_port()
    server = serve(args.db, port)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = (args.out or Path(tmp)).resolve()
            out.mkdir(parents=True, exist_ok=True)
            failures = check(want, *browse_pages(port, want, args.study, out))
    finally:
        server.terminate()
        server.wait(timeout=30)
    for f in failures:
        print(f"FAIL {f}")
    if not failures:
        print(
            f"ok: {len(want['runs'])} newest runs shown by name, a chart of success_rate, "
            f"the report's {SUCCESS_FIGURE} among its artifacts"
        )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
