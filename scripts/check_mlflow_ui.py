"""Open `mlflow ui` on a tracking database and check its pages in headless Chromium.

    python scripts/check_mlflow_ui.py [--db mlflow.db] [--experiment hactvq] [--study NAME]
                                      [--out DIR]

1. `mlflow server` serves the database on a free local port (this interpreter's mlflow);
2. Chromium (Debian's: `apt-get install -y chromium`) loads three pages headless, dumps each
   page's DOM after its scripts ran and takes a screenshot (`<out>/{runs,charts,report}.png`):
   - the runs table of the experiment (of one study with `--study`: the search
     ``tags.`hactvq.study` = 'NAME'``), newest first;
   - the same runs as charts, one per metric;
   - the artifacts of the newest `report` run, where the study's success-rate chart is;
3. the newest runs' names (as many as the table shows without scrolling) must be in the table,
   each evaluation's name must lead with its variant (`hact_vq · transfer_cube · ...`, what the
   UI's cut-off run column shows first), the chart page must draw the evaluation metrics
   (`success_rate` among the chart titles), the report's artifacts must list its
   success-rate figure, and no screenshot may be blank.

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
from check_dvc_plots import CHROMIUM_FLAGS, _read_png

BIN = Path(sys.executable).parent
ROWS_SHOWN = 10  # rows of the runs table a 1100-pixel window shows without scrolling
SUCCESS_FIGURE = "success-rate.png"  # the report's Table I as bars (evaluation.report)


def serve(db: Path, port: int) -> subprocess.Popen:
    """`mlflow server` on 127.0.0.1:`port`, once it answers /health (within 90 s)."""
    mlflow = str(BIN / "mlflow") if (BIN / "mlflow").is_file() else "mlflow"
    server = subprocess.Popen(
        [mlflow, "server", "--backend-store-uri", f"sqlite:///{db.resolve()}", "--host",
         "127.0.0.1", "--port", str(port), "--workers", "1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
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
    runs = client.search_runs([exp.experiment_id], query, order_by=["attributes.start_time DESC"],
                              max_results=ROWS_SHOWN)  # fmt: skip
    if not runs:
        raise SystemExit(f"{uri}: experiment {experiment!r} has no run matching {query!r}")
    report_query = " and ".join(filter(None, [query, "tags.`hactvq.stage` = 'report'"]))
    reports = client.search_runs([exp.experiment_id], report_query,
                                 order_by=["attributes.start_time DESC"], max_results=1)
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


def browse(url: str, shot: Path, ready: str) -> str:
    """The DOM of `url` after its scripts ran; its screenshot goes to `shot`.

    The UI fills its pages after further requests to the server; on a busy machine a page can
    be dumped before, so a DOM without the text `ready` is taken again (3 tries)."""
    browser = next((b for b in ("/usr/bin/chromium", "/usr/bin/chromium-browser")
                    if Path(b).is_file()), None)  # fmt: skip
    if browser is None:
        raise SystemExit("no chromium: apt-get install -y chromium")
    for _ in range(3):
        with tempfile.TemporaryDirectory() as profile:
            flags = [*CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--window-size=1600,1100"]
            dom = subprocess.run([browser, *flags, "--dump-dom", url], capture_output=True,
                                 text=True, check=True, timeout=180).stdout  # fmt: skip
            subprocess.run([browser, *flags, f"--screenshot={shot}", url], capture_output=True,
                           check=True, timeout=180)  # fmt: skip
        if ready in dom:
            break
    return dom


def evaluated(want: dict) -> bool:
    """Whether an evaluation is among the newest runs (then success_rate must be charted)."""
    return any("success_rate" in r.data.metrics for r in want["runs"])


def check(want: dict, doms: dict[str, str], shots: dict[str, Path]) -> list[str]:
    failures = []
    for run in want["runs"]:
        name = run.info.run_name
        if name not in doms["runs"]:
            failures.append(f"runs table: run {name!r} is not shown")
        variant = run.data.tags.get("hactvq.variant")
        if run.data.tags.get("hactvq.stage", "").startswith("evaluate") and variant \
                and not name.startswith(f"{variant} · "):  # fmt: skip
            failures.append(f"runs table: {name!r} does not lead with its variant {variant}")
    if evaluated(want) and "success_rate" not in doms["charts"]:
        failures.append("charts: no chart of success_rate")
    if want["report"] is None:
        failures.append("no report run to show the success-rate chart")
    elif SUCCESS_FIGURE not in doms["report"]:
        failures.append(f"report run: its artifacts do not list {SUCCESS_FIGURE}")
    for shot in shots.values():
        if (_read_png(shot) < 250).any(axis=-1).mean() < 0.01:
            failures.append(f"{shot}: the screenshot is blank")
    return failures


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
            urls = {v: page(port, want["id"], v, args.study) for v in ("runs", "charts")}
            if want["report"] is not None:
                run_id = want["report"].info.run_id
                urls["report"] = f"{page(port, want['id'], 'report', None)}/runs/{run_id}" \
                    f"/artifacts/figures/{SUCCESS_FIGURE}"  # fmt: skip
            shots = {v: out / f"{v}.png" for v in urls}
            ready = {"runs": want["runs"][0].info.run_name, "report": SUCCESS_FIGURE,
                     "charts": "success_rate" if evaluated(want) else "Model metrics"}
            doms = {v: browse(u, shots[v], ready[v]) for v, u in urls.items()}
            doms.setdefault("report", "")
            failures = check(want, doms, shots)
    finally:
        server.terminate()
        server.wait(timeout=30)
    for f in failures:
        print(f"FAIL {f}")
    if not failures:
        print(f"ok: {len(want['runs'])} newest runs shown by name, charts of their metrics, "
              f"the report's {SUCCESS_FIGURE} among its artifacts")  # fmt: skip
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
