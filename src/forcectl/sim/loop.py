"""The digital loop: sample, controller update, zero-order hold, integrate, log.

At each sample t_k = t_start + kT: the plant is measured (through the sensor models, if any),
the controller computes τ_k from the measurement alone, the truth is logged, and the plant
integrates over [t_k, t_k + T) with τ_k held. Divergence is checked every sample; when it is
detected the loop stops, and the :class:`~forcectl.errors.DivergenceError` it raises carries the
partial :class:`~forcectl.results.result.Result`.
"""
from __future__ import annotations

import math
import sys
import time as _time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from forcectl.util import interrupt as _interrupt
from forcectl.errors import DivergenceError, Interrupted, KinematicsError, ModelError
from forcectl.task.forces import ForceSplit
from forcectl.plants.base import Measurement, Plant
from forcectl.results.result import Result

__all__ = ["Limits", "ReferenceBundle", "Switch", "simulate", "Progress"]


@dataclass
class Limits:
    """Bounds past which a run is declared diverged (checked every sample)."""

    max_observation_error: float = 0.5  # rad, |z|
    max_velocity: float = 20.0  # rad/s, |q̇| and |q̇_o|
    max_drift: float = 0.01  # m, |φ| on a rigid plant (penetration + separation on a compliant one)
    max_force: float = 1e4  # N, |λ|
    max_torque: float = 1e5  # N·m, |τ| commanded


class ReferenceBundle(Protocol):
    """What the logger needs of the reference: q_d, x_d and λ_d at time t."""

    def joint(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def cartesian(self, t: float) -> np.ndarray: ...

    def force(self, t: float) -> np.ndarray: ...


@dataclass
class Switch:
    """A scheduled action at time ``t`` (e.g. free motion → force control), logged as an event."""

    t: float
    kind: str
    action: Callable[[], None]
    detail: str = ""


class Progress:
    """The progress of one run: a tqdm bar (:func:`forcectl.util.progress.bar`) in simulated seconds,
    in a notebook or on a terminal, only for runs longer than ``after`` s of wall time.

    Called with the simulated time done (s); :meth:`sub` gives a bar for another phase (the
    reference IK), :meth:`announce` names a phase without steps (the figures) on the bar.
    """

    def __init__(self, total: float, enabled: bool = True, after: float = 1.0, stream=None,
                 label: str = "simulating", unit: str = "s") -> None:
        from forcectl.util.progress import in_notebook, is_terminal

        self.stream = stream or sys.stderr
        self.enabled = enabled and (in_notebook() or is_terminal(self.stream))
        self.total = total
        self.after = after
        self.label = label
        self.unit = unit
        self.shown = False
        self._bar = None

    def _get(self):
        if self._bar is None and self.enabled:
            from forcectl.util.progress import bar

            self._bar = bar(max(float(self.total), 0.0), self.label, unit=self.unit, stream=self.stream,
                            delay=self.after, bar_format="  {desc}: {percentage:5.1f}%|{bar}| {n:.4g}/{total:.4g} "
                                                         "{unit} [{elapsed}<{remaining}]")
        return self._bar

    def __call__(self, done: float) -> None:
        b = self._get()
        if b is None:
            return
        target = min(float(done), float(self.total)) if self.total > 0 else float(self.total)
        if self.total <= 0:
            b.total = 1.0
            target = 1.0
        if target > b.n:
            b.update(target - b.n)
        self.shown = True

    def sub(self, label: str, total: float) -> "Progress":
        """A progress bar for another phase (e.g. the reference IK), shown on the same terms."""
        return Progress(total, enabled=self.enabled, after=self.after, stream=self.stream, label=label,
                        unit="samples")

    def announce(self, label: str) -> None:
        """A phase without steps (the figures): its name on the bar while it runs."""
        b = self._get()
        if b is not None:
            b.set_description_str(label, refresh=True)
            self.shown = True

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _chunk_rows(default: int = 4096) -> int:
    import os

    try:
        return max(1, int(os.environ.get("FORCECTL_STREAM_CHUNK", default)))
    except ValueError:
        return default


#: rows of the time series kept in memory before they are written out (see _Log); env FORCECTL_STREAM_CHUNK
CHUNK_ROWS = _chunk_rows()


def _n_samples(t_start: float, t_end: float, T: float) -> int:
    k = (t_end - t_start) / T
    return int(math.floor(k + 1e-9)) + 1


def simulate(
    *,
    controller: Any,
    plant: Plant,
    reference: ReferenceBundle,
    t_start: float,
    t_end: float,
    sensors: Any = None,
    limits: Limits | None = None,
    switches: list[Switch] | None = None,
    lyapunov: bool = True,
    progress: Callable[[float], None] | None = None,
    meta: dict[str, Any] | None = None,
    sink: Any = None,
) -> Result:
    """Run ``controller`` against ``plant`` from ``t_start`` to ``t_end`` at the controller's T.

    Parameters
    ----------
    controller
        Any object with ``T``, ``update(t, q_measured, force_measured) -> tau`` and optionally
        ``velocity_estimate()``, ``signals()``, ``lyapunov(q, qdot)`` and ``stability_hint(q)``.
    plant
        A plant: ``step(tau, dt)``, ``measure()``, ``truth()``.
    reference
        q_d, x_d and λ_d for the log.
    sensors
        Optional object with ``measure(t, measurement, truth) -> Measurement`` (encoder and force
        sensor models) and ``actuate(t, tau) -> tau`` (saturation).
    limits
        Divergence bounds.
    switches
        Scheduled mode changes, executed before the controller update at the first sample with
        t ≥ switch.t.
    sink
        Optional :class:`forcectl.results.stream.TimeSeriesWriter`: the time series streams to it in chunks
        (memory flat in the run length) and the result is what its ``finish`` returns.

    Returns
    -------
    Result
        Named time series at the sample instants and metadata.

    Raises
    ------
    DivergenceError
        With the time, the diverging quantity, a likely cause and the partial result.
    """
    T = float(controller.T)
    limits = limits or Limits()
    N = _n_samples(t_start, t_end, T)
    n = plant.truth().q.size
    m = plant.truth().lam.size
    constraint = getattr(plant, "constraint", None)
    log = _Log(N, n, m, getattr(constraint, "surface", None), sink=sink, meta=meta)
    if hasattr(controller, "lambda_hat"):  # a controller that estimates λ (force_source: estimated)
        log.add_force_estimate()
    switches = sorted(switches or [], key=lambda s: s.t)
    events: list[dict[str, Any]] = []
    has_v = hasattr(controller, "velocity_estimate")
    has_V = lyapunov and hasattr(controller, "lyapunov")
    has_sat = sensors is not None and hasattr(sensors, "actuate")
    no_vel = np.full(n, np.nan)
    screen = _Screen(limits)
    k = rows = 0
    failure: DivergenceError | None = None
    stopped: int | None = None  # the signal that stopped the run (forcectl.util.interrupt)
    t = t_start
    # the standard case in compiled code, block by block, once the controller's first update is done
    fast = _Fast.make(controller, plant, sensors, reference, switches, log, has_V) if has_v else None
    try:
        _interrupt.enter_deferred()
        k = 0
        while k < N:
            if _interrupt.received is not None:  # SIGINT / SIGTERM: stop before this sample
                stopped = _interrupt.received
                break
            block = min(FAST_BLOCK, N - k, _before_switch(k, switches, t_start, T)) if fast is not None else 0
            if block > 0 and fast.ready(screen):
                done, failed = fast.run(k, block, t_start, T, screen)
                k += done
                rows = k
                if done and progress is not None:
                    progress((t_start + (k - 1) * T) - t_start)
                if not failed:
                    continue
                # the screen failed at sample k (its row is logged): name the quantity, as a sample below would
                rows = k + 1
                t = t_start + k * T
                truth, tau, vel = plant.truth(), controller.tau, controller.qdot_o
                tau_applied = tau
                bad = _check(t, truth, controller, tau, vel, limits)
            else:
                t = t_start + k * T
                while switches and switches[0].t <= t + 1e-12:
                    sw = switches.pop(0)
                    sw.action()
                    events.append({"t": t, "kind": sw.kind, "detail": sw.detail})
                truth = plant.truth()
                meas = plant.measure()
                if sensors is not None:
                    meas = sensors.measure(t, meas, truth)
                tau = controller.update(t, meas.q, meas.force)
                tau_applied = sensors.actuate(t, tau) if has_sat else tau
                q_d = reference.joint(t)[0]
                vel = controller.velocity_estimate() if has_v else no_vel
                V, nx = controller.lyapunov(truth.q, truth.qdot) if has_V else (math.nan, math.nan)
                log.write(k, t, truth, meas, q_d, reference.cartesian(t), reference.force(t), controller,
                          vel, tau_applied, V, nx)
                rows = k + 1
                bad = None if screen.passes(truth, controller, tau, vel) else _check(t, truth, controller, tau, vel,
                                                                                     limits)
            if bad is not None:
                quantity, value = bad
                hint = _hint(controller, truth.q, quantity, _reference_poses(reference, t_start, t_end, T))
                failure = DivergenceError(t, quantity, value, hint)
                break
            plant.step(tau_applied, T)
            if progress is not None:
                progress(t - t_start)
            k += 1
    except KinematicsError as exc:
        # a reference solved as the loop goes (past JointReference.cache_limit samples) left the workspace at
        # sample k: the run stops there, as a divergence would, with every sample before it kept
        t = t_start + k * T
        failure = DivergenceError(t, "reference q_d (inverse kinematics)", math.nan,
                                  f"the reference cannot be followed from t = {t:.6g} s: {exc}")
    except (KeyboardInterrupt, Interrupted) as exc:  # Ctrl-C without forcectl's handlers, or a second signal
        stopped = getattr(exc, "signum", 2)
    finally:
        _interrupt.leave_deferred()
    if rows:
        t = log.time_of(rows - 1)
    for ev in getattr(plant, "events", []):
        events.append({"t": ev.t, "kind": ev.kind, "detail": ev.detail})
    events.sort(key=lambda e: e["t"])
    md = dict(meta or {})
    md.update({"t_start": t_start, "t_end": t if failure or stopped else t_end, "T": T, "n": n, "m": m,
               "status": "diverged" if failure else "interrupted" if stopped else "ok"})
    if failure is not None:
        md["divergence"] = {"time": failure.time, "quantity": failure.quantity, "value": failure.value,
                            "hint": failure.hint}
    result = log.result(rows, md, events)
    if stopped is not None:
        md["interrupted"] = {"time": t, "signal": _interrupt.signal_name(stopped)}
        raise Interrupted(stopped, result)
    if failure is not None:
        failure.result = result
        raise failure
    return result


def _before_switch(k: int, switches: list[Switch], t_start: float, T: float) -> int:
    """How many samples from k run before the next scheduled switch (which the sample loop executes at
    the first sample with t ≥ switch.t, t = t_start + kT as it computes it); a large number without one."""
    if not switches:
        return 1 << 30
    ts = switches[0].t
    j = max(k, int(math.floor((ts - t_start) / T)) - 2)
    while t_start + j * T + 1e-12 < ts:  # the sample loop's test, on its own t
        j += 1
    while j > k and not (t_start + (j - 1) * T + 1e-12 < ts):
        j -= 1
    return j - k


class _Screen:
    """A cheap per-sample screen in front of :func:`_check`: one fused test of every value it checks.

    ``passes`` is True only when every value is finite and within its bound, and then
    :func:`_check` would find nothing; otherwise :func:`_check` runs, names the quantity, or finds
    nothing (it ignores a non-finite velocity estimate, as from a controller that has none).
    """

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self._inv: np.ndarray | None = None  # 1/bound per concatenated entry
        self._key: tuple[int, int] = (-1, -1)  # (number of entries, size of the drift part)

    def passes(self, truth, controller, tau, vel) -> bool:
        lim = self.limits
        z = getattr(controller, "z", None)
        extra = truth.extra
        drift = (extra["drift"],) if "drift" in extra else truth.phi
        parts = [tau, truth.qdot, truth.lam, drift, vel]
        bounds = [lim.max_torque, lim.max_velocity, lim.max_force, lim.max_drift, lim.max_velocity]
        if z is not None:
            parts.append(z)
            bounds.append(lim.max_observation_error)
        vals = np.concatenate(parts)
        key = (vals.size, len(drift))
        if key != self._key:  # the layout is fixed for a run; rebuilt if a plant changes it
            self._key = key
            sizes = tuple(np.size(p) for p in parts)
            with np.errstate(divide="ignore"):
                self._inv = np.concatenate([np.full(k, 1.0 / np.float64(b)) for k, b in zip(sizes, bounds)])
        # NaN anywhere (also inf·0 for an infinite value under an infinite bound) fails the test
        return bool(np.maximum.reduce(np.abs(vals) * self._inv) <= 1.0)  # the ufunc itself: no wrapper


def _check(t, truth, controller, tau, vel, limits: Limits) -> tuple[str, float] | None:
    """The first quantity out of bounds (or non-finite), else None."""
    z = getattr(controller, "z", None)
    checks = [
        ("torque command |tau|", np.abs(tau).max(), limits.max_torque),
        ("velocity |qdot|", np.abs(truth.qdot).max(), limits.max_velocity),
        ("contact force |lambda|", np.abs(truth.lam).max() if truth.lam.size else 0.0, limits.max_force),
        # a plant may define its own drift (a compliant one: the penetration, not the distance in free space)
        ("constraint drift |phi|", truth.extra["drift"] if "drift" in truth.extra
         else (np.abs(truth.phi).max() if truth.phi.size else 0.0), limits.max_drift),
        ("velocity estimate |qdot_o|", np.abs(vel).max() if np.all(np.isfinite(vel)) else 0.0, limits.max_velocity),
    ]
    if z is not None:
        checks.insert(0, ("observation error |z|", np.abs(z).max(), limits.max_observation_error))
    for name, value, bound in checks:
        if not np.isfinite(value) or value > bound:
            return name, float(value)
    if not np.all(np.isfinite(tau)):
        return "torque command |tau|", float("nan")
    return None


def _reference_poses(reference, t_start: float, t_end: float, T: float, count: int = 9) -> list[np.ndarray]:
    """q_d at ``count`` sample instants spread over the run (for the divergence message)."""
    N = _n_samples(t_start, t_end, T)
    out = []
    for k in sorted({int(round(i * (N - 1) / max(1, count - 1))) for i in range(count)}):
        try:
            out.append(np.asarray(reference.joint(t_start + k * T)[0], dtype=float))
        except Exception:  # a reference that cannot be evaluated there: use the others
            continue
    return out


def _hint(controller, q, quantity: str, poses: list[np.ndarray] | None = None) -> str:
    from forcectl.theory.advice import divergence_hint

    # the paper's controller: every practical check at the current and the reference poses (gain_advice.py)
    hint = divergence_hint(controller, [q] + list(poses or []))
    if not hint:
        fn = getattr(controller, "stability_hint", None)
        hint = fn(q) if fn is not None else ""
    if not hint:
        if "drift" in quantity:
            hint = "the plant left the surface: contact force or Baumgarte settings"
        else:
            hint = "gains too aggressive for the sample time, or a model mismatch"
    return hint


class _Log:
    """Per-sample storage; signal names are those of ``timeseries.csv``.

    Without a ``sink`` all N rows are preallocated. With one (:class:`forcectl.results.stream.TimeSeriesWriter`)
    only :data:`CHUNK_ROWS` rows are: each full chunk is handed to the sink (written to disk) and
    the buffer reused, so memory does not grow with the run length.
    """

    def __init__(self, N: int, n: int, m: int, surface: Any = None, sink: Any = None, meta: Any = None,
                 chunk: int | None = None) -> None:
        self.sink, self.meta = sink, meta
        self.offset = 0  # sample index of the buffer's first row
        self.C = N if sink is None else max(1, min(N, chunk or CHUNK_ROWS))
        N = self.C
        self.N, self.n, self.m = N, n, m
        self._lhat = False
        # F_d along the current normals and the tangential force F_t (forces.py); needs the surface
        self._split = ForceSplit(surface) if surface is not None and m and surface.m == m else None
        z = lambda *s: np.full((N, *s), np.nan)  # noqa: E731
        self.t = np.full(N, np.nan)
        self.s = {
            "q": z(n), "qd": z(n), "qhat": z(n), "qdot": z(n), "qdot_o": z(n),
            "x": z(3), "xd": z(3), "lambda": z(m), "lambda_d": z(m), "phi": z(m), "tau": z(n),
            "lambda_meas": z(m), "F": z(3), "F_t": z(), "F_d": z(3), "q_meas": z(n), "V": z(), "norm_x": z(),
        }

    def add_force_estimate(self) -> None:
        """Also log λ̂ and λ̂ − λ (columns ``lambda_hat``, ``lambda_hat_error``) of an estimating controller."""
        self._lhat = True
        self.s["lambda_hat"] = np.full((self.N, self.m), np.nan)
        self.s["lambda_hat_error"] = np.full((self.N, self.m), np.nan)

    def _flush(self, rows: int) -> None:
        self.sink.append(self.t[:rows], {k: v[:rows] for k, v in self.s.items()}, self.meta)
        self.offset += rows

    def reserve(self, k: int) -> int:
        """The buffer row of sample ``k`` for a writer other than :meth:`write` (the compiled loop),
        streaming the buffer out first when it is full; rows up to ``C`` are free from there."""
        b = k - self.offset
        if b == self.C:
            self._flush(b)
            b = 0
        return b

    def time_of(self, k: int) -> float:
        return float(self.t[k - self.offset])

    def write(self, k, t, truth, meas, q_d, x_d, lam_d, controller, vel, tau, V, nx) -> None:
        s = self.s
        k -= self.offset
        if k == self.C:  # the buffer is full: stream it out (sink only; without one C = N)
            self._flush(k)
            k = 0
        if self._lhat and controller.lambda_hat.size == self.m:  # in force control (not during an approach)
            s["lambda_hat"][k] = controller.lambda_hat
            s["lambda_hat_error"][k] = controller.lambda_hat - truth.lam
        self.t[k] = t
        s["q"][k] = truth.q
        s["qd"][k] = q_d
        s["qhat"][k] = getattr(controller, "q_hat", meas.q)
        s["qdot"][k] = truth.qdot
        s["qdot_o"][k] = vel
        s["x"][k] = truth.x
        s["xd"][k] = x_d
        if self.m:
            s["lambda"][k] = truth.lam
            s["lambda_d"][k] = lam_d
            s["phi"][k] = truth.phi
            s["lambda_meas"][k] = meas.force
        s["F"][k] = truth.force
        if self._split is not None:
            s["F_d"][k], s["F_t"][k] = self._split(truth.x, truth.force, lam_d)
        s["tau"][k] = tau
        s["q_meas"][k] = meas.q
        s["V"][k] = V
        s["norm_x"][k] = nx

    def result(self, rows: int, meta: dict, events: list) -> Result:
        if self.sink is not None:
            if rows > self.offset:
                self._flush(rows - self.offset)
            return self.sink.finish(meta, events, {k: v.shape[1:] for k, v in self.s.items()})
        return Result(t=self.t[:rows].copy(), signals={k: v[:rows].copy() for k, v in self.s.items()},
                      meta=meta, events=events)


#: samples per call of the compiled loop (:class:`_Fast`): a signal stops the run at the end of the
#: block being computed (a few ms), the log and the plant and controller objects complete to there
FAST_BLOCK = 64


class _Baseline:
    """A hybrid-law baseline (:class:`~forcectl.control.hybrid_law.GivenVelocityHybridController`) in the
    compiled loop: ``full_state`` with the experiment's tachometer (the plant's true q̇),
    ``backward_difference`` and ``dirty_derivative``. The kernel runs the paper's law kernels with
    q̂ = q_meas, v_o = v and k_d = 0 (z = 0, q̇_o = q̇̂ = v: the law (9), (19), (22) the baselines
    evaluate); the velocity estimators' arithmetic is theirs operation for operation, the law and
    its Lyapunov terms equal the Pinocchio path's to round-off (tests/test_fast_loop.py)."""

    @staticmethod
    def make(controller, plant) -> "_Baseline | None":
        from forcectl import kernels as compiled
        from forcectl.control.backward_difference import BackwardDifference, BackwardDifferenceController
        from forcectl.control.dirty_derivative import DirtyDerivative, DirtyDerivativeController
        from forcectl.control.full_state import FullStateController

        kind = type(controller)
        if kind is FullStateController:
            plants = getattr(controller.tachometer, "plant_list", None)  # the experiment's: plants[0].truth().qdot
            if not (isinstance(plants, list) and plants and plants[0] is plant):
                return None
            vm = 1
        elif kind is BackwardDifferenceController and type(controller.estimator) is BackwardDifference:
            vm = 2
        elif kind is DirtyDerivativeController and type(controller.estimator) is DirtyDerivative:
            vm = 3
        else:
            return None
        if vm > 1 and controller.estimator.T != controller.T:
            return None
        chain = compiled.chain_params(controller.robot)
        if chain is None:
            return None
        return _Baseline(controller, vm, chain)

    def __init__(self, controller, vm: int, chain) -> None:
        from forcectl import kernels as compiled

        self.c, self.vm = controller, vm
        self.alpha = float(controller.estimator.alpha) if vm == 3 else 0.0
        self.C = chain.packed()
        self.W = compiled.workspace(controller.n)
        self._key: tuple | None = None
        self._P: np.ndarray | None = None
        self._inv: tuple | None = None

    def _mode(self) -> tuple:
        law = self.c.law
        return (id(law.gains), law.m, id(law._surface))

    def ready(self) -> bool:
        """In a mode the kernel runs (m = 0, or m = 1 on a plane or a sphere) with the estimator primed."""
        from forcectl import kernels as compiled

        law = self.c.law
        if law.m == 1:
            if compiled.surface_params(law._surface) is None:
                return False
        elif law.m != 0:
            return False
        return self.vm == 1 or self.c.estimator._q_prev is not None

    def params(self) -> np.ndarray:
        """:func:`forcectl.kernels.observer_params` of the law in its current mode (k_d = 0)."""
        from forcectl import kernels as compiled

        key = self._mode()
        if key != self._key or self._P is None:
            law, c = self.c.law, self.c
            g, D, n = law.gains, law._D, c.n
            Lam = np.asarray(g.Lambda, dtype=float)
            if law.m == 1:
                self._P = compiled.observer_params(c.T, 0.0, g.k_f, g.beta, float(g.xi[0]),
                                                   compiled.surface_params(law._surface), Lam, Lam, np.zeros(n),
                                                   g.K_R, D + g.K_R)
            else:
                self._P = compiled.observer_params(c.T, 0.0, 0.0, 0.0, 0.0, np.zeros(6), Lam, Lam, np.zeros(n),
                                                   g.K_R, D)
            self._key = key
        return self._P

    def screen_inv(self, inv: np.ndarray) -> np.ndarray:
        """The screen's bounds with z's (which the baselines do not have: z = 0 here) appended as 0."""
        if self._inv is None or self._inv[0] is not inv:
            self._inv = (inv, np.concatenate([inv, np.zeros(self.c.n)]))
        return self._inv[1]

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q_{k−1}, v_{k−1}) of the estimator, the kernel's q̂ and v_o slots."""
        n, est = self.c.n, getattr(self.c, "estimator", None)
        if self.vm == 1:
            return np.zeros(n), np.zeros(n)
        return est._q_prev, (est._v if self.vm == 3 else np.zeros(n))

    def sync(self, S, O, qhat_row, cm, idF, idl, idFu, ilamd) -> None:
        """The controller and its estimator as ``GivenVelocityHybridController.update`` leaves them."""
        c, n = self.c, self.c.n
        c.q_hat = qhat_row.copy()
        c.qdot_o, c.qdot_r, c.qddot_r_hat, c.tau = O[2], O[3], O[4], O[5]
        if cm == 1:
            c.delta_F = np.array((S[idFu],))
            c._dF = np.array((S[idF],))
            c.lambda_d = np.array((S[ilamd],))
            c.delta_lambda = np.array((S[idl],))
        if self.vm >= 2:
            c.estimator._q_prev = S[:n].copy()
        if self.vm == 3:
            c.estimator._v = S[n:2 * n].copy()


class _Fast:
    """The standard case of :func:`simulate` and the test bed in compiled code (:func:`forcectl.kernels.loop_samples`).

    Taken when every part is one the kernel reproduces operation for operation: the paper's
    controller (:class:`~forcectl.control.hybrid_observer.HybridObserverController`, m = 1 or free
    motion, on its compiled path) or a hybrid-law baseline (:class:`_Baseline`: ``full_state`` with the
    experiment's tachometer, ``backward_difference``, ``dirty_derivative``; equal to their Pinocchio
    law to round-off), the rigid or the compliant plant (m = 1) on its compiled path, ideal
    measurements or a :class:`~forcectl.plants.sensors.SensorSuite` of encoders and a force sensor
    without filter or delay on a flat surface, with or without the actuators' saturation, no λ̂
    logging. Scheduled switches (the test bed's free motion → force control) run in the sample
    loop: the blocks stop before each. Anything else runs the sample loop of :func:`simulate`, as do
    the first two samples (the controller's first update is its Pinocchio branch) and the sample
    after a switch. Between blocks the plant, the controller and the sensors are left exactly as the
    sample loop leaves them (state, logged attributes, events, noise draws, saturation record), so
    the general loop can take over at any sample. ``FORCECTL_FAST_LOOP=0`` turns it off (tests compare both).
    """

    @staticmethod
    def make(controller, plant, sensors, reference, switches, log, lyapunov) -> "_Fast | None":
        import os

        if os.environ.get("FORCECTL_FAST_LOOP", "1").strip().lower() in ("0", "false", "no", "off"):
            return None
        from forcectl import kernels as compiled
        from forcectl.control.hybrid_observer import HybridObserverController
        from forcectl.plants.compliant import CompliantContactPlant
        from forcectl.plants.rigid import RigidContactPlant
        from forcectl.plants.sensors import ActuatorModel, EncoderModel, ForceSensorModel, SensorSuite

        if not compiled.available() or log._lhat:
            return None
        if type(plant) is RigidContactPlant and plant.m >= 2:  # m constraint rows: loop_samples_m
            return _FastM.make(controller, plant, sensors, reference, log, lyapunov)
        if type(plant) not in (RigidContactPlant, CompliantContactPlant):
            return None
        if type(controller) is HybridObserverController:
            if not controller.compiled:
                return None
        elif _Baseline.make(controller, plant) is None:
            return None
        if not (plant._kargs is not None and plant.m == 1 and plant.n == controller.n):
            return None
        enc = frc = act = None
        if sensors is not None:
            if type(sensors) is not SensorSuite:
                return None
            enc, frc, act = sensors.encoder, sensors.force, sensors.actuator
            if act is not None and (type(act) is not ActuatorModel or act.limits.size != controller.n):
                return None
            if enc is not None and (type(enc) is not EncoderModel or (enc._noisy and not enc._draws._block)):
                return None
            if frc is not None and (type(frc) is not ForceSensorModel or not frc._direct or frc._g is None
                                    or (frc.noise > 0 and not frc._draws._block)):
                return None
        return _Fast(controller, plant, enc, frc, act, reference, log, lyapunov)

    def __init__(self, controller, plant, enc, frc, act, reference, log, lyapunov) -> None:
        from forcectl import kernels as compiled
        from forcectl.plants.compliant import CompliantContactPlant

        self.c, self.p, self.enc, self.frc, self.act, self.ref, self.log = (controller, plant, enc, frc, act,
                                                                            reference, log)
        self.compliant = type(plant) is CompliantContactPlant
        #: a hybrid-law baseline's kernel arrays (None: the paper's controller)
        self.base = _Baseline.make(controller, plant)
        self.lyap = bool(lyapunov)
        self.kernel = compiled.loop_samples
        n = self.n = controller.n
        self.nsteps = None
        sp = np.zeros(16 + 2 * n)
        if enc is not None:
            sp[0] = 1.0 if enc._every else 2.0
            sp[1] = float(enc._noisy)
            sp[16:16 + n], sp[16 + n:] = enc.resolution, enc.noise
        if frc is not None:
            sp[2], sp[3], sp[4], sp[5], sp[6] = 1.0, float(frc.noise > 0), float(frc._every), frc.noise, frc._gg
            sp[7:10], sp[10:13], sp[13:16] = frc.bias, frc._g, frc.resolution
        self.SP = sp
        self.ACT = np.asarray(act.limits, dtype=float) if act is not None else np.zeros(0)
        self.S = np.zeros(compiled.sample_state_size(n))
        self.Oc = np.empty((8, n))
        self.PS = np.empty(2 * n + 8)
        self.Op = np.empty(2 * n + 9)
        self.EV = self.PH = None
        self._none = np.zeros((0, 0))

    def ready(self, screen: "_Screen") -> bool:
        """The controller is in a mode the kernel runs (m = 1 compiled, or free motion), has done its
        first update (compiled from now on), and the screen knows its layout."""
        c = self.c
        if self.base is not None:
            return self.base.ready() and screen._inv is not None and screen._key == (3 * self.n + 2, 1)
        if c.m == 1:
            if not (c._fast_m1 and c._ksp is not None):
                return False
        elif c.m != 0:
            return False
        return c._vo is not None and c._kP is not None and screen._inv is not None and screen._key == (4 * self.n + 2, 1)

    def run(self, k: int, count: int, t_start: float, T: float, screen: "_Screen") -> tuple[int, bool]:
        """Samples k … k + count − 1 (fewer if the screen fails or the event buffer fills): their log
        rows, the controller's and the plant's steps. Returns (samples done, screen failed at k + done)."""
        c, p, log, n = self.c, self.p, self.log, self.n
        row0 = log.reserve(k)
        count = min(count, log.C - row0)
        if self.nsteps is None:
            from forcectl.plants.base import substeps

            self.nsteps = substeps(T, p.h)
            # events a block can hold before it hands back: 16 λ sign changes (rigid), or room for every
            # step of two more samples (compliant: a contact change can come at any step)
            self.EV = np.zeros((2 * (self.nsteps + 2) if self.compliant else 16, 4))
            self.PH = np.empty(self.nsteps + 1)
        cm = c.m
        # references, row by row as the loop would ask for them; a reference that cannot be solved at a
        # sample (past JointReference.cache_limit, solved as the loop goes) ends the block before it
        jr, ref = c.joint_reference, self.ref
        ts = [t_start + (k + i) * T for i in range(count)]  # the sample instants, as the loop computes them
        # the controller's and the log's references are evaluated once each when they are the same objects
        rj, rf = getattr(ref, "_joint", None), getattr(ref, "_force", None)
        fr = c.force_reference if cm == 1 else None
        shared_joint = rj is not None and rj is jr
        shared_force = fr is not None and rf is fr
        got = []
        for t in ts:
            try:
                j = jr(t)
                got.append((j, fr(t)[0] if fr is not None else 0.0, None if shared_joint else ref.joint(t)[0],
                            ref.cartesian(t), None if shared_force else ref.force(t)[0]))
            except KinematicsError:
                if not got:
                    raise
                break
        if len(got) < count:
            count, ts = len(got), ts[:len(got)]
        R = np.empty((count, 4 * n + 5))
        R[:, :n] = [g[0][0] for g in got]
        R[:, n:2 * n] = [g[0][1] for g in got]
        R[:, 2 * n:3 * n] = [g[0][2] for g in got]
        R[:, 3 * n] = [g[1] for g in got]
        R[:, 3 * n + 1:4 * n + 1] = R[:, :n] if shared_joint else [g[2] for g in got]
        R[:, 4 * n + 1:4 * n + 4] = [g[3] for g in got]
        R[:, 4 * n + 4] = R[:, 3 * n] if shared_force else [g[4] for g in got]
        enc, frc, act = self.enc, self.frc, self.act
        EN = enc._draws.take(count) if enc is not None and enc._noisy else self._none
        FN = frc._draws.take(count) if frc is not None and frc.noise > 0 else self._none
        SAT = np.empty((count, n)) if act is not None else self._none
        # the state as the sample loop left it
        S, PS = self.S, self.PS
        base = self.base
        if base is None:
            S[:n], S[n:2 * n] = c._qhat, c._vo
            kP, kC, kW, inv, vm, alpha = c._kP, c._kC, c._kW, screen._inv, 0, 0.0
        else:
            S[:n], S[n:2 * n] = base.state()
            kP, kC, kW, inv = base.params(), base.C, base.W, base.screen_inv(screen._inv)
            vm, alpha = base.vm, base.alpha
        S[2 * n] = c._dF[0] if cm == 1 else 0.0
        S[2 * n + 1] = p.t
        S[2 * n + 2] = (1.0 if p._contact[0] else 0.0) if self.compliant else (1.0 if p._separating else 0.0)
        S[2 * n + 6] = 0.0
        if self.compliant:
            PS[:n], PS[n:2 * n], PS[2 * n] = p.q, p.qdot, p.lam[0]
            PS[2 * n + 1:2 * n + 4], PS[2 * n + 4] = p._x, p._phi[0]
            PS[2 * n + 5:] = p._F_s
        else:
            tr = p.truth()
            PS[:n], PS[n:2 * n], PS[2 * n] = tr.q, tr.qdot, tr.lam[0]
            PS[2 * n + 1:2 * n + 4], PS[2 * n + 4] = tr.x, tr.phi[0]
            PS[2 * n + 5:] = p._grad if p._grad is not None else 0.0
        xi = float(c.gains.xi[0]) if cm == 1 else 0.0
        Pp, Cp, Wp = p._kargs
        s = log.s
        done, failed = self.kernel(
            k, count, row0, t_start, T, self.nsteps, p.h, xi, self.lyap, R, EN, FN, self.SP, S, PS, self.Oc, kP,
            kC, kW, Pp, Cp, Wp, self.Op, inv, self.EV, log.t, s["q"], s["qd"], s["qhat"], s["qdot"],
            s["qdot_o"], s["x"], s["xd"], s["lambda"], s["lambda_d"], s["phi"], s["tau"], s["lambda_meas"], s["F"],
            s["q_meas"], s["V"], s["norm_x"], 1 if self.compliant else 0, cm, self.ACT, SAT, self.PH, vm, alpha)
        ran = done + 1 if failed else done  # samples whose measurement and update were computed
        if EN.size and ran < count:
            enc._draws.unread(count - ran)
        if FN.size and ran < count:
            frc._draws.unread(count - ran)
        if act is not None and ran:  # ActuatorModel.apply's record of these samples
            act.times.extend(ts[:ran])
            act._flags += SAT[:ran].astype(np.uint8).tobytes()
        split = log._split
        if split is not None:  # F_d and F_t of the rows written, by the logger's own function
            Fd, Ft, F, x, ld = s["F_d"], s["F_t"], s["F"], s["x"], s["lambda_d"]
            for b in range(row0, row0 + ran):
                Fd[b], Ft[b] = split(x[b], F[b], ld[b])
        if ran:
            self._sync(row0 + ran - 1, done, cm)
        return done, failed

    def _sync(self, row: int, done: int, cm: int) -> None:
        """Leave the controller, the plant and the sensors as the sample loop leaves them after the
        last sample run (log row ``row``; ``done`` plant steps taken)."""
        from forcectl.plants.base import PlantState

        c, p, n, S, O = self.c, self.p, self.n, self.S, self.Oc.copy()
        idF, itp, isep, idl, idFu, ilamd, inev, iJ, itau, iFm, iFt = (2 * n, 2 * n + 1, 2 * n + 2, 2 * n + 3,
                                                                     2 * n + 4, 2 * n + 5, 2 * n + 6, 2 * n + 7,
                                                                     3 * n + 7, 4 * n + 7, 4 * n + 10)
        if self.base is not None:  # the baseline after its last update (GivenVelocityHybridController.update)
            self.base.sync(S, O, self.log.s["qhat"][row], cm, idF, idl, idFu, ilamd)
        # the controller after its last update (HybridObserverController._update_compiled[_m0])
        elif cm == 1:
            c.delta_F = np.array((S[idFu],))
            c._dF = np.array((S[idF],))
            c.lambda_d = np.array((S[ilamd],))
            c.delta_lambda = np.array((S[idl],))
            c.J_phi = S[iJ:iJ + n].reshape(1, -1).copy()
        else:
            c.J_phi = c._J0
        if self.base is None:
            c.q_hat = self.log.s["qhat"][row].copy()
            c.z, c.qdot_hat, c.qdot_o, c.qdot_r, c.qddot_r_hat, c.tau = O[0], O[1], O[2], O[3], O[4], O[5]
            c._qhat, c._vo = S[:n].copy(), S[n:2 * n].copy()
        if self.frc is not None:
            self.frc.last_force = S[iFm:iFm + 3].copy()
            self.frc.last_tangential = S[iFt:iFt + 3].copy()
        if done == 0:
            return
        PS = self.PS
        p.q, p.qdot = PS[:n].copy(), PS[n:2 * n].copy()
        p.t = float(S[itp])
        p.tau = S[itau:itau + n].copy()
        p.lam = PS[2 * n:2 * n + 1].copy()
        p._x = PS[2 * n + 1:2 * n + 4].copy()
        p._phi = PS[2 * n + 4:2 * n + 5].copy()
        if self.compliant:  # the plant after its last hold interval (CompliantContactPlant.step)
            p._F_s = PS[2 * n + 5:2 * n + 8].copy()
            for e in range(int(S[inev])):
                t_b, a, b, now = self.EV[e]
                p.contact_event(0, float(a), float(b), float(t_b), bool(now))
            p._contact = np.array([S[isep] != 0.0])
            return
        # the plant after its last hold interval (RigidContactPlant.step and _evaluate)
        p._grad = PS[2 * n + 5:].copy()
        force = -(p._grad * p.lam[0])
        p._truth = PlantState(t=p.t, q=p.q, qdot=p.qdot, lam=p.lam, phi=p._phi, x=p._x, force=force)
        for e in range(int(S[inev])):
            t_e, lam_e, neg = self.EV[e, :3]
            p.record_sign_change(float(t_e), np.array([lam_e]), bool(neg))
        p._separating = S[isep] != 0.0


class _FastM:
    """:class:`_Fast` for m ≥ 2 constraint rows (a groove, an edge, a corner): :func:`forcectl.kernels.loop_samples_m`.

    Taken when the paper's controller (:class:`~forcectl.control.hybrid_observer.HybridObserverController`
    on its compiled path, in contact with the plant's m rows or in free motion) drives the rigid plant on
    its compiled m-row path (:func:`forcectl.kernels.plant_rk4_m`, a plane set), with ideal measurements
    (no sensors, or a :class:`~forcectl.plants.sensors.SensorSuite` without encoders and force sensor)
    and with or without the actuators' saturation, no λ̂ logging. Anything else (the hybrid-law
    baselines, sensors, a custom surface, the compliant plant) runs the sample loop. The kernel runs the
    same kernels as the sample loop's compiled update and plant step, in the same order, so the numbers
    are the sample loop's bit for bit (tests/test_compiled_m2.py); blocks, switches, the screen and the
    hand-over to the sample loop are those of :class:`_Fast`.
    """

    @staticmethod
    def make(controller, plant, sensors, reference, log, lyapunov) -> "_FastM | None":
        from forcectl.control.hybrid_observer import HybridObserverController
        from forcectl.plants.sensors import ActuatorModel, SensorSuite

        if type(controller) is not HybridObserverController or not controller.compiled:
            return None
        if plant._kargs is None or plant.n != controller.n:
            return None
        act = None
        if sensors is not None:
            if type(sensors) is not SensorSuite or sensors.encoder is not None or sensors.force is not None:
                return None
            act = sensors.actuator
            if act is not None and (type(act) is not ActuatorModel or act.limits.size != controller.n):
                return None
        return _FastM(controller, plant, act, reference, log, lyapunov)

    def __init__(self, controller, plant, act, reference, log, lyapunov) -> None:
        from forcectl import kernels as compiled

        self.c, self.p, self.act, self.ref, self.log = controller, plant, act, reference, log
        self.lyap = bool(lyapunov)
        self.kernel = compiled.loop_samples_m
        n, m = self.n, self.m = controller.n, plant.m
        self.nsteps: int | None = None
        self.ACT = np.asarray(act.limits, dtype=float) if act is not None else np.zeros(0)
        self.S = np.zeros(compiled.sample_state_size_m(n, m))
        self.Oc = np.empty((8, n))
        self.Mc = np.empty(2 * m + m * n)
        self.PS = np.empty(compiled.plant_output_size_m(n, m))
        self.Op = np.empty(compiled.plant_output_size_m(n, m))
        self.EV = np.zeros((16, 2 + m))
        self._none = np.zeros((0, 0))
        self._W0: np.ndarray | None = None  # the free-motion kernel's workspace (the m-row one holds it)

    def ready(self, screen: "_Screen") -> bool:
        """The controller is in a mode the kernel runs (the plant's m rows compiled, or free motion), has
        done its first update (compiled from now on), and the screen knows its layout."""
        c, m = self.c, self.m
        if c.m == m:
            if c._ksp_m is None or c._kWm is None:
                return False
        elif c.m != 0:
            return False
        return c._vo is not None and c._kP is not None and screen._inv is not None and screen._key == (4 * self.n + 2 * m, m)

    def run(self, k: int, count: int, t_start: float, T: float, screen: "_Screen") -> tuple[int, bool]:
        """Samples k … k + count − 1 as :meth:`_Fast.run`. Returns (samples done, screen failed at k + done)."""
        c, p, log, n, m = self.c, self.p, self.log, self.n, self.m
        row0 = log.reserve(k)
        count = min(count, log.C - row0)
        if self.nsteps is None:
            from forcectl.plants.base import substeps

            self.nsteps = substeps(T, p.h)
        cm = c.m
        jr, ref = c.joint_reference, self.ref
        ts = [t_start + (k + i) * T for i in range(count)]
        rj, rf = getattr(ref, "_joint", None), getattr(ref, "_force", None)
        fr = c.force_reference if cm else None
        shared_joint = rj is not None and rj is jr
        shared_force = fr is not None and rf is fr
        got = []
        for t in ts:
            try:
                j = jr(t)
                got.append((j, fr(t) if fr is not None else None, None if shared_joint else ref.joint(t)[0],
                            ref.cartesian(t), None if shared_force else ref.force(t)))
            except KinematicsError:
                if not got:
                    raise
                break
        if len(got) < count:
            count, ts = len(got), ts[:len(got)]
        # R rows: q_d, q̇_d, q̈_d, λ_d (the controller's), q_d, x_d, λ_d (the log's)
        R = np.zeros((count, 4 * n + 2 * m + 3))
        rl, rq, rx, rld = 3 * n, 3 * n + m, 4 * n + m, 4 * n + m + 3
        R[:, :n] = [g[0][0] for g in got]
        R[:, n:2 * n] = [g[0][1] for g in got]
        R[:, 2 * n:3 * n] = [g[0][2] for g in got]
        if fr is not None:
            R[:, rl:rl + m] = [g[1] for g in got]
        R[:, rq:rq + n] = R[:, :n] if shared_joint else [g[2] for g in got]
        R[:, rx:rx + 3] = [g[3] for g in got]
        R[:, rld:rld + m] = R[:, rl:rl + m] if shared_force else [g[4] for g in got]
        act = self.act
        SAT = np.empty((count, n)) if act is not None else self._none
        S, PS = self.S, self.PS
        idF, itp, isep, inev = 2 * n, 2 * n + m, 2 * n + m + 1, 2 * n + m + 2
        S[:n], S[n:2 * n] = c._qhat, c._vo
        S[idF:idF + m] = c._dF if cm else 0.0
        S[itp] = p.t
        S[isep] = 1.0 if p._separating else 0.0
        S[inev] = 0.0
        tr = p.truth()
        PS[:n], PS[n:2 * n], PS[2 * n:2 * n + m] = tr.q, tr.qdot, tr.lam
        PS[2 * n + m:2 * n + m + 3], PS[2 * n + m + 3:2 * n + 2 * m + 3] = tr.x, tr.phi
        PS[2 * n + 2 * m + 3:2 * n + 5 * m + 3] = p._grad.reshape(-1)
        PS[2 * n + 5 * m + 3:] = tr.force
        if cm:
            kW, xi = c._kWm, c.gains.xi
        else:  # free motion: observer_step_m0 on the controller's m = 0 workspace
            kW, xi = c._kW, np.zeros(m)
        Pp, Cp, Wp = p._kargs
        s = log.s
        done, failed = self.kernel(
            k, count, row0, t_start, T, self.nsteps, p.h, self.lyap, R, S, PS, self.Oc, self.Mc, c._kP, c._kC, kW,
            Pp, Cp, Wp, self.Op, screen._inv, self.EV, xi, log.t, s["q"], s["qd"], s["qhat"], s["qdot"],
            s["qdot_o"], s["x"], s["xd"], s["lambda"], s["lambda_d"], s["phi"], s["tau"], s["lambda_meas"], s["F"],
            s["q_meas"], s["V"], s["norm_x"], cm, self.ACT, SAT)
        ran = done + 1 if failed else done
        if act is not None and ran:  # ActuatorModel.apply's record of these samples
            act.times.extend(ts[:ran])
            act._flags += SAT[:ran].astype(np.uint8).tobytes()
        split = log._split
        if split is not None:  # F_d and F_t of the rows written, by the logger's own function
            Fd, Ft, F, x, ld = s["F_d"], s["F_t"], s["F"], s["x"], s["lambda_d"]
            for b in range(row0, row0 + ran):
                Fd[b], Ft[b] = split(x[b], F[b], ld[b])
        if ran:
            self._sync(row0 + ran - 1, done, cm)
        return done, failed

    def _sync(self, row: int, done: int, cm: int) -> None:
        """Leave the controller and the plant as the sample loop leaves them after the last sample run."""
        from forcectl.plants.base import PlantState

        c, p, n, m, S, O = self.c, self.p, self.n, self.m, self.S, self.Oc.copy()
        idF, itp, isep, inev = 2 * n, 2 * n + m, 2 * n + m + 1, 2 * n + m + 2
        itau = itp + 3
        idl = itau + n
        idFu, ilamd, iJ = idl + m, idl + 2 * m, idl + 3 * m
        if cm:  # HybridObserverController._update_compiled_m
            c.delta_F = S[idFu:idFu + m].copy()
            c._dF = S[idF:idF + m].copy()
            c.lambda_d = S[ilamd:ilamd + m].copy()
            c.delta_lambda = S[idl:idl + m].copy()
            c.J_phi = S[iJ:iJ + m * n].reshape(m, n).copy()
        else:
            c.J_phi = c._J0
        c.q_hat = self.log.s["qhat"][row].copy()
        c.z, c.qdot_hat, c.qdot_o, c.qdot_r, c.qddot_r_hat, c.tau = O[0], O[1], O[2], O[3], O[4], O[5]
        c._qhat, c._vo = S[:n].copy(), S[n:2 * n].copy()
        if done == 0:
            return
        PS = self.PS.copy()
        p.q, p.qdot = PS[:n], PS[n:2 * n]
        p.t = float(S[itp])
        p.tau = S[itau:itau + n].copy()
        p.lam = PS[2 * n:2 * n + m]
        p._x = PS[2 * n + m:2 * n + m + 3]
        p._phi = PS[2 * n + m + 3:2 * n + 2 * m + 3]
        p._grad = PS[2 * n + 2 * m + 3:2 * n + 5 * m + 3].reshape(m, 3)
        force = PS[2 * n + 5 * m + 3:]
        p._truth = PlantState(t=p.t, q=p.q, qdot=p.qdot, lam=p.lam, phi=p._phi, x=p._x, force=force)
        for e in range(int(S[inev])):
            p.record_sign_change(float(self.EV[e, 0]), self.EV[e, 2:2 + m].copy(), bool(self.EV[e, 1]))
        p._separating = S[isep] != 0.0
