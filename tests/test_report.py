"""The HTML report (forcectl.report): its data checked against the run, and the page in a real browser."""
from __future__ import annotations

import base64
import html
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("meshcat")
pytest.importorskip("plotly")

from forcectl.cli.main import main  # noqa: E402
from forcectl.report import REPORT_NAME, ReportError, load_run, report, run_events, write_report  # noqa: E402
from forcectl.report.plots import decimate_minmax  # noqa: E402
from forcectl.results.result import Result  # noqa: E402

# a short run whose arm visibly moves: the paper's circle (r = 5 cm) in 4 s instead of 40 s, 3 s of it
SHORT = ["--set", "timing.t_end=18", "--set", "reference.t_f=19", "-q"]


def _data(page: str) -> dict:
    m = re.search(r'<script type="application/json" id="forcectl-data">(.*?)</script>', page, re.S)
    assert m is not None
    return json.loads(m.group(1).replace("<\\/", "</"))


def _f32(s: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype=np.float32)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report") / "run"
    assert main(["run", "a465-paper", "--out", str(out), "--report", *SHORT]) == 0
    return out


def test_run_report_is_self_contained_and_holds_the_run(run_dir):
    path = run_dir / REPORT_NAME
    page = path.read_text(encoding="utf-8")
    size = path.stat().st_size
    assert 3e6 < size < 8e6  # two inlined libraries (~5.7 MB) and the data; well within an e-mail's limit
    # nothing is fetched: no external scripts, styles, images or fonts in the page's markup (the
    # libraries' own code is checked in the browser test, which fails on any network request)
    markup = re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S)
    assert not re.search(r'<script[^>]+src=', page)
    assert not re.search(r'<link[^>]+href=', markup)
    assert not re.search(r'(src|href)=["\']https?:', markup)
    assert "plotly.js v" in page and "MeshCat" in page
    doc = json.loads((run_dir / "metrics.json").read_text())
    for key in ("rms_delta_lambda", "rms_q_tilde", "rms_z"):  # the metrics of metrics.json, not recomputed
        assert f"{doc['metrics'][key]:.4g}" in page
    assert html.escape((run_dir / "scenario.yaml").read_text()) in page  # the resolved scenario, verbatim
    d = _data(page)
    assert {f["id"] for f in d["figures"]} == {"fig2", "fig3", "lyapunov", "overview"}


def test_scene_frames_follow_the_run(run_dir):
    """The 3D view's tool-tip geometry sits at the logged contact point x(t) at every display frame, and
    the force arrows start there with the logged force F at the stated scale (m/N)."""
    page = (run_dir / REPORT_NAME).read_text(encoding="utf-8")
    sc = _data(page)["scene"]
    r = load_run(run_dir).result
    t = np.asarray(sc["t"])
    assert 2 <= len(t) <= 1000 and t[0] == pytest.approx(r.t[0]) and t[-1] == pytest.approx(r.t[-1])
    k = np.clip(np.searchsorted(r.t, t + 1e-12, side="right") - 1, 0, len(r.t) - 1)
    tip = [o for o in sc["objects"] if o["path"].endswith("/tool_tip")]
    assert len(tip) == 1
    m = _f32(tip[0]["data"]).reshape(len(t), 3, 4)
    np.testing.assert_allclose(m[:, :, 3], r["x"][k], atol=2e-6)  # float32 of ~0.6 m
    np.testing.assert_allclose(np.einsum("kij,kil->kjl", m[:, :, :3], m[:, :, :3]),
                               np.broadcast_to(np.eye(3), (len(t), 3, 3)), atol=1e-5)  # rotations
    force = next(a for a in sc["arrows"] if a["shaft"].endswith("/force/shaft"))
    scale = sc["meta"]["force_scale_m_per_N"]
    np.testing.assert_allclose(_f32(force["tip"]).reshape(-1, 3), r["x"][k], atol=2e-6)
    F = _f32(force["vector"]).reshape(-1, 3) / scale
    push = np.asarray(r.meta["push_direction"])
    np.testing.assert_allclose(F @ push, r["lambda"][k, 0], rtol=1e-5, atol=1e-4)  # normal part: λ
    np.testing.assert_allclose(F[:, 1:], r["F"][k, 1:], atol=1e-4)  # the logged F_y, F_z
    assert r["lambda"][k, 0].min() > 20.0  # pushing all along
    # the largest desired force is drawn 0.25 m long
    desired = next(a for a in sc["arrows"] if a["shaft"].endswith("/force_desired/shaft"))
    assert np.linalg.norm(_f32(desired["vector"]).reshape(-1, 3), axis=1).max() == pytest.approx(0.25, rel=0.02)


def test_decimate_minmax_keeps_extremes_and_ends():
    t = np.linspace(0.0, 10.0, 100_001)
    y = np.sin(7 * t) + 0.01 * np.random.default_rng(1).standard_normal(t.size)
    y[54_321] = 5.0  # a one-sample spike
    td, yd = decimate_minmax(t, y, 1500)
    assert len(td) <= 1502 and np.all(np.diff(td) > 0)
    assert td[0] == t[0] and td[-1] == t[-1]
    assert yd.max() == 5.0 and yd.min() == y.min()
    short = np.arange(10.0)
    assert decimate_minmax(short, short, 1500)[0] is short  # nothing to decimate


def test_events_mark_saturation_spans_and_divergence():
    t = np.arange(10) * 0.01
    tau = np.zeros((10, 2))
    tau[3:6, 1] = -5.0  # at the limit for samples 3..5
    r = Result(t=t, signals={"tau": tau}, meta={"T": 0.01, "plant_model": {"torque_limits": [10.0, 5.0]},
                                                "status": "diverged",
                                                "divergence": {"time": 0.09, "quantity": "|q|", "value": 9.0}},
               events=[{"t": 0.01, "kind": "force_control", "detail": ""}], metrics={"saturated_time": 0.03})
    evs = run_events(r)
    assert [e["kind"] for e in evs] == ["force_control", "saturation", "diverged"]
    sat = evs[1]
    assert sat["t"] == pytest.approx(0.03) and sat["t_end"] == pytest.approx(0.06) and "[2]" in sat["detail"]
    assert evs[2]["t"] == pytest.approx(0.09)


def test_diverged_run_gets_a_report_with_the_divergence(tmp_path):
    from forcectl.errors import DivergenceError
    from forcectl.sim.experiment import run
    from forcectl.scenario import load_scenario

    out = tmp_path / "gains"
    with pytest.raises(DivergenceError):  # the paper's literal gains on the A465 model (docs/method.md §6)
        run(scenario=load_scenario("a465-paper-gains", ["timing.t_end=15.5"]), out=out, figures=False)
    page = write_report(out).read_text(encoding="utf-8")
    assert "diverged at t = 15.1" in page
    kinds = [e["kind"] for e in run_events(load_run(out).result)]
    assert kinds[-1] == "diverged"


def test_cli_report_errors_name_the_folder(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReportError, match="missing timeseries.csv, metrics.json, scenario.yaml"):
        report(tmp_path / "empty")


def test_compare_report_overlays_the_controllers(tmp_path, capsys):
    from forcectl.studies.compare import compare
    from forcectl.scenario import load_scenario

    out = tmp_path / "cmp"
    compare(scenario=load_scenario("a465-paper", ["timing.t_end=15.5"]),
            controllers=["hybrid_observer", "backward_difference"], out=out, figures=False)
    assert main(["report", str(out)]) == 0
    assert str(out / REPORT_NAME) in capsys.readouterr().out
    page = (out / REPORT_NAME).read_text(encoding="utf-8")
    d = _data(page)
    roots = [mk["root"] for mk in d["scene"]["markers"]]
    assert roots == ["/meshcat/robots/hybrid_observer", "/meshcat/robots/backward_difference"]
    names = [tr["name"] for tr in d["figures"][0]["figure"]["data"] if tr.get("showlegend")]
    assert names == ["hybrid_observer", "backward_difference"]
    assert "RMS |d_lambda| [N]" in page  # the compare table, with compare.csv's columns
    rows = (out / "compare.csv").read_text().splitlines()
    assert len(rows) == 3


# ----------------------------------------------------------------------------- a real browser
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader"]  # WebGL on the CPU (SwiftShader) with the GPU disabled


def _browser_or_skip():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e '.[test]')")
    if not Path(CHROMIUM).is_file():
        pytest.skip("no Chromium at /usr/bin/chromium (apt-get install chromium; .ci/run installs it)")
    return sync_playwright


def _png(b: bytes) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(b)).convert("RGB"), dtype=np.int16)


def test_report_in_headless_chromium(run_dir, tmp_path):
    """Loads with no console error; the 3D canvas is drawn (not blank); two slider times show the robot in
    different poses; the four plots are drawn."""
    sync_playwright = _browser_or_skip()
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch_persistent_context(str(tmp_path / "profile"), executable_path=CHROMIUM,
                                                       args=FLAGS, viewport={"width": 1280, "height": 900})
        try:
            page = browser.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda r: None if r.url.startswith(("file:", "data:", "blob:"))
                    else errors.append(f"network request {r.url}"))
            page.goto((run_dir / REPORT_NAME).as_uri(), timeout=240_000)
            page.wait_for_function("window.forcectlReport && window.forcectlReport.ready", timeout=60_000)
            n = page.evaluate("forcectlReport.frames")
            assert n > 100
            canvas = page.locator("#scene-pane canvas")
            box = canvas.bounding_box()
            assert box["width"] > 300 and box["height"] > 300

            def at(k: int) -> tuple[np.ndarray, dict]:
                page.evaluate(f"() => {{ const s = document.getElementById('slider'); s.value = {k};"
                              f" s.dispatchEvent(new Event('input')); }}")
                # drawn: the viewer's render loop cleared its dirty flag for this frame, then one more frame
                page.wait_for_function("() => !forcectlReport.viewer.needs_render", timeout=60_000)
                page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
                # the robot's screen region: its geometry's projected centres (three.js, from the viewer)
                region = page.evaluate("""() => {
                    const v = forcectlReport.viewer, cam = v.camera, el = v.renderer.domElement;
                    const root = v.scene_tree.find(["meshcat", "robot"]).object;
                    let xs = [], ys = [];
                    root.traverse(o => { if (o.isMesh) {
                        const p = o.position.clone().setFromMatrixPosition(o.matrixWorld).project(cam);
                        xs.push((p.x + 1) / 2 * el.clientWidth); ys.push((1 - p.y) / 2 * el.clientHeight); } });
                    return {x0: Math.min(...xs), x1: Math.max(...xs), y0: Math.min(...ys), y1: Math.max(...ys),
                            slider: +document.getElementById('slider').value,
                            label: document.getElementById('tlabel').textContent}; }""")
                shot = canvas.screenshot()
                (tmp_path / f"frame{k}.png").write_bytes(shot)  # kept for a person to look at
                return _png(shot), region

            img0, reg0 = at(0)
            img1, reg1 = at(n - 1)
            assert reg0["slider"] == 0 and reg1["slider"] == n - 1 and reg0["label"] != reg1["label"]
            # not blank: many colours and a spread of brightness
            assert len(np.unique(img0.reshape(-1, 3), axis=0)) > 200 and img0.std() > 10
            # the robot moved: compare the region both poses cover (padded)
            x0 = int(max(0, min(reg0["x0"], reg1["x0"]) - 30))
            x1 = int(min(img0.shape[1], max(reg0["x1"], reg1["x1"]) + 30))
            y0 = int(max(0, min(reg0["y0"], reg1["y0"]) - 30))
            y1 = int(min(img0.shape[0], max(reg0["y1"], reg1["y1"]) + 30))
            assert x1 - x0 > 50 and y1 - y0 > 50
            diff = np.abs(img0[y0:y1, x0:x1] - img1[y0:y1, x0:x1]).sum(axis=2) > 30
            assert diff.sum() > 200, f"only {diff.sum()} pixels changed in the robot's region"
            # the rest of the canvas outside the robot's region hardly changes (it is the same scene)
            mask = np.ones(img0.shape[:2], dtype=bool)
            mask[y0:y1, x0:x1] = False
            outside = (np.abs(img0 - img1).sum(axis=2) > 30)[mask]
            assert outside.mean() < 0.02
            # the plots: four Plotly figures, each with its SVG drawn and the cursor moved to the last time
            assert page.locator(".plotdiv .main-svg").count() >= 4
            assert page.evaluate("() => document.querySelectorAll('.plotdiv').length") == 4
            t_last = page.evaluate("forcectlReport.times[forcectlReport.frames - 1]")
            x_cursor = page.evaluate("""() => { const d = document.getElementById('plot-lyapunov');
                return d.layout.shapes.find(s => s.name === 'cursor').x0; }""")
            assert x_cursor == pytest.approx(t_last, abs=1e-6)
        finally:
            browser.close()
    assert errors == []
