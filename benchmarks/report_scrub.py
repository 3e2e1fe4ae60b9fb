"""Time per step of the HTML report's time line, in headless Chromium: the page as it is against the
same page moving a Plotly cursor shape in every figure at each step (what the report did before).

    python benchmarks/report_scrub.py [RUN_DIR]

Without RUN_DIR it simulates the 40 s ``a465-paper`` run into a temporary folder. Each step is
``setFrame(k)`` (robot, arrows, readout, cursor overlays) plus one render of the 3D view, timed in
the page (performance.now); "with relayout" adds ``Plotly.relayout`` of a cursor shape in each
figure. Interleaved, 60 steps of each; medians and their ratio. Needs Chromium at /usr/bin/chromium
and playwright (the test extra).
"""
from __future__ import annotations

import shutil
import statistics
import sys
import tempfile
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--enable-unsafe-swiftshader"]

STEPS = """async (withRelayout) => {
    const f = forcectlReport, n = f.frames, divs = Array.from(document.querySelectorAll('.plotdiv'));
    if (withRelayout) for (const d of divs) if (!(d.layout.shapes || []).some(s => s.name === 'bench'))
        await Plotly.relayout(d, {shapes: (d.layout.shapes || []).concat([{type: 'line', name: 'bench',
            xref: 'x', yref: 'paper', x0: 0, x1: 0, y0: 0, y1: 1}])});
    const ms = [];
    for (let i = 0; i < 60; i++) {
        const k = Math.round((i + 0.5) * (n - 1) / 60), t = f.times[k];
        const t0 = performance.now();
        f.setFrame(k);
        if (withRelayout) for (const d of divs) {
            const j = d.layout.shapes.findIndex(s => s.name === 'bench'), u = {};
            u['shapes[' + j + '].x0'] = t; u['shapes[' + j + '].x1'] = t;
            Plotly.relayout(d, u);
        }
        f.viewer.render();
        ms.push(performance.now() - t0);
        await new Promise(r => requestAnimationFrame(r));
    }
    return ms; }"""


def main() -> int:
    from playwright.sync_api import sync_playwright

    from forcectl.cli.main import main as cli

    tmp = None
    if len(sys.argv) > 1:
        run_dir = Path(sys.argv[1])
    else:
        tmp = Path(tempfile.mkdtemp())
        run_dir = tmp / "a465-paper"
        cli(["run", "a465-paper", "--out", str(run_dir), "--no-figures", "-q"])
    from forcectl.report import write_report

    page_path = write_report(run_dir)
    try:
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(tempfile.mkdtemp(), executable_path="/usr/bin/chromium",
                                                       args=FLAGS, viewport={"width": 1280, "height": 900})
            page = ctx.new_page()
            page.goto(page_path.as_uri(), timeout=240_000)
            page.wait_for_function("window.forcectlReport && window.forcectlReport.ready", timeout=120_000)
            now, old = [], []
            for _ in range(3):  # interleaved: the machine's load hits both alike
                now += page.evaluate(STEPS, False)
                old += page.evaluate(STEPS, True)
            ctx.close()
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    a, b = statistics.median(now), statistics.median(old)
    print(f"per step, median of {len(now)}: {a:.1f} ms as it is, {b:.1f} ms with a Plotly relayout per figure "
          f"(ratio {b / a:.1f}x); max {max(now):.1f} / {max(old):.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
