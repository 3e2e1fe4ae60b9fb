"""The hybrid-law baselines in the compiled loop (issue 25): ``full_state``, ``backward_difference`` and
``dirty_derivative`` (forcectl.sim.loop._Baseline, forcectl.kernels.loop_samples with vm = 1, 2, 3).

* per step: the law the kernel evaluates for them (the paper's law kernels with q̂ = q, v_o = v,
  k_d = 0) against :meth:`forcectl.control.hybrid_law.HybridLaw.evaluate` (Pinocchio) from the same
  random states, m = 1 on a plane and a sphere and m = 0: τ within 1e-11 of its scale, q̇_r and q̈̂_r
  within 1e-12 of theirs, J_φ within 1e-14;
* their velocity estimators in the compiled loop: the logged q̇_o is v of the estimator's own
  arithmetic on the logged q_meas, bit for bit (q̇, (q_k − q_{k−1})/T, the filter);
* whole runs against the sample loop (``FORCECTL_FAST_LOOP=0``, the Pinocchio law): all but the
  first sample of a mode in compiled blocks, the signals within round-off (1e-9 of their scale on
  a465-paper, whose rigid wall does not amplify it), and the controller and its estimator left as
  the sample loop leaves them, to the same round-off.
"""
from __future__ import annotations

import numpy as np
import pytest

from forcectl import kernels as compiled
from forcectl.control.backward_difference import BackwardDifferenceController
from forcectl.control.dirty_derivative import DirtyDerivativeController
from forcectl.control.full_state import FullStateController
from forcectl.control.hybrid_law import HybridGains
from forcectl.errors import DivergenceError
from forcectl.scenario import load_scenario
from forcectl.sim import loop
from forcectl.sim.experiment import build
from forcectl.studies.compare import _scenario_for
from forcectl.task.surfaces import Constraint, Plane, Sphere

pytestmark = pytest.mark.skipif(not compiled.available(), reason="numba not installed (the pure-Python path runs)")

BASELINES = ("full_state", "backward_difference", "dirty_derivative")


def _controller(kind, robot, constraint, gains):
    ref = lambda t: (np.zeros(3), np.zeros(3), np.zeros(3))  # noqa: E731 - not evaluated here
    fref = lambda t: np.array([40.0])  # noqa: E731
    if kind == "full_state":
        return FullStateController(robot, constraint, ref, fref, gains, 0.007, tachometer=lambda: np.zeros(3))
    if kind == "backward_difference":
        return BackwardDifferenceController(robot, constraint, ref, fref, gains, 0.007)
    return DirtyDerivativeController(robot, constraint, ref, fref, gains, 0.007)


@pytest.mark.parametrize("surface", ["plane", "sphere", "free"])
def test_the_kernel_law_equals_the_pinocchio_law_per_step(a465, rng, surface):
    """From 40 random states: τ, q̇_r, q̈̂_r (and J_φ) of the kernel step with the baseline's packed
    parameters equal HybridLaw.evaluate's to round-off."""
    surf = {"plane": Plane([-1.0, 0.0, 0.0], [0.626, 0.0, 0.0]),
            "sphere": Sphere([0.826, 0.0, 0.535], 0.206155281280883, outside=True), "free": None}[surface]
    constraint = None if surf is None else Constraint(a465, surf)
    gains = HybridGains(Lambda=[20.0, 15.0, 25.0], K_R=[20.0, 30.0, 10.0], k_f=10.0, xi=0.002, beta=12.0)
    c = FullStateController(a465, constraint, lambda t: None, lambda t: None, gains, 0.007,
                            tachometer=lambda: np.zeros(3))
    chain = compiled.chain_params(a465)
    base = loop._Baseline(c, 1, chain)
    P = base.params()
    O = np.empty((8, 3))
    for _ in range(40):
        q = np.array([0.0, 0.3, 1.2]) + rng.uniform(-0.4, 0.4, 3)
        v = rng.uniform(-1.0, 1.0, 3)
        q_d = q + rng.uniform(-1e-2, 1e-2, 3)
        qdot_d, qddot_d = rng.uniform(-0.5, 0.5, 3), rng.uniform(-2.0, 2.0, 3)
        lam_d, f_meas, dF = rng.uniform(10.0, 70.0), rng.uniform(10.0, 70.0), rng.uniform(-5.0, 5.0)
        m = c.law.m
        want = c.law.evaluate(q, q, v, v, q_d, qdot_d, qddot_d, np.full(m, lam_d), np.full(m, f_meas - lam_d),
                              np.full(m, dF))
        if m:
            dl = compiled.observer_step_m1(q, q.copy(), v.copy(), q_d, qdot_d, qddot_d, f_meas, lam_d, dF, P,
                                           base.C, base.W, O)
            assert dl == f_meas - lam_d
            J = base.W[compiled.row_j_slot(3):compiled.row_j_slot(3) + 3]
            np.testing.assert_allclose(J, want.J[0], rtol=0, atol=1e-14 * max(1.0, np.abs(want.J).max()))
        else:
            compiled.observer_step_m0(q, q.copy(), v.copy(), q_d, qdot_d, qddot_d, P, base.C, base.W, O)
        assert np.array_equal(O[0], np.zeros(3)) and np.array_equal(O[2], v)  # z = 0, q̇_o = v
        for row, name, tol in ((5, "tau", 1e-11), (3, "qdot_r", 1e-12), (4, "qddot_r_hat", 1e-12)):
            w = getattr(want, name)
            np.testing.assert_allclose(O[row], w, rtol=0, atol=tol * max(1.0, np.abs(w).max()), err_msg=name)


def _run(name, overrides, fast, monkeypatch, calls=None, scenario="a465-paper"):
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1" if fast else "0")
    sc = _scenario_for(load_scenario(scenario, overrides), name)
    e = build(sc)
    if calls is not None:
        real = compiled.loop_samples

        def counted(*a):
            calls.append(a[1])
            return real(*a)

        monkeypatch.setattr(compiled, "loop_samples", counted)
    try:
        try:
            res = e.simulate()
        except DivergenceError as exc:  # pragma: no cover - a465-paper does not diverge
            res = exc.result
    finally:
        monkeypatch.setattr(compiled, "loop_samples", real if calls is not None else compiled.loop_samples)
    return e, res


def _close(a, b, tol):
    assert np.array_equal(a.t, b.t)
    assert set(a.signals) == set(b.signals)
    for k in a.signals:
        x, y = a.signals[k], b.signals[k]
        scale = max(1.0, float(np.nanmax(np.abs(y)))) if y.size else 1.0
        np.testing.assert_allclose(x, y, rtol=0, atol=tol * scale, equal_nan=True, err_msg=k)


@pytest.mark.parametrize("name", BASELINES)
def test_baselines_in_the_compiled_loop_equal_the_sample_loop(name, monkeypatch):
    """2 s of a465-paper with the test bed's sensors: all but the first sample in compiled blocks; every
    signal within 1e-9 of its scale; the controller and its estimator as the sample loop leaves them."""
    ov = ["timing.t_end=17.0", "sensors={seed: 7, encoder: {resolution: 1.571e-5}, force: {noise: 0.2, "
                               "resolution: 0.025}}"]
    calls: list[int] = []
    e1, a = _run(name, ov, True, monkeypatch, calls)
    e2, b = _run(name, ov, False, monkeypatch)
    assert type(e1.controller).__name__.lower().startswith(name.split("_")[0])
    assert len(a.t) == 286 and sum(calls) == 285  # all but the first sample (the estimator's v0)
    _close(a, b, 1e-9)
    c1, c2 = e1.controller, e2.controller
    for attr in ("q_hat", "qdot_o", "qdot_r", "qddot_r_hat", "tau", "delta_F", "delta_lambda", "lambda_d", "_dF"):
        x, y = getattr(c1, attr), getattr(c2, attr)
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * max(1.0, np.abs(y).max()), err_msg=attr)
    if name != "full_state":
        np.testing.assert_allclose(c1.estimator._q_prev, c2.estimator._q_prev, rtol=0, atol=1e-9)
    if name == "dirty_derivative":
        np.testing.assert_allclose(c1.estimator._v, c2.estimator._v, rtol=0, atol=1e-9)
    # the estimator's arithmetic, bit for bit, on the compiled run's own measurements
    qm, vo, T = a["q_meas"], a["qdot_o"], 0.007
    if name == "full_state":
        assert np.array_equal(vo, a["qdot"])
    elif name == "backward_difference":
        assert np.array_equal(vo[1:], (qm[1:] - qm[:-1]) / T)
    else:
        alpha = c1.estimator.alpha
        assert np.array_equal(vo[1:], alpha * vo[:-1] + (1.0 - alpha) * (qm[1:] - qm[:-1]) / T)


def test_the_test_bed_runs_both_modes_in_compiled_blocks(monkeypatch):
    """a465-testbed with backward_difference to 1 s past the switch: the approach (m = 0) and the force
    control (m = 1) in compiled blocks, the switch's sample in the sample loop; close to the sample loop
    over the approach (the stiff wall and the quantiser amplify round-off once in contact)."""
    calls: list[int] = []
    e1, a = _run("backward_difference", ["timing.t_end=16.0"], True, monkeypatch, calls, scenario="a465-testbed")
    e2, b = _run("backward_difference", ["timing.t_end=16.0"], False, monkeypatch, scenario="a465-testbed")
    n = len(a.t)
    assert n == len(b.t) == 2286
    assert sum(calls) == n - 2  # the first sample and the switch's sample in the sample loop
    before = a.t < 14.9
    for k in ("q", "qdot", "tau", "qdot_o"):
        np.testing.assert_allclose(a[k][before], b[k][before], rtol=0, atol=1e-8 * max(1.0, np.abs(b[k]).max()),
                                   err_msg=k)
    assert np.abs(a["lambda"][-100:] - b["lambda"][-100:]).max() < 1.0  # N, of a force of about 45 N
