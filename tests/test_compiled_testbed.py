"""The compiled test bed (issue 25): the compliant plant's kernel, the free-motion update and the
compiled loop with the compliant plant, the actuators and the approach's switch.

* the kernel's RK4 step of the compliant plant (contact law, friction, joint Coulomb friction; H q̈
  by Cholesky) against the Pinocchio path (ABA) from the same states: 1e-12 of the state's scale;
* its contact events (made / lost, timed inside the step) against the Pinocchio path's;
* the compiled m = 0 update against the Pinocchio m = 0 branch: 1e-12;
* the test bed (``a465-testbed``: approach in free motion, switch to force control, compliant wall,
  sensors, torque saturation) in compiled blocks against the sample loop: bit for bit, and the
  objects after; and against the pure-Python path: within round-off amplified by the stiff wall.
"""
from __future__ import annotations

import numpy as np
import pytest

from forcectl import kernels as C
from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains
from forcectl.plants.compliant import CompliantContactPlant
from forcectl.scenario import load_scenario
from forcectl.sim.experiment import build
from forcectl.task.reference import JointQuintic
from forcectl.task.surfaces import Constraint, Plane, Sphere

pytestmark = pytest.mark.skipif(not C.available(), reason="numba not installed (the pure-Python path runs)")


def _pair(robot, surf, q0, **kw):
    fast = CompliantContactPlant(robot, Constraint(robot, surf), q0, **kw)
    slow = CompliantContactPlant(robot, Constraint(robot, surf), q0, compiled=False, **kw)
    assert fast._kargs is not None and slow._kargs is None
    return fast, slow


@pytest.mark.parametrize("surface_kind", ["plane", "sphere"])
@pytest.mark.parametrize("coulomb", [False, True])
@pytest.mark.parametrize("friction", [0.0, 0.3])
def test_compliant_step_kernel_equals_pinocchio(a465, rng, surface_kind, coulomb, friction):
    """From random states 0–20 µm inside the wall (and some outside) with random torques, one hold
    interval of 14 steps: q, q̇, λ, φ, x, F_s of both paths within 1e-12 (q, x) and 1e-9 (q̇, λ, F_s:
    the wall's k = 1e7 N/m multiplies the round-off of x by 1e7) of their scale."""
    q0 = np.array([0.1, 0.6, 0.9])
    x0 = C.chain_terms(q0, np.zeros(3), np.zeros(3), C.chain_params(a465).packed())[0]
    surf = Plane([-1.0, 0.0, 0.0], x0) if surface_kind == "plane" else Sphere(x0 + [0.1, 0.0, 0.0], 0.1)
    for _ in range(6):
        q = q0 + 1e-5 * rng.standard_normal(3)
        v = 0.05 * rng.standard_normal(3)
        fast, slow = _pair(a465, surf, q, qdot0=v, h=5e-4, stiffness=1e7, damping=5e3, friction=friction,
                           coulomb=coulomb)
        for p in (fast, slow):
            assert p.lam.shape == (1,)
        assert np.allclose(fast.lam, slow.lam, rtol=1e-12, atol=1e-9)
        assert fast._phi[0] == pytest.approx(slow._phi[0], rel=0, abs=1e-15)
        tau = 5.0 * rng.standard_normal(3) + a465.gravity(q)
        for p in (fast, slow):
            p.step(tau, 0.007)
        assert fast.t == slow.t
        sq, sv = np.abs(slow.q).max(), max(1.0, np.abs(slow.qdot).max())
        assert np.allclose(fast.q, slow.q, rtol=0, atol=1e-12 * sq)
        assert np.allclose(fast.qdot, slow.qdot, rtol=0, atol=1e-9 * sv)
        assert np.allclose(fast._x, slow._x, rtol=0, atol=1e-13)
        sl = max(1.0, float(np.abs(slow.lam).max()))
        assert np.allclose(fast.lam, slow.lam, rtol=0, atol=1e-9 * sl)
        assert np.allclose(fast._F_s, slow._F_s, rtol=0, atol=1e-9 * sl)
        assert np.array_equal(fast.in_contact, slow.in_contact)


def test_compliant_kernel_contact_events_equal_pinocchio(a465):
    """Pushed into the wall and pulled off again (open loop, 0.3 s): the same contact_made / contact_lost
    events, at the same times (1e-9 s), as the Pinocchio path."""
    q0 = np.array([0.1, 0.6, 0.9])
    x0 = C.chain_terms(q0, np.zeros(3), np.zeros(3), C.chain_params(a465).packed())[0]
    wall = Plane([-1.0, 0.0, 0.0], x0 + [2e-4, 0.0, 0.0])  # 0.2 mm in front of the tool
    fast, slow = _pair(a465, wall, q0, h=5e-4, stiffness=1e6, damping=100.0, friction=0.1, coulomb=True)
    push = np.array([0.0, 1.0, 1.0]) * 3.0
    for k in range(43):
        tau = a465.gravity(fast.q) + (push if k < 15 else -push)
        for p in (fast, slow):
            p.step(tau, 0.007)
    assert [e.kind for e in fast.events] == [e.kind for e in slow.events]
    assert {"contact_made", "contact_lost"} <= {e.kind for e in fast.events}
    for a, b in zip(fast.events, slow.events):
        assert a.t == pytest.approx(b.t, rel=0, abs=1e-9)


def test_free_motion_update_kernel_equals_pinocchio(a465, rng):
    """The compiled m = 0 sample (free motion, the approach) against the Pinocchio m = 0 branch: τ, q̇_o,
    q̂ and v_o of 50 samples within 1e-12 of their scale."""
    q_a, q_b = np.array([0.0, 0.0, 1.5708]), np.array([0.1, 0.6, 0.9])
    ref = JointQuintic(q_a, q_b, 0.0, 1.0)
    ctl = [HybridObserverController(a465, None, ref, None, ObserverGains(k_d=150.0), 0.007, q_a + 0.01)
           for _ in range(2)]
    ctl[1].compiled = False
    q = q_a.copy()
    for k in range(50):
        t = 0.007 * k
        q = q + 1e-4 * rng.standard_normal(3)
        out = [c.update(t, q, np.zeros(1)) for c in ctl]
        sc = max(1.0, np.abs(out[1]).max())
        assert np.allclose(out[0], out[1], rtol=0, atol=1e-12 * sc)
        for name in ("qdot_o", "qdot_r", "qddot_r_hat", "_qhat", "_vo"):
            a, b = getattr(ctl[0], name), getattr(ctl[1], name)
            assert np.allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max())), name
        assert ctl[0].J_phi.shape == (0, 3)
    assert ctl[0]._kP is not None  # the compiled branch ran


def _testbed(monkeypatch, fast: bool, compiled: bool = True, t_end: float = 15.6, extra=()):
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1" if fast else "0")
    e = build(load_scenario("a465-testbed", [f"timing.t_end={t_end}", *extra]))
    if not compiled:
        e.plant._kargs = None
        e.controller.compiled = False
    calls: list[int] = []
    real = C.loop_samples

    def counted(*a):
        calls.append(a[1])
        return real(*a)

    monkeypatch.setattr(C, "loop_samples", counted)
    try:
        r = e.simulate()
    finally:
        monkeypatch.setattr(C, "loop_samples", real)
    return e, r, calls


def test_the_compiled_loop_gives_the_sample_loops_numbers_on_the_test_bed(monkeypatch):
    """15.6 s of a465-testbed (free-motion approach, contact made at 8.8 s, the switch to force control at
    15 s, torque limits low enough to saturate): in compiled blocks around the switch, every signal, event and
    saturation record bit for bit as the sample loop, and the objects after."""
    low = ["actuators={saturate: true, torque_limits: [39.5, 17.45, 12.62]}"]  # 2, 3 saturate at times
    e1, a, calls = _testbed(monkeypatch, True, extra=low)
    e2, b, none = _testbed(monkeypatch, False, extra=low)
    assert none == [] and sum(calls) >= len(a.t) - 4  # all but the first two samples and the switch's
    assert np.array_equal(a.t, b.t)
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k], equal_nan=True), k
    assert a.events == b.events and a.meta == b.meta
    assert [ev["kind"] for ev in a.events] == ["contact_made", "force_control"]
    s1, s2 = e1.sensors.actuator, e2.sensors.actuator
    assert list(s1.times) == list(s2.times) and np.array_equal(s1.saturated, s2.saturated)
    assert s1.saturated.any()  # the record and the clipping are exercised
    c1, c2, p1, p2 = e1.controller, e2.controller, e1.plant, e2.plant
    for name in ("q_hat", "z", "qdot_hat", "qdot_o", "qdot_r", "qddot_r_hat", "tau", "delta_F", "delta_lambda",
                 "lambda_d", "J_phi", "_qhat", "_vo", "_dF"):
        assert np.array_equal(getattr(c1, name), getattr(c2, name)), name
    assert p1.t == p2.t
    for name in ("q", "qdot", "lam", "tau", "_x", "_phi", "_F_s", "_contact"):
        assert np.array_equal(getattr(p1, name), getattr(p2, name)), name
    f1, f2 = e1.sensors.force, e2.sensors.force
    assert np.array_equal(f1.last_force, f2.last_force) and np.array_equal(f1._draws.take(3), f2._draws.take(3))


def test_the_compiled_test_bed_equals_the_pure_python_path_to_round_off(monkeypatch):
    """The same 15.6 s on the compiled path and on the pure-Python (Pinocchio) path: the compliant wall
    (k = 1e7 N/m) turns the round-off of x into force differences of ~1e-7 of their scale, which the
    encoders' and the force sensor's quantisation mostly absorb; every signal within 1e-5 of its scale
    and the same events to 1e-6 s."""
    _, a, _ = _testbed(monkeypatch, True)
    _, b, _ = _testbed(monkeypatch, False, compiled=False)
    for k in a.signals:
        x, y = a.signals[k], b.signals[k]
        fin = np.isfinite(y)
        assert np.array_equal(fin, np.isfinite(x)), k
        if fin.any():
            sc = max(1e-12, float(np.abs(y[fin]).max()))
            assert float(np.abs(x[fin] - y[fin]).max()) <= 1e-5 * sc, k
    assert [e["kind"] for e in a.events] == [e["kind"] for e in b.events]
    for ea, eb in zip(a.events, b.events):
        assert ea["t"] == pytest.approx(eb["t"], abs=1e-6)
