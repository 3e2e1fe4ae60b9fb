"""The compiled path for m ≥ 2 constraint rows (forcectl.kernels' m ≥ 2 section, issue 25).

Three statements, each against something the kernels do not compute themselves:

* per evaluation, the compiled plant (the KKT system with m multipliers) and the compiled controller
  update (the paper's (9), (19), (22), (26) with m rows) equal the general Python path (Pinocchio's KKT
  solve, ``HybridLaw.evaluate``) to round-off, 1e-12 of their scale — not bit for bit: A⁻¹ and
  (J_φH⁻¹J_φᵀ)⁻¹ are Cholesky solves here and ``np.linalg.inv`` / Pinocchio there; and they satisfy the
  equations as the paper writes them (the constraint rows of the KKT system, Q a + J⁺b with the
  projector Q and J⁺ formed explicitly);
* a short closed-loop run of ``a465-groove`` (m = 2) computed compiled and on the general Python path in
  this test agrees to 1e-12 relative in q and λ (every signal within 1e-9 of its scale);
* the whole-sample kernel (``loop_samples_m``) gives the sample loop's numbers bit for bit (it runs the
  same kernels in the same order), and configurations without a kernel take the sample loop or the
  general Python path, as the test checks.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from forcectl import kernels as K
from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains
from forcectl.errors import DivergenceError
from forcectl.plants.rigid import RigidContactPlant
from forcectl.scenario import load_scenario
from forcectl.sim import loop
from forcectl.sim.experiment import build
from forcectl.task.surfaces import Constraint, CustomSurface, PlaneSet, code_allowed_here

pytestmark = pytest.mark.skipif(not K.available(), reason="numba not installed (the pure-Python path runs)")

Q0 = np.array([0.1, 0.6, 0.9])
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_SAT = "actuators={saturate: true, torque_limits: [15.0, 60.0, 4.0]}"


def _planes(robot, m):
    """m planes through the contact point at Q0 (m = 2: an edge, m = 3: a corner), unit normals."""
    x0 = robot.contact_point(Q0)
    normals = [[-1.0, 0.1, 0.0], [0.1, 0.2, -1.0], [0.2, -1.0, 0.3]][:m]
    return PlaneSet(normals, [x0] * m)


@pytest.mark.parametrize("m", [2, 3])
@pytest.mark.parametrize("coulomb", [False, True])
def test_plant_kernel_m_rows_equals_pinocchio_kkt(a465, rng, m, coulomb):
    """q̈ and λ of the compiled m-row dynamics equal Pinocchio's KKT solve (1e-12 of their scale) and
    satisfy the system itself: H q̈ + Cq̇ + g + Dq̇ + τ_c = τ + J_φᵀλ and J_φq̈ + J̇_φq̇ = −2αJ_φq̇ − α²φ;
    seven RK4 steps of each from the same state agree to 1e-12; λ, φ, x and the force −∇ψᵀλ too."""
    con = Constraint(a465, _planes(a465, m))
    fast = RigidContactPlant(a465, con, Q0, coulomb=coulomb)
    slow = RigidContactPlant(a465, con, Q0, coulomb=coulomb, compiled=False)
    assert fast._kargs is not None and slow._kargs is None
    model, data = a465.model, a465.model.createData()
    G = con.surface.gradient(np.zeros(3))
    for _ in range(8):
        q, v, tau = Q0 + 0.05 * rng.standard_normal(3), rng.standard_normal(3), 5 * rng.standard_normal(3)
        a_ref = slow._accel(q, v, tau)
        lam_ref = np.array(slow._d.lambda_c)
        a_c, lam_c, x_c = K.plant_accel_m(q, v, tau, *fast._kargs)
        assert np.allclose(a_c, a_ref, rtol=0, atol=1e-12 * np.abs(a_ref).max())
        assert np.allclose(lam_c, lam_ref, rtol=0, atol=1e-12 * max(1.0, np.abs(lam_ref).max()))
        assert np.allclose(x_c, a465.contact_point(q), rtol=0, atol=1e-14)
        # the KKT rows, by hand from Pinocchio's terms
        H = pin.crba(model, data, q)
        H = np.triu(H) + np.triu(H, 1).T
        nle = pin.nonLinearEffects(model, data, q, v)
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        pin.updateFramePlacements(model, data)
        Jx = pin.getFrameJacobian(model, data, a465.frame_id, _LWA)[:3]
        dJx = pin.getFrameJacobianTimeVariation(model, data, a465.frame_id, _LWA)[:3]
        J = G @ Jx
        fric = a465.coulomb_friction * np.tanh(v / fast._veps) if coulomb else 0.0
        res = H @ a_c + nle + a465.damping * v + fric - tau - J.T @ lam_c
        assert np.abs(res).max() <= 1e-10 * max(1.0, np.abs(tau).max())
        phi = con.surface.value(a465.contact_point(q))
        alpha = fast.alpha
        res_c = J @ a_c + G @ dJx @ v + 2 * alpha * J @ v + alpha ** 2 * phi
        assert np.abs(res_c).max() <= 1e-10
    tau = np.array([1.0, -2.0, 0.5])
    fast.step(tau, 0.007)
    slow.step(tau, 0.007)
    assert fast.t == slow.t
    assert np.allclose(fast.q, slow.q, rtol=0, atol=1e-13)
    assert np.allclose(fast.qdot, slow.qdot, rtol=0, atol=1e-12)
    a, b = fast.truth(), slow.truth()
    # with Coulomb friction F_c tanh(q̇/v_ε), v_ε = 1e-3 rad/s, λ at the new state moves by F_c/v_ε times
    # the round-off of q̇ (≈ 1e-15 rad/s after the steps): 1e-9 of λ's scale there, 1e-12 without
    tol = (1e-9 if coulomb else 1e-12) * np.abs(b.lam).max()
    assert a.lam.shape == b.lam.shape == (m,) and np.allclose(a.lam, b.lam, rtol=0, atol=tol)
    for k in ("x", "phi"):
        assert np.allclose(getattr(a, k), getattr(b, k), rtol=0, atol=1e-14), k
    assert np.allclose(a.force, b.force, rtol=0, atol=tol)


def _controllers(robot, m, rng):
    """The paper's controller with m rows twice (compiled and the general branch) at the same state."""
    con = Constraint(robot, _planes(robot, m))
    qd = Q0 + 0.01 * rng.standard_normal(3)
    jref = lambda t: (qd, np.array([0.02, -0.01, 0.03]), np.array([0.1, 0.2, -0.1]))  # noqa: E731
    fref = lambda t: np.linspace(30.0, 40.0, m)  # noqa: E731
    gains = ObserverGains(Lambda=[20.0, 15.0, 25.0], K_R=[20.0, 30.0, 10.0], k_d=60.0, k_f=10.0,
                          xi=np.linspace(1e-3, 3e-3, m), beta=10.0)
    out = []
    for compiled in (True, False):
        c = HybridObserverController(robot, con, jref, fref, gains, 0.007, q_hat0=Q0)
        c.compiled = compiled
        c._qhat = Q0 + 1e-3 * np.array([1.0, -2.0, 0.5])
        c._vo = np.array([0.05, -0.1, 0.2])
        c._dF = np.linspace(0.2, -0.1, m)
        out.append(c)
    return out, con, gains, jref, fref


@pytest.mark.parametrize("m", [2, 3])
def test_controller_kernel_m_rows_equals_the_general_branch_and_the_paper(a465, rng, m):
    """One update with m rows: the compiled sample equals the general (HybridLaw) branch to 1e-12 of each
    quantity's scale (τ, q̇_r, q̈̂_r, J_φ, Δλ, the next q̂, v_o, ΔF), and both equal (9), (19), (22), (26)
    written with the projector Q = I − J⁺J_φ, J⁺, Q̇[q̇_o] and J̇⁺[q̇_o] formed as matrices (Constraint's
    projector, pinv, projector_dot, pinv_dot, each checked against finite differences in test_surfaces)."""
    (fast, slow), con, g, jref, fref = _controllers(a465, m, rng)
    q = Q0 + 2e-3 * np.array([0.3, -0.4, 0.5])
    lam = np.linspace(31.0, 38.0, m)
    state = dict(slow.state)
    called = []
    real = fast._update_compiled_m
    fast._update_compiled_m = lambda *a: called.append(1) or real(*a)
    tf, ts = fast.update(0.3, q, lam), slow.update(0.3, q, lam)
    assert called == [1]
    for name in ("tau", "qdot_r", "qddot_r_hat", "qdot_o", "J_phi", "delta_lambda", "_qhat", "_vo", "_dF",
                 "delta_F", "lambda_d"):
        a, b = np.asarray(getattr(fast, name)), np.asarray(getattr(slow, name))
        assert a.shape == b.shape, name
        assert np.allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max())), name
    assert np.array_equal(tf, fast.tau) and np.array_equal(ts, slow.tau)
    # the paper's equations with the matrices formed
    qh, vo, dF = state["q_hat"], state["v_o"], state["delta_F"]
    for c in (fast, slow):  # the signals report the q̂ the sample used, before its Euler step
        assert np.array_equal(c.q_hat, qh) and np.array_equal(c.signals()["q_hat"], qh)
    q_d, qdot_d, qddot_d = jref(0.3)
    z = q - qh
    Lam = np.asarray(g.Lambda)
    qdot_hat = vo + (Lam + g.k_d) * z
    qdot_o = vo + g.k_d * z
    a = qdot_d - Lam * (qh - q_d)
    u = qddot_d - Lam * (qdot_hat - qdot_d)
    Q, Jp, J = con.projector(q), con.pinv(q), con.jacobian(q)
    Qd, Jpd = con.projector_dot(q, qdot_o), con.pinv_dot(q, qdot_o)
    xi = np.asarray(g.xi)
    dlam = lam - fref(0.3)
    b = xi * dF - g.beta * con.phi(q)
    qdot_r = Q @ a + Jp @ b  # (9)
    qddot_r = Qd @ a + Jpd @ b + Q @ u + Jp @ (-g.beta * (J @ qdot_o) + xi * dlam)  # (19)
    model, data = a465.model, a465.model.createData()
    tau = (pin.rnea(model, data, q, qdot_r, qddot_r) + a465.damping * qdot_r - np.asarray(g.K_R) * (qdot_o - qdot_r)
           - J.T @ (fref(0.3) - g.k_f * dF))  # (22)
    vo_dot = qddot_r + g.k_d * Lam * z + np.linalg.solve(a465.inertia(q), J.T @ (dlam + g.k_f * dF))  # (26)
    assert np.allclose(J @ fast.qdot_r, b, rtol=0, atol=1e-12)  # J_φQ = 0, J_φJ⁺ = I
    for got, want in ((fast.qdot_r, qdot_r), (fast.qddot_r_hat, qddot_r), (fast.tau, tau),
                      (fast._vo, vo + 0.007 * vo_dot), (fast._qhat, qh + 0.007 * qdot_hat),
                      (fast._dF, dF + 0.007 * dlam)):
        assert np.allclose(got, want, rtol=0, atol=1e-10 * max(1.0, np.abs(want).max()))


def _max_rel(a, b) -> dict[str, float]:
    out = {}
    for k, y in b.signals.items():
        x = a.signals[k]
        if np.all(np.isnan(y)):
            continue
        y2, x2 = y.reshape(len(y), -1), x.reshape(len(x), -1)
        scale = np.nanmax(np.abs(y2), axis=0)
        scale[scale == 0] = 1.0
        out[k] = float(np.nanmax(np.abs(x2 - y2) / scale))
    return out


def test_groove_closed_loop_compiled_equals_the_general_python_path(monkeypatch):
    """a465-groove (m = 2) for 1 s (143 samples), compiled (loop_samples_m) and on the general Python path
    (Pinocchio plant, HybridLaw branch): q and λ within 1e-12 relative, every signal within 1e-9 of its
    column's scale; φ (≈ 1e-14 m, round-off of ψ(x) at x ≈ 0.6 m) within 1e-14 m, F_t (≈ 1e-16 N) within
    1e-12 of the scale of F."""
    calls: list[int] = []
    real = K.loop_samples_m

    def counted(*a):
        calls.append(a[1])
        return real(*a)

    monkeypatch.setattr(K, "loop_samples_m", counted)
    sc = load_scenario("a465-groove", ["timing.t_end=1.0"])
    fast, slow = build(sc), build(sc)
    slow.plant._kargs = None
    slow.controller.compiled = False
    assert fast.plant._kargs is not None and fast.controller._ksp_m is not None
    a, b = fast.simulate(), slow.simulate()
    assert len(a.t) == len(b.t) == 143 and sum(calls) == 141  # all but the first two samples compiled
    rel = _max_rel(a, b)
    assert max(np.abs(a["phi"] - b["phi"]).max(), 0.0) <= 1e-14
    assert np.abs(a["F_t"] - b["F_t"]).max() <= 1e-12 * np.abs(b["F"]).max()
    rel.pop("phi"), rel.pop("F_t")
    assert rel["q"] <= 1e-12 and rel["lambda"] <= 1e-12, (rel["q"], rel["lambda"])
    assert max(rel.values()) <= 1e-9, rel
    assert a.events == b.events and a.status == b.status == "ok"


def _run(name, overrides, fast, monkeypatch, calls=None, free=False):
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1" if fast else "0")
    e = build(load_scenario(name, overrides))
    if free:  # the controller in free motion (m = 0) on the plant's two rows: observer_step_m0 in the kernel
        e.controller.switch(None)
    if calls is not None:
        real = K.loop_samples_m

        def counted(*a):
            calls.append(a[1])
            return real(*a)

        monkeypatch.setattr(K, "loop_samples_m", counted)
    try:
        res, err = e.simulate(), None
    except DivergenceError as exc:
        res, err = exc.result, exc
    monkeypatch.setattr(K, "loop_samples_m", K.loop_samples_m)
    return e, res, err


@pytest.mark.parametrize("case", ["plain", "saturated", "diverging", "free"])
def test_the_m_row_loop_kernel_gives_the_sample_loops_numbers(case, monkeypatch):
    """a465-groove for 2 s: loop_samples_m against the sample loop (both with the compiled update and
    plant step): every signal, the events, the metadata bit for bit, and the controller and plant after;
    with the actuators' saturation (joint 3 at 4 N m), a run whose screen fails inside a block
    (k_d = 2, below condition (44)): the same divergence both ways, and the controller in free motion
    (m = 0) while the plant keeps its two rows."""
    ov = {"plain": [], "saturated": [_SAT], "diverging": ["controller.k_d=2.0"], "free": []}[case]
    ov = ["timing.t_end=2.0"] + ov
    calls: list[int] = []
    free = case == "free"
    e1, a, ea = _run("a465-groove", ov, True, monkeypatch, calls, free)
    e2, b, eb = _run("a465-groove", ov, False, monkeypatch, free=free)
    assert e1.controller.m == (0 if free else 2)
    assert sum(calls) >= (284 if case != "diverging" else 10)
    if case == "diverging":
        assert ea is not None and eb is not None
        assert (ea.time, ea.quantity, ea.value, ea.hint) == (eb.time, eb.quantity, eb.value, eb.hint)
    else:
        assert ea is None and eb is None and len(a.t) == 286
    if case == "saturated":
        assert e1.sensors.actuator.saturated.any()
        assert np.array_equal(e1.sensors.actuator.saturated, e2.sensors.actuator.saturated)
        assert list(e1.sensors.actuator.times) == list(e2.sensors.actuator.times)
    assert np.array_equal(a.t, b.t) and set(a.signals) == set(b.signals)
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k], equal_nan=True), k
    assert a.events == b.events and a.meta == b.meta
    c1, c2, p1, p2 = e1.controller, e2.controller, e1.plant, e2.plant
    for name in ("q_hat", "z", "qdot_hat", "qdot_o", "qdot_r", "qddot_r_hat", "tau", "delta_F", "delta_lambda",
                 "lambda_d", "J_phi", "_qhat", "_vo", "_dF"):
        assert np.array_equal(getattr(c1, name), getattr(c2, name)), name
    assert p1.t == p2.t and p1._separating == p2._separating
    t1, t2 = p1.truth(), p2.truth()
    for name in ("q", "qdot", "lam", "phi", "x", "force"):
        assert np.array_equal(getattr(t1, name), getattr(t2, name)), name
    assert np.array_equal(p1.tau, p2.tau) and np.array_equal(p1._grad, p2._grad)


def test_sign_change_events_in_the_m_row_kernel(monkeypatch):
    """A controller asked for λ_d,1 = −5 + 10 sin(2πt) N on one face (the scenario refuses a pulling force:
    the force reference is replaced on the controller): λ_1 turns negative and back (a real contact would
    separate); the events, their messages and every signal are the sample loop's."""
    out = []
    for fast in (True, False):
        monkeypatch.setenv("FORCECTL_FAST_LOOP", "1" if fast else "0")
        e = build(load_scenario("a465-groove", ["timing.t_end=1.5"]))
        e.controller.force_reference = lambda t: np.array([-5.0 + 10.0 * np.sin(2 * np.pi * t), 30.0])
        calls: list[int] = []
        real = K.loop_samples_m
        monkeypatch.setattr(K, "loop_samples_m", lambda *a: calls.append(a[1]) or real(*a))
        out.append((e.simulate(), sum(calls)))
        monkeypatch.setattr(K, "loop_samples_m", real)
    (a, na), (b, nb) = out
    assert na > 200 and nb == 0
    kinds = [ev["kind"] for ev in a.events]
    assert kinds.count("lambda_negative") >= 2 and kinds.count("lambda_positive") >= 1
    assert a.events == b.events
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k], equal_nan=True), k


def test_configurations_without_an_m_row_kernel_fall_back(a465, monkeypatch):
    """Which path each configuration takes: a custom m = 2 surface has no kernel (plant and controller on
    the Pinocchio path, the general branch); the compliant plant with m = 2 and a force sensor at m = 2
    run the sample loop (the compliant plant on its Pinocchio path, the controller compiled); the plain
    groove and the groove with the actuators' saturation run loop_samples_m. Each fallback run is
    finite and ends with status ok."""
    with code_allowed_here():
        custom = CustomSurface("plugin_surfaces:TwoPlanesFull",
                               {"normals": [[-1.0, 0.0, -1.0], [-1.0, 0.0, 1.0]], "offsets": [0.0, 0.0]})
    con = Constraint(a465, custom)
    assert K.surface_params_m(custom) is None
    assert RigidContactPlant(a465, con, Q0)._kargs is None
    c = HybridObserverController(a465, con, lambda t: (Q0, np.zeros(3), np.zeros(3)), lambda t: np.zeros(2),
                                 ObserverGains(), 0.007, q_hat0=Q0)
    assert c.compiled and c._ksp_m is None  # the general branch at every sample

    def path(overrides):
        monkeypatch.setenv("FORCECTL_FAST_LOOP", "1")
        calls: list[int] = []
        real = K.loop_samples_m
        monkeypatch.setattr(K, "loop_samples_m", lambda *a: calls.append(a[1]) or real(*a))
        e = build(load_scenario("a465-groove", ["timing.t_end=0.2"] + overrides))
        log = loop._Log(4, e.plant.n, e.plant.m, e.plant.constraint.surface)
        fast = loop._Fast.make(e.controller, e.plant, e.sensors, e.reference, [], log, True)
        r = e.simulate()
        monkeypatch.setattr(K, "loop_samples_m", real)
        assert r.status == "ok" and np.all(np.isfinite(r["q"]))
        return type(fast).__name__ if fast is not None else None, sum(calls), e

    kind, done, e = path(["plant={type: compliant}"])
    assert (kind, done, e.plant._kargs) == (None, 0, None) and e.controller._ksp_m is not None
    kind, done, e = path(["sensors={seed: 1, force: {noise: 0.1}}"])
    assert (kind, done) == (None, 0) and e.plant._kargs is not None
    assert path([])[:2] == ("_FastM", 27)
    assert path([_SAT])[:2] == ("_FastM", 27)


def test_force_terms_by_hand():
    """(ΔFᵀξΔF, ΔFᵀΔF) of force_terms: the sums by hand."""
    dF, xi = np.array([0.5, -2.0, 3.0]), np.array([1e-3, 2e-3, 4e-3])
    a, b = K.force_terms(dF, xi)
    assert a == pytest.approx(0.25e-3 + 8e-3 + 36e-3, rel=1e-15)
    assert b == pytest.approx(0.25 + 4.0 + 9.0, rel=1e-15)
    assert K.force_terms(np.zeros(0), np.zeros(0)) == (0.0, 0.0)


def test_which_m_row_runs_take_the_loop_kernel_one_condition_at_a_time(monkeypatch):
    """Each condition of _FastM.make alone on the groove: the controller's compiled path off, a controller of
    another class, the plant without kernel arguments or of another size, a sensor suite of another class,
    with an encoder, with a force sensor, an actuator model of another class or size — no kernel; no
    sensors, a suite with nothing, with only the actuators — the kernel. And ready(): the controller's mode
    (the plant's m rows compiled, or free motion; not another m), its first update done, the screen's layout."""
    from forcectl.control.full_state import FullStateController
    from forcectl.plants.sensors import ActuatorModel, EncoderModel, ForceSensorModel, SensorSuite
    from types import SimpleNamespace

    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1")
    e = build(load_scenario("a465-groove", ["timing.t_end=0.05"]))
    c, p = e.controller, e.plant
    n, m = p.n, p.m

    def make(controller=c, plant=p, sensors=None):
        log = loop._Log(4, n, m, p.constraint.surface)
        return loop._FastM.make(controller, plant, sensors, e.reference, log, True)

    assert type(make()).__name__ == "_FastM"
    c.compiled = False
    assert make() is None
    c.compiled = True

    class Sub(HybridObserverController):
        pass

    other = Sub.__new__(Sub)
    other.__dict__.update(c.__dict__)
    assert make(controller=other) is None
    law = FullStateController.__new__(FullStateController)
    law.compiled = True  # a baseline with the attribute set: still not the paper's controller
    assert make(controller=law) is None
    assert make(plant=SimpleNamespace(_kargs=None, n=n)) is None
    assert make(plant=SimpleNamespace(_kargs=p._kargs, n=n + 1)) is None
    assert make(plant=SimpleNamespace(_kargs=p._kargs, n=n, m=m)) is not None
    act = ActuatorModel([15.0, 60.0, 4.0], 0.007)
    assert make(sensors=SensorSuite()) is not None and make(sensors=SensorSuite(actuator=act)) is not None

    class Suite(SensorSuite):
        pass

    assert make(sensors=Suite()) is None
    assert make(sensors=SensorSuite(encoder=EncoderModel(n, 1.571e-5), actuator=act)) is None
    assert make(sensors=SensorSuite(encoder=EncoderModel(n, 1.571e-5))) is None
    assert make(sensors=SensorSuite(force=ForceSensorModel(p.constraint.surface, 0.007, noise=0.1))) is None

    class Act(ActuatorModel):
        pass

    assert make(sensors=SensorSuite(actuator=Act([15.0, 60.0, 4.0], 0.007))) is None
    assert make(sensors=SensorSuite(actuator=ActuatorModel([15.0, 60.0], 0.007))) is None
    f = make(sensors=SensorSuite(actuator=act))
    assert f.act is act and np.array_equal(f.ACT, [15.0, 60.0, 4.0]) and f.ACT.dtype == float
    assert make().ACT.size == 0
    # ready(): before the first update (no v_o, no packed gains) and with the screen not laid out: no block
    scr = loop._Screen(loop.Limits())
    f = make()
    assert not f.ready(scr)
    for t in (0.0, 0.007):  # the first update sets v_o(0), the second is the compiled one
        e.controller.update(t, p.truth().q, p.truth().lam)
        if t == 0.0:
            assert not f.ready(scr)
    assert c._vo is not None and c._kP is not None and c._kWm is not None
    assert not f.ready(scr)  # the screen has no bounds yet
    scr._inv, scr._key = np.ones(4 * n + 2 * m), (4 * n + 2 * m, m)
    assert f.ready(scr)
    scr._key = (4 * n + 2 * m, 1)
    assert not f.ready(scr)
    scr._key = (4 * n + 2 * m + 1, m)
    assert not f.ready(scr)
    scr._key = (4 * n + 2 * m, m)
    inv, scr._inv = scr._inv, None
    assert not f.ready(scr)
    scr._inv = inv
    for name in ("_ksp_m", "_kWm", "_vo", "_kP"):
        keep = getattr(c, name)
        setattr(c, name, None)
        assert not f.ready(scr), name
        setattr(c, name, keep)
    assert f.ready(scr)
    c.m = 1  # a controller with one row on the two-row plant: not this kernel
    assert not f.ready(scr)
    c.m = 0  # free motion: observer_step_m0, whatever the m-row fields hold
    keep = c._ksp_m, c._kWm
    c._ksp_m = c._kWm = None
    assert f.ready(scr)
    c.m = m
    c._ksp_m, c._kWm = keep


@pytest.mark.parametrize("sizes", [(1,), (1, 2, 1, 3)])
def test_m_row_blocks_handing_back_early_give_the_sample_loops_run(sizes, monkeypatch):
    """The kernel made to hand back after 1 sample (every block), or after 1, 2, 1, 3 samples in turn (as when
    its event buffer fills): each block's state handed to the controller and the plant and picked up by the
    next one; every signal, the events and the objects after the run are the sample loop's bit for bit."""
    real = K.loop_samples_m
    done: list[int] = []

    def short(*a):
        a = list(a)
        a[1] = min(a[1], sizes[len(done) % len(sizes)])
        out = real(*a)
        done.append(out[0])
        return out

    ov = ["timing.t_end=0.3", _SAT]
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1")
    e1 = build(load_scenario("a465-groove", ov))
    monkeypatch.setattr(K, "loop_samples_m", short)
    a = e1.simulate()
    monkeypatch.setattr(K, "loop_samples_m", real)
    e2, b, _ = _run("a465-groove", ov, False, monkeypatch)
    assert len(a.t) == 43 and sum(done) == 41 and set(done) == set(sizes)
    assert np.array_equal(a.t, b.t)
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k], equal_nan=True), k
    assert a.events == b.events and a.meta == b.meta
    c1, c2, p1, p2 = e1.controller, e2.controller, e1.plant, e2.plant
    for name in ("q_hat", "z", "qdot_hat", "qdot_o", "qdot_r", "qddot_r_hat", "tau", "delta_F", "delta_lambda",
                 "lambda_d", "J_phi", "_qhat", "_vo", "_dF"):
        assert np.array_equal(getattr(c1, name), getattr(c2, name)), name
    assert p1.t == p2.t and np.array_equal(p1.tau, p2.tau) and np.array_equal(p1._grad, p2._grad)
    assert p1.truth().t == p2.truth().t == p1.t
    for name in ("q", "qdot", "lam", "phi", "x", "force"):
        assert np.array_equal(getattr(p1.truth(), name), getattr(p2.truth(), name)), name
    assert list(e1.sensors.actuator.times) == list(e2.sensors.actuator.times)
    assert np.array_equal(e1.sensors.actuator.saturated, e2.sensors.actuator.saturated)


class _Counted:
    """A joint or force reference that counts its evaluations, offset by a constant (cartesian passed on)."""

    def __init__(self, fn, offset=0.0):
        self.fn, self.offset, self.count = fn, offset, 0

    def __call__(self, t):
        self.count += 1
        out = self.fn(t)
        return (out[0] + self.offset, *out[1:]) if isinstance(out, tuple) else out + self.offset

    def cartesian(self, t):
        return self.fn.cartesian(t) + self.offset


def _groove(ov, fast, monkeypatch):
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1" if fast else "0")
    return build(load_scenario("a465-groove", ["timing.t_end=0.3", *ov]))


def test_m_row_loop_logs_its_own_reference_and_evaluates_a_shared_one_once(monkeypatch):
    """The log's q_d, x_d, λ_d (m = 2) come from the reference bundle, the controller's from its own: a
    bundle without PaperReference's attributes and a PaperReference of other functions, offset from the
    controller's (q_d + 1e-3 rad, x_d + 1e-3 m, λ_d + 1.5 N), are logged as they are, both in the m-row
    kernel and in the sample loop, and the controller's run is unchanged. When the bundle holds the
    controller's own references, the kernel's blocks evaluate each once per sample (the first two
    samples run in the sample loop, which evaluates them for the controller and for the log)."""
    from forcectl.sim.experiment import PaperReference

    class Bundle:  # the ReferenceBundle protocol only
        def __init__(self, jr, fr):
            self.j, self.f = _Counted(jr, 1e-3), _Counted(fr, 1.5)

        def joint(self, t):
            return self.j(t)

        def cartesian(self, t):
            return self.j.cartesian(t)

        def force(self, t):
            return self.f(t)

    runs = {}
    for kind in ("bundle", "paper", "own"):
        for fast in (True, False):
            e = _groove([], fast, monkeypatch)
            jr, fr = e.controller.joint_reference, e.controller.force_reference
            if kind != "own":
                e.reference = Bundle(jr, fr) if kind == "bundle" else PaperReference(_Counted(jr, 1e-3),
                                                                                     _Counted(fr, 1.5))
            res = e.simulate()
            assert e.controller.m == 2 and len(res.t) == 43
            if kind != "own":
                qd = np.array([jr(t)[0] for t in res.t]) + 1e-3
                xd = np.array([jr.cartesian(t) for t in res.t]) + 1e-3
                ld = np.array([fr(t) for t in res.t]) + 1.5
                assert ld.shape == (43, 2)
                assert np.array_equal(res["qd"], qd) and np.array_equal(res["xd"], xd)
                assert np.array_equal(res["lambda_d"], ld)
            runs[kind, fast] = res
    for kind in ("bundle", "paper", "own"):
        a, b = runs[kind, True], runs[kind, False]
        for k in a.signals:
            assert np.array_equal(a.signals[k], b.signals[k], equal_nan=True), (kind, k)
        for k in ("q", "tau", "lambda", "qhat", "V"):  # the controller does not see the log's reference
            assert np.array_equal(a[k], runs["own", True][k], equal_nan=True), (kind, k)
    # shared: once per sample in the kernel's blocks, twice (controller, log) per sample in the sample loop
    for fast in (True, False):
        calls: list[int] = []
        e = _groove([], fast, monkeypatch)
        real = K.loop_samples_m
        monkeypatch.setattr(K, "loop_samples_m", lambda *a: calls.append(a[1]) or real(*a))
        jr, fr = _Counted(e.controller.joint_reference), _Counted(e.controller.force_reference)
        e.controller.joint_reference, e.controller.force_reference = jr, fr
        e.reference = PaperReference(jr, fr)
        res = e.simulate()
        monkeypatch.setattr(K, "loop_samples_m", real)
        N = len(res.t)
        assert N == 43 and sum(calls) == (N - 2 if fast else 0)
        assert (jr.count, fr.count) == ((N + 2, N + 2) if fast else (2 * N, 2 * N)), (fast, jr.count, fr.count)


def test_m_row_loop_streamed_in_small_chunks_writes_the_sample_loops_rows(monkeypatch, tmp_path):
    """A streamed m = 2 run in chunks of 50 rows (not a multiple of the 64-sample block, so blocks are cut
    at every chunk's end) and of 1 row: the CSV and the run have every row of the sample loop's, bit for bit."""
    from forcectl.results.result import Result
    from forcectl.results.stream import TimeSeriesWriter

    for chunk in (50, 1):
        monkeypatch.setattr(loop, "CHUNK_ROWS", chunk)
        out = {}
        for fast in (True, False):
            calls: list[int] = []
            e = _groove(["timing.t_end=1.0"], fast, monkeypatch)
            real = K.loop_samples_m
            monkeypatch.setattr(K, "loop_samples_m", lambda *a: calls.append(a[1]) or real(*a))
            sink = TimeSeriesWriter(tmp_path / f"ts{chunk}{fast}.csv", 143)
            res = e.simulate(sink=sink)
            monkeypatch.setattr(K, "loop_samples_m", real)
            out[fast] = (res, Result.from_csv(tmp_path / f"ts{chunk}{fast}.csv"), calls)
        (fa, fa_csv, calls), (sl, sl_csv, _) = out[True], out[False]
        assert len(fa.t) == len(sl.t) == len(fa_csv.t) == len(sl_csv.t) == 143
        assert max(calls) <= chunk and sum(calls) > 0
        assert np.array_equal(fa_csv.t, sl_csv.t) and np.array_equal(fa.t, sl.t)
        for k in sl_csv.signals:
            assert np.array_equal(fa_csv[k], sl_csv[k], equal_nan=True), (chunk, k)
        for k in sl.signals:
            assert np.array_equal(fa[k], sl[k], equal_nan=True), (chunk, k)


@pytest.mark.parametrize("t_fail, block", [(0.2, 27), (0.014, None)])
def test_m_row_loop_reference_that_cannot_be_solved_ends_the_block_before_it(t_fail, block, monkeypatch):
    """A joint reference that raises KinematicsError from t_fail on (as one solved as the loop goes, past
    the workspace): the kernel's block ends at the last sample before it (samples 2 … 28 for t_fail = 0.2,
    sample 29 at 0.203 s) and the sample loop stops the run there with its divergence; when the block's first
    sample cannot be solved (sample 2, t_fail = 0.014) the kernel is not called. The run, the error and the
    controller are the sample loop's."""
    from forcectl.errors import KinematicsError
    from forcectl.sim.experiment import PaperReference

    class Failing:
        def __init__(self, jr):
            self.jr = jr

        def __call__(self, t):
            if t >= t_fail - 1e-12:
                raise KinematicsError(f"no solution at t = {t:.4f} s")
            return self.jr(t)

        def cartesian(self, t):
            return self.jr.cartesian(t)

    out = {}
    for fast in (True, False):
        calls: list[int] = []
        e = _groove([], fast, monkeypatch)
        real = K.loop_samples_m
        monkeypatch.setattr(K, "loop_samples_m", lambda *a: calls.append(a[1]) or real(*a))
        w = Failing(e.controller.joint_reference)
        e.controller.joint_reference = w
        e.reference = PaperReference(w, e.controller.force_reference)
        with pytest.raises(DivergenceError) as info:
            e.simulate()
        monkeypatch.setattr(K, "loop_samples_m", real)
        out[fast] = (e, info.value, calls)
    (e1, x1, calls), (e2, x2, _) = out[True], out[False]
    k_fail = round(t_fail / 0.007)
    assert x1.time == pytest.approx(k_fail * 0.007, abs=1e-12) and x1.quantity == "reference q_d (inverse kinematics)"
    assert (x1.time, x1.quantity, x1.hint) == (x2.time, x2.quantity, x2.hint)
    assert calls == ([block] if block is not None else [])
    a, b = x1.result, x2.result
    assert len(a.t) == len(b.t) == k_fail and np.array_equal(a.t, b.t)
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k], equal_nan=True), k
    for name in ("q_hat", "tau", "delta_F", "J_phi", "_qhat", "_vo", "_dF"):
        assert np.array_equal(getattr(e1.controller, name), getattr(e2.controller, name)), name


@pytest.mark.parametrize("m", [2, 3])
def test_lyapunov_with_m_rows_is_37_and_32_by_hand(a465, rng, m):
    """V of (37) and ‖x‖ of (32) after one update with m rows, compiled and on the general branch, against
    the formulas written here: s = q̇ − q̇_r, r = q̇ − q̇_o, V = ½sᵀH(q)s + ½rᵀH(q)r + ½ΔFᵀ diag(ξ) ΔF and
    ‖x‖ = √(sᵀs + rᵀr + ΔFᵀΔF), with H(q) the robot's inertia matrix (armature included)."""
    (fast, slow), con, g, jref, fref = _controllers(a465, m, rng)
    q = Q0 + 2e-3 * np.array([0.3, -0.4, 0.5])
    qdot = np.array([0.04, -0.07, 0.11])
    lam = np.linspace(31.0, 38.0, m)
    for c in (fast, slow):
        c.update(0.3, q, lam)
        assert c.m == m and c.delta_F.shape == (m,) and np.abs(c.delta_F).min() >= 0.04
        s, r, dF = qdot - c.qdot_r, qdot - c.qdot_o, np.asarray(c.delta_F)
        H = a465.inertia(q)
        V = 0.5 * s @ H @ s + 0.5 * r @ H @ r + 0.5 * dF @ (np.asarray(g.xi) * dF)
        nx = np.sqrt(s @ s + r @ r + dF @ dF)
        got_V, got_nx = c.lyapunov(q, qdot)
        assert isinstance(got_V, float) and isinstance(got_nx, float)
        assert got_V == pytest.approx(V, rel=1e-12) and got_nx == pytest.approx(nx, rel=1e-12), c.compiled
    # the general branch (FORCECTL_COMPILED=0 runs) takes Pinocchio's kinetic energies, bit for bit
    s, r, dF = qdot - slow.qdot_r, qdot - slow.qdot_o, slow.delta_F
    model, data = a465.model, a465.model.createData()
    V = (pin.computeKineticEnergy(model, data, q, s) + pin.computeKineticEnergy(model, data, q, r)
         + 0.5 * dF.dot(np.asarray(g.xi) * dF))
    assert slow.lyapunov(q, qdot) == (float(V), float(np.sqrt(s.dot(s) + r.dot(r) + dF.dot(dF))))


def test_controller_switched_from_two_rows_to_three_resizes_its_compiled_workspace(a465, rng):
    """A compiled controller updated on an edge (m = 2), then switched to a corner (m = 3) with its ξ and
    λ_d: its next update equals the general branch's after the same switch (τ, Δλ, J_φ, the next q̂, v_o,
    ΔF to 1e-12 of their scale), and J_φ is the corner's 3 × 3 Jacobian."""
    (fast, slow), con, g, jref, fref = _controllers(a465, 2, rng)
    q = Q0 + 2e-3 * np.array([0.3, -0.4, 0.5])
    corner = Constraint(a465, _planes(a465, 3))
    g3 = ObserverGains(Lambda=[20.0, 15.0, 25.0], K_R=[20.0, 30.0, 10.0], k_d=60.0, k_f=10.0,
                       xi=[1e-3, 2e-3, 3e-3], beta=10.0)
    f3 = lambda t: np.array([30.0, 35.0, 40.0])  # noqa: E731
    for c in (fast, slow):
        c.update(0.3, q, np.array([31.0, 38.0]))
        c.switch(corner, force_reference=f3, gains=g3)
        c.update(0.307, q + 1e-4, np.array([31.0, 36.0, 41.0]))
        assert c.m == 3
    assert np.allclose(fast.J_phi, corner.jacobian(q + 1e-4), rtol=0, atol=1e-12)
    for name in ("tau", "qdot_r", "qddot_r_hat", "J_phi", "delta_lambda", "_qhat", "_vo", "_dF", "delta_F"):
        a, b = np.asarray(getattr(fast, name)), np.asarray(getattr(slow, name))
        assert a.shape == b.shape, name
        assert np.allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max())), name
