"""Progress bars: a tqdm line on a terminal, tqdm.auto in a Jupyter kernel, nothing on a pipe or a log file."""
from __future__ import annotations

import io
import sys
import types

import tqdm

from forcectl.util import progress


class _Tty(io.StringIO):
    def isatty(self):
        return True


def _ipython(monkeypatch, get):
    fake = types.ModuleType("IPython")
    fake.get_ipython = get
    monkeypatch.setitem(sys.modules, "IPython", fake)


def test_is_terminal_only_for_a_stream_that_says_it_is_a_tty():
    assert progress.is_terminal(_Tty())
    assert not progress.is_terminal(io.StringIO())
    assert not progress.is_terminal(object())  # no isatty at all


def test_only_a_zmq_shell_is_a_notebook(monkeypatch):
    monkeypatch.delitem(sys.modules, "IPython", raising=False)
    assert progress.in_notebook() is False

    class TerminalInteractiveShell:
        pass

    class ZMQInteractiveShell:
        pass

    _ipython(monkeypatch, lambda: None)
    assert progress.in_notebook() is False
    _ipython(monkeypatch, TerminalInteractiveShell)
    assert progress.in_notebook() is False
    _ipython(monkeypatch, lambda: 1 / 0)  # an IPython that breaks: not a notebook
    assert progress.in_notebook() is False
    _ipython(monkeypatch, ZMQInteractiveShell)
    assert progress.in_notebook() is True


def test_a_bar_on_a_terminal_is_drawn_there_with_its_settings_and_leaves_no_line(monkeypatch):
    monkeypatch.delitem(sys.modules, "IPython", raising=False)
    assert progress.bar(10, "x", stream=io.StringIO()) is None
    tty = _Tty()
    b = progress.bar(10.0, "simulating", unit="s", stream=tty, delay=0.0, mininterval=0)
    assert type(b) is tqdm.std.tqdm
    assert (b.total, b.desc, b.unit, b.leave, b.delay) == (10.0, "simulating", "s", False, 0.0)
    assert callable(b.dynamic_ncols)  # dynamic_ncols=True: tqdm keeps the function that reads the width
    b.update(5)
    b.close()
    text = tty.getvalue()
    assert "simulating" in text and "5/10" in text and text.endswith("\r")  # cleared, no line left
    tty = _Tty()
    b = progress.bar(3, "now", stream=tty)  # no delay by default: drawn at once
    assert b.delay == 0 and "now" in tty.getvalue()
    b.close()
    monkeypatch.setattr(sys, "stderr", _Tty())
    b = progress.bar(None, "d", delay=7.0)
    assert b.fp is not None and b.delay == 7.0 and b.unit == "it"
    b.close()


def test_in_a_notebook_the_bar_is_tqdm_auto_whatever_the_stream(monkeypatch):
    class ZMQInteractiveShell:
        pass

    _ipython(monkeypatch, ZMQInteractiveShell)
    import tqdm.auto

    b = progress.bar(4, "runs", unit="run", stream=io.StringIO(), delay=3.0)
    try:
        assert isinstance(b, tqdm.auto.tqdm)
        assert (b.total, b.desc, b.unit, b.leave, b.delay) == (4, "runs", "run", False, 3.0)
    finally:
        b.close()
