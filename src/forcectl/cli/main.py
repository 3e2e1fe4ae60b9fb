"""The ``forcectl`` command line.

    forcectl reproduce [--out DIR] [--quiet]          the paper's experiment (a465-paper)
    forcectl run FILE|NAME [--out DIR] [--set k=v]    any scenario
    forcectl scenario list | show NAME                built-in scenarios as YAML
    forcectl excite ROBOT_OR_SCENARIO [--out FILE]    an excitation scenario for identification
    forcectl identify RUN_DIR... --robot FILE         the robot's parameters from its logs
    forcectl --version

Every command takes ``-v``/``--verbose`` (debug messages) and ``-q``/``--quiet`` (warnings only, no
progress bar), also before the command (``forcectl -v run ...``); the messages go through the
standard :mod:`logging` (logger ``forcectl``). Every command that writes files ends with one line
``written: WHERE (ITEM, ...)`` (:func:`forcectl.cli.common.closing_line`). A closed standard output
(``forcectl scenario list | head``) ends the command quietly with status 0.

Exit status (:data:`forcectl.errors.EXIT_STATUS_TABLE`): 0 ok, 1 a simulation diverged (its
partial results are still written) or a checked condition failed, 2 bad input (malformed scenario,
unreachable target, bad option, robot file), 3 an output folder or file that cannot be written,
4 `deploy` stopped for safety, 5 an internal error, 6 `deploy` ran to the end with lost measurements, 130/143 interrupted by SIGINT/SIGTERM (everything computed so far written).
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
from typing import Sequence

from forcectl.errors import EXIT_STATUS_TABLE, ForcectlError, Interrupted, exit_status

from forcectl.cli.common import format_metrics_table  # noqa: F401  (re-exported)

__all__ = ["main", "build_parser", "format_metrics_table"]

#: the command modules, in the order of ``forcectl --help``: each has ``register(subparsers)`` and sets ``func``
COMMANDS: list[str] = ["forcectl.cli.run", "forcectl.cli.compare", "forcectl.cli.gains", "forcectl.cli.report",
                       "forcectl.cli.sweep", "forcectl.cli.hardware", "forcectl.cli.scenario",
                       "forcectl.cli.scene", "forcectl.cli.excite", "forcectl.cli.identify"]

def _add_log_options(parser: argparse.ArgumentParser) -> None:
    """``-v``/``--verbose`` on every (sub-)command, and ``-q``/``--quiet`` where the command has none."""
    opts = {s for a in parser._actions for s in a.option_strings}
    if "-v" not in opts and "--verbose" not in opts:
        parser.add_argument("-v", "--verbose", action="count", default=0, help="debug messages on stderr")
    if "-q" not in opts and "--quiet" not in opts:
        parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only on stderr")
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sp in a.choices.values():
                _add_log_options(sp)


def build_parser() -> argparse.ArgumentParser:
    """The ``forcectl`` parser: one sub-command per module of :data:`COMMANDS`."""
    from forcectl import __version__

    p = argparse.ArgumentParser(prog="forcectl", description="Hybrid force/position control with a velocity observer.",
                                epilog=EXIT_STATUS_TABLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"forcectl {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, dest="log_verbose",
                   help="debug messages on stderr (also after the command)")
    p.add_argument("-q", "--quiet", action="store_true", dest="log_quiet",
                   help="warnings and errors only, no progress bars (also after the command)")
    sub = p.add_subparsers(dest="command", required=True)
    for module in COMMANDS:
        importlib.import_module(module).register(sub)
    for sp in sub.choices.values():
        _add_log_options(sp)
    _add_allow_code(sub)
    return p


#: the help of ``--allow-code`` (docs/scenario.md, "Custom surfaces")
ALLOW_CODE_HELP = ("this scenario runs Python code: let a custom surface (surface.class) import its module or run "
                   "its file (refused without it; only for scenarios you trust as a program)")


def _add_allow_code(sub: argparse._SubParsersAction) -> None:
    """``--allow-code`` on every command (:func:`forcectl.task.surfaces.allow_code`)."""
    for parser in dict.fromkeys(sub.choices.values()):
        nested = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if nested:
            for n in nested:
                _add_allow_code(n)
        elif not any("--allow-code" in a.option_strings for a in parser._actions):
            parser.add_argument("--allow-code", action="store_true", dest="allow_code", help=ALLOW_CODE_HELP)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (see :data:`forcectl.errors.EXIT_STATUS_TABLE`).

    As the program itself (``argv`` None: the ``forcectl`` script, ``python -m forcectl``) the process
    then ends at once (:func:`_leave`): everything is written and closed by then, and the interpreter's
    own teardown of the loaded modules (Pinocchio, Numba, Matplotlib) would cost ≈ 0.4 s of CPU.
    """
    code = _main(argv)
    if argv is None:
        _leave(code)
    return code


def _leave(code: int) -> None:
    """End the process with ``code`` after the ``atexit`` handlers and a flush of the standard streams,
    without the interpreter's teardown of modules and objects; only with no other thread running (a
    thread would be joined by a normal exit)."""
    import atexit
    import os
    import threading

    if threading.active_count() != 1:
        return
    run_exit = getattr(atexit, "_run_exitfuncs", None)
    if run_exit is None:  # not CPython: the normal exit
        return
    run_exit()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more can be said
            pass
    os._exit(code)


def _main(argv: Sequence[str] | None) -> int:
    from forcectl.util import interrupt
    from forcectl.util import outdir
    from forcectl.errors import EXIT_OUTPUT

    try:  # the command modules import the numerical stack here: a signal is recorded, acted on below
        with interrupt.recorded():
            parser = build_parser()
            args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error, already printed (2)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    except KeyboardInterrupt:  # (not the main thread: no handler could be installed)
        interrupt.received = interrupt.received or 2
    if interrupt.received is not None:
        signum, interrupt.received = interrupt.received, None
        print(f"interrupted by {interrupt.signal_name(signum)} before the command started: nothing was written",
              file=sys.stderr)
        return 128 + signum
    from forcectl.cli.common import configure_logging

    if getattr(args, "log_quiet", False):
        args.quiet = True  # ``forcectl -q CMD`` as ``forcectl CMD -q``
    configure_logging(verbose=int(getattr(args, "verbose", 0) or 0) + int(getattr(args, "log_verbose", 0) or 0),
                      quiet=bool(getattr(args, "quiet", False)))
    allowed = contextlib.nullcontext()
    if getattr(args, "allow_code", False):  # this command's scenarios may run the Python code they name
        from forcectl.task.surfaces import code_allowed_here

        allowed = code_allowed_here()
    with interrupt.handlers(), allowed:
        code = EXIT_OUTPUT
        try:
            code = _dispatch(args, argv)
            return code
        finally:
            if code in (0, 1):  # finished (diverged runs are results): their folders are protected
                outdir.finish()
            outdir.release()


def _dispatch(args: argparse.Namespace, argv: Sequence[str] | None) -> int:
    """The command's exit status; every exception turned into its message and status."""
    from forcectl.errors import EXIT_OUTPUT

    try:
        return int(args.func(args) or 0)
    except Interrupted as exc:
        if exc.result is None:
            print(f"{exc}", file=sys.stderr)
        return exit_status(exc)
    except KeyboardInterrupt:  # a signal handler that could not be installed (not the main thread)
        print("interrupted", file=sys.stderr)
        return 130
    except ForcectlError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exit_status(exc)
    except BrokenPipeError:  # stdout closed early (e.g. piped into head): the reader has what it wanted
        _silence_stdout()
        return 0
    except OSError as exc:  # a file forcectl could not read or write, outside the checked paths
        name = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"error: I/O failure on{name}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_OUTPUT
    except Exception as exc:  # noqa: BLE001 - never a bare traceback for the user
        return _internal_error(exc, argv)


def _silence_stdout() -> None:
    """Point the closed standard output at /dev/null, so that the interpreter's last flush does not
    fail again (Python's own advice for SIGPIPE)."""
    import os

    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError):  # no real file descriptor (a test's captured stdout)
        pass


def _internal_error(exc: BaseException, argv: Sequence[str] | None) -> int:
    """Say that this is a bug, save the traceback to a file and say where to report it."""
    import os
    import tempfile
    import traceback

    from forcectl.errors import EXIT_INTERNAL

    text = "".join(traceback.format_exception(exc))
    cmd = " ".join(["forcectl", *(sys.argv[1:] if argv is None else list(argv))])
    log = None
    try:
        fd, log = tempfile.mkstemp(prefix="forcectl-internal-error-", suffix=".txt")
        with os.fdopen(fd, "w") as fh:
            fh.write(f"command: {cmd}\n\n{text}")
    except OSError:
        log = None
    print(f"internal error (a bug in forcectl, not in your input): {type(exc).__name__}: {exc}", file=sys.stderr)
    print("please report it on the forcectl project's issue tracker with the command line"
          + (f" and the traceback saved in {log}" if log else f" and this traceback:\n{text}"), file=sys.stderr)
    if os.environ.get("FORCECTL_DEBUG"):
        print(text, file=sys.stderr)
    return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
