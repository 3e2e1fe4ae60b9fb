"""Domain exception hierarchy of forcectl.

Every error forcectl raises on purpose derives from :class:`ForcectlError`, so a caller can
catch the whole family with one ``except`` clause and still tell the kinds apart.
"""
from __future__ import annotations

from typing import Any

__all__ = [
    "ForcectlError",
    "ModelError",
    "IdentificationError",
    "ScenarioError",
    "KinematicsError",
    "UnreachableError",
    "JointLimitError",
    "SimulationError",
    "DivergenceError",
    "DependencyError",
    "OutputError",
    "Interrupted",
    "EXIT_OK",
    "EXIT_FAILED",
    "EXIT_INPUT",
    "EXIT_OUTPUT",
    "EXIT_INTERNAL",
    "EXIT_STATUS_TABLE",
    "exit_status",
]


class ForcectlError(Exception):
    """Base class of every error forcectl raises on purpose."""


class ModelError(ForcectlError):
    """A robot description, frame or parameter that cannot be used."""


class ScenarioError(ForcectlError, ValueError):
    """A malformed scenario; the message names the key path and the problem.

    Parameters
    ----------
    problems
        List of ``(key_path, message)`` pairs.
    """

    def __init__(self, problems: list[tuple[str, str]] | str) -> None:
        if isinstance(problems, str):
            problems = [("", problems)]
        self.problems = problems
        lines = [f"{path}: {msg}" if path else msg for path, msg in problems]
        super().__init__("invalid scenario:\n  " + "\n  ".join(lines))


class KinematicsError(ForcectlError):
    """Inverse kinematics failed."""


class UnreachableError(KinematicsError):
    """A Cartesian target the contact point cannot reach.

    Attributes
    ----------
    point
        The target point (world frame, m).
    time
        The reference time at which the target was asked for, if known.
    """

    def __init__(self, message: str, point: Any = None, time: float | None = None) -> None:
        self.point = point
        self.time = time
        super().__init__(message)


class JointLimitError(UnreachableError):
    """The target is reachable only outside the joint limits (or on the other branch)."""


class SimulationError(ForcectlError):
    """A simulation that could not go on. ``result`` keeps what was computed so far."""

    def __init__(self, message: str, result: Any = None) -> None:
        self.result = result
        super().__init__(message)


class DivergenceError(SimulationError):
    """The closed loop diverged.

    Attributes
    ----------
    time
        Simulation time (s) at which divergence was detected.
    quantity
        Name of the quantity that left its bound.
    value
        Its value when detected.
    hint
        The likely cause, in words.
    result
        The partial :class:`~forcectl.results.result.Result` up to that time.
    """

    def __init__(self, time: float, quantity: str, value: float, hint: str, result: Any = None) -> None:
        self.time = time
        self.quantity = quantity
        self.value = value
        self.hint = hint
        msg = f"simulation diverged at t = {time:.4f} s: {quantity} = {value:.4g}"
        if hint:
            msg += f"\n  likely cause: {hint}"
        super().__init__(msg, result)


class DependencyError(ForcectlError, ImportError):
    """An optional dependency (e.g. MuJoCo) is needed but not installed."""


class OutputError(ForcectlError, OSError):
    """An output folder or file that cannot be used: not creatable, not writable, a file in the way,
    in use by another forcectl process, or holding other files (exit status 3).

    Attributes
    ----------
    path
        The folder or file concerned.
    """

    def __init__(self, message: str, path: Any = None) -> None:
        self.path = path
        super().__init__(message)

    def __str__(self) -> str:  # OSError's own formatting would show the args tuple
        return str(self.args[0]) if self.args else ""


class IdentificationError(ForcectlError):
    """Identification (forcectl identify) cannot use its input: a folder that is not a run, missing
    columns, a robot that does not match the run, or data that do not excite every base parameter."""


class Interrupted(SimulationError):
    """The process was asked to stop (SIGINT / SIGTERM, see :mod:`forcectl.util.interrupt`).

    Attributes
    ----------
    signum
        The signal number.
    result
        The partial :class:`~forcectl.results.result.Result` when a simulation was stopped, else None.
    """

    def __init__(self, signum: int, result: Any = None) -> None:
        import signal

        self.signum = int(signum)
        try:
            name = signal.Signals(self.signum).name
        except ValueError:  # pragma: no cover
            name = f"signal {self.signum}"
        self.signal_name = name
        super().__init__(f"interrupted by {name}", result)


# ---------------------------------------------------------------------- exit statuses
EXIT_OK = 0  #: success
EXIT_FAILED = 1  #: the simulation diverged (partial results written) or a checked condition failed
EXIT_INPUT = 2  #: bad input: scenario, command line, robot file, URDF, missing optional dependency
EXIT_OUTPUT = 3  #: an output folder or file cannot be written (checked before any simulation)
EXIT_SAFETY = 4  #: ``forcectl deploy`` stopped for safety (a supervisor trip, the robot in its safe mode, the robot lost)
EXIT_INTERNAL = 5  #: an internal error (a bug in forcectl): the message says where to report it

#: the table printed by ``forcectl --help`` and in the README
EXIT_STATUS_TABLE = """exit status:
  0        ok
  1        the simulation diverged (partial results written) or a checked condition failed
  2        bad input: scenario, command-line option, robot file or URDF (the message names it)
  3        output/I-O failure: the output folder or a file cannot be written, or is in use
  4        forcectl deploy stopped for safety (supervisor trip, robot in its safe mode, robot lost)
  5        internal error (a bug in forcectl; the message says where to report it)
  6        forcectl deploy ran to the end but lost measurements on the way (the status names them)
  130/143  interrupted by SIGINT (Ctrl-C) / SIGTERM: everything computed so far is written"""


def exit_status(exc: BaseException) -> int:
    """The command-line exit status for an exception (see :data:`EXIT_STATUS_TABLE`)."""
    if isinstance(exc, (Interrupted, StudyInterrupted)):
        return 128 + exc.signum
    if isinstance(exc, OutputError):
        return EXIT_OUTPUT
    if isinstance(exc, DivergenceError):
        return EXIT_FAILED
    if isinstance(exc, ForcectlError):
        return EXIT_INPUT
    return EXIT_INTERNAL
class StudyError(ScenarioError):
    """A malformed study file (studies/study.py): names the key path (``axes.controller.kd``) and the problem."""

    def __init__(self, problems: list[tuple[str, str]] | str) -> None:
        super().__init__(problems)
        lines = [f"{path}: {msg}" if path else msg for path, msg in self.problems]
        self.args = ("invalid study:\n  " + "\n  ".join(lines),)


class StudyInterrupted(ForcectlError):
    """A study stopped before every run finished (Ctrl-C); what finished is kept and the same command resumes it."""

    def __init__(self, done: int, total: int, folder: Any = None, signum: int = 2) -> None:
        self.done, self.total, self.folder, self.signum = done, total, folder, int(signum)
        super().__init__(f"interrupted: {done} of {total} runs finished and kept in {folder}; "
                         f"run the same command again to continue")


class RunFolderError(ForcectlError):
    """A folder that is not a readable run folder (:meth:`forcectl.results.result.Result.load`): the
    message names the missing or unreadable file (exit status 2)."""
