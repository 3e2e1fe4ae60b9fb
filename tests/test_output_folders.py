"""Output folders and files that keep the user's data: atomic writes, the folder lock, the marker.

Every statement here is checked from outside the code: files read back from disk after a writer
failed between its write and its rename, a second real process racing for the folder lock, the
marker read as plain JSON.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
from pathlib import Path

import pytest

from forcectl.errors import OutputError
from forcectl.util import atomic, outdir


# ---------------------------------------------------------------- atomic files

def test_temp_name_is_hidden_in_the_same_folder_with_the_pid_and_the_extension(tmp_path):
    p = tmp_path / "fig.png"
    assert atomic.temp_name(p) == tmp_path / f".fig.tmp-{os.getpid()}.png"


def test_a_crash_between_write_and_rename_keeps_the_old_file_whole(tmp_path):
    p = tmp_path / "metrics.json"
    p.write_text("old\n")
    with pytest.raises(KeyboardInterrupt):
        with atomic.atomic_path(p) as tmp:
            tmp.write_text("new, half written")
            raise KeyboardInterrupt  # the process is stopped before the rename
    assert p.read_text() == "old\n"
    assert sorted(e.name for e in tmp_path.iterdir()) == ["metrics.json"]  # no temporary file left


def test_a_write_that_fails_is_an_output_error_naming_the_file_and_leaves_nothing(tmp_path):
    p = tmp_path / "a.txt"
    with pytest.raises(OutputError) as e:
        with atomic.atomic_path(p) as tmp:
            tmp.write_text("x")
            raise PermissionError(13, "Permission denied")
    assert str(e.value) == f"cannot write {p}: Permission denied"
    assert e.value.path == p
    assert list(tmp_path.iterdir()) == []
    missing = tmp_path / "no" / "such" / "b.txt"
    with pytest.raises(OutputError, match=rf"cannot write {missing}: No such file or directory"):
        atomic.write_text(missing, "x")


def test_write_text_replaces_the_file_whole_and_returns_its_path(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("a much longer old content\n" * 10)
    assert atomic.write_text(str(p), "b: 1\n") == p
    assert p.read_bytes() == b"b: 1\n"
    assert [e.name for e in tmp_path.iterdir()] == ["s.yaml"]


def test_savefig_writes_a_png_the_format_read_from_the_final_name(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=(1, 1))
    p = tmp_path / "f.png"
    assert atomic.savefig(fig, str(p), dpi=10) == p
    plt.close(fig)
    png = p.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert int.from_bytes(png[16:20], "big") == int.from_bytes(png[20:24], "big") == 10  # 1 in at dpi=10
    assert [e.name for e in tmp_path.iterdir()] == ["f.png"]


# ---------------------------------------------------------------- folder lock and marker

def _try_prepare(path: str, q) -> None:  # pragma: no cover - runs in a child process
    try:
        outdir.prepare(path, key="k", command="run")
        q.put("got it")
    except OutputError as exc:
        q.put(str(exc))
    except BaseException as exc:  # anything else: say so at once rather than leave the parent waiting
        q.put(f"crashed: {exc!r}")


def _race(path: Path) -> str:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_try_prepare, args=(str(path), q))
    p.start()
    out = q.get(timeout=30)
    p.join(30)
    return out


def test_two_processes_racing_for_a_folder_the_second_is_refused_until_release(tmp_path):
    out = tmp_path / "run"
    outdir.prepare(out, key="k", command="run")
    try:
        assert outdir.held(out)
        assert _race(out) == (f"the output folder {out} is in use by another forcectl process; wait for it or "
                              f"choose another --out")
    finally:
        outdir.release(out)
    assert not outdir.held(out)
    assert _race(out) == "got it"  # released: the other process gets it (and releases it at its end)


def test_marker_says_running_then_done_with_command_and_key(tmp_path):
    out = tmp_path / "r"
    assert outdir.prepare(out, key="abc", command="forcectl run") == out
    try:
        assert json.loads((out / outdir.MARKER).read_text()) == {"command": "forcectl run", "key": "abc",
                                                                  "state": "running"}
        assert sorted(e.name for e in out.iterdir()) == [outdir.MARKER]  # the write probe is gone
        outdir.finish()
        assert json.loads((out / outdir.MARKER).read_text())["state"] == "done"
    finally:
        outdir.release()


def test_an_explicit_folder_with_other_files_is_refused_and_kept(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    with pytest.raises(OutputError) as e:
        outdir.prepare(out, key="k")
    assert str(e.value) == (f"the output folder {out} holds other files; pass --overwrite to replace its "
                            f"contents, or choose another --out")
    assert e.value.path == out
    assert (out / "thesis.tex").read_text() == "years of work"
    other = tmp_path / "held-meanwhile"
    outdir.prepare(other, key="o")
    try:
        with pytest.raises(OutputError):
            outdir.prepare(out, key="k")
        assert outdir.held(other)  # a refusal releases its own folder only
    finally:
        outdir.release(other)
    assert not outdir.held(out)  # the refusal releases the lock
    outdir.prepare(out, key="k", overwrite=True)
    outdir.release(out)
    assert sorted(e.name for e in out.iterdir()) == [outdir.MARKER]


def test_another_finished_run_is_refused_naming_its_command(tmp_path):
    out = tmp_path / "r"
    outdir.prepare(out, key="one", command="forcectl run")
    outdir.finish(out)
    outdir.release(out)
    with pytest.raises(OutputError, match=r"holds another forcectl run \(written by forcectl run\); pass "
                                          r"--overwrite"):
        outdir.prepare(out, key="two", command="forcectl run")
    with pytest.raises(OutputError, match=r"holds another forcectl run \(an earlier forcectl run with other "
                                          r"input: a changed study or other --set\)"):
        outdir.prepare(out, key="two", command="forcectl run", resume=True)
    assert json.loads((out / outdir.MARKER).read_text())["key"] == "one"


def test_same_command_replaces_and_resume_keeps(tmp_path):
    out = tmp_path / "s"
    outdir.prepare(out, key="k", command="sweep")
    (out / "runs.csv").write_text("finished runs")
    outdir.finish(out)
    outdir.release(out)
    outdir.prepare(out, key="k", command="sweep", resume=True)  # resume: kept, marker back to running
    outdir.release(out)
    assert (out / "runs.csv").read_text() == "finished runs"
    assert json.loads((out / outdir.MARKER).read_text()) == {"command": "sweep", "key": "k", "state": "running"}
    outdir.prepare(out, key="k", command="sweep")  # the same command without resume: replaced
    outdir.release(out)
    assert sorted(e.name for e in out.iterdir()) == [outdir.MARKER]


def test_an_unfinished_attempt_is_reused_only_by_the_same_kind_of_command_without_resume(tmp_path):
    out = tmp_path / "u"
    outdir.prepare(out, key="a", command="run")
    (out / "timeseries.csv").write_text("partial")
    outdir.release(out)  # killed: the marker still says running
    with pytest.raises(OutputError):
        outdir.prepare(out, key="b", command="sweep")
    with pytest.raises(OutputError):
        outdir.prepare(out, key="b", command="run", resume=True)
    outdir.prepare(out, key="b", command="run")
    outdir.release(out)
    assert json.loads((out / outdir.MARKER).read_text())["key"] == "b"
    assert not (out / "timeseries.csv").exists()


def test_a_default_folder_holding_only_forcectl_files_is_replaced_and_other_files_are_not(tmp_path):
    out = tmp_path / "runs" / "a465"
    out.mkdir(parents=True)
    for n in ("timeseries.csv", "metrics.json", "scenario.yaml", "force.png", "compare.csv", "gains_map.csv",
              f".x{atomic.TEMP_MARK}12.png"):
        (out / n).write_text("x")
    sub = out / "case-1"
    sub.mkdir()
    (sub / outdir.MARKER).write_text("{}")
    outdir.prepare(out, key="k", explicit=False)
    outdir.finish(out)
    outdir.release(out)
    assert sorted(e.name for e in out.iterdir()) == [outdir.MARKER]
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="holds another forcectl run"):
        outdir.prepare(out, key="other", explicit=False)
    assert (out / "notes.txt").read_text() == "mine"
    deep = tmp_path / "d"
    (deep / "a" / "b").mkdir(parents=True)
    (deep / "a" / "b" / "timeseries.csv").write_text("x")
    outdir.prepare(deep, key="k", explicit=False)  # two unmarked levels of forcectl files: ours
    outdir.release(deep)
    assert sorted(e.name for e in deep.iterdir()) == [outdir.MARKER]
    (deep / "a" / "b" / "c").mkdir(parents=True)
    (deep / "a" / "b" / "c" / "timeseries.csv").write_text("x")  # three unmarked levels down: not ours
    (deep / outdir.MARKER).unlink()
    with pytest.raises(OutputError, match="holds other files"):
        outdir.prepare(deep, key="k", explicit=False)


def test_a_file_in_the_way_and_an_unwritable_folder_are_output_errors(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError) as e:
        outdir.prepare(f / "run", key="k")
    assert str(e.value) == f"output folder {f / 'run'}: {f} is a file, not a folder"
    assert e.value.path == f / "run"
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            with pytest.raises(OutputError, match=rf"the output folder {ro} is not writable: Permission denied"):
                outdir.prepare(ro, key="k")
            with pytest.raises(OutputError, match=rf"cannot create the output folder {ro / 'x'}: Permission"):
                outdir.prepare(ro / "x", key="k")
        finally:
            ro.chmod(0o700)


def test_preparing_a_held_folder_again_keeps_it(tmp_path):
    out = tmp_path / "h"
    outdir.prepare(out, key="k")
    (out / "timeseries.csv").write_text("rows")
    try:
        assert outdir.prepare(out, key="other") == out
        assert (out / "timeseries.csv").read_text() == "rows"
    finally:
        outdir.release(out)


def test_command_key_and_default_folder_by_hand(tmp_path):
    import hashlib
    assert outdir.command_key("run", "a465", 3) == hashlib.sha256(b"run\x1fa465\x1f3").hexdigest()[:16]
    assert outdir.default_folder(tmp_path, "a465") == tmp_path / "a465"
    h = hashlib.sha256("kf=2\x1fm=1".encode()).hexdigest()[:8]
    assert outdir.default_folder(tmp_path, "a465", ["kf=2", "m=1"]) == tmp_path / f"a465-set-{h}"


def test_a_forked_helper_closes_the_inherited_locks_and_asks_for_sigkill_at_its_parents_death(tmp_path,
                                                                                              monkeypatch):
    """prctl(2): ``PR_SET_PDEATHSIG`` is option 1 and its argument the signal (SIGKILL, 9); a child whose
    parent is already gone leaves with status 1. The real fork-and-kill is in tests/test_trust.py; here the
    calls are recorded in this process (prctl and _exit replaced) and the lock state read back."""
    from forcectl.util import forked

    calls = []

    class _Libc:
        def prctl(self, *args):
            calls.append(("prctl", *args))
            return 0

    monkeypatch.setattr(forked.ctypes, "CDLL", lambda name, use_errno: calls.append(("CDLL", name, use_errno))
                        or _Libc())
    monkeypatch.setattr(forked.os, "_exit", lambda code: calls.append(("exit", code)))
    out = tmp_path / "held"
    outdir.prepare(out, key="k")
    fd = outdir._held[out.resolve()]
    dup = os.dup(fd)  # the parent's copy of the open file (the one a fork would keep)
    try:
        forked.enter_child(os.getppid())
        assert not outdir.held(out)  # forgotten in the "child" ...
        assert calls == [("CDLL", None, True), ("prctl", 1, 9, 0, 0, 0)]
        with pytest.raises(OSError):
            os.fstat(fd)  # ... by closing its descriptor,
        assert _race(out).endswith("is in use by another forcectl process; wait for it or choose another --out")
        calls.clear()
        forked.enter_child(-1)  # the parent is not this process's parent any more: leave at once
        assert calls[-1] == ("exit", 1)
    finally:
        os.close(dup)  # ... not by unlocking it: the lock lived on the parent's copy until here
    assert _race(out) == "got it"


def test_finish_and_release_of_one_folder_leave_the_others_held(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    outdir.prepare(a, key="ka")
    outdir.prepare(b, key="kb")
    try:
        outdir.finish(a)
        assert json.loads((a / outdir.MARKER).read_text())["state"] == "done"
        assert json.loads((b / outdir.MARKER).read_text())["state"] == "running"
        outdir.release(a)
        assert not outdir.held(a) and outdir.held(b)
        outdir.release(tmp_path / "never-held")  # nothing to release: no error
        assert outdir.held(b)
    finally:
        outdir.release()
    assert not outdir.held(b)


def test_a_marker_that_is_not_a_json_object_is_another_run_not_a_crash(tmp_path):
    for text in ("[1, 2]\n", "not json", '"running"'):
        out = tmp_path / f"m{len(text)}"
        out.mkdir()
        (out / outdir.MARKER).write_text(text)
        with pytest.raises(OutputError, match=r"holds another forcectl run; pass --overwrite"):
            outdir.prepare(out, key="k")
        assert (out / outdir.MARKER).read_text() == text


def test_an_old_file_that_cannot_be_removed_is_an_output_error_naming_it(tmp_path, monkeypatch):
    out = tmp_path / "r"
    (out / "case-1").mkdir(parents=True)
    (out / "case-1" / outdir.MARKER).write_text("{}")

    def refuse(path, *a, **k):
        raise PermissionError(13, "Permission denied")  # what the OS says for a file it keeps

    monkeypatch.setattr(outdir.shutil, "rmtree", refuse)
    with pytest.raises(OutputError) as e:
        outdir.prepare(out, key="k", overwrite=True)
    assert str(e.value) == f"cannot remove the old {out / 'case-1'} from the output folder: Permission denied"
    assert e.value.path == out / "case-1"
    assert not outdir.held(out)


def test_defaults_a_named_folder_created_with_its_parents_for_a_run(tmp_path):
    out = tmp_path / "a" / "b" / "c"
    outdir.prepare(out, key="k")
    outdir.release(out)
    assert json.loads((out / outdir.MARKER).read_text()) == {"command": "run", "key": "k", "state": "running"}
    named = tmp_path / "named"
    named.mkdir()
    (named / "timeseries.csv").write_text("someone's csv")  # only forcectl's names, but the user named it
    with pytest.raises(OutputError, match="holds other files"):
        outdir.prepare(named, key="k")
    assert (named / "timeseries.csv").read_text() == "someone's csv"


def test_a_folder_that_cannot_be_created_or_written_is_an_output_error_naming_it(tmp_path, monkeypatch):
    """The OS's refusals are simulated (this may run as root, for whom permissions refuse nothing)."""
    def refuse(self, *a, **k):
        raise PermissionError(13, "Permission denied")

    out = tmp_path / "x"
    with monkeypatch.context() as m:
        m.setattr(Path, "mkdir", refuse)
        with pytest.raises(OutputError) as e:
            outdir.prepare(out, key="k")
    assert str(e.value) == f"cannot create the output folder {out}: Permission denied" and e.value.path == out
    with monkeypatch.context() as m:
        m.setattr(Path, "write_bytes", refuse)
        with pytest.raises(OutputError) as e:
            outdir.prepare(out, key="k")
    assert str(e.value) == f"the output folder {out} is not writable: Permission denied" and e.value.path == out
    assert list(out.iterdir()) == [] and not outdir.held(out)


def test_a_folder_locked_by_another_open_file_is_refused_naming_it(tmp_path):
    import fcntl
    out = tmp_path / "taken"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # held as another process's prepare would hold it
    try:
        with pytest.raises(OutputError) as e:
            outdir.prepare(out, key="k")
        assert e.value.path == out and "is in use by another forcectl process" in str(e.value)
        assert not outdir.held(out) and list(out.iterdir()) == []
    finally:
        os.close(fd)
