"""How fast ``groomfit view`` and the report's 3D view load in a browser.

    groomfit demo                                    # writes demo-out/
    python benchmarks/bench_viewer.py demo-out [--out benchmarks/VIEWER.md]

For a run folder (the demo's: ~150K strands, 16 views): seconds to read the
run (``load_view_scene``), to start the server with the scene
(``serve``), and for headless Chromium (software WebGL, the same driver as
the browser tests: ``tests/browser.py``) to draw the page until strands show where the head is, for the default
strand count and more; then the report's offline page (``report.html`` with
its embedded ``report/scene.html``), and one click of the Refine panel's
Re-densify (the fitted guides densified again). Goal (issue 23): the page
loads within 10 s on 2 cores with the 150K-strand demo groom.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the groomfit CLI does (apps/cli.py)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.browser, from a checkout

from recon.viewer import load_view_scene, serve  # noqa: E402
from recon.viewer.redensify import RefineSettings  # noqa: E402
from recon.viewer.server import DEFAULT_MAX_STRANDS, stop  # noqa: E402
from tests.browser import free_port, hair_pixels, open_page, strands_drawn, why_not  # noqa: E402

COUNTS = (DEFAULT_MAX_STRANDS, 20000)


def _page(url: str, **kwargs) -> dict:
    page = open_page(url, until=strands_drawn, **kwargs)
    return {"draw_s": page.seconds, "errors": len(page.errors), "hair": hair_pixels(page.image)}


def main(run: Path, out: Path | None) -> list[dict]:
    if reason := why_not():
        raise SystemExit(f"cannot run the viewer benchmark: {reason}")
    rows = []
    for count in COUNTS:
        t = time.perf_counter()
        scene = load_view_scene(run)
        load_s = time.perf_counter() - t
        t = time.perf_counter()
        port = free_port()
        viewer = serve(scene, port=port, max_strands=count)
        serve_s = time.perf_counter() - t
        try:
            row = {"what": f"groomfit view, {count} strands drawn", "load_s": load_s,
                   "serve_s": serve_s, **_page(f"http://127.0.0.1:{port}")}  # fmt: skip
            if count == DEFAULT_MAX_STRANDS and scene.refine is not None:
                t = time.perf_counter()
                viewer.redensify(RefineSettings(wisps=300, stickiness=0.3, noise=0.1))
                row["redensify_s"] = time.perf_counter() - t
        finally:
            stop(viewer.server)
        rows.append(row)
        print(row, flush=True)
    report = run / "report.html"
    if report.is_file():
        row = {"what": "report.html, its offline 3D view",
               **_page(report.as_uri(), frame="iframe.scene")}  # fmt: skip
        rows.append(row)
        print(row, flush=True)
    if out:
        out.write_text(_table(run, len(scene.groom), rows))
        print(f"wrote {out}")
    return rows


def _table(run: Path, strands: int, rows: list[dict]) -> str:
    def f(row, key):
        return f"{row[key]:.1f}" if key in row else "-"

    load = os.getloadavg()[0]
    lines = [
        "# Viewer load times",
        "",
        f"`python benchmarks/bench_viewer.py {run.name}` on {platform.machine()}, "
        f"{os.cpu_count()} cores, headless Chromium with SwiftShader (software WebGL) on "
        f"the same cores; a run of {strands} strands. Load average when it ran: {load:.1f}. "
        "Goal (issue 23): the page loads within 10 s on 2 cores with the 150K-strand demo "
        "groom. *draw* is from opening the page until a screenshot shows strands (`tests.browser.strands_drawn`); *read* "
        "and *start* are the server's (`groomfit view` prints its URL after both).",
        "",
        "| page | read run (s) | start server (s) | draw in browser (s) | hair pixels "
        "| console errors | Re-densify click (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['what']} | {f(r, 'load_s')} | {f(r, 'serve_s')} | {f(r, 'draw_s')} "
                     f"| {r['hair']:.2f} | {r['errors']} | {f(r, 'redensify_s')} |")  # fmt: skip
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="a run folder of groomfit reconstruct")
    parser.add_argument("--out", type=Path, help="write the result table (markdown) here")
    args = parser.parse_args()
    main(args.run, args.out)
