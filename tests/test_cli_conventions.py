"""CLI conventions: --version, -v/-q through logging on every command, one option name per thing
(old spellings kept), one closing-line format, a closed pipe is not an error, whole descriptions in
``scenario list``, and a README whose commands run after its own set-up."""
from __future__ import annotations

import argparse
import io
import re
import subprocess
import sys
from pathlib import Path

import pytest

from forcectl.cli.main import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["--set", "timing.t_end=15.3", "--no-figures"]


def test_version(capsys):
    from forcectl import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"forcectl {__version__}"


def _leaves(p: argparse.ArgumentParser, path: str = "forcectl"):
    subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, p
    for a in subs:
        for name, sp in a.choices.items():
            yield from _leaves(sp, f"{path} {name}")


def test_every_command_takes_verbose_and_quiet():
    leaves = list(_leaves(build_parser()))
    assert len(leaves) >= 10
    for path, p in leaves:
        opts = {s for a in p._actions for s in a.option_strings}
        assert {"-v", "--verbose", "-q", "--quiet"} <= opts, path


def test_verbose_and_quiet_go_through_logging(tmp_path, capsys):
    out = str(tmp_path / "r")
    assert main(["run", "a465-paper", "--out", out, "--overwrite", *SHORT]) == 0
    err = capsys.readouterr().err
    assert re.search(r"^a465-paper: simulated 0\.3 s in [\d.]+ s wall$", err, re.M) and "debug:" not in err
    assert main(["-v", "run", "a465-paper", "--out", out, "--overwrite", *SHORT]) == 0
    err = capsys.readouterr().err
    assert re.search(r"^debug: a465-paper: 43 samples at T = 0\.007 s", err, re.M)
    assert main(["run", "a465-paper", "--out", out, "--overwrite", "-v", *SHORT]) == 0  # after the command too
    assert "debug:" in capsys.readouterr().err
    for q in (["-q", "run"], ["run", "-q"]):
        assert main([*q, "a465-paper", "--out", out, "--overwrite", *SHORT]) == 0
        assert capsys.readouterr().err == ""
    import logging

    assert logging.getLogger("forcectl").level == logging.WARNING


def test_old_option_spellings_stay_aliases():
    p = build_parser()
    a = p.parse_args(["gains", "map", "a465-paper", "--jobs", "3"])
    b = p.parse_args(["gains", "map", "a465-paper", "--workers", "3"])
    assert a.jobs == b.jobs == 3
    # the same thing has the same name everywhere: local worker processes are --workers
    for cmd in (["compare", "x"], ["sweep", "x"], ["gains", "map", "x"]):
        help_text = _help(cmd[:-1])
        assert "--workers" in help_text, cmd


def _help(cmd: list[str]) -> str:
    buf = io.StringIO()
    p = build_parser()
    for path, leaf in _leaves(p):
        if path == "forcectl " + " ".join(cmd):
            leaf.print_help(buf)
    return buf.getvalue()


def test_one_closing_line_for_every_command(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "a465-paper", "--out", str(out), *SHORT, "-q"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == f"written: {out} (timeseries.csv, metrics.json, scenario.yaml)"
    assert main(["report", str(out)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert re.fullmatch(rf"written: {re.escape(str(out / 'report.html'))} \(\d+\.\d MB\)", last)
    assert main(["gains", "check", "a465-paper", "--json", str(tmp_path / "g.json")]) in (0, 1)  # 1: (43) fails
    assert capsys.readouterr().out.strip().splitlines()[-1] == f"written: {tmp_path / 'g.json'}"
    cmp = tmp_path / "c"
    assert main(["compare", "a465-paper", "--controllers", "hybrid_observer,backward_difference", "--out", str(cmp),
                 "--workers", "1", *SHORT, "-q"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == f"written: {cmp} (compare.csv, hybrid_observer/, backward_difference/)"


def test_a_closed_pipe_is_not_an_error(monkeypatch):
    class Closed(io.StringIO):
        def write(self, s):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(sys, "stdout", Closed())
    assert main(["scenario", "list"]) == 0
    monkeypatch.undo()
    # a real pipe whose reader stops after one line (as `forcectl scenario list | head -1`)
    proc = subprocess.Popen([sys.executable, "-m", "forcectl", "scenario", "list"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env={**__import__("os").environ,
                                                         "PYTHONPATH": str(ROOT / "src")})
    first = proc.stdout.readline()
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0 and first.startswith(b"a465-bowl") and b"Error" not in err


def test_scenario_list_shows_whole_descriptions(capsys):
    from forcectl.scenario import builtin_scenarios, load_scenario

    assert main(["scenario", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name, line in zip(builtin_scenarios(), lines):
        first = load_scenario(name).description.split(". ")[0].strip()
        assert line == f"{name:24s} {first}"
    assert max(len(ln) for ln in lines) > 24 + 91  # some first sentences are longer than the old cut


def test_readme_commands_run_in_the_set_up_environment():
    """The set-up activates the virtual environment before the first bare ``forcectl``/``pip``/``python``,
    so that every later command of the README runs as written."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```bash\n(.*?)```", text, re.S)
    setup = blocks[0]
    assert ". .venv/bin/activate" in setup
    before = setup.split(". .venv/bin/activate")[0]
    assert not re.search(r"(^|&& |\n)(forcectl|pip|python) ", before)
    assert "in a new shell, `. .venv/bin/activate`" in text
