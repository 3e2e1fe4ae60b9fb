"""The Python surface: ``forcectl.run`` takes a scenario, a name or a path; ``Result.load`` reads a run
folder back whole; a short ``repr`` and a notebook display; progress through tqdm in a terminal and in a
notebook."""
from __future__ import annotations

import io
import json
import sys
import types

import numpy as np
import pytest

import forcectl
from forcectl.errors import RunFolderError
from forcectl.results.result import Result
from forcectl.scenario import builtin_scenario_text, load_scenario

SHORT = ["timing.t_end=15.3"]


def test_run_takes_a_name_a_path_or_a_scenario(tmp_path):
    by_name = forcectl.run("a465-paper", overrides=SHORT)
    p = tmp_path / "paper.yaml"
    p.write_text(builtin_scenario_text("a465-paper"))
    by_path = forcectl.run(p, overrides=SHORT)
    by_object = forcectl.run(scenario=load_scenario("a465-paper", SHORT))
    positional = forcectl.run(load_scenario("a465-paper", SHORT))
    for other in (by_path, by_object, positional):
        np.testing.assert_array_equal(other["q"], by_name["q"])
        assert other.metrics["rms_delta_lambda"] == by_name.metrics["rms_delta_lambda"]
    with pytest.raises(forcectl.ScenarioError, match="no built-in of that name"):
        forcectl.run("no-such-scenario")


def test_result_load_reads_metrics_events_and_status(tmp_path):
    res = forcectl.run("a465-paper", overrides=SHORT, out=tmp_path / "r", figures=False)
    back = Result.load(tmp_path / "r")
    doc = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert back.metrics == doc["metrics"] and back.events == doc["events"] and back.status == "ok"
    assert back.meta["scenario"] == "a465-paper"
    np.testing.assert_array_equal(back["q"], res["q"])  # 17 significant digits: exact
    assert Result.from_csv(tmp_path / "r" / "timeseries.csv").status == "unknown"  # no metadata: not "ok"
    with pytest.raises(RunFolderError, match="missing timeseries.csv, metrics.json"):
        Result.load(tmp_path)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "timeseries.csv").write_text("t\n0\n")
    (tmp_path / "bad" / "metrics.json").write_text("{not json")
    with pytest.raises(RunFolderError, match=r"metrics\.json: unreadable"):
        Result.load(tmp_path / "bad")


def test_repr_is_short_and_the_notebook_display_a_table():
    res = forcectl.run("a465-paper", overrides=SHORT)
    r = repr(res)
    assert len(r) < 600, len(r)
    assert r.startswith("<Result 'a465-paper' status='ok' t = 15 … 15.294 s, 43 samples; signals: q, qd")
    assert "rms_delta_lambda=" in r and "array" not in r
    h = res._repr_html_()
    assert h.startswith("<table>") and "<th style='text-align:left'>status</th>" in h and "43 samples" in h
    empty = Result(t=np.zeros(0), signals={})
    assert "no samples" in repr(empty) and "status='ok'" in repr(empty)


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_true_draws_a_tqdm_bar_on_a_terminal(monkeypatch):
    err = _Tty()
    monkeypatch.setattr(sys, "stderr", err)
    from forcectl.sim import loop

    seen = []
    real = loop.Progress.__call__

    def spy(self, done):
        seen.append(done)
        real(self, done)
        if self._bar is not None:
            seen.append(type(self._bar).__module__)

    monkeypatch.setattr(loop.Progress, "__call__", spy)
    monkeypatch.setattr(loop.Progress.__init__, "__defaults__", (True, 0.0, None, "simulating", "s"))
    forcectl.run("a465-paper", overrides=SHORT, progress=True)
    assert "tqdm.std" in seen and max(d for d in seen if isinstance(d, float)) == pytest.approx(0.287, abs=0.01)
    assert "simulating" in err.getvalue() and err.getvalue().endswith("\r")  # drawn, then cleared
    quiet = io.StringIO()
    monkeypatch.setattr(sys, "stderr", quiet)
    forcectl.run("a465-paper", overrides=SHORT, progress=True)
    assert quiet.getvalue() == ""  # not a terminal, not a notebook: nothing


def test_progress_in_a_notebook_is_tqdm_auto(monkeypatch):
    """In a Jupyter kernel the bar is tqdm.auto's (a widget where ipywidgets is installed), whatever stderr is."""
    from forcectl.util.progress import bar, in_notebook

    assert not in_notebook()

    class ZMQInteractiveShell:
        pass

    fake = types.ModuleType("IPython")
    fake.get_ipython = lambda: ZMQInteractiveShell()
    monkeypatch.setitem(sys.modules, "IPython", fake)
    assert in_notebook()
    import tqdm.auto

    b = bar(10, "simulating", stream=io.StringIO())
    try:
        assert isinstance(b, tqdm.auto.tqdm)
    finally:
        b.close()
    from forcectl.studies.engine import Progress

    p = Progress(3, label="sweep", stream=io.StringIO())
    p.update("ok")
    assert p.tty and p._bar.n == 1
    p.close()
