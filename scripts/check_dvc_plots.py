"""Render `dvc plots show` of a repository and check the page in headless Chromium.

    python scripts/check_dvc_plots.py [REPO] [--out DIR] [--js-dir DIR]

1. vega, vega-lite and vega-embed come from the npm registry into a cache folder (`--js-dir`,
   default ~/.cache/hactvq/vega): DVC's own page loads them from a CDN, so a machine without
   one would show an empty page and the check would prove nothing;
2. `dvc plots show --html-template` writes a page that loads those files and draws in SVG (so
   the drawn text can be read back);
3. Chromium (Debian's: `apt-get install -y chromium`) runs it headless, dumps the DOM after the
   scripts ran and takes a screenshot (`<out>/plots.png`);
4. every plot dvc.yaml defines (`dvc plots show --json`) must be drawn: one SVG per plot, its
   title, both axis labels and the name of every run in its data among the drawn text, and
   the screenshot must not be blank.

Exit status 0 when all hold; 1 with each failure on a line.
"""

from __future__ import annotations

import argparse
import html
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from devtools import browser

VEGA = ("vega@5", "vega-lite@5", "vega-embed@6")
BUNDLES = (
    "vega/build/vega.min.js",
    "vega-lite/build/vega-lite.min.js",
    "vega-embed/build/vega-embed.min.js",
)
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--hide-scrollbars",
    "--virtual-time-budget=20000",
)
# this interpreter's own dvc (its venv's), else the one on PATH
DVC = (
    str(Path(sys.executable).parent / "dvc")
    if (Path(sys.executable).parent / "dvc").is_file()
    else "dvc"
)
PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>DVC plots</title>
{scripts_here}
<script>
  // DVC's page calls vegaEmbed(id, spec): draw in SVG so that the text is in the DOM
  const embed = vegaEmbed;
  window.vegaEmbed = (el, spec, opt) => embed(el, spec, Object.assign({renderer: "svg"}, opt));
</script>
</head><body>{plot_divs}</body></html>
"""


def vega_scripts(js_dir: Path) -> list[Path]:
    """The three bundles, installed with npm into `js_dir` once."""
    files = [js_dir / "node_modules" / b for b in BUNDLES]
    if not all(f.is_file() for f in files):
        js_dir.mkdir(parents=True, exist_ok=True)
        subprocess.run(
            [
                "npm",
                "install",
                "--no-audit",
                "--no-fund",
                "--silent",
                "--prefix",
                str(js_dir),
                *VEGA,
            ],
            check=True,
        )
    return files


def expected_plots(repo: Path) -> list[dict]:
    """What each plot should show: {"id", "title", "x_label", "y_label", "runs"}."""
    out = subprocess.run(
        [DVC, "plots", "show", "--json"], cwd=repo, capture_output=True, text=True, check=True
    )
    shown = json.loads(out.stdout)
    if shown.get("errors"):
        raise SystemExit(f"dvc plots show reports errors: {shown['errors']}")
    plots = []
    for plot_id, (plot, *_) in shown["data"].items():
        spec = plot["content"]
        enc = spec["encoding"]
        plots.append(
            {
                "id": plot_id,
                "title": spec["title"],
                "x_label": enc["x"]["title"],
                "y_label": enc["y"]["title"],
                "runs": sorted({r["run"] for r in spec["data"]["values"] if "run" in r}),
            }
        )
    return plots


def render(repo: Path, out: Path, js_dir: Path) -> tuple[str, Path]:
    """(the DOM after the scripts ran, the screenshot) of `dvc plots show`'s page."""
    scripts = "\n".join(f'<script src="{f.as_uri()}"></script>' for f in vega_scripts(js_dir))
    template = out / "template.html"
    template.write_text(PAGE.replace("{scripts_here}", scripts))
    subprocess.run(
        [DVC, "plots", "show", "-o", str(out / "page"), "--html-template", str(template)],
        cwd=repo,
        check=True,
        capture_output=True,
    )
    page = (out / "page" / "index.html").as_uri()
    chromium = browser()
    with tempfile.TemporaryDirectory() as profile:
        flags = [*CHROMIUM_FLAGS, f"--user-data-dir={profile}"]
        dom = subprocess.run(
            [chromium, *flags, "--dump-dom", page],
            capture_output=True,
            text=True,
            check=True,
            timeout=120,
        ).stdout
        shot = out / "plots.png"
        subprocess.run(
            [chromium, *flags, "--window-size=1100,1500", f"--screenshot={shot}", page],
            capture_output=True,
            check=True,
            timeout=120,
        )
    return dom, shot


def check(plots: list[dict], dom: str, shot: Path) -> list[str]:
    """The failures: a plot not drawn, or drawn without its title, labels or runs."""
    failures = []
    texts = {html.unescape(t) for t in re.findall(r"<text[^>]*>([^<]*)</text>", dom)}
    n_svg = len(re.findall(r"<svg[^>]*class=\"marks\"", dom))
    if n_svg != len(plots):
        failures.append(f"{n_svg} plots drawn, dvc.yaml defines {len(plots)}")
    for p in plots:
        for what in ("title", "x_label", "y_label"):
            if p[what] not in texts:
                failures.append(f"{p['id']}: its {what} {p[what]!r} is not drawn")
        failures += [
            f"{p['id']}: run {r} is not in its legend" for r in p["runs"] if r not in texts
        ]
        if not p["runs"]:
            failures.append(f"{p['id']}: no run to plot")
    image = _read_png(shot)
    if (image < 250).any(axis=-1).mean() < 0.01:
        failures.append(f"{shot}: the screenshot is blank")
    return failures


def _read_png(path: Path) -> np.ndarray:
    import imageio.v3 as iio

    return np.asarray(iio.imread(path))[..., :3]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("repo", nargs="?", default=".", type=Path)
    ap.add_argument("--out", type=Path, help="keep the page and the screenshot here")
    ap.add_argument("--js-dir", type=Path, default=Path.home() / ".cache" / "hactvq" / "vega")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        plots = expected_plots(args.repo)
        dom, shot = render(args.repo.resolve(), out.resolve(), args.js_dir)
        failures = check(plots, dom, shot)
    for f in failures:
        print(f"FAIL {f}")
    if not failures:
        print(f"ok: {len(plots)} plots drawn with their titles, axis labels and runs")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
