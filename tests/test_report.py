"""The HTML report (forcectl.report): its data checked against the run, and the page in a real browser."""
from __future__ import annotations

import base64
import csv
import html
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("meshcat")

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
    assert 2e6 < size < 5e6  # two inlined libraries (~2.3 MB: meshcat, plotly.js basic) and the data
    # nothing is fetched: no external scripts, styles, images or fonts in the page's markup (the
    # libraries' own code is checked in the browser test, which fails on any network request)
    markup = re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S)
    assert not re.search(r'<script[^>]+src=', page)
    assert not re.search(r'<link[^>]+href=', markup)
    assert not re.search(r'(src|href)=["\']https?:', markup)
    assert "plotly.js (basic - minified) v" in page and "MeshCat" in page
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


def _csv_columns(path: Path) -> dict[str, np.ndarray]:
    """timeseries.csv read with the csv module alone: column name → float array."""
    import csv

    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def _arr(v) -> np.ndarray:
    return _f32(v["bdata"]) if isinstance(v, dict) else np.asarray(v, float)


def _readout_rows(run_dir: Path) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """The frame times, the readout's numbers per frame (λ₁, λ_d,1, ‖x − x_d‖) and the CSV row each frame shows."""
    d = _data((run_dir / REPORT_NAME).read_text(encoding="utf-8"))
    t = np.asarray(d["scene"]["t"])
    (name, v), = d["values"].items()
    vals = {"lambda": _arr(v["lambda"][0]), "lambda_d": _arr(v["lambda_d"][0]), "ex": _arr(v["ex"])}
    csv_t = _csv_columns(run_dir / "timeseries.csv")["t"]
    k = np.array([np.flatnonzero(csv_t <= tf + 1e-9)[-1] for tf in t])  # the last sample at or before the frame
    return t, vals, k


def test_readout_numbers_are_the_csv_values_at_each_frame(run_dir):
    """λ, λ_d and ‖x − x_d‖ shown beside the 3D view at every display frame are timeseries.csv's λ, λ_d and
    the norm of its (x, y, z) − (xd, yd, zd) at the last sample at or before the frame (float32)."""
    t, vals, k = _readout_rows(run_dir)
    c = _csv_columns(run_dir / "timeseries.csv")
    assert len(t) > 100 and len(set(k)) == len(k)  # distinct samples: the numbers move with the slider
    np.testing.assert_allclose(vals["lambda"], c["lambda"][k], rtol=2e-7, atol=1e-6)
    np.testing.assert_allclose(vals["lambda_d"], c["lambda_d"][k], rtol=2e-7, atol=1e-6)
    ex = np.sqrt((c["x"] - c["xd"]) ** 2 + (c["y"] - c["yd"]) ** 2 + (c["z"] - c["zd"]) ** 2)[k]
    np.testing.assert_allclose(vals["ex"], ex, rtol=1e-6, atol=1e-12)
    assert np.ptp(vals["lambda_d"]) > 1.0 and np.ptp(vals["ex"]) > 0  # the readout is not constant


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


# ----------------------------------------------------------------------------- geometry, colours, panels
def test_meshes_resolve_through_the_installed_package_and_dist_urls():
    """``package://example-robot-data/...`` (the UR5's URDF) is found in the package's share folder above
    the URDF, and ``example-robot-data://...`` (DIST://) names the same file."""
    from forcectl.model.robot import load_robot
    from forcectl.report.scene import _visual_model, resolve_mesh

    robot = load_robot("ur5")
    urdf = Path(robot.source)
    via_package = resolve_mesh("package://example-robot-data/robots/ur_description/meshes/ur5/visual/base.dae", urdf)
    via_dist = resolve_mesh("example-robot-data://robots/ur_description/meshes/ur5/visual/base.dae", urdf)
    assert via_package is not None and via_package.is_file() and via_package == via_dist
    assert resolve_mesh("package://no-such-package/x.stl", urdf) is None
    g = _visual_model(robot)
    assert g.source == "urdf" and g.missing == []
    names = [o.name for o in g.model.geometryObjects]
    assert sum(n.endswith("_link_0") for n in names) == 7 and "tool_tip" in names and "tool" in names  # base + 6


def test_a_missing_mesh_is_named_and_the_arm_still_drawn(tmp_path):
    from conftest import PLANAR_URDF, make_planar
    from forcectl.report.scene import RobotTrack, _visual_model, build_scene

    urdf = PLANAR_URDF.replace('<link name="l2">', '<link name="l2"><visual><geometry><box size="0.05 0.05 0.3"/>'
                               '</geometry></visual>').replace(
        '<link name="l1">', '<link name="l1"><visual><geometry><mesh filename="package://nowhere/l1.stl"/>'
                            '</geometry></visual>')
    (tmp_path / "planar2.urdf").write_text(urdf)
    robot = make_planar(str(tmp_path / "planar2.urdf"))
    g = _visual_model(robot)
    assert g.source == "urdf" and g.missing == ["package://nowhere/l1.stl"]
    names = [o.name for o in g.model.geometryObjects]
    assert "l2_0" in names and any(n.startswith("link_") for n in names)  # the box, and the arm as primitives
    t = np.linspace(0.0, 1.0, 11)
    q = np.tile([0.3, 1.2], (11, 1))
    x = np.tile([0.5, 0.0, 0.3], (11, 1))
    F = np.tile([1.0, 0.0, 0.0], (11, 1))
    sc = build_scene([RobotTrack(robot=robot, t=t, q=q, x=x, F=F, Fd=F)],
                     {"type": "plane", "normal": [-1.0, 0, 0], "point": [0.5, 0, 0]}, x)
    assert sc.missing == ["package://nowhere/l1.stl"] and "not found" in sc.geometry_source


@pytest.mark.parametrize("name", ["a465-paper", "a465-groove", "a465-bowl", "a465-pipe", "panda-ball"])
def test_surfaces_are_drawn_as_themselves(name):
    """Every vertex of the drawn surface lies on the scenario's surface (hand-evaluated equations); a
    groove's half-planes lie on the free side of each other and meet at the edge; the bowl keeps the
    part of its sphere below the rim and holds the path."""
    from forcectl.report.scene import surface_mesh
    from forcectl.scenario import load_scenario
    from forcectl.sim.experiment import build

    sc = load_scenario(name)
    t0 = sc.timing.t_start
    exp = build(load_scenario(name, [f"timing.t_end={t0 + 0.1}"]))
    s = sc.surface.model_dump(mode="json")
    path = np.array([exp.reference.cartesian(t) for t in np.linspace(sc.reference.t_i, sc.reference.t_f, 200)])
    assert path.shape == (200, 3)
    # toward the free side: minus the direction the robot pushes (for a plane its normal)
    free = -np.asarray(exp.meta["push_direction"], float)
    meshes = surface_mesh(s, path, free / np.linalg.norm(free), 0.4)
    assert meshes
    for _, v, f in meshes:
        assert f.min() >= 0 and f.max() < len(v) and len(f) >= 2
    if s["type"] == "plane":
        n = np.asarray(s["normal"]) / np.linalg.norm(s["normal"])
        np.testing.assert_allclose((meshes[0][1] - s["point"]) @ n, 0.0, atol=1e-12)
    elif s["type"] == "planes":
        N = np.asarray(s["normals"], float)
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        P = np.asarray(s["points"], float)
        assert len(meshes) == 2
        for i, (_, v, _) in enumerate(meshes):
            np.testing.assert_allclose((v - P[i]) @ N[i], 0.0, atol=1e-12)  # on its own plane
            assert ((v - P[1 - i]) @ N[1 - i]).min() > -1e-12  # on the free side of the other
            assert ((v - P[1 - i]) @ N[1 - i]).max() > 0.05  # reaching out from the edge
        edge0 = meshes[0][1][np.abs((meshes[0][1] - P[1]) @ N[1]) < 1e-12]
        assert len(edge0) >= 2  # the two half-planes share the edge
    elif s["type"] == "sphere":
        d = np.linalg.norm(meshes[0][1] - s["center"], axis=1)
        np.testing.assert_allclose(d, s["radius"], rtol=1e-12)
        if not s.get("outside", True):  # the bowl: open above the path, the whole path inside its cap
            o = free / np.linalg.norm(free)
            h = (meshes[0][1] - s["center"]) @ o
            assert h.max() >= ((path - s["center"]) @ o).max() - 1e-9 and h.max() < s["radius"] * 0.999
    elif s["type"] == "cylinder":
        a = np.asarray(s["axis"], float) / np.linalg.norm(s["axis"])
        r = meshes[0][1] - s["point"]
        np.testing.assert_allclose(np.linalg.norm(r - np.outer(r @ a, a), axis=1), s["radius"], rtol=1e-12)


def test_the_camera_frames_the_task():
    """The target is the centre of the task's bounding box, every task point is inside the field of
    view, and the view is 45° off the surface normal (the path seen from the free side, the force
    arrow along the normal seen from aside)."""
    from forcectl.report.scene import VIEW_FOV_DEG, camera_view

    rng = np.random.default_rng(3)
    pts = np.array([0.6, 0.0, 0.5]) + 0.05 * rng.standard_normal((50, 3))
    n = np.array([-1.0, 0.0, 0.0])
    eye, target = camera_view(pts, n)
    np.testing.assert_allclose(target, 0.5 * (pts.min(0) + pts.max(0)))
    view = (eye - target) / np.linalg.norm(eye - target)
    assert float(view @ n) == pytest.approx(np.cos(np.radians(45.0)))
    assert view[2] > 0  # from above
    d = pts - eye
    ang = np.degrees(np.arccos((d @ -view) / np.linalg.norm(d, axis=1)))
    assert ang.max() < VIEW_FOV_DEG / 2


def test_panels_and_colours_for_any_number():
    from forcectl.report.plots import controller_colours, panel_letter

    assert [panel_letter(i) for i in (0, 13, 25, 26, 27)] == ["a", "n", "z", "aa", "ab"]
    cs = controller_colours(30)
    assert len(set(cs)) == 30 and cs[:8] == controller_colours(8)
    assert not {"#d62728", "#2ca02c", "#ff7f0e"} & set(cs)


# ----------------------------------------------------------------------------- a real browser
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader"]  # WebGL on the CPU (SwiftShader) with the GPU disabled


def _missing(reason: str):
    """In CI (``CI`` set, .ci/run installs Chromium) a missing browser fails the test; elsewhere it skips."""
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("playwright is not installed (pip install -e '.[test]')")
    if not Path(CHROMIUM).is_file():
        _missing("no Chromium at /usr/bin/chromium (apt-get install chromium; .ci/run installs it)")
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(tmp_path_factory.mktemp("profile")), executable_path=CHROMIUM,
                                                   args=FLAGS, viewport={"width": 1280, "height": 900})
        try:
            yield ctx
        finally:
            ctx.close()


def _open(browser, path: Path, report_ready: bool = True):
    page = browser.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("request", lambda r: None if r.url.startswith(("file:", "data:", "blob:"))
            else errors.append(f"network request {r.url}"))
    page.goto(path.as_uri(), timeout=240_000)
    if report_ready:
        page.wait_for_function("window.forcectlReport && window.forcectlReport.ready", timeout=120_000)
    return page, errors


def _png(b: bytes) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(b)).convert("RGB"), dtype=np.int16)


def _drawn(page) -> None:
    """The viewer's render loop cleared its dirty flag, then one more frame."""
    page.wait_for_function("() => !forcectlReport.viewer.needs_render", timeout=60_000)
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


_POSE = """(k) => {
    const f = forcectlReport, v = f.viewer, cam = v.camera, el = v.renderer.domElement;
    const root = v.scene_tree.find(f.markers[k].root.split('/').filter(s => s.length)).object;
    root.updateMatrixWorld(true);
    let pts = [], xs = [], ys = [];
    root.traverse(o => { if (o.isMesh && o.visible && !o.parent.name.startsWith('force')) {
        const p = o.position.clone().setFromMatrixPosition(o.matrixWorld);
        pts.push([p.x, p.y, p.z]);
        const s = p.clone().project(cam);
        xs.push((s.x + 1) / 2 * el.clientWidth); ys.push((1 - s.y) / 2 * el.clientHeight); } });
    return {pts: pts, x0: Math.min(...xs), x1: Math.max(...xs), y0: Math.min(...ys), y1: Math.max(...ys),
            visible: root.visible, slider: +document.getElementById('slider').value,
            label: document.getElementById('tlabel').textContent}; }"""


def check_report_page(page, errors: list[str], tmp_path: Path, track: int = 0, min_move: float = 1e-3) -> None:
    """No console error or network request; the 3D canvas shows the scene (against the background alone);
    the robot shown moves between the first and the last frame, in 3D and on screen; every figure's
    cursor overlay sits at the last time."""
    n = page.evaluate("forcectlReport.frames")
    assert n >= 2
    canvas = page.locator("#scene-pane canvas")
    box = canvas.bounding_box()
    assert box["width"] > 300 and box["height"] > 300

    def at(k: int):
        page.evaluate(f"() => {{ const s = document.getElementById('slider'); s.value = {k};"
                      f" s.dispatchEvent(new Event('input')); }}")
        page.wait_for_function(f"() => +document.getElementById('slider').value === {k} && "
                               f"document.getElementById('tlabel').textContent === "
                               f"'t = ' + forcectlReport.times[{k}].toFixed(3) + ' s'", timeout=60_000)
        _drawn(page)
        shot = canvas.screenshot()
        (tmp_path / f"frame{k}.png").write_bytes(shot)  # kept for a person to look at
        return _png(shot), page.evaluate(_POSE, track)

    img0, pose0 = at(0)
    img1, pose1 = at(n - 1)
    assert pose0["visible"] and pose0["label"] != pose1["label"]
    # not blank: the scene against the background alone (everything under /meshcat hidden)
    page.evaluate("() => { const v = forcectlReport.viewer; v.scene_tree.find(['meshcat']).object.visible = false;"
                  " v.set_dirty(); }")
    _drawn(page)
    bg = _png(canvas.screenshot())
    page.evaluate("() => { const v = forcectlReport.viewer; v.scene_tree.find(['meshcat']).object.visible = true;"
                  " v.set_dirty(); }")
    _drawn(page)
    assert (np.abs(img1 - bg).sum(axis=2) > 30).mean() > 0.01, "the canvas shows nothing but its background"
    # the pose follows the cursor: the robot's geometry moved, and so did pixels in its screen region
    p0, p1 = np.asarray(pose0["pts"]), np.asarray(pose1["pts"])
    assert p0.shape == p1.shape and len(p0) >= 2
    move = float(np.max(np.linalg.norm(p0 - p1, axis=1)))
    assert move > min_move, f"the robot moved {move:.2e} m between the first and the last frame"
    x0 = int(max(0, min(pose0["x0"], pose1["x0"]) - 30))
    x1 = int(min(img0.shape[1], max(pose0["x1"], pose1["x1"]) + 30))
    y0 = int(max(0, min(pose0["y0"], pose1["y0"]) - 30))
    y1 = int(min(img0.shape[0], max(pose0["y1"], pose1["y1"]) + 30))
    assert x1 - x0 > 20 and y1 - y0 > 20, "the robot is out of view"
    diff = np.abs(img0[y0:y1, x0:x1] - img1[y0:y1, x0:x1]).sum(axis=2) > 30
    assert diff.sum() > 20, f"only {diff.sum()} pixels changed in the robot's region"
    # the plots: every figure drawn, its cursor overlay at the last time and shown
    figs = page.evaluate("() => Array.from(document.querySelectorAll('.plotdiv')).map(d => d.id.slice(5))")
    assert figs and page.locator(".plotdiv .main-svg").count() >= len(figs)
    t_last = page.evaluate("forcectlReport.times[forcectlReport.frames - 1]")
    for fid in figs:
        assert page.evaluate(f"forcectlReport.cursorX('{fid}')") == pytest.approx(t_last, abs=1e-6)
    assert page.evaluate("() => Array.from(document.querySelectorAll('.cursor')).some(c => c.style.display === "
                         "'block')")
    assert errors == []


def test_report_in_headless_chromium(run_dir, browser, tmp_path):
    """The A465 run: loads with no console error; the 3D canvas is drawn; two slider times show the robot in
    different poses; the four plots are drawn with their cursors; the rest of the canvas hardly changes."""
    page, errors = _open(browser, run_dir / REPORT_NAME)
    try:
        check_report_page(page, errors, tmp_path, min_move=0.01)
        assert page.evaluate("() => document.querySelectorAll('.plotdiv').length") == 4
        # the readout at the last frame: the numbers of the CSV row it shows, as the page prints them
        cells = page.evaluate("() => Array.from(document.querySelectorAll('#readout td')).map(e => e.textContent)")
        n = page.evaluate("forcectlReport.frames")
        _, _, k = _readout_rows(run_dir)
        c = _csv_columns(run_dir / "timeseries.csv")
        kk = k[n - 1]
        assert cells[0] == f"{c['lambda'][kk]:.2f}" and cells[1] == f"{c['lambda_d'][kk]:.2f}"
        ex = float(np.sqrt((c["x"][kk] - c["xd"][kk]) ** 2 + (c["y"][kk] - c["yd"][kk]) ** 2
                           + (c["z"][kk] - c["zd"][kk]) ** 2))
        assert float(cells[2].split()[0]) == pytest.approx(ex, rel=6e-3)  # toExponential(2)
        assert page.locator("#robot-select").count() == 0 and page.locator("#scene-note").count() == 0
    finally:
        page.close()


@pytest.fixture(scope="module")
def full_run_dir(tmp_path_factory) -> Path:
    """The paper's 40 s run (t = 15 … 55 s), as ``forcectl run a465-paper --report`` writes it."""
    out = tmp_path_factory.mktemp("report40") / "run"
    assert main(["run", "a465-paper", "--out", str(out), "--report", "--no-figures", "-q"]) == 0
    return out


def test_scrubbing_a_40_s_run_takes_at_most_50_ms_a_step(full_run_dir, browser):
    """A time step (the robot's transforms, the arrows, the readout, the plots' cursors, and the 3D view
    rendered) takes ≤ 50 ms of the page's time (median of 40 steps across the run); slider input events
    are coalesced to one step per frame, and no figure is redrawn while scrubbing."""
    page, errors = _open(browser, full_run_dir / REPORT_NAME)
    try:
        assert page.evaluate("forcectlReport.times[forcectlReport.frames - 1] - forcectlReport.times[0]") == \
            pytest.approx(40.0, abs=0.01)
        stats = page.evaluate("""async () => {
            const f = forcectlReport, n = f.frames, s = document.getElementById('slider');
            let redraws = 0;
            document.querySelectorAll('.plotdiv').forEach(d => d.on('plotly_afterplot', () => redraws++));
            const ms = [];
            for (let i = 0; i < 40; i++) {
                const t0 = performance.now();
                f.setFrame(Math.round((i + 0.5) * (n - 1) / 40));
                f.viewer.render();
                ms.push(performance.now() - t0);
            }
            const before = f.steps;
            for (let i = 0; i < 10; i++) { s.value = 10 * i; s.dispatchEvent(new Event('input')); }
            await new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)));
            ms.sort((a, b) => a - b);
            return {median: ms[20], max: ms[39], steps: f.steps - before, slider: +s.value, redraws: redraws}; }""")
        print(f"scrubbing: median {stats['median']:.1f} ms, max {stats['max']:.1f} ms per step")
        assert stats["median"] <= 50.0, stats
        assert stats["steps"] == 1 and stats["slider"] == 90  # ten input events, one step, at the last value
        assert stats["redraws"] == 0
        assert errors == []
    finally:
        page.close()


def _short(name: str) -> list[str]:
    from forcectl.scenario import load_scenario

    sc = load_scenario(name)  # 1.5 s from the later of the start and the reference's start (after an approach)
    return ["--set", f"timing.t_end={max(sc.timing.t_start, sc.reference.t_i) + 1.5}"]


@pytest.mark.parametrize("name", __import__("forcectl.scenario", fromlist=["builtin_scenarios"]).builtin_scenarios())
def test_every_builtin_scenario_gets_a_working_report(name, browser, tmp_path):
    """``forcectl run NAME --report`` (1.5 s of it) for every built-in and gallery scenario: any number of
    joints and constraints, every robot; the page works in the browser (see :func:`check_report_page`)."""
    out = tmp_path / "run"
    code = main(["run", name, "--out", str(out), "--report", "--no-figures", "-q", *_short(name)])
    assert code in (0, 1)  # 1: a465-paper-gains diverges by design (its report shows where)
    d = _data((out / REPORT_NAME).read_text(encoding="utf-8"))
    r = load_run(out).result
    n, m = r["q"].shape[1], r["lambda"].shape[1]
    titles = [a["text"] for a in d["figures"][0]["figure"]["layout"]["annotations"] if ")" in a["text"]]
    assert len(titles) == 2 * n  # Fig. 2: a panel per joint and error
    assert len(d["values"][next(iter(d["values"]))]["lambda"]) == m  # every λ_i in the readout
    if load_run(out).scenario.robot.model in ("ur5", "panda"):
        assert d["scene"]["geometry"] == "URDF meshes" and d["scene"]["missing"] == []
    page, errors = _open(browser, out / REPORT_NAME)
    try:
        check_report_page(page, errors, tmp_path, min_move=1e-4)
        if m > 1:
            assert page.evaluate("() => document.querySelector('#readout tr').textContent").count("λ") == 2 * m
    finally:
        page.close()


def test_compare_report_shows_one_robot_at_a_time_with_every_path(tmp_path, browser):
    from forcectl.studies.compare import compare
    from forcectl.scenario import load_scenario

    out = tmp_path / "cmp"
    names = ["hybrid_observer", "backward_difference", "dirty_derivative"]
    compare(scenario=load_scenario("a465-paper", ["timing.t_end=17", "reference.t_f=18"]), controllers=names,
            out=out, figures=False, workers=1)
    assert main(["report", str(out)]) == 0
    d = _data((out / REPORT_NAME).read_text(encoding="utf-8"))
    assert [mk["label"] for mk in d["scene"]["markers"]] == names
    colours = [mk["colour"] for mk in d["scene"]["markers"]]
    assert len(set(colours)) == 3
    page, errors = _open(browser, out / REPORT_NAME)
    try:
        assert page.locator("#robot-select option").count() == 3
        vis = "() => forcectlReport.markers.map(mk => forcectlReport.viewer.scene_tree.find(" \
              "mk.root.split('/').filter(s => s.length)).object.visible)"
        paths = "() => forcectlReport.markers.map(mk => forcectlReport.viewer.scene_tree.find(" \
                "mk.traced.split('/').filter(s => s.length)).object.visible)"
        assert page.evaluate(vis) == [True, False, False]
        page.select_option("#robot-select", "2")
        assert page.evaluate(vis) == [False, False, True]
        assert page.evaluate(paths) == [True, True, True]  # every controller's traced path, always
        check_report_page(page, errors, tmp_path, track=2, min_move=0.01)
    finally:
        page.close()


def test_study_report_opens_in_chromium(tmp_path, browser):
    """The study report (figures as images, tables): no console error, every image decoded."""
    from forcectl.studies.study import load_study
    from forcectl.studies.sweep import run_study

    p = tmp_path / "tiny.yaml"
    p.write_text("name: tiny\ndescription: Two short runs.\nbase: a465-paper\nset: ['timing.t_end=15.5']\n"
                 "samples: 2\nseed: 1\naxes:\n  model_error.plant.damping: {uniform: [0.5, 1.5]}\n")
    run_study(load_study(p), out=tmp_path / "s", workers=1, progress=False)
    path = report(tmp_path / "s")
    page, errors = _open(browser, path, report_ready=False)
    try:
        page.wait_for_load_state("load")
        imgs = page.evaluate("() => Array.from(document.images).map(i => i.complete && i.naturalWidth > 0)")
        assert imgs and all(imgs)
        assert errors == []
    finally:
        page.close()


# ----------------------------------------------------------------------------- the plots' data, on hand-made runs
def _hand_result(N=50, n=3, m=1, seed=0, t0=15.0, T=0.007, meta=None, events=None):
    """A run of N samples with every signal the report reads, random values (V, ‖x‖ positive)."""
    rng = np.random.default_rng(seed)
    t = t0 + T * np.arange(N)
    q = np.array([0.1, 0.5, -0.3, 0.2, 0.1, 0.0, 0.3] * 3)[:n] + 0.01 * np.cumsum(rng.normal(size=(N, n)), axis=0)
    x = np.array([0.626, 0.0, 0.55]) + 0.001 * rng.normal(size=(N, 3))
    sig = {"q": q, "qd": q + 1e-3 * rng.normal(size=(N, n)), "qhat": q + 1e-4 * rng.normal(size=(N, n)),
           "qdot": rng.normal(size=(N, n)), "qdot_o": rng.normal(size=(N, n)), "x": x,
           "xd": x + 1e-3 * rng.normal(size=(N, 3)), "lambda": 40 + rng.normal(size=(N, m)),
           "lambda_d": 40 + np.linspace(0, 5, N)[:, None] + np.arange(m)[None, :],
           "phi": 1e-5 * rng.normal(size=(N, m)), "tau": rng.normal(size=(N, n)),
           "lambda_meas": 40 + rng.normal(size=(N, m)), "F": rng.normal(size=(N, 3)), "F_t": np.abs(rng.normal(size=N)),
           "F_d": rng.normal(size=(N, 3)), "q_meas": q + 1e-5 * rng.normal(size=(N, n)),
           "V": np.exp(rng.normal(size=N)), "norm_x": np.exp(rng.normal(size=N))}
    meta = {"scenario": "hand", "status": "ok", "T": T, **(meta or {})}
    return Result(t=t, signals=sig, meta=meta, events=list(events or []))


def _f4(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32)


def _panels(layout: dict) -> dict[str, dict]:
    """Axis suffix ("", "2", …) → {"title", "ylabel", "xaxis", "yaxis"}: each panel's title is the annotation
    placed at its x domain's left end, just above its y domain (where a reader sees it)."""
    out = {}
    for key in layout:
        if key.startswith("xaxis"):
            sfx = key[len("xaxis"):]
            xa, ya = layout[key], layout[f"yaxis{sfx}"]
            (title,) = [a["text"] for a in layout["annotations"] if a.get("xref") == "paper"
                        and a["x"] == xa["domain"][0] and abs(a["y"] - (ya["domain"][1] + 0.01)) < 1e-12]
            out[sfx] = {"title": title, "ylabel": ya["title"]["text"], "xaxis": xa, "yaxis": ya}
    return out


def _traces_by_panel(fig: dict) -> dict[str, list[dict]]:
    """Panel title → its traces (a trace's axes ``x<k>``/``y<k>`` name the panel)."""
    panels = _panels(fig["layout"])
    out: dict[str, list[dict]] = {p["title"]: [] for p in panels.values()}
    for tr in fig["data"]:
        sfx = tr["xaxis"][1:]
        assert tr["yaxis"] == "y" + sfx  # x and y axes of the same panel
        out[panels[sfx]["title"]].append(tr)
    return out


def test_run_figures_trace_the_signals_under_their_panel_titles():
    """Fig. 2: q̃ᵢ = qᵢ − q_d,ᵢ under "a) tracking error q̃1" …, zᵢ = qᵢ − q̂ᵢ under "d) observation error z1" …;
    Fig. 3: x̃ and the measured and desired force; the Lyapunov plot and the overview over the whole run;
    every value the float32 of the signal at its time (no decimation below 1500 samples)."""
    from forcectl.report.plots import run_figures

    r = _hand_result(meta={"plot_window": (15.05, 15.25)})
    sel = (r.t >= 15.05 - 1e-9) & (r.t <= 15.25 + 1e-9)
    figs = {f["id"]: f for f in run_figures(r, [])}
    assert [f["id"] for f in run_figures(r, [])] == ["fig2", "fig3", "lyapunov", "overview"]
    assert figs["fig2"]["title"] == "Fig. 2 — tracking and observation errors in joint coordinates"
    assert figs["fig3"]["title"] == "Fig. 3 — Cartesian tracking errors and contact forces"
    assert figs["lyapunov"]["title"] == "Lyapunov function and state norm"
    assert figs["overview"]["title"] == "The whole run: contact force, distance to the surface, torques"
    by = _traces_by_panel(figs["fig2"]["figure"])
    assert list(by) == ["a) tracking error q̃1", "d) observation error z1", "b) tracking error q̃2",
                        "e) observation error z2", "c) tracking error q̃3", "f) observation error z3"]
    ylabels = [p["ylabel"] for p in _panels(figs["fig2"]["figure"]["layout"]).values()]
    assert ylabels == ["q̃1 [rad]", "z1 [rad]", "q̃2 [rad]", "z2 [rad]", "q̃3 [rad]", "z3 [rad]"]
    for i in range(3):
        (tr,) = by[f"{'abc'[i]}) tracking error q̃{i + 1}"]
        assert np.array_equal(tr["x"], _f4(r.t[sel])) and np.array_equal(tr["y"], _f4((r["q"] - r["qd"])[sel, i]))
        assert tr["name"] == f"q̃{i + 1}" and tr["showlegend"] is False
        (tr,) = by[f"{'def'[i]}) observation error z{i + 1}"]
        assert np.array_equal(tr["y"], _f4((r["q"] - r["qhat"])[sel, i])) and tr["name"] == f"z{i + 1}"
        assert tr["x"].dtype == np.float32 and tr["type"] == "scatter" and tr["mode"] == "lines"
    by = _traces_by_panel(figs["fig3"]["figure"])
    assert list(by) == [t for i, c in enumerate("xyz")
                        for t in (f"{'abc'[i]}) tracking error {c}\u0303", f"{'def'[i]}) force F{c}")]
    ylabels = [p["ylabel"] for p in _panels(figs["fig3"]["figure"]["layout"]).values()]
    assert ylabels == [t for c in "xyz" for t in (f"{c}\u0303 [m]", f"F{c} [N]")]
    for i, c in enumerate("xyz"):
        (tr,) = by[f"{'abc'[i]}) tracking error {c}\u0303"]
        assert np.array_equal(tr["y"], _f4((r["x"] - r["xd"])[sel, i])) and tr["name"] == f"{c}\u0303"
        meas, des = by[f"{'def'[i]}) force F{c}"]
        assert np.array_equal(meas["y"], _f4(r["F"][sel, i])) and np.array_equal(des["y"], _f4(r["F_d"][sel, i]))
        assert np.array_equal(des["x"], _f4(r.t[sel]))
        assert (meas["name"], des["name"]) == (("measured", "desired") if i == 0 else (f"F{c}", f"F{c} desired"))
        assert meas["showlegend"] is (i == 0) and des["showlegend"] is (i == 0)  # one legend entry each
        assert (meas["legendgroup"], des["legendgroup"]) == ("measured", "desired")
        assert des["line"]["dash"] == "dash" and "dash" not in meas["line"]
        assert des["line"]["color"] == "#2ca02c" and meas["line"]["color"] == "#000000"
    # the Lyapunov plot and the overview: the whole run
    lay = figs["lyapunov"]["figure"]["layout"]
    by = _traces_by_panel(figs["lyapunov"]["figure"])
    assert list(by) == ["Lyapunov function V(x) (37), true q̇", "state norm ‖x‖ (32), x = (s, r, ΔF)"]
    assert [p["ylabel"] for p in _panels(lay).values()] == ["V(x)", "‖x‖"]
    assert lay["yaxis"]["type"] == "log" and lay["yaxis2"]["type"] == "log"
    (v,), (nx,) = by.values()
    assert np.array_equal(v["x"], _f4(r.t)) and np.array_equal(v["y"], _f4(r["V"]))
    assert np.array_equal(nx["y"], _f4(r["norm_x"])) and (v["name"], nx["name"]) == ("V(x)", "‖x‖")
    by = _traces_by_panel(figs["overview"]["figure"])
    assert list(by) == ["normal contact force λ (≥ 0: the robot pushes)", "constraint value φ(q) = ψ(x(q))",
                        "applied joint torques τ"]
    assert [p["ylabel"] for p in _panels(figs["overview"]["figure"]["layout"]).values()] == \
        ["λ [N]", "φ [m]", "τ [N·m]"]
    meas, true, des = by["normal contact force λ (≥ 0: the robot pushes)"]
    assert [meas["name"], true["name"], des["name"]] == ["λ measured (sensor)", "λ true", "λ desired"]
    assert np.array_equal(meas["y"], _f4(r["lambda_meas"][:, 0])) and np.array_equal(true["y"], _f4(r["lambda"][:, 0]))
    assert np.array_equal(des["y"], _f4(r["lambda_d"][:, 0])) and np.array_equal(true["x"], _f4(r.t))
    assert meas["line"]["dash"] == "dot" and meas["opacity"] == 0.45 and "opacity" not in true
    assert des["line"]["color"] == "#2ca02c" and des["line"]["dash"] == "dash" and true["line"]["color"] == "#000000"
    (phi,) = by["constraint value φ(q) = ψ(x(q))"]
    assert np.array_equal(phi["y"], _f4(r["phi"][:, 0])) and phi["name"] == "φ" and phi["line"]["color"] == "#1f77b4"
    taus = by["applied joint torques τ"]
    assert [tr["name"] for tr in taus] == ["τ1", "τ2", "τ3"]
    for i, tr in enumerate(taus):
        assert np.array_equal(tr["y"], _f4(r["tau"][:, i]))
    assert len({tr["line"]["color"] for tr in taus}) == 3  # one colour per joint


def test_run_figures_layout_window_axes_and_log_scales():
    """The time axis of Fig. 2 and Fig. 3 is the plot window (clipped to the run's end), of the others the
    whole run; each column shares its x axis, only the bottom row has tick labels and "t [s]"; the panels'
    domains lie in [0, 1] without overlapping."""
    from forcectl.report.plots import run_figures

    r = _hand_result(meta={"plot_window": (15.1, 99.0)})
    figs = {f["id"]: f["figure"]["layout"] for f in run_figures(r, [])}
    end = float(r.t[-1])
    for fid, rows, cols, (lo, hi) in (("fig2", 3, 2, (15.1, end)), ("fig3", 3, 2, (15.1, end)),
                                      ("lyapunov", 2, 1, (15.0, end)), ("overview", 3, 1, (15.0, end))):
        lay = figs[fid]
        panels = _panels(lay)
        assert len(panels) == rows * cols and "_panels" not in lay
        for i, (sfx, p) in enumerate(panels.items()):
            r_, c = divmod(i, cols)
            xa, ya = p["xaxis"], p["yaxis"]
            assert xa["anchor"] == f"y{sfx}" and ya["anchor"] == f"x{sfx}"
            if r_ == 0:
                assert xa["range"] == [pytest.approx(lo), pytest.approx(hi)] and "matches" not in xa
            else:
                assert xa["matches"] == ("x" if c == 0 else f"x{c + 1}") and "range" not in xa
            if r_ == rows - 1:
                assert xa["title"] == {"text": "t [s]"} and "showticklabels" not in xa
            else:
                assert xa["showticklabels"] is False and "title" not in xa
            assert ya["exponentformat"] == "e" and xa["showgrid"] and ya["showgrid"]
        doms = [(p["xaxis"]["domain"], p["yaxis"]["domain"]) for p in panels.values()]
        for (x0, x1), (y0, y1) in doms:
            assert 0.0 <= x0 < x1 <= 1.0 + 1e-12 and 0.0 - 1e-12 <= y0 < y1 <= 1.0
        for i, (xd, yd) in enumerate(doms):
            for xe, ye in doms[i + 1:]:
                assert min(xd[1], xe[1]) <= max(xd[0], xe[0]) + 1e-12 or min(yd[1], ye[1]) <= max(yd[0], ye[0]) + 1e-12
        assert max(d[0][1] for d in doms) == pytest.approx(1.0) and max(d[1][1] for d in doms) == pytest.approx(1.0)
        assert min(d[0][0] for d in doms) == 0.0 and min(d[1][0] for d in doms) == pytest.approx(0.0, abs=1e-12)
    assert figs["fig2"]["height"] == 190 * 3 + 80 and figs["fig3"]["height"] == 650
    assert figs["lyapunov"]["height"] == 460 and figs["overview"]["height"] == 620
    assert figs["overview"].get("yaxis", {}).get("type") != "log" and "type" not in figs["fig2"]["yaxis"]
    # a run that stopped before its plot window: the whole run
    r = _hand_result(meta={"plot_window": (20.0, 30.0)})
    fig2 = run_figures(r, [])[0]["figure"]
    assert fig2["layout"]["xaxis"]["range"] == [pytest.approx(15.0), pytest.approx(end)]
    assert np.array_equal(fig2["data"][0]["x"], _f4(r.t))
    # no plot window: the whole run
    r = _hand_result()
    fig2 = run_figures(r, [])[0]["figure"]
    assert np.array_equal(fig2["data"][0]["x"], _f4(r.t))


@pytest.mark.parametrize("n", [6, 7, 14])
def test_panel_letters_of_many_joints(n):
    """2n panels: q̃ᵢ lettered a, b, … and zᵢ from the n-th letter on, past z as aa, ab, …; each under its
    own title with its own data."""
    from forcectl.report.plots import panel_letter, run_figures

    r = _hand_result(N=12, n=n, seed=n)
    by = _traces_by_panel(run_figures(r, [])[0]["figure"])
    letters = "abcdefghijklmnopqrstuvwxyz"
    expect = []
    for i in range(n):
        zl = letters[n + i] if n + i < 26 else "a" + letters[n + i - 26]
        expect += [f"{letters[i]}) tracking error q̃{i + 1}", f"{zl}) observation error z{i + 1}"]
        assert panel_letter(i) == letters[i] and panel_letter(n + i) == zl
    assert list(by) == expect
    for i in range(n):
        (tr,) = by[expect[2 * i + 1]]
        assert np.array_equal(tr["y"], _f4((r["q"] - r["qhat"])[:, i]))
    assert run_figures(r, [])[0]["figure"]["layout"]["height"] == 190 * n + 80


def test_overview_of_two_constraints_names_and_colours_each():
    from forcectl.report.plots import CONSTRAINT_COLOURS, run_figures

    r = _hand_result(m=2)
    by = _traces_by_panel(run_figures(r, [])[3]["figure"])
    lam = by["normal contact force λ (≥ 0: the robot pushes)"]
    assert [tr["name"] for tr in lam] == ["λ1 measured (sensor)", "λ1 true", "λ1 desired",
                                          "λ2 measured (sensor)", "λ2 true", "λ2 desired"]
    for j in range(2):
        meas, true, des = lam[3 * j:3 * j + 3]
        assert np.array_equal(true["y"], _f4(r["lambda"][:, j])) and np.array_equal(des["y"], _f4(r["lambda_d"][:, j]))
        assert np.array_equal(meas["y"], _f4(r["lambda_meas"][:, j]))
        assert meas["line"]["color"] == true["line"]["color"] == des["line"]["color"] == CONSTRAINT_COLOURS[j]
    phis = by["constraint value φ(q) = ψ(x(q))"]
    assert [tr["name"] for tr in phis] == ["φ1", "φ2"]
    assert [tr["line"]["color"] for tr in phis] == CONSTRAINT_COLOURS[:2]
    assert np.array_equal(phis[1]["y"], _f4(r["phi"][:, 1]))
    # more constraints than constraint colours: distinct colours all the same
    r = _hand_result(N=8, m=5)
    lam = _traces_by_panel(run_figures(r, [])[3]["figure"])["normal contact force λ (≥ 0: the robot pushes)"]
    assert len({tr["line"]["color"] for tr in lam[1::3]}) == 5


def test_lyapunov_plot_leaves_out_values_that_are_not_positive():
    from forcectl.report.plots import run_figures

    r = _hand_result(N=10)
    r.signals["V"][[2, 5]] = [0.0, -3.0]
    r.signals["norm_x"][7] = 0.0
    v, nx = run_figures(r, [])[2]["figure"]["data"]
    assert np.flatnonzero(np.isnan(v["y"])).tolist() == [2, 5] and np.flatnonzero(np.isnan(nx["y"])).tolist() == [7]
    assert v["y"][3] == _f4(r["V"][3])


def test_events_are_drawn_in_every_panel_and_labelled_in_the_first():
    """An event inside the time axis: a dotted line in each panel (its label once, in the first panel); a span
    (t to t_end): a shaded rectangle; outside the axis: nothing. Colours and labels from EVENT_STYLE."""
    from forcectl.report.plots import EVENT_STYLE, run_figures

    evs = [{"t": 15.02, "kind": "contact_made"}, {"t": 15.1, "kind": "force_control"},
           {"t": 15.12, "t_end": 15.2, "kind": "saturation"}, {"t": 15.3, "kind": "mystery"},
           {"t": 14.0, "t_end": 14.5, "kind": "saturation"}, {"t": 16.0, "kind": "diverged"}]
    r = _hand_result(meta={"plot_window": (15.05, 15.25)})
    figs = {f["id"]: f["figure"]["layout"] for f in run_figures(r, evs)}
    lay = figs["fig2"]  # axis 15.05 … 15.25: the force-control switch and the saturation span
    lines = [s for s in lay["shapes"] if s["type"] == "line"]
    rects = [s for s in lay["shapes"] if s["type"] == "rect"]
    sfx = ["" if i == 0 else str(i + 1) for i in range(6)]
    assert [(s["xref"], s["yref"], s["x0"], s["x1"]) for s in lines] == [(f"x{a}", f"y{a} domain", 15.1, 15.1)
                                                                        for a in sfx]
    assert all(s["line"] == {"color": EVENT_STYLE["force_control"][1], "width": 1, "dash": "dot"} and
               (s["y0"], s["y1"]) == (0, 1) for s in lines)
    assert [(s["xref"], s["x0"], s["x1"]) for s in rects] == [(f"x{a}", 15.12, 15.2) for a in sfx]
    assert all(s["fillcolor"] == EVENT_STYLE["saturation"][1] and s["opacity"] == 0.15 and
               (s["y0"], s["y1"], s["yref"]) == (0, 1, s["yref"]) and s["yref"].endswith(" domain") for s in rects)
    labels = [a for a in lay["annotations"] if a.get("xref") != "paper"]
    assert [(a["text"], a["x"], a["xref"], a["y"]) for a in labels] == [("force control", 15.1, "x", 1.0)]
    assert labels[0]["font"]["color"] == EVENT_STYLE["force_control"][1]
    lay = figs["overview"]  # the whole run, 15.0 … 15.343: contact, switch, span, the unknown kind (grey)
    labels = [(a["text"], a["x"]) for a in lay["annotations"] if a.get("xref") != "paper"]
    assert labels == [("contact", 15.02), ("force control", 15.1), ("mystery", 15.3)]
    grey = [s for s in lay["shapes"] if s["type"] == "line" and s["x0"] == 15.3]
    assert len(grey) == 3 and all(s["line"]["color"] == "#7f7f7f" for s in grey)
    # at the ends of the axis: drawn (an event exactly at the last sample, a span ending at the first)
    end = float(r.t[-1])
    lay = run_figures(r, [{"t": end, "kind": "interrupted"}, {"t": 14.0, "t_end": 15.0, "kind": "saturation"}])[2]
    shapes = lay["figure"]["layout"]["shapes"]
    assert sorted(s["type"] for s in shapes) == ["line", "line", "rect", "rect"]


def test_compare_figures_overlay_the_controllers_errors_and_torques():
    """|Δλ| (largest over the constraints), ‖x − x_d‖, ‖q̇ − q̇_o‖ (log scales: values ≤ 0 not drawn) and each
    τᵢ over the first run's plot window, one colour per controller, one legend entry per controller."""
    from forcectl.report.plots import compare_figures, controller_colours

    a = _hand_result(m=2, seed=1, meta={"plot_window": (15.05, 15.25)})
    b = _hand_result(m=2, seed=2, meta={"plot_window": (15.0, 15.3)})
    b.signals["qdot_o"][20] = b.signals["qdot"][20]  # a zero velocity error: a gap on the log axis
    evs = {"A": [{"t": 15.1, "kind": "force_control"}, {"t": 15.2, "kind": "diverged"}],
           "B": [{"t": 15.1 + 1e-12, "kind": "force_control"}, {"t": 15.06, "kind": "contact_made"},
                 {"t": 15.22, "kind": "diverged"}, {"t": 15.15, "kind": "contact_lost"}]}
    (fig,) = compare_figures({"A": a, "B": b}, evs)
    assert fig["id"] == "compare" and fig["title"] == "The controllers overlaid"
    lay = fig["figure"]["layout"]
    panels = _panels(lay)
    titles = [p["title"] for p in panels.values()]
    assert titles == ["force error |λ − λ_d| (true force)", "Cartesian tracking error ‖x − x_d‖",
                      "velocity-estimation error ‖q̇ − q̇_o‖", "applied torque τ1", "applied torque τ2", "applied torque τ3"]
    assert [p["ylabel"] for p in panels.values()] == ["|Δλ| [N]", "‖x − x_d‖ [m]", "‖q̇ − q̇_o‖ [rad/s]",
                                                      "τ1 [N·m]", "τ2 [N·m]", "τ3 [N·m]"]
    assert [p["yaxis"].get("type") for p in panels.values()] == ["log", "log", "log", None, None, None]
    assert lay["height"] == 230 * 6 and lay["xaxis"]["range"] == [15.05, pytest.approx(15.25)]
    by = _traces_by_panel(fig["figure"])
    colours = controller_colours(2)
    for c, (name, r) in enumerate((("A", a), ("B", b))):
        sel = (r.t >= 15.05 - 1e-9) & (r.t <= 15.25 + 1e-9)  # the first run's window for both
        expect = [np.abs(r["lambda"] - r["lambda_d"]).max(axis=1), np.linalg.norm(r["x"] - r["xd"], axis=1),
                  np.linalg.norm(r["qdot"] - r["qdot_o"], axis=1), *r["tau"].T]
        for p, title in enumerate(titles):
            tr = by[title][c]
            y = expect[p][sel]
            if p < 3:
                y = np.where(y > 0, y, np.nan)
            assert np.array_equal(tr["y"], _f4(y), equal_nan=True), (name, title)
            assert np.array_equal(tr["x"], _f4(r.t[sel]))
            assert tr["name"] == name and tr["legendgroup"] == name and tr["line"]["color"] == colours[c]
            assert tr["showlegend"] is (p == 0)
    first = int(np.flatnonzero(b.t >= 15.05 - 1e-9)[0])
    assert np.isnan(by[titles[2]][1]["y"][20 - first])
    # the events: the switch once (the same time in both runs), each run's divergence, no contact loss
    labels = [(x["text"], x["x"]) for x in lay["annotations"] if x.get("xref") != "paper"]
    assert sorted(labels) == [("contact", 15.06), ("diverged", 15.2), ("diverged", 15.22), ("force control", 15.1)]
    # free motion (m = 0): a zero force error, not drawn on the log axis
    a0, b0 = _hand_result(m=0, seed=3), _hand_result(m=0, seed=4)
    (fig,) = compare_figures({"A": a0, "B": b0}, {"A": [], "B": []})
    assert np.all(np.isnan(fig["figure"]["data"][0]["y"])) and len(fig["figure"]["data"][0]["y"]) == 50


def test_decimate_minmax_keeps_first_min_and_max_of_every_bucket():
    """A property over generated series: the kept samples are exactly the first, smallest and largest of each
    of the max_points // 3 buckets (NaN ignored; an all-NaN bucket keeps its first) and the last sample."""
    from forcectl.report.plots import decimate_minmax

    rng = np.random.default_rng(5)
    for N, mp in ((1000, 90), (1001, 91), (5000, 300), (97, 9), (301, 300), (50, 5)):
        t = np.cumsum(rng.uniform(0.5, 1.5, size=N))
        y = rng.normal(size=N)
        y[rng.integers(0, N, size=N // 10)] = np.nan
        y[N // 3: N // 3 + N // 5] = np.nan  # whole buckets of NaN: gaps
        td, yd = decimate_minmax(t, y, mp)
        nb = mp // 3
        expect = {N - 1}
        for j in range(nb):
            a, b = (j * N) // nb, ((j + 1) * N) // nb
            seg = y[a:b]
            expect.add(a)
            if not np.all(np.isnan(seg)):
                expect |= {a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))}
        k = np.array(sorted(expect))
        assert np.array_equal(td, t[k]) and np.array_equal(yd, y[k], equal_nan=True), (N, mp)
    t = np.arange(10.0)
    td, yd = decimate_minmax(t, -t, 10)
    assert td is not None and np.array_equal(td, t) and np.array_equal(yd, -t)  # N ≤ max_points: as given
    td, yd = decimate_minmax(np.arange(5.0), np.arange(5.0), 2)  # fewer than 3 points: one bucket
    assert td.tolist() == [0.0, 4.0]
    td, yd = decimate_minmax([0, 1, 2, 3], [3, 1, 2, 0], 3)  # lists are taken as float arrays
    assert td.tolist() == [0.0, 3.0] and yd.tolist() == [3.0, 0.0]


def test_decimate_minmax_default_limit_and_float_output():
    """The default limit is 1500 samples: 1500 are returned as given, 1501 are cut to the first, min and max of
    500 buckets and the last; integer input (and None, a gap) comes back as float arrays (None as NaN)."""
    from forcectl.report.plots import decimate_minmax

    rng = np.random.default_rng(11)
    y = rng.normal(size=1501)
    td, yd = decimate_minmax(np.arange(1500.0), y[:1500])
    assert len(td) == 1500 and np.array_equal(yd, y[:1500])
    td, yd = decimate_minmax(np.arange(1501.0), y)
    assert len(td) < 1501 and td[0] == 0.0 and td[-1] == 1500.0
    for j in range(500):  # every bucket's extremes are kept (bucket j: samples ⌊1501 j/500⌋ … )
        a, b = (1501 * j) // 500, (1501 * (j + 1)) // 500
        assert y[a:b].min() in yd and y[a:b].max() in yd
    ti, yi = decimate_minmax(list(range(12)), [5, 3, 9, 1, 7, 2, 8, 0, 6, 4, 11, 10], 6)
    assert ti.dtype == np.float64 and yi.dtype == np.float64
    assert ti.tolist() == [0.0, 2.0, 3.0, 6.0, 7.0, 10.0, 11.0]  # buckets 0–5 (min 1 at 3, max 9 at 2), 6–11
    ts, ys = decimate_minmax([0, 1, 2], [1, None, 2])  # nothing to decimate: still float, the gap a NaN
    assert ts.dtype == ys.dtype == np.float64 and np.isnan(ys[1]) and ys[[0, 2]].tolist() == [1.0, 2.0]


def test_traces_are_decimated_to_at_most_1500_points_keeping_the_spike():
    from forcectl.report.plots import run_figures

    r = _hand_result(N=1600, seed=9)
    r.signals["tau"][1234, 1] = 99.0
    ov = run_figures(r, [])[3]["figure"]
    (tau2,) = [tr for tr in ov["data"] if tr["name"] == "τ2"]
    assert len(tau2["x"]) <= 1501 and tau2["y"].max() == 99.0 and tau2["x"][-1] == _f4(r.t[-1])
    k = np.searchsorted(_f4(r.t), tau2["x"])
    assert np.array_equal(tau2["y"], _f4(r["tau"][k, 1]))  # each point is a sample of the signal
    fig = run_figures(r, [], max_points=90)[0]["figure"]
    assert all(len(tr["x"]) <= 91 for tr in fig["data"])


def test_contact_and_desired_force_of_an_old_run_folder():
    """A folder written before F had its own columns reads F_x as NaN: F_x = (λ − n_y F_y − n_z F_z)/n_x
    (n the push direction), 0 where n_x = 0; before F_d was logged the desired force is λ_d along n."""
    from forcectl.report.plots import _desired_force, contact_force

    r = _hand_result(N=5)
    np.testing.assert_array_equal(contact_force(r), r["F"])
    np.testing.assert_array_equal(_desired_force(r), r["F_d"])
    F = r.signals["F"]
    F[:, 0] = np.nan
    n = np.array([0.6, 0.0, 0.8])
    r.meta["push_direction"] = n.tolist()
    got = contact_force(r)
    np.testing.assert_allclose(got[:, 0], (r["lambda"][:, 0] - 0.8 * F[:, 2]) / 0.6, rtol=1e-14)
    np.testing.assert_array_equal(got[:, 1:], F[:, 1:])
    assert np.all(np.isnan(r["F"][:, 0]))  # the result's own array is not changed
    r.meta["push_direction"] = [0.0, 0.0, 1.0]
    assert np.all(contact_force(r)[:, 0] == 0.0)
    del r.meta["push_direction"]  # the default: the paper's wall normal (1, 0, 0)
    np.testing.assert_allclose(contact_force(r)[:, 0], r["lambda"][:, 0], rtol=1e-14)
    r.signals["F_d"][:] = np.nan
    np.testing.assert_array_equal(_desired_force(r), r["lambda_d"][:, :1] * np.array([[1.0, 0.0, 0.0]]))
    r.meta["push_direction"] = n.tolist()
    np.testing.assert_allclose(_desired_force(r), r["lambda_d"][:, :1] * n[None, :], rtol=1e-15)
    del r.signals["F_d"]
    np.testing.assert_allclose(_desired_force(r), r["lambda_d"][:, :1] * n[None, :], rtol=1e-15)
    r0 = _hand_result(N=5, m=0)
    r0.signals["F"][:, 0] = np.nan
    del r0.signals["F_d"]
    assert np.all(contact_force(r0)[:, 0] == 0.0) and np.all(_desired_force(r0) == 0.0)


def test_contact_force_of_an_old_run_folder_has_the_normal_force_along_any_push_direction():
    """F_x rebuilt from λ = F·n_push for a push direction with all three components (F·n = λ checked as a
    dot product), n_x ≤ 1e-9 taken as 0 (F_x drawn as 0); before F_d, with two constraints the desired force
    is the first λ_d along n, and without a constraint it is (N, 3) zeros."""
    from forcectl.report.plots import _desired_force, contact_force

    r = _hand_result(N=7, m=2, seed=4)
    r.signals["F"][:, 0] = np.nan
    n = np.array([0.48, 0.6, 0.64])  # |n| = 1
    r.meta["push_direction"] = n.tolist()
    got = contact_force(r)
    np.testing.assert_allclose(got @ n, r["lambda"][:, 0], rtol=1e-12)
    np.testing.assert_array_equal(got[:, 1:], r["F"][:, 1:])
    r.meta["push_direction"] = [1e-9, 0.0, 1.0]  # at the tolerance: tangential, not divided by 1e-9
    assert np.all(contact_force(r)[:, 0] == 0.0)
    r.meta["push_direction"] = [2e-9, 0.0, 1.0]
    np.testing.assert_allclose(contact_force(r)[:, 0], (r["lambda"][:, 0] - r["F"][:, 2]) / 2e-9, rtol=1e-12)
    del r.signals["F_d"]
    r.meta["push_direction"] = n.tolist()
    Fd = _desired_force(r)
    assert Fd.shape == (7, 3)
    for k in range(7):
        np.testing.assert_allclose(Fd[k], r["lambda_d"][k, 0] * n, rtol=1e-15)
    r0 = _hand_result(N=6, m=0)
    del r0.signals["F_d"]
    assert _desired_force(r0).shape == (6, 3) and np.all(_desired_force(r0) == 0.0)


def test_controller_colours_avoid_the_reserved_hues_and_alternate_lightness():
    import colorsys

    from forcectl.report.plots import CONTROLLER_COLOURS, controller_colours

    cs = controller_colours(40)
    assert cs[:8] == CONTROLLER_COLOURS and len(set(cs)) == 40 and controller_colours(3) == CONTROLLER_COLOURS[:3]
    assert controller_colours(0) == []
    lights = []
    for c in cs[8:]:
        r, g, b = (int(c[i:i + 2], 16) / 255 for i in (1, 3, 5))
        h, light, s = colorsys.rgb_to_hls(r, g, b)
        assert all(min(abs(360 * h - x), 360 - abs(360 * h - x)) >= 14.0 for x in (0.0, 30.0, 120.0)), c
        assert s == pytest.approx(0.75, abs=0.03)
        lights.append(round(light, 1))
    assert set(lights) == {0.3, 0.5, 0.6}  # dark, middle and light, in turn


# ----------------------------------------------------------------------------- the page's data, on hand-made folders
def _hand_folder(folder: Path, seed=0, status="ok", metrics_extra=None, scenario=None, **kw) -> Path:
    """A run folder written from a hand-made run (no simulation): timeseries.csv, metrics.json (the
    metrics of compute_metrics and ``metrics_extra``), scenario.yaml (the built-in a465-paper's)."""
    from forcectl.results.result import compute_metrics
    from forcectl.scenario import load_scenario

    r = _hand_result(seed=seed, **kw)
    r.meta["status"] = status
    r.metrics = {**compute_metrics(r), **(metrics_extra or {})}
    r.save(folder, scenario_yaml=(scenario or load_scenario("a465-paper")).to_yaml(), figures=False)
    return folder


def _page_of(path: Path) -> tuple[str, dict]:
    page = path.read_text(encoding="utf-8")
    return page, _data(page)


@pytest.fixture(scope="module")
def hand_report(tmp_path_factory):
    """A hand-made run with a force-control switch, a saturation span (τ₂ at its limit for samples 10–12)
    and a plot window; its report with at most 30 display frames."""
    folder = tmp_path_factory.mktemp("hand") / "run"
    meta = {"plot_window": (15.05, 15.25), "metrics_from": 15.05, "plant_model": {"torque_limits": [None, 2.5, 9.0]},
            "controller": "hybrid_observer", "plant": "rigid", "push_direction": [1.0, 0.0, 0.0]}
    _hand_folder(folder, meta=meta, events=[{"t": 15.1, "kind": "force_control", "detail": "λ_d > 0 <now>"}],
                 metrics_extra={"saturated_time": 0.021, "per_joint": [0.5, 2, None]})
    r = Result.load(folder)
    tau = r["tau"].copy()
    tau[:, 1] = np.clip(tau[:, 1], -2.0, 2.0)
    tau[10:13, 1] = -2.5
    r.signals["tau"] = tau
    r.save(folder, figures=False)  # the CSV again, with the saturated samples
    return folder, lambda: write_report(folder, max_frames=30)  # each test writes the page itself


def test_page_readout_numbers_are_the_csv_values_at_each_frame(hand_report):
    """The numbers beside the 3D view at each display frame: λ, λ_d and ‖x − x_d‖ of timeseries.csv (read
    with the csv module) at the last sample at or before the frame, in float32; the frames span the run."""
    folder, write = hand_report
    path = write()
    t, vals, k = _readout_rows(folder)
    c = _csv_columns(folder / "timeseries.csv")
    assert len(t) == 30 and t[0] == c["t"][0] and t[-1] == pytest.approx(c["t"][-1], abs=1e-12)
    np.testing.assert_allclose(np.diff(t), (c["t"][-1] - c["t"][0]) / 29, rtol=1e-9)
    np.testing.assert_array_equal(vals["lambda"], _f4(c["lambda"][k]))
    np.testing.assert_array_equal(vals["lambda_d"], _f4(c["lambda_d"][k]))
    ex = np.sqrt((c["x"] - c["xd"]) ** 2 + (c["y"] - c["yd"]) ** 2 + (c["z"] - c["zd"]) ** 2)[k]
    np.testing.assert_allclose(vals["ex"], _f4(ex), rtol=1e-7)
    page = path.read_text(encoding="utf-8")
    (v,) = _data(page)["values"].values()
    assert v["t_end"] == c["t"][-1] and len(v["lambda"]) == len(v["lambda_d"]) == 1
    assert set(v["ex"]) == {"dtype", "bdata"} and v["ex"]["dtype"] == "f4"  # the page decodes float32 blocks
    # the data element: compact JSON with no "</" inside (that would end the <script> element early)
    raw = re.search(r'<script type="application/json" id="forcectl-data">(.*?)</script>', page, re.S).group(1)
    assert "</" not in raw and raw == json.dumps(json.loads(raw), separators=(",", ":")).replace("</", "<\\/")
    fig2 = next(f for f in _data(page)["figures"] if f["id"] == "fig2")["figure"]
    assert fig2["data"][0]["hovertemplate"] == "t=%{x:.3f} s<br>%{y:.4g}<extra>q̃1</extra>"
    assert int(re.search(r'id="slider" type="range" min="0" max="(\d+)"', path.read_text()).group(1)) == 29


def test_page_figures_are_the_csv_columns(hand_report):
    """Fig. 2's q̃₁ and z₃, Fig. 3's F_y (measured, desired), the overview's λ and τ₂ in the page's JSON are
    the CSV's columns (q1 − qd1, q3 − qhat3, Fy, Fdy, lambda, tau2) over the plot window or the whole run."""
    folder, write = hand_report
    path = write()
    c = _csv_columns(folder / "timeseries.csv")
    figs = {f["id"]: f["figure"] for f in _data(path.read_text(encoding="utf-8"))["figures"]}
    sel = (c["t"] >= 15.05 - 1e-9) & (c["t"] <= 15.25 + 1e-9)
    tr = lambda fid, name: next(x for x in figs[fid]["data"] if x["name"] == name)  # noqa: E731
    np.testing.assert_array_equal(_arr(tr("fig2", "q̃1")["y"]), _f4((c["q1"] - c["qd1"])[sel]))
    np.testing.assert_array_equal(_arr(tr("fig2", "q̃1")["x"]), _f4(c["t"][sel]))
    np.testing.assert_array_equal(_arr(tr("fig2", "z3")["y"]), _f4((c["q3"] - c["qhat3"])[sel]))
    np.testing.assert_array_equal(_arr(tr("fig3", "Fy")["y"]), _f4(c["Fy"][sel]))
    np.testing.assert_array_equal(_arr(tr("fig3", "Fy desired")["y"]), _f4(c["Fdy"][sel]))
    np.testing.assert_array_equal(_arr(tr("overview", "λ true")["y"]), _f4(c["lambda"]))
    np.testing.assert_array_equal(_arr(tr("overview", "τ2")["y"]), _f4(c["tau2"]))
    # the saturation span is shaded in the overview, from sample 10 to one sample time past sample 12
    rects = [s for s in figs["overview"]["layout"]["shapes"] if s["type"] == "rect"]
    assert {(s["x0"], s["x1"]) for s in rects} == {(c["t"][10], c["t"][12] + 0.007)}


def test_page_tables_show_the_values_of_metrics_json(hand_report):
    """Every metric row is the label a reader sees, its unit and metrics.json's value to 4 significant digits;
    the whole metrics.json is listed too; the run table, the events, the status and the scenario."""
    folder, write = hand_report
    path = write()
    page = path.read_text(encoding="utf-8")
    doc = json.loads((folder / "metrics.json").read_text())
    m = doc["metrics"]
    rows = [("rms_q_tilde", "RMS q̃", "rad"), ("max_q_tilde", "max |q̃|", "rad"), ("rms_z", "RMS z = q − q̂", "rad"),
            ("max_z", "max |z|", "rad"), ("rms_cartesian_error", "RMS ‖x − x_d‖", "m"),
            ("max_cartesian_error", "max ‖x − x_d‖", "m"), ("rms_delta_lambda", "RMS Δλ", "N"),
            ("max_delta_lambda", "max |Δλ|", "N"), ("max_abs_phi", "max |φ| (from force control on)", "m"),
            ("rms_velocity_error", "RMS q̇ − q̇_o", "rad/s"), ("peak_torque", "peak |τ|", "N·m"),
            ("torque_variation_per_s", "torque chatter TV(τ)/s", "N·m/s"), ("saturated_time", "saturated time", "s"),
            ("V_increase_fraction", "fraction of samples V increases", "–"), ("V_final", "V at the end", "–")]
    table = re.search(r"<table class='metrics'>.*?</table>", page, re.S).group(0)
    got = re.findall(r"<tr><th>([^<]*)</th><td class='unit'>([^<]*)</td><td>([^<]*)</td></tr>", table)
    assert got == [(html.escape(label), unit, f"{m[key]:.4g}") for key, label, unit in rows]
    assert "<tr><th>status</th><td></td><td>ok</td></tr>" in table
    assert "<caption>after the transient, t ≥ 15.05 s</caption>" in table
    assert "<thead><tr><th>metric</th><th>unit</th><th>a465-paper</th></tr></thead>" in table
    every = re.search(r"<summary>every metric in metrics.json</summary><table class='kv'>(.*?)</table>", page).group(1)
    assert re.fullmatch(r"(<tr><th>[^<]*</th><td>[^<]*</td></tr>)+", every)
    kv = dict(re.findall(r"<tr><th>([^<]*)</th><td>([^<]*)</td></tr>", every))
    assert list(kv) == list(m)
    assert kv["per_joint"] == "[0.5, 2, –]" and kv["samples"] == str(m["samples"])
    assert kv["rms_z"] == f"{m['rms_z']:.4g}" and kv["V_increase_tolerance"] == html.escape(m["V_increase_tolerance"])
    info = dict(re.findall(r"<tr><th>([^<]*)</th><td>([^<]*)</td></tr>",
                           re.search(r"<h2>run</h2><table class='kv'>(.*?)</table>", page).group(1)))
    c = _csv_columns(folder / "timeseries.csv")
    sc = _data(page)["scene"]
    assert info == {"scenario": "a465-paper", "controller": "hybrid_observer", "plant": "rigid", "robot": "a465_3dof",
                    "T (sample time)": "0.007 s", "run": f"15 – {c['t'][-1]:g} s, 50 samples",
                    "3D geometry": sc["geometry"],
                    "force arrows": f"{sc['meta']['force_scale_m_per_N'] * 1000:.3g} mm per N"}
    events = re.findall(r"<li><a href='#' class='ev' data-t='([^']*)' style='color:([^']*)'>t = ([^<]*) s</a> "
                        r"<b>([^<]*)</b> <span class='muted'>([^<]*)</span></li>", page)
    assert events == [("15.07", "#ff7f0e", f"15.070–{c['t'][12] + 0.007:.3f}", "saturated",
                       "torque at the limit on joint(s) [2]"),
                      ("15.1", "#2ca02c", "15.100", "force control", "λ_d &gt; 0 &lt;now&gt;")]
    assert "<span class='badge ok'>ok</span>" in page
    assert "<title>forcectl report — a465-paper</title>" in page
    assert ("<div class=\"sub\">The experiment of Section 4 of Gudino-Lau &amp; Arteaga, simulated on an exact "
            "model: the CRS A465 (joints 1-3) pushes on the rigid wall x = 0.626 m while its tool …") in page
    assert f"<pre class='yaml'>{html.escape((folder / 'scenario.yaml').read_text())}</pre>" in page
    assert "<select id='robot-select'" not in page and "<div class='scene-note'" not in page  # one robot, all found
    assert "<h2>now</h2><div id=\"readout\"></div><h2>run</h2>" in page
    assert "<span class='swatch' style='background:#ff7f0e'></span>traced path" in page
    assert [h for h in re.findall(r"<h3>([^<]*)</h3>", page) if h != "events"] == [
        "Fig. 2 — tracking and observation errors in joint coordinates",
        "Fig. 3 — Cartesian tracking errors and contact forces", "Lyapunov function and state norm",
        "The whole run: contact force, distance to the surface, torques"]
    assert re.findall(r"<section><h2>([^<]*)</h2>", page) == ["metrics", "resolved scenario"]


def test_report_of_a_diverged_and_of_an_interrupted_hand_made_run(tmp_path):
    folder = _hand_folder(tmp_path / "d", status="diverged",
                          meta={"divergence": {"time": 15.123456, "quantity": "|q|", "value": 9.5, "hint": "k_d"}})
    page = write_report(folder, out=tmp_path / "d.html", max_frames=5).read_text(encoding="utf-8")
    assert "<span class='badge bad'>diverged at t = 15.1235 s (|q|)</span>" in page
    assert "<b>diverged</b> <span class='muted'>|q| = 9.5; k_d</span>" in page
    assert not (folder / REPORT_NAME).exists() and len(_data(page)["scene"]["t"]) == 5
    folder = _hand_folder(tmp_path / "i", status="interrupted")
    page = report(folder).read_text(encoding="utf-8")
    assert "<span class='badge bad'>interrupted</span>" in page
    assert f"<b>interrupted</b> <span class='muted'>status interrupted</span>" in page


def _compare_folder(folder: Path) -> Path:
    """compare.csv (hand-written) and two hand-made run folders, plus a row whose folder does not exist."""
    import csv

    folder.mkdir()
    _hand_folder(folder / "hybrid_observer", seed=1)
    _hand_folder(folder / "full_state", seed=2, m=2, status="diverged",
                 meta={"divergence": {"time": 15.2, "quantity": "|q|", "value": 3.0}})
    with open(folder / "compare.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["controller", "rms_delta_lambda", "peak_torque", "diverged", "diverged_at", "status", "extra"])
        w.writerow(["hybrid_observer", "0.123456789", "12", "False", "", "ok", "a<b"])
        w.writerow(["full_state", "1e-300", "inf", "True", "15.2", "diverged", "x"])
        w.writerow(["gone", "1", "2", "false", "", "failed", ""])
    return folder


def test_compare_page_data_selector_and_table_are_compare_csvs(tmp_path):
    from forcectl.report import write_compare_report
    from forcectl.report.plots import controller_colours

    folder = _compare_folder(tmp_path / "cmp")
    page, d = _page_of(write_compare_report(folder, max_frames=20))
    names = ["hybrid_observer", "full_state"]
    c0, c1 = controller_colours(2)
    # one robot at a time: the selector names the controllers in compare.csv's order
    assert re.findall(r"<option value='(\d)'>([^<]*)</option>", page.split("robot-select")[1].split("</select>")[0]) \
        == [("0", "hybrid_observer"), ("1", "full_state")]
    assert [(mk["label"], mk["root"], mk["colour"]) for mk in d["scene"]["markers"]] == \
        [(n, f"/meshcat/robots/{n}", c) for n, c in zip(names, (c0, c1))]
    # each controller's readout: its own CSV's λ (one entry per constraint) at each frame
    assert list(d["values"]) == names
    t = np.asarray(d["scene"]["t"])
    for name, m in zip(names, (1, 2)):
        c = _csv_columns(folder / name / "timeseries.csv")
        k = np.array([np.flatnonzero(c["t"] <= tf + 1e-9)[-1] for tf in t])
        v = d["values"][name]
        cols = ["lambda"] if m == 1 else ["lambda1", "lambda2"]
        assert len(v["lambda"]) == m and v["t_end"] == c["t"][-1]
        for j, col in enumerate(cols):
            np.testing.assert_array_equal(_arr(v["lambda"][j]), _f4(c[col][k]))
            np.testing.assert_array_equal(_arr(v["lambda_d"][j]), _f4(c[col.replace("lambda", "lambda_d")][k]))
        ex = np.sqrt((c["x"] - c["xd"]) ** 2 + (c["y"] - c["yd"]) ** 2 + (c["z"] - c["zd"]) ** 2)[k]
        np.testing.assert_allclose(_arr(v["ex"]), _f4(ex), rtol=1e-7)
    # the compare table: compare.csv's columns (labelled, the key as tooltip) and values as a reader sees them
    table = page.split("<h2>compare table (compare.csv)</h2>")[1].split("</table>")[0]
    assert re.findall(r"<th title='([^']*)'>([^<]*)</th>", table) == [
        ("controller", "controller"), ("rms_delta_lambda", "RMS |d_lambda| [N]"), ("peak_torque", "peak |tau| [N m]"),
        ("diverged", "diverged"), ("diverged_at", "diverged at t [s]"), ("status", "status"), ("extra", "extra")]
    body = re.findall(r"<tr><th style='color:([^']*)'>([^<]*)</th>((?:<td>[^<]*</td>)*)</tr>", table)
    assert [(col, n, re.findall(r"<td>([^<]*)</td>", cells)) for col, n, cells in body] == [
        (c0, "hybrid_observer", ["0.1235", "12", "no", "–", "ok", "a&lt;b"]),
        (c1, "full_state", ["1e-300", "–", "yes", "15.2", "diverged", "x"]),
        ("#000", "gone", ["1", "2", "no", "–", "failed", "–"])]
    # the metrics of each run folder side by side, the badges, the legend, each run's scenario
    mt = page.split("<h2>metrics per controller</h2>")[1].split("</table>")[0]
    assert "<th>metric</th><th>unit</th><th>hybrid_observer</th><th>full_state</th>" in mt
    m0 = json.loads((folder / "hybrid_observer" / "metrics.json").read_text())["metrics"]
    m1 = json.loads((folder / "full_state" / "metrics.json").read_text())["metrics"]
    assert (f"<tr><th>RMS Δλ</th><td class='unit'>N</td><td>{m0['rms_delta_lambda']:.4g}</td>"
            f"<td>{m1['rms_delta_lambda']:.4g}</td></tr>") in mt
    assert "<tr><th>status</th><td></td><td>ok</td><td>diverged</td></tr>" in mt
    assert (f"<span class='badge ok' style='border-color:{c0}'>hybrid_observer: ok</span> "
            f"<span class='badge bad' style='border-color:{c1}'>full_state: diverged</span>") in page
    assert (f"<span class='swatch' style='background:{c0}'></span>hybrid_observer "
            f"<span class='swatch' style='background:{c1}'></span>full_state ") in page
    assert "traced paths:" in page
    assert page.count("<summary>hybrid_observer: events and resolved scenario</summary>") == 1
    assert "<title>forcectl compare — a465-paper</title>" in page
    assert "<div class=\"sub\">2 controllers, same plant, sensors, seed and reference </div>" in page
    assert ("<p>one robot per controller on the same time line; the selector under the view chooses the robot "
            "shown, the traced paths of all are drawn in their colours</p><span class='badge") in page
    assert [tr["name"] for tr in d["figures"][0]["figure"]["data"] if tr["showlegend"]] == names
    assert re.findall(r"<section><h2>([^<]*)</h2>", page) == [
        "compare table (compare.csv)", "metrics per controller", "runs"]


def test_compare_folder_errors_name_the_file(tmp_path):
    from forcectl.report import write_compare_report

    with pytest.raises(ReportError, match=r"^.*x: not a compare folder \(missing compare.csv\)$"):
        write_compare_report(tmp_path / "x")
    d = tmp_path / "c"
    d.mkdir()
    (d / "compare.csv").write_text("controller,status\nnobody,ok\n")
    with pytest.raises(ReportError) as info:
        write_compare_report(d)
    assert str(info.value) == f"{d}: compare.csv names no run folder that exists (['nobody'])"
    (d / "compare.csv").write_text("name,status\na,ok\n")
    with pytest.raises(ReportError) as info:
        report(d)
    assert str(info.value) == f"{d / 'compare.csv'}: damaged (no column 'controller'; columns: name, status)"
    (d / "compare.csv").write_bytes(b"controller\n\xff\xfe\n")
    with pytest.raises(ReportError, match=r"compare\.csv: damaged \(not the CSV table forcectl compare writes: "):
        report(d)
    (d / "compare.csv").write_text("")
    with pytest.raises(ReportError, match=r"names no run folder that exists \(\[\]\)"):
        report(d)


def test_run_folder_errors_name_the_file(tmp_path):
    folder = _hand_folder(tmp_path / "r")
    with pytest.raises(ReportError) as info:
        report(tmp_path / "nowhere")
    assert str(info.value) == f"{tmp_path / 'nowhere'}: no such folder"
    (tmp_path / "f").write_text("x")
    with pytest.raises(ReportError, match="no such folder"):
        report(tmp_path / "f")
    (folder / "scenario.yaml").write_text("controller: {type: nope}\n")
    with pytest.raises(ReportError, match=r"^.*scenario\.yaml: damaged: "):
        load_run(folder)
    (folder / "scenario.yaml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ReportError, match=r"scenario\.yaml"):
        load_run(folder)
    (folder / "metrics.json").unlink()
    with pytest.raises(ReportError) as info:
        load_run(folder)
    assert str(info.value) == f"{folder}: not a run folder (missing metrics.json)"
    folder = _hand_folder(tmp_path / "e")
    (folder / "timeseries.csv").write_text((folder / "timeseries.csv").read_text().splitlines()[0] + "\n")
    with pytest.raises(ReportError) as info:
        load_run(folder)
    assert str(info.value) == f"{folder / 'timeseries.csv'}: no samples"
    (folder / "metrics.json").write_text("{not json")
    with pytest.raises(ReportError):
        load_run(folder)
    rf = load_run(_hand_folder(tmp_path / "ok"))
    assert rf.name == "hand" and rf.path == tmp_path / "ok" and rf.scenario.name == "a465-paper"
    rf.result.meta.pop("scenario")
    assert rf.name == "ok"


def test_run_folder_messages_whole_and_a_one_sample_run(tmp_path):
    """Each damaged file of a run folder is named in the message, with what is wrong in it: a binary
    scenario.yaml, YAML that does not parse (its own path given to the parser too), a cell of
    timeseries.csv that is not a number; a run of a single sample is a run and loads."""
    folder = _hand_folder(tmp_path / "r")
    sy = folder / "scenario.yaml"
    sy.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ReportError) as info:
        load_run(folder)
    assert str(info.value) == f"{sy}: not a run folder's scenario.yaml file (binary content)"
    sy.write_text("controller: [\n")
    with pytest.raises(ReportError) as info:
        load_run(folder)
    assert str(info.value).startswith(f"{sy}: damaged: invalid scenario:\n  {sy}: not valid YAML: ")
    folder = _hand_folder(tmp_path / "c")
    ts = folder / "timeseries.csv"
    head, first = ts.read_text().splitlines()[:2]
    cells = first.split(",")
    cells[2] = "x" + cells[2]
    ts.write_text(head + "\n" + ",".join(cells) + "\n")
    with pytest.raises(ReportError) as info:
        load_run(folder)
    assert str(info.value).startswith(f"{ts}: unreadable (") and f"'{cells[2]}'" in str(info.value)
    ts.write_text(head + "\n" + first + "\n")
    rf = load_run(folder)
    with open(ts, newline="") as fh:
        row = next(csv.DictReader(fh))
    assert len(rf.result.t) == 1 and rf.result.t[0] == float(row["t"])
    assert rf.result["q"][0, 1] == float(row["q2"]) and rf.result["lambda"][0, 0] == float(row["lambda"])


def test_run_events_saturation_spans_per_joint_and_the_end_of_a_run():
    """Spans of samples at a torque limit (|τᵢ| ≥ limᵢ(1 − 1e-9)), each naming its joints, ending one sample
    time after its last sample; no limit (None) on a joint; none without a saturated time in the metrics."""
    t = 2.0 + np.arange(12) * 0.5
    tau = np.zeros((12, 3))
    tau[0, 0] = 4.0 * (1 - 1e-10)  # at the limit to 1e-9 relative
    tau[4:6, 1] = [-2.0, 2.5]
    tau[5, 0] = -4.0
    tau[8, 2] = 1e6  # no limit on joint 3
    tau[11, 1] = 2.0
    lims = {"plant_model": {"torque_limits": [4.0, 2.0, None]}}
    r = Result(t=t, signals={"tau": tau}, meta={"T": 0.5, **lims}, metrics={"saturated_time": 1.0},
               events=[{"t": 3.0, "kind": "contact_made", "detail": ""}])
    evs = run_events(r)
    assert evs == [{"t": 2.0, "t_end": 2.5, "kind": "saturation", "detail": "torque at the limit on joint(s) [1]"},
                   {"t": 3.0, "kind": "contact_made", "detail": ""},
                   {"t": 4.0, "t_end": 5.0, "kind": "saturation", "detail": "torque at the limit on joint(s) [1, 2]"},
                   {"t": 7.5, "t_end": 8.0, "kind": "saturation", "detail": "torque at the limit on joint(s) [2]"}]
    assert evs[1] is not r.events[0]  # copies: the result's events are not changed
    # without T in meta: the median sample interval
    r.meta.pop("T")
    assert run_events(r)[0]["t_end"] == 2.5
    # no saturated time, or other joint counts, or no tau: no span
    assert [e["kind"] for e in run_events(Result(t=t, signals={"tau": tau}, meta=lims))] == []
    assert run_events(Result(t=t, signals={"tau": tau[:, :2]}, meta=lims, metrics={"saturated_time": 1.0})) == []
    assert run_events(Result(t=t, signals={"tau": tau}, meta={"plant_model": {"torque_limits": [None] * 3}},
                             metrics={"saturated_time": 1.0})) == []
    assert run_events(Result(t=t, signals={}, meta=lims, metrics={"saturated_time": 1.0})) == []
    # a divergence without a time or a hint; an interrupted or failed run's end
    r = Result(t=t, signals={}, meta={"status": "diverged", "divergence": {"quantity": "V", "value": 1e9}})
    assert run_events(r) == [{"t": 7.5, "kind": "diverged", "detail": "V = 1000000000.0"}]
    r.meta["divergence"] = {"time": 3.25, "quantity": "X", "value": "X", "hint": "raise k_X"}
    assert run_events(r) == [{"t": 3.25, "kind": "diverged", "detail": "X = X; raise k_X"}]
    r.meta["divergence"] = {"time": 3.25, "quantity": "X", "value": 1, "hint": None}
    assert run_events(r)[0]["detail"] == "X = 1"
    r = Result(t=t, signals={}, meta={"status": "failed"}, events=[{"t": 9.0, "kind": "x"}])
    assert run_events(r) == [{"t": 7.5, "kind": "interrupted", "detail": "status failed"}, {"t": 9.0, "kind": "x"}]
    assert run_events(Result(t=t, signals={}, meta={"status": "diverged"})) == []


def test_formatting_of_the_page_values():
    from forcectl.report import _events_list, _fmt, _metrics_table, _num, _short, _status_badge

    assert [_fmt(v) for v in (None, True, False, 3, np.int64(-2), 0.000123456, np.float32(2.5), float("nan"),
                              float("-inf"), [1, 2.25, None], (True,), "<a & b>")] == \
        ["–", "yes", "no", "3", "-2", "0.0001235", "2.5", "–", "–", "[1, 2.25, –]", "[yes]", "&lt;a &amp; b&gt;"]
    assert [_num(s) for s in (None, "", "True", "true", "False", "false", "1.5", "1e3", "abc")] == \
        [None, None, True, True, False, False, 1.5, 1000.0, "abc"]
    assert _short("One. Two.") == "One" and _short("") == "" and _short(None) == ""
    long = "word " * 40
    assert _short(long) == ("word " * 32).strip() + " …" and len(_short(long, 20)) <= 22
    assert _short("a" * 160) == "a" * 160 and _short("ab cd", limit=4) == "ab …"
    assert _status_badge("ok", {}) == "<span class='badge ok'>ok</span>"
    assert _status_badge("a<b", {"divergence": {"quantity": "q"}}) == \
        "<span class='badge bad'>a&lt;b at t = 0.0000 s (q)</span>"
    assert _events_list([]) == "<p class='muted'>no events logged</p>"
    forty = _events_list([{"t": 0.001 * i, "kind": "contact_lost"} for i in range(40)])
    assert forty.startswith("<ul class='events'><li><a") and forty.endswith("</li></ul>") and "more" not in forty
    assert forty.count("</li><li>") == 39
    assert "more" not in _events_list([{"t": 0.0, "kind": "x"}] * 40)
    assert "<li class='muted'>… 1 more</li>" in _events_list([{"t": 0.0, "kind": "x"}] * 41)
    odd = _events_list([{"t": 1.0, "kind": "my_kind", "detail": "d"}])
    assert odd == ("<ul class='events'><li><a href='#' class='ev' data-t='1.0' style='color:#7f7f7f'>t = 1.000 s</a> "
                   "<b>my_kind</b> <span class='muted'>d</span></li></ul>")
    many = _events_list([{"t": 0.001 * i, "kind": "contact_lost"} for i in range(43)])
    assert many.count("<li><a") == 40 and "<li class='muted'>… 3 more</li>" in many and "color:#9467bd" in many
    assert "t = 0.039 s</a> <b>contact lost</b> <span class='muted'></span>" in many
    tab = _metrics_table({"A": {"rms_z": 0.5, "t_from": 2.5}, "B<": {"peak_torque": 3}})
    assert "<th>A</th><th>B&lt;</th>" in tab and "<caption>after the transient, t ≥ 2.5 s</caption>" in tab
    assert "<tr><th>RMS z = q − q̂</th><td class='unit'>rad</td><td>0.5</td><td>–</td></tr>" in tab
    assert "<tr><th>peak |τ|</th><td class='unit'>N·m</td><td>–</td><td>3</td></tr>" in tab
    assert "<tr><th>status</th><td></td><td>?</td><td>?</td></tr>" in tab and "RMS q̃" not in tab
    assert tab.endswith("<tbody><tr><th>RMS z = q − q̂</th><td class='unit'>rad</td><td>0.5</td><td>–</td></tr>"
                        "<tr><th>peak |τ|</th><td class='unit'>N·m</td><td>–</td><td>3</td></tr>"
                        "<tr><th>status</th><td></td><td>?</td><td>?</td></tr></tbody></table>")
    assert _short("a" * 161) == "a" * 160 + " …"
    assert "<caption></caption>" in _metrics_table({"A": {}})


def test_compare_scene_is_built_from_the_first_run_with_opaque_controller_colours(tmp_path, monkeypatch):
    """The scene of a compare folder: one track per controller in compare.csv's order, each opaque in its
    controller's colour (RGBA, alpha 1), the first run's surface and desired path, at most 600 frames unless
    asked; a quoted cell keeps its line break; the header and the rows of the compare table in order."""
    import csv

    from forcectl.report import scene as scene_mod
    from forcectl.report import write_compare_report
    from forcectl.report.plots import controller_colours

    folder = _compare_folder(tmp_path / "cmp")
    first = Result.load(folder / "hybrid_observer")
    with open(folder / "compare.csv", "a", newline="") as f:
        csv.writer(f).writerow(["nobody", "", "", "", "", "ok", "two\rlines"])
    calls = []
    real = scene_mod.build_scene

    def spy(tracks, surface, path, **kw):
        calls.append((tracks, surface, np.asarray(path), kw))
        return real(tracks, surface, path, max_frames=5)

    monkeypatch.setattr(scene_mod, "build_scene", spy)
    page = write_compare_report(folder).read_bytes().decode("utf-8")  # no newline translation
    (tracks, surface, path, kw), = calls
    assert kw == {"max_frames": 600}
    assert [tr.label for tr in tracks] == ["hybrid_observer", "full_state"]
    for tr, hexc in zip(tracks, controller_colours(2)):
        assert tr.colour == [int(hexc[i:i + 2], 16) / 255 for i in (1, 3, 5)] + [1.0]
    np.testing.assert_array_equal(path, first["xd"])
    from forcectl.scenario import load_scenario

    assert surface == load_scenario("a465-paper").surface.model_dump(mode="json")
    write_compare_report(folder, out=tmp_path / "p.html", max_frames=7)
    assert calls[1][3] == {"max_frames": 7}
    assert "<td>two\rlines</td>" in page
    table = page.split("<h2>compare table (compare.csv)</h2>")[1].split("</table>")[0]
    assert table.startswith("<table class='metrics'><thead><tr><th title='controller'>controller</th>"
                            "<th title='rms_delta_lambda'>RMS |d_lambda| [N]</th><th title='peak_torque'>")
    assert re.fullmatch(r"<table class='metrics'><thead><tr>(<th title='[^']*'>[^<]*</th>){7}</tr></thead><tbody>"
                        r"(<tr><th style='color:[^']*'>[^<]*</th>(<td>[^<]*</td>){6}</tr>){4}</tbody>", table)
    # a short row of a damaged file (its controller cell missing) names no run: listed, not drawn
    (folder / "compare.csv").write_text("status,controller\nok\nok,full_state\n")
    page = write_compare_report(folder).read_text(encoding="utf-8")
    assert "<tr><th style='color:#000'></th></tr>" in page.replace("<td>ok</td>", "")
    assert [mk["label"] for mk in _data(page)["scene"]["markers"]] == ["full_state"]
    (folder / "compare.csv").write_text("status,controller\nok\n")
    with pytest.raises(ReportError, match=r"compare.csv names no run folder that exists \(\[None\]\)"):
        write_compare_report(folder)


def test_compare_traces_are_decimated_above_1200_samples():
    """The overlay keeps every sample of a run of at most 1200 in its window, and decimates a longer one."""
    from forcectl.report.plots import compare_figures

    for N, decimated in ((1200, False), (1201, True)):
        a = _hand_result(N=N, seed=N)
        (fig,) = compare_figures({"A": a}, {"A": []})
        lens = {len(tr["x"]) for tr in fig["figure"]["data"]}
        assert (lens == {N}) is (not decimated) and max(lens) <= N, (N, lens)


def test_plot_windows_include_samples_at_their_ends_to_1e_9():
    """A sample 1e-9 before the window's start or after its end (a tie in floating point) is plotted, in
    Fig. 2 and in the compare overlay."""
    from forcectl.report.plots import compare_figures, run_figures

    r = _hand_result(N=40)
    ks = [k for k in range(5, 35) if (r.t[k] + 1e-9) - 1e-9 == r.t[k] and (r.t[k] - 1e-9) + 1e-9 == r.t[k]]
    lo_k, hi_k = ks[0], ks[-1]
    assert hi_k - lo_k > 10
    r.meta["plot_window"] = (float(r.t[lo_k] + 1e-9), float(r.t[hi_k] - 1e-9))
    x = run_figures(r, [])[0]["figure"]["data"][0]["x"]
    assert np.array_equal(x, _f4(r.t[lo_k:hi_k + 1]))
    (fig,) = compare_figures({"A": r}, {"A": []})
    assert np.array_equal(fig["figure"]["data"][0]["x"], _f4(r.t[lo_k:hi_k + 1]))


def test_compare_events_merge_only_the_same_kind_within_1e_9():
    from forcectl.report.plots import compare_figures

    a, b = _hand_result(N=40, seed=1, t0=0.0), _hand_result(N=40, seed=2, t0=0.0)
    assert (1e-9 - 0.0) == 1e-9
    evs = {"A": [{"t": 0.0, "kind": "force_control"}, {"t": 0.05, "kind": "contact_made"},
                 {"t": 0.25, "kind": "diverged"}],
           "B": [{"t": 1e-9, "kind": "force_control"}, {"t": 0.2, "kind": "force_control"},
                 {"t": 0.05 + 1e-12, "kind": "contact_made"}, {"t": 0.25, "kind": "diverged"},
                 {"t": 0.1, "kind": "saturation", "t_end": 0.2}]}
    (fig,) = compare_figures({"A": a, "B": b}, evs)
    labels = sorted((x["text"], x["x"]) for x in fig["figure"]["layout"]["annotations"] if x.get("xref") != "paper")
    assert labels == [("contact", 0.05), ("diverged", 0.25), ("diverged", 0.25), ("force control", 0.0),
                      ("force control", 1e-9), ("force control", 0.2)]
    assert not [s for s in fig["figure"]["layout"]["shapes"] if s["type"] == "rect"]  # no saturation span


def test_controller_colours_past_the_eight_follow_the_golden_angle():
    """Colour 9 on: hue k·137.50776° (mod 360) for k = 1, 2, … in turn, skipping the hues within 15° of the
    reserved red (0°), orange (30°) and green (120°); lightness 0.35, 0.5, 0.62 by k mod 3; saturation 0.75."""
    import colorsys

    from forcectl.report.plots import controller_colours

    cs = controller_colours(30)[8:]
    k, expect = 0, []
    while len(expect) < len(cs):
        k += 1
        h = (k * 137.50776) % 360.0
        if min(min(abs(h - r), 360 - abs(h - r)) for r in (0.0, 30.0, 120.0)) < 15.0:
            continue
        r, g, b = colorsys.hls_to_rgb(h / 360.0, (0.35, 0.5, 0.62)[k % 3], 0.75)
        expect.append("#%02x%02x%02x" % (round(255 * r), round(255 * g), round(255 * b)))
    assert cs == expect
    assert k > len(cs)  # some hues were skipped


def test_without_meshcat_the_report_says_how_to_install_it(tmp_path, monkeypatch):
    import sys

    from forcectl.errors import DependencyError

    folder = _hand_folder(tmp_path / "r")
    monkeypatch.setitem(sys.modules, "meshcat", None)  # import meshcat raises ImportError
    with pytest.raises(DependencyError) as info:
        __import__("forcectl.report", fromlist=["_libraries"])._libraries()
    assert str(info.value).startswith("the HTML report needs meshcat (pip install 'forcectl[report]'): ")
    assert folder.is_dir()


def test_run_events_at_the_limit_exactly_and_of_short_runs():
    """|τ| = lim·(1 − 1e-9) exactly is at the limit (its joint named); a span ends one sample time T (meta's)
    after its last sample, else one median sample interval, else (a single sample) at that sample."""
    lim = 3.0
    t = np.array([0.0, 0.5, 1.0, 1.5])
    tau = np.zeros((4, 2))
    tau[1, 1] = -lim * (1 - 1e-9)
    r = Result(t=t, signals={"tau": tau}, meta={"T": 0.3, "plant_model": {"torque_limits": [None, lim]}},
               metrics={"saturated_time": 0.3})
    assert run_events(r) == [{"t": 0.5, "t_end": 0.8, "kind": "saturation",
                              "detail": "torque at the limit on joint(s) [2]"}]
    r.meta.pop("T")
    assert run_events(r)[0]["t_end"] == 1.0
    r = Result(t=t[:2], signals={"tau": tau[:2]}, meta=dict(r.meta), metrics=r.metrics)
    assert run_events(r)[0]["t_end"] == 1.0  # two samples: their interval
    r = Result(t=t[1:2], signals={"tau": tau[1:2]}, meta=dict(r.meta), metrics=r.metrics)
    assert run_events(r) == [{"t": 0.5, "t_end": 0.5, "kind": "saturation",
                              "detail": "torque at the limit on joint(s) [2]"}]


def test_page_selector_and_missing_mesh_note():
    """More than one robot: a selector naming each (escaped); meshes not found: the first six named and how
    many more, with the note that the arm is also drawn as primitives; one robot and every mesh: neither."""
    from forcectl.report import _page

    scene = {"markers": [{"label": "a<1"}, {"label": "b"}], "t": [0.0, 0.5, 1.0],
             "missing": [f"m{i}.stl" for i in range(8)]}
    page = _page("T", "S", "<b>ok</b>", scene, [{"id": "x", "title": "plot <1>"}], {},
                 [("side", "<p>side body</p>"), ("later", "<p>later body</p>")], [("n1", "#123456")])
    assert ("<label>robot <select id='robot-select' aria-label='robot shown'><option value='0'>a&lt;1</option>"
            "<option value='1'>b</option></select></label>") in page
    assert ("<div class='scene-note' id='scene-note'>mesh not found: m0.stl, m1.stl, m2.stl, m3.stl, m4.stl, "
            "m5.stl and 2 more — the arm is also drawn as primitives</div>") in page
    assert 'id="slider" type="range" min="0" max="2"' in page
    assert "<section class='plot'><h3>plot &lt;1&gt;</h3><div id='plot-x' class='plotdiv'></div></section>" in page
    assert "<h2>side</h2><p>side body</p></div>" in page and "<section><h2>later</h2><p>later body</p></section>" in page
    assert "<span class='swatch' style='background:#123456'></span>n1 " in page and "<b>ok</b>" in page
    assert "traced paths:" in page and "background:#ff7f0e" not in page
    page2 = _page("T", "S", "", scene, [{"id": "x", "title": "A"}, {"id": "y", "title": "B"}], {},
                  [("side", "<p>1</p>"), ("b", "<p>2</p>"), ("c", "<p>3</p>")], [])
    assert ("<section class='plot'><h3>A</h3><div id='plot-x' class='plotdiv'></div></section>"
            "<section class='plot'><h3>B</h3>") in page2
    assert "<section><h2>b</h2><p>2</p></section><section><h2>c</h2><p>3</p></section>" in page2
    assert "<span class='swatch' style='background:#ff7f0e'></span>traced path\n" in page2
    scene = {"markers": [{"label": "a"}], "t": [0.0], "missing": [f"m{i}.stl" for i in range(6)]}
    page = _page("T", "S", "", scene, [], {}, [], [])
    assert "<select id='robot-select'" not in page and "<label>robot" not in page
    assert "mesh not found: m0.stl, m1.stl, m2.stl, m3.stl, m4.stl, m5.stl — the arm" in page
    page = _page("T", "S", "", {"markers": [{"label": "a"}], "t": [0.0], "missing": []}, [], {}, [], [])
    assert '<div class="side"><h2>now</h2><div id="readout"></div></div>' in page
    assert "<div class='scene-note'" not in page and "mesh not found" not in page
    assert '<div id="scene-pane"></div>\n    <div class="controls">' in page  # nothing in the note's place
    seven = {"markers": [{"label": "a"}], "t": [0.0], "missing": [f"m{i}.stl" for i in range(7)]}
    assert "m5.stl and 1 more — the arm" in _page("T", "S", "", seven, [], {}, [], [("x", "#000000")])
    assert "traced paths:\n" in _page("T", "S", "", seven, [], {}, [], [("x", "#000000")])
    assert '<div class="controls">\n      <button id="play"' in page  # no selector, nothing in its place
