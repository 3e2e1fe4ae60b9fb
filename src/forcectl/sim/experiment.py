"""From a :class:`~forcectl.scenario.Scenario` to a :class:`~forcectl.results.result.Result`.

``build(scenario)`` assembles the parts (the controller's and the plant's models are built
separately, so model error is a plant/controller mismatch and nothing else); ``run(*, scenario)``
simulates them and, with ``out``, writes the run folder.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import logging

import numpy as np

from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains
from forcectl.errors import (DependencyError, DivergenceError, ForcectlError, Interrupted, ModelError, ScenarioError,
                     UnreachableError)
from forcectl.sim.loop import Limits, Switch, simulate
from forcectl.plants.rigid import RigidContactPlant
from forcectl.task.reference import JointReference
from forcectl.task import refcache
from forcectl.results.result import Result, compute_metrics
from forcectl.model.robot import RobotModel, load_robot, load_robot_spec  # noqa: F401
from forcectl.scenario import Scenario
from forcectl.task.surfaces import Constraint, Surface
from forcectl.sim.testbed import apply_scenario_model_error, prepare_approach, scenario_sensors
from forcectl.task.workpiece import build_workpiece, verify_path, verify_path_chunks  # noqa: F401

__all__ = ["Experiment", "PaperReference", "build", "run", "sample_times", "sample_count", "OBSERVER_TYPES"]

#: controller types built on the paper's controller (its observer and gains): the paper's and its extensions
OBSERVER_TYPES = ("hybrid_observer", "hybrid_observer_adaptive")


_log = logging.getLogger(__name__)


def per_joint(value: Any, n: int, key: str) -> np.ndarray:
    """A number (the same for every joint) or exactly ``n`` values; else a ScenarioError naming ``key``."""
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.size == 1:
        return np.full(n, float(a[0]))
    if a.size != n:
        raise ScenarioError([(key, f"{a.size} values given, the robot has {n} joints (give one number or {n})")])
    return a.copy()


def sample_count(t_start: float, t_end: float, T: float) -> int:
    """How many controller samples t_start + kT ≤ t_end there are (the length of :func:`sample_times`)."""
    return int(np.floor((t_end - t_start) / T + 1e-9)) + 1


def sample_times(t_start: float, t_end: float, T: float) -> np.ndarray:
    """The controller's sample instants t_start + kT ≤ t_end."""
    return t_start + T * np.arange(sample_count(t_start, t_end, T))


#: samples per piece when the setup walks every sample time (the reference IK, the path check): the
#: memory of the setup does not grow with the length of the run
SETUP_CHUNK = 1 << 16


def _time_chunks(t_start: float, T: float, k0: int, N: int, size: int = SETUP_CHUNK):
    """The sample times t_start + kT for k0 ≤ k < N, as arrays of at most ``size`` (the same numbers as
    :func:`sample_times`, piece by piece)."""
    for a in range(k0, N, size):
        yield t_start + T * np.arange(a, min(a + size, N), dtype=float)


def _first_at_or_after(t_start: float, T: float, N: int, t: float) -> int:
    """The first k with t_start + kT >= t (N if none): the boundary of ``times >= t`` without the array."""
    k = min(max(int(np.ceil((t - t_start) / T)) - 1, 0), N)
    while k < N and not (t_start + T * np.float64(k)) >= t:
        k += 1
    while k > 0 and (t_start + T * np.float64(k - 1)) >= t:
        k -= 1
    return k


class PaperReference:
    """q_d, x_d and λ_d of the scenario (the controller's reference, also used for logging)."""

    def __init__(self, joint: JointReference, force: Callable[[float], np.ndarray]) -> None:
        self._joint = joint
        self._force = force

    def joint(self, t: float):
        return self._joint(t)

    def cartesian(self, t: float) -> np.ndarray:
        return self._joint.cartesian(t)

    def force(self, t: float) -> np.ndarray:
        return self._force(t)


@dataclass
class Experiment:
    """The assembled parts of one scenario."""

    scenario: Scenario
    controller_robot: RobotModel
    plant_robot: RobotModel
    surface: Surface
    reference: PaperReference
    controller: Any
    plant: Any
    limits: Limits
    switches: list[Switch] = field(default_factory=list)
    sensors: Any = None
    meta: dict[str, Any] = field(default_factory=dict)

    def simulate(self, progress: Callable[[float], None] | None = None, sink: Any = None) -> Result:
        sc = self.scenario
        return simulate(controller=self.controller, plant=self.plant, reference=self.reference,
                        t_start=sc.timing.t_start, t_end=sc.timing.t_end, sensors=self.sensors,
                        limits=self.limits, switches=self.switches, progress=progress, meta=self.meta,
                        sink=sink)


def _robot(sc: Scenario) -> RobotModel:
    return load_robot_spec(sc.robot)


def make_controller(sc: Scenario, robot: RobotModel, constraint: Constraint | None, jref, force,
                    q_hat0: np.ndarray, qdot_o0: np.ndarray,
                    tachometer: Callable[[], np.ndarray] | None = None) -> Any:
    """The controller named by ``sc.controller.type``, on the controller's own model.

    ``tachometer`` (a callable returning q̇) is the velocity sensor of the ``full_state`` baseline;
    :func:`build` binds it to the plant's true velocity. The baselines are built by
    :func:`forcectl.control.factory.make_baseline`.
    """
    c = sc.controller
    if c.type not in OBSERVER_TYPES:
        from forcectl.control.factory import make_baseline

        try:
            return make_baseline(c, robot, constraint, jref, force, sc.timing.T, qdot0=qdot_o0,
                                 tachometer=tachometer)
        except ModelError as exc:
            raise ScenarioError([("controller", str(exc))]) from None
    gains = ObserverGains(Lambda=np.asarray(c.Lambda, float), K_R=np.asarray(c.K_R, float), k_d=c.k_d,
                          k_f=c.k_f, xi=np.asarray(c.xi, float), beta=c.beta)
    try:
        controller: Any = HybridObserverController(robot, constraint, jref, force, gains, sc.timing.T,
                                                   q_hat0=q_hat0, qdot_o0=qdot_o0)
    except ModelError as exc:
        raise ScenarioError([("controller", str(exc))]) from None
    # extensions beyond the paper: the paper's controller runs unchanged inside them
    if c.type == "hybrid_observer_adaptive":
        from forcectl.control.adaptive import AdaptiveHybridObserverController, adaptation_gains, quantisation_dead_zone

        rho = sc.sensors.encoder.resolution if sc.sensors is not None else 0.0
        try:
            dz = quantisation_dead_zone(c.k_d, rho, robot.n)
            fc0 = robot.coulomb_friction if c.coulomb_compensation else None
            controller = AdaptiveHybridObserverController(controller, adaptation_gains(c.adaptation, default_dead_zone=dz),
                                                          coulomb0=fc0)
        except ModelError as exc:
            raise ScenarioError([("controller.adaptation", str(exc))]) from None
        controller.mu_hat = float(c.contact_friction)  # μ̂(0): 0, or an identified coefficient
    elif c.coulomb_compensation or c.contact_friction > 0:  # extensions beyond the paper: known friction fed forward
        from forcectl.control.friction import FrictionCompensation

        try:
            controller = FrictionCompensation(controller, coulomb=c.coulomb_compensation, velocity=c.coulomb_velocity,
                                              contact_friction=c.contact_friction)
        except ModelError as exc:
            raise ScenarioError([("controller.coulomb_velocity", str(exc))]) from None
    if c.force_source == "estimated":
        from forcectl.control.force_estimation import EstimatedForceController

        try:
            controller = EstimatedForceController(controller, c.force_estimator.bandwidth)
        except ModelError as exc:
            raise ScenarioError([("controller.force_estimator.bandwidth", str(exc))]) from None
    return controller


def make_plant(sc: Scenario, robot: RobotModel, constraint: Constraint, q0: np.ndarray,
               tau0: np.ndarray | None) -> Any:
    """The plant named by ``sc.plant.type``, on the plant's own model."""
    p = sc.plant
    if p.type == "compliant":
        from forcectl.plants.compliant import CompliantContactPlant

        try:
            return CompliantContactPlant(robot, constraint, q0, h=p.h, stiffness=p.stiffness, damping=p.damping,
                                         friction=p.friction, friction_velocity=p.friction_velocity,
                                         coulomb=p.coulomb, coulomb_velocity=p.coulomb_velocity, tau0=tau0,
                                         t0=sc.timing.t_start)
        except ModelError as exc:
            raise ScenarioError([("plant", str(exc))]) from None
    if p.type == "mujoco":
        from forcectl.plants.mujoco import MujocoContactPlant  # imports MuJoCo lazily: DependencyError if missing

        try:
            return MujocoContactPlant(robot, constraint, q0, h=p.h, coulomb=p.coulomb, coulomb_model=p.coulomb_model,
                                      coulomb_velocity=p.coulomb_velocity, friction=p.friction,
                                      tip_radius=p.tip_radius, solref=(p.timeconst or 2.0 * p.h, p.dampratio),
                                      solimp=p.solimp, integrator=p.integrator, tau0=tau0, t0=sc.timing.t_start,
                                      friction_solref=(None if p.friction_timeconst is None
                                                       else (p.friction_timeconst, p.dampratio)),
                                      stiffness=p.stiffness, damping=p.damping, friction_damping=p.friction_damping)
        except ModelError as exc:
            raise ScenarioError([("plant", str(exc))]) from None
    return RigidContactPlant(robot, constraint, q0, h=p.h, baumgarte=p.baumgarte, coulomb=p.coulomb,
                             coulomb_velocity=p.coulomb_velocity, tau0=tau0, t0=sc.timing.t_start)


#: set by :func:`_load_compiled`: this process has loaded Numba's target (nothing left to overlap with the IK)
_compiled_loaded = False


def _load_compiled() -> None:
    """Import the compiled kernels and load Numba's CPU target (its typing and lowering registries, SciPy's
    BLAS bindings: ≈ 0.45 s of CPU at the first kernel a process loads), as the controller's first kernel
    call would; nothing when Numba is not there or off."""
    global _compiled_loaded
    from forcectl import kernels

    _compiled_loaded = True

    if kernels.available():
        try:
            from numba.core.registry import cpu_target

            cpu_target.typing_context.refresh()
            cpu_target.target_context.refresh()
        except Exception:  # noqa: BLE001  pragma: no cover - another Numba: its first kernel call does it
            pass


def build(scenario: Scenario, progress: Any = None) -> Experiment:
    """Assemble controller, plant and reference for ``scenario``.

    Raises
    ------
    ScenarioError
        When a part cannot be built (names the key).
    UnreachableError
        When the reference leaves the workspace (names the time and the point).
    """
    sc = scenario
    try:
        rp = _robot(sc)
    except (ModelError, DependencyError) as exc:
        raise ScenarioError([("robot.model", str(exc))]) from None
    rc = _controller_robot(sc, rp)
    for key in ("seed", "posture"):
        v = getattr(sc.robot, key)
        if v is not None and len(v) != rc.n:
            raise ScenarioError([(f"robot.{key}", f"{len(v)} joint values given, the robot has {rc.n} joints "
                                                  f"({', '.join(rc.joint_names)})")])
    rc, rp, model_error = apply_scenario_model_error(sc, rc, rp)  # separate, possibly different models
    ref = sc.reference
    T = sc.timing.T
    t_start = sc.timing.t_start
    N = sample_count(t_start, sc.timing.t_end, T)  # the times are walked piece by piece: memory flat in N
    work = build_workpiece(sc, t_start + T * np.arange(1), check=False)  # surface, path, force (workpiece.py)
    surface, path, force = work.surface, work.path, work.force
    if sc.excitation is not None:  # an identification run: a Fourier trajectory in free space (ident/excitation.py)
        return _build_excitation(sc, rc, rp, surface, _time_chunks(t_start, T, 0, N), model_error)
    cc, cp = Constraint(rc, surface), Constraint(rp, surface)
    branch = sc.robot.branch
    if branch is not None and branch not in rc.branches:
        raise ScenarioError([("robot.branch", f"unknown branch {branch!r}; the robot has {list(rc.branches)}")])
    try:
        jref = JointReference(rc, path, branch=branch, orientation=ref.orientation.model_dump(), surface=surface,
                              posture=sc.robot.posture, seed=sc.robot.seed, t_anchor=ref.t_i)
    except ModelError as exc:
        raise ScenarioError([("reference.orientation", str(exc))]) from None
    approach = None
    k0 = 0
    if sc.approach is not None:  # free-space start at home, force control from t_i (testbed.py)
        k0 = _first_at_or_after(t_start, T, N, ref.t_i - 1e-12)
        approach = prepare_approach(sc, rc, cc, jref, force, t_start + T * np.arange(k0, dtype=float))
    if not _compiled_loaded and N - k0 <= SETUP_CHUNK * (refcache.MAX_ENTRIES - 1):
        # the first run of a process: the IK in a forked child while the kernels load here
        refcache.solve_ahead(jref, list(_time_chunks(t_start, T, k0, N)), _load_compiled)
    # raises UnreachableError naming the time and point; a progress line on a terminal for long paths
    sub = progress.sub("reference IK", N - k0) if hasattr(progress, "sub") else None
    for a, chunk in zip(range(k0, N, SETUP_CHUNK), _time_chunks(t_start, T, k0, N)):
        jref.precompute(chunk, progress=None if sub is None else (lambda i, off=a - k0: sub(i + off)))
    if sub is not None and hasattr(sub, "close"):
        sub.close()
    verify_path_chunks(work, sc, ((c, np.array([jref.cartesian(float(t)) for t in c]).reshape(-1, 3))
                                  for c in _time_chunks(t_start, T, k0, N)))  # on the surface at every sample
    if approach is None:
        q0 = jref(sc.timing.t_start)[0]
        phi0 = float(np.abs(cp.phi(q0)).max())
        if phi0 > 1e-6:
            raise ScenarioError([("reference.path", f"the path starts {phi0:.3g} m off the surface at t_start")])
    else:
        q0 = approach.q0
    z0 = per_joint(sc.initial.observation_error, rc.n, "initial.observation_error")
    qdo0 = per_joint(sc.initial.velocity_estimate, rc.n, "initial.velocity_estimate")
    plants: list[Any] = []  # the plant is built below; the tachometer reads it at run time

    def tachometer() -> np.ndarray:
        """The plant's true q̇: the ideal velocity sensor of the ``full_state`` baseline only."""
        return np.array(plants[0].truth().qdot, dtype=float)

    tachometer.plant_list = plants  # type: ignore[attr-defined]  # what it reads (loop._Baseline checks it)

    if approach is None:
        controller = make_controller(sc, rc, cc, jref, force, q_hat0=q0 - z0, qdot_o0=qdo0, tachometer=tachometer)
    else:  # free motion (m = 0) until the switch at t_i
        controller = make_controller(sc, rc, None, approach.free_reference, force, q_hat0=q0 - z0, qdot_o0=qdo0,
                                     tachometer=tachometer)
    tau0 = None
    if sc.initial.hold_torque:
        tau0 = rp.gravity(q0)
        if approach is None:
            tau0 = tau0 - cp.jacobian(q0).T @ force(sc.timing.t_start)
    plant = make_plant(sc, rp, cp, q0, tau0)
    plants.append(plant)
    push = -surface.gradient(rp.contact_point(q0) if approach is None else approach.x_target)[0]
    meta = {
        "scenario": sc.name,
        "controller": controller.name,
        "plant": plant.name,
        "plot_window": [max(ref.t_i, sc.timing.t_start), min(ref.t_f, sc.timing.t_end)],
        "metrics_from": max(ref.t_i, sc.timing.t_start) + sc.metrics.transient,
        "push_direction": push.tolist(),
        "path_on_surface": {"max_abs_phi": work.check.max_abs_phi, "t": work.check.time,
                            "tolerance": ref.path_tolerance},
        "surface": surface.describe(),
        "controller_model": rc.describe(),
        "plant_model": rp.describe(),
    }
    sensors = scenario_sensors(sc, rp, surface)  # encoders, force sensor, torque limits (any plant)
    switches: list[Switch] = []
    reference: Any = PaperReference(jref, force)
    if model_error is not None:
        meta["model_error"] = model_error
    if sensors is not None:
        meta["sensors"] = sensors.describe()
    if approach is not None:
        gains = None
        if sc.controller.type in OBSERVER_TYPES:
            c = sc.controller
            gains = ObserverGains(Lambda=np.asarray(c.Lambda, float), K_R=np.asarray(c.K_R, float), k_d=c.k_d,
                                  k_f=c.k_f, xi=np.asarray(c.xi, float), beta=c.beta)
        switches.append(approach.switch(controller, cc, jref, force, gains))
        reference = approach.reference
        meta["approach"] = approach.meta
    return Experiment(scenario=sc, controller_robot=rc, plant_robot=rp, surface=surface,
                      reference=reference, controller=controller, plant=plant,
                      limits=Limits(**sc.limits.model_dump()), switches=switches, sensors=sensors, meta=meta)


def _controller_robot(sc: Scenario, plant_robot: RobotModel) -> RobotModel:
    """The controller's model: ``robot.controller_model`` when given (checked against the plant's joints), else
    another copy of ``robot.model``."""
    spec = sc.robot.controller_model
    if spec is None:
        try:
            return _robot(sc)
        except (ModelError, DependencyError) as exc:  # pragma: no cover - the plant's model loaded a moment ago
            raise ScenarioError([("robot.model", str(exc))]) from None
    tool = sc.robot.tool
    try:
        rc = load_robot(spec, contact_frame=sc.robot.contact_frame, tool=None if tool is None else tool.model_dump())
    except (ModelError, DependencyError) as exc:
        raise ScenarioError([("robot.controller_model", str(exc))]) from None
    if rc.joint_names != plant_robot.joint_names:
        raise ScenarioError([("robot.controller_model", f"its joints {rc.joint_names} are not the plant's "
                                                         f"{plant_robot.joint_names} (robot.model)")])
    return rc


class ExcitationReference:
    """q_d, x_d, λ_d of an excitation run: the Fourier trajectory, its contact point, no force."""

    def __init__(self, trajectory: Any, robot: RobotModel, m: int) -> None:
        self._traj, self._robot = trajectory, robot
        self._zero = np.zeros(m)

    def joint(self, t: float):
        return self._traj(t)

    def cartesian(self, t: float) -> np.ndarray:
        return self._robot.contact_point(self._traj(t)[0])

    def force(self, t: float) -> np.ndarray:
        return self._zero


def _build_excitation(sc: Scenario, rc: RobotModel, rp: RobotModel, surface: Surface, chunks: Iterable[np.ndarray],
                      model_error: dict[str, Any] | None) -> Experiment:
    """:func:`build` for a scenario with ``excitation``: free motion (m = 0) along the Fourier trajectory.

    Raises
    ------
    ScenarioError
        ``excitation.offset`` of the wrong size; ``excitation`` when the trajectory leaves the joint
        limits or reaches the surface at a sample (naming the time).
    """
    from forcectl.ident.excitation import FourierTrajectory

    ex = sc.excitation
    if len(ex.offset) != rc.n:
        raise ScenarioError([("excitation.offset", f"{len(ex.offset)} joint values given, the robot has {rc.n} joints")])
    try:
        traj = FourierTrajectory(ex.frequency, ex.offset, ex.a, ex.b, t0=sc.timing.t_start)
    except ModelError as exc:
        raise ScenarioError([("excitation", str(exc))]) from None
    cc, cp = Constraint(rc, surface), Constraint(rp, surface)
    min_phi = np.inf
    for times in chunks:  # the sample times piece by piece (memory flat in the run length)
        for t, q in zip(times, traj.sample(times)[0]):
            phi = cc.phi(q)
            min_phi = min(min_phi, float(np.min(phi)))
            if not rc.within_limits(q):
                raise ScenarioError([("excitation", f"at t = {t:.4f} s the trajectory leaves the joint limits "
                                                    f"(q = {np.round(q, 4).tolist()} rad)")])
            if np.any(phi <= 0.0):
                raise ScenarioError([("excitation", f"at t = {t:.4f} s the trajectory reaches the surface (φ = "
                                                    f"{np.round(phi, 6).tolist()} m); it must stay in free "
                                                    f"space")])
    q0 = traj(sc.timing.t_start)[0]
    z0 = per_joint(sc.initial.observation_error, rc.n, "initial.observation_error")
    qdo0 = per_joint(sc.initial.velocity_estimate, rc.n, "initial.velocity_estimate")
    reference = ExcitationReference(traj, rc, cp.m)
    plants: list[Any] = []

    def tachometer() -> np.ndarray:
        return np.array(plants[0].truth().qdot, dtype=float)

    tachometer.plant_list = plants  # type: ignore[attr-defined]  # what it reads (loop._Baseline checks it)

    controller = make_controller(sc, rc, None, traj, reference.force, q_hat0=q0 - z0, qdot_o0=qdo0,
                                 tachometer=tachometer)
    tau0 = rp.gravity(q0) if sc.initial.hold_torque else None
    plant = make_plant(sc, rp, cp, q0, tau0)
    plants.append(plant)
    t0, t1 = sc.timing.t_start, sc.timing.t_end
    meta = {
        "scenario": sc.name, "controller": controller.name, "plant": plant.name,
        "plot_window": [t0, t1], "metrics_from": t0 + sc.metrics.transient,
        "push_direction": (-surface.gradient(rp.contact_point(q0))[0]).tolist(),
        "surface": surface.describe(), "controller_model": rc.describe(), "plant_model": rp.describe(),
        "excitation": {"frequency": ex.frequency, "harmonics": len(ex.a[0]), "periods": (t1 - t0) * ex.frequency,
                       "condition": ex.condition,
                       "min_phi": min_phi},
    }
    sensors = scenario_sensors(sc, rp, surface)
    if model_error is not None:
        meta["model_error"] = model_error
    if sensors is not None:
        meta["sensors"] = sensors.describe()
    return Experiment(scenario=sc, controller_robot=rc, plant_robot=rp, surface=surface, reference=reference,
                      controller=controller, plant=plant, limits=Limits(**sc.limits.model_dump()), switches=[],
                      sensors=sensors, meta=meta)


def run(scenario: Scenario | str | Path, *, out: str | Path | None = None,
        progress: Callable[[float], None] | bool | None = None, figures: bool = True, overwrite: bool = False,
        overrides: list[str] | None = None, drawer: Any = None) -> Result:
    """Simulate ``scenario``; with ``out``, write the run folder (also when the run diverges or is interrupted).

    ``forcectl.run("a465-paper")``, ``run("my.yaml", overrides=["timing.t_end=20"])`` and
    ``run(scenario=load_scenario(...))`` all work (as for :func:`forcectl.studies.compare.compare`).
    The folder is checked and locked before anything is simulated (:func:`forcectl.util.outdir.prepare`;
    a folder holding other files needs ``overwrite=True``).

    Parameters
    ----------
    scenario
        A :class:`~forcectl.scenario.Scenario`, a built-in scenario name or a YAML path.
    out
        The run folder to write (default: none, the result is only returned).
    progress
        ``True``: a progress bar (tqdm: a widget in a notebook, a line on a terminal);
        a callable: called with the simulated time done (s); ``None``/``False``: none.
    figures
        Also draw the figures into ``out``.
    overwrite
        Allow ``out`` to hold other files.
    overrides
        ``key.path=value`` overrides applied to the scenario (validated as for a file).
    drawer
        A :class:`forcectl.results.drawer.FigureDrawer` started before (it draws the figures, with Matplotlib
        imported while the run went); the caller closes it.

    Raises
    ------
    DivergenceError
        After writing the partial result (when ``out`` is given); ``exc.result`` holds it.
    Interrupted
        SIGINT / SIGTERM (or Ctrl-C): after writing everything computed so far, ``status: interrupted``.
    OutputError
        Before any simulation, when ``out`` cannot be used.
    """
    from forcectl.scenario import as_scenario
    from forcectl.util import interrupt
    from forcectl.util import outdir

    scenario = as_scenario(scenario, overrides)
    tm = scenario.timing
    _log.debug("%s: %d samples at T = %g s from t = %g to %g s, %s plant, %s controller%s", scenario.name,
               len(sample_times(tm.t_start, tm.t_end, tm.T)), tm.T, tm.t_start, tm.t_end, scenario.plant.type,
               scenario.controller.type, f", writing {out}" if out is not None else "")
    bar = None
    if progress is True:
        from forcectl.sim.loop import Progress

        progress = bar = Progress(scenario.timing.t_end - scenario.timing.t_start)
    elif progress is False:
        progress = None
    owned = False
    if out is not None and not outdir.held(out):
        outdir.prepare(out, key=outdir.command_key("api-run", scenario.to_yaml()), command="forcectl.run",
                       overwrite=overwrite)
        owned = True
    try:
        try:
            exp = build(scenario, progress=progress)
        except Interrupted:
            if out is not None:  # stopped in the reference IK: the resolved scenario and the status
                with interrupt.deferred():
                    _stub(out, scenario, "interrupted before the simulation started (reference IK)")
            raise
        sink = None
        if out is not None:  # the time series streams into the folder while the run goes
            from forcectl.results.stream import TimeSeriesWriter

            tm = scenario.timing
            sink = TimeSeriesWriter(Path(out) / "timeseries.csv", sample_count(tm.t_start, tm.t_end, tm.T),
                                    v_tolerance=scenario.metrics.v_tolerance)
        try:
            result = exp.simulate(progress=progress, sink=sink)
        except (DivergenceError, Interrupted) as exc:
            if exc.result is not None:
                with interrupt.deferred():
                    _finish(exp, scenario, exc.result, out, figures, progress, drawer)
                    if owned and isinstance(exc, DivergenceError):  # a result: protected like a finished run
                        outdir.finish(out)
            raise
        with interrupt.deferred():
            _finish(exp, scenario, result, out, figures, progress, drawer)
            if owned:
                outdir.finish(out)
        return result
    finally:
        if bar is not None:
            bar.close()
        if owned:
            outdir.release(out)


def _stub(out: str | Path, scenario: Scenario, note: str) -> None:
    import json

    from forcectl.util.atomic import write_text

    write_text(Path(out) / "scenario.yaml", scenario.to_yaml())
    doc = {"meta": {"scenario": scenario.name, "status": "interrupted", "note": note}, "metrics": {"status": "interrupted"},
           "events": []}
    write_text(Path(out) / "metrics.json", json.dumps(doc, indent=2))


def _finish(exp: Experiment, scenario: Scenario, result: Result, out: str | Path | None, figures: bool,
            progress: Any = None, drawer: Any = None) -> None:
    """Metrics (computed from the streamed data: :func:`forcectl.results.stream.metrics_of`), sensor metrics
    and (with ``out``) the run folder of a finished or stopped run."""
    from forcectl.results.stream import metrics_of

    result.metrics = metrics_of(result, v_tolerance=scenario.metrics.v_tolerance)
    _sensor_metrics(exp, result)
    if out is not None:
        if figures and hasattr(progress, "announce"):
            progress.announce("drawing figures")
        result.save(out, scenario.to_yaml(), figures=figures, drawer=drawer)


def _sensor_metrics(exp: Experiment, result: Result) -> None:
    """Add the actuator-saturation statistics (saturated time, s) of the sensor suite to the metrics."""
    if exp.sensors is not None and hasattr(exp.sensors, "metrics"):
        result.metrics.update(exp.sensors.metrics(result.metrics.get("t_from")))
