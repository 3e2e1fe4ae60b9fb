"""Checks a scenario passes before anything is computed, and the size of the run it asks for.

:func:`preflight` is what the command line runs on every scenario right after loading it (the
schema has already checked every key, type, sign and finiteness): the optional dependency of the
plant, the robot file, the lengths of the per-joint lists, and the size of the run. A run with more
than :data:`LARGE_SAMPLES` samples prints its estimated disk size, memory and wall time first.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

from forcectl.util.human import duration_text
from forcectl.errors import ModelError, ScenarioError

__all__ = ["RunSize", "run_size", "preflight", "LARGE_SAMPLES"]

#: runs with more samples than this print their estimate (about 2 h of simulated time at T = 7 ms)
LARGE_SAMPLES = 1_000_000
#: measured on the 2-core reference machine (README, Performance): loop + reference, per sample
_SECONDS_PER_SAMPLE = 1.2e-4
#: bytes per sample and column of timeseries.csv (full-precision text)
_CSV_BYTES_PER_VALUE = 18.0


@dataclass(frozen=True)
class RunSize:
    """What a run will cost: samples, columns of the time series, disk, memory and wall time."""

    samples: int
    columns: int
    disk_bytes: float
    memory_bytes: float
    seconds: float

    def describe(self) -> str:
        return (f"{self.samples:,} samples: timeseries.csv about {self.disk_bytes / 1e6:,.0f} MB on disk, "
                f"memory about {self.memory_bytes / 1e6:,.0f} MB above the program's own (the time series "
                f"streams to disk), about {duration_text(self.seconds)} of wall time")


def run_size(scenario: Any, n: int, m: int) -> RunSize:
    """The size of ``scenario``'s run for a robot with ``n`` joints and ``m`` constraints."""
    from forcectl.sim.loop import CHUNK_ROWS

    tm = scenario.timing
    samples = int((tm.t_end - tm.t_start) / tm.T + 1e-9) + 1
    columns = 1 + 7 * n + 4 * m + 6 + 2 + 2  # t, q..q_meas, lambda.., x/xd, Fy/Fz, V/norm_x
    chunk = min(samples, CHUNK_ROWS)
    memory = chunk * (columns + 8) * 8.0 * 2 + 40e6  # chunk buffers, the bounded IK cache, the figures
    return RunSize(samples=samples, columns=columns, disk_bytes=samples * columns * _CSV_BYTES_PER_VALUE,
                   memory_bytes=memory, seconds=samples * _SECONDS_PER_SAMPLE * max(1.0, n / 3))


def _check_lengths(sc: Any, n: int) -> None:
    problems = []

    def length(value: Any, key: str, sizes: tuple[int, ...]) -> None:
        if isinstance(value, list) and len(value) not in sizes:
            want = " or ".join(str(s) for s in sizes)
            problems.append((key, f"{len(value)} values given, {want} expected (the robot has {n} joints)"))

    one_or_n = (1, n)
    length(sc.initial.observation_error, "initial.observation_error", one_or_n)
    length(sc.initial.velocity_estimate, "initial.velocity_estimate", one_or_n)
    for key in ("Lambda", "K_R"):
        if hasattr(sc.controller, key):
            length(getattr(sc.controller, key), f"controller.{key}", one_or_n)
    if sc.sensors is not None:
        length(sc.sensors.encoder.resolution, "sensors.encoder.resolution", one_or_n)
        length(sc.sensors.encoder.noise, "sensors.encoder.noise", one_or_n)
    if sc.actuators is not None and sc.actuators.torque_limits is not None:
        length(sc.actuators.torque_limits, "actuators.torque_limits", (n,))
    if sc.approach is not None:
        length(sc.approach.home, "approach.home", (n,))
    if sc.model_error is not None:
        for side in ("plant", "controller"):
            spec = getattr(sc.model_error, side)
            for q in ("mass", "inertia", "com", "armature", "damping", "coulomb"):
                length(getattr(spec, q), f"model_error.{side}.{q}", one_or_n)
    if problems:
        raise ScenarioError(problems)


def preflight(scenario: Any, *, quiet: bool = False, stream: Any = None) -> RunSize:
    """Check ``scenario`` beyond its schema before anything is computed; print the estimate of a large run.

    Raises
    ------
    ScenarioError
        A robot file that cannot be loaded (naming the file and the reason), a per-joint list of
        the wrong length (naming the key).
    DependencyError
        The plant needs an optional dependency that is not installed.
    """
    from forcectl.model.robot import load_robot

    sc = scenario
    if sc.plant.type == "mujoco":
        from forcectl.plants.mujoco import import_mujoco

        import_mujoco()  # raises DependencyError naming the install command
    try:
        robot = load_robot(sc.robot.model, contact_frame=sc.robot.contact_frame)
    except ModelError as exc:
        raise ScenarioError([("robot.model", str(exc))]) from None
    _check_lengths(sc, robot.n)
    m = {"plane": 1, "sphere": 1}.get(sc.surface.type, len(getattr(sc.surface, "normals", [None])))
    size = run_size(sc, robot.n, m)
    if size.samples > LARGE_SAMPLES and not quiet:
        print(f"note: a large run: {size.describe()}", file=stream or sys.stderr)
    return size
