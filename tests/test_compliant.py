"""The compliant, unilateral contact plant (plants/compliant.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.errors import ModelError, ScenarioError
from forcectl.sim.experiment import run
from forcectl.plants.compliant import CompliantContactPlant, critical_damping
from forcectl.plants.rigid import RigidContactPlant
from forcectl.model.robot import load_robot
from forcectl.scenario import load_scenario
from forcectl.task.surfaces import Constraint, Plane
import pinocchio as pin
from forcectl.task.surfaces import PlaneSet, Sphere

WALL = Plane(normal=[-1.0, 0.0, 0.0], point=[0.626, 0.0, 0.0])
T = 0.007


def _robot():
    r = load_robot("a465_3dof")
    c = Constraint(r, WALL)
    q0 = r.inverse_kinematics(np.array([0.626, 0.0, 0.585]), branch="elbow_up")
    return r, c, q0


def test_contact_law_pushes_never_pulls_and_friction_opposes_sliding():
    r, c, q0 = _robot()
    p = CompliantContactPlant(r, c, q0, stiffness=1e6, damping=2e3, friction=0.2, friction_velocity=1e-3)
    n = np.array([-1.0, 0.0, 0.0])  # ∇ψ: out of the wall, toward the robot
    # 1 mm inside, at rest: λ = kδ, pushing the robot out along ∇ψ
    lam, phi, F = p.contact_force(np.array([0.627, 0.0, 0.5]), np.zeros(3))
    assert phi[0] == pytest.approx(-1e-3)
    assert lam[0] == pytest.approx(1e3)
    assert F == pytest.approx(1e3 * n)
    # separated: nothing
    lam, phi, F = p.contact_force(np.array([0.620, 0.0, 0.5]), np.array([1.0, 0.0, 0.0]))
    assert lam[0] == 0.0 and np.all(F == 0.0)
    # inside but rebounding fast (kδ + cδ̇ < 0): no pulling, λ = 0
    lam, _, F = p.contact_force(np.array([0.6261, 0.0, 0.5]), np.array([-0.1, 0.0, 0.0]))
    assert lam[0] == 0.0 and np.all(F == 0.0)
    # sliding at 10 mm/s along +y while pressed: friction −μλ·v/√(v²+v_ε²) on the robot, opposing y
    lam, _, F = p.contact_force(np.array([0.627, 0.0, 0.5]), np.array([0.0, 0.01, 0.0]))
    assert F[0] == pytest.approx(-lam[0])
    assert F[1] == pytest.approx(-0.2 * lam[0] * 0.01 / math.sqrt(0.01 ** 2 + 1e-6))
    assert F[2] == 0.0


def test_stiff_wall_approaches_the_rigid_plant():
    """Open loop, the same held torques g(q0) − J_φᵀ(40 + 20 sin 4πt): λ of the compliant plant → λ of the rigid
    one as k grows (0.2 s ≤ t ≤ 1 s, damping ratio 0.2 of the contact mode)."""
    r0, c0, q0 = _robot()
    J = c0.jacobian(q0)
    G = r0.gravity(q0)

    def tau(t: float) -> np.ndarray:
        return G - J.T @ np.array([40.0 + 20.0 * math.sin(4 * math.pi * t)])

    def lam_series(make) -> np.ndarray:
        p = make()
        out = []
        for i in range(143):
            p.step(tau(i * T), T)
            out.append(p.truth().lam[0])
        return np.array(out[29:])

    def rigid():
        r, c, q = _robot()
        return RigidContactPlant(r, c, q, h=1e-3, tau0=tau(0.0))

    def compliant(k: float, h: float):
        def make():
            r, c, q = _robot()
            return CompliantContactPlant(r, c, q, h=h, stiffness=k, damping=critical_damping(r, c, q, k, 0.2),
                                         friction=0.1, tau0=tau(0.0))
        return make

    lr = lam_series(rigid)
    err = {k: np.abs(lam_series(compliant(k, h)) - lr).max() for k, h in [(1e6, 5e-4), (1e7, 5e-4), (1e9, 1e-4)]}
    assert err[1e6] < 1.0  # N, of a 20–60 N push
    assert err[1e7] < 0.1
    assert err[1e9] < 1e-3
    assert err[1e9] < err[1e7] < err[1e6]


def _pull_away(t_end: float = 17.9):
    """Static point on the wall with λ_d = 5 + 20 sin(π(t − 15)) N: negative half the time (the controller
    pulls), so the tool leaves the wall and comes back."""
    return load_scenario("a465-paper", [
        f"timing.t_end={t_end}", "reference.path={type: point, point: [0.626, 0.0, 0.585]}",
        "reference.force={type: sine, mean: 5.0, amplitude: 20.0, period: 2.0}",
        "plant={type: compliant, stiffness: 1.0e7, damping: 5000.0, friction: 0.1}"])


def test_contact_loss_and_recontact_run_to_the_end_without_nan():
    res = run(scenario=_pull_away())
    assert res.status == "ok"
    assert res.t[-1] == pytest.approx(17.9, abs=T)
    for name, a in res.signals.items():
        if name not in ("V", "norm_x"):
            assert np.all(np.isfinite(a)), name
    kinds = [e["kind"] for e in res.events]
    assert "contact_lost" in kinds and "contact_made" in kinds
    lost = [e["t"] for e in res.events if e["kind"] == "contact_lost" and e["t"] > 16.0]
    made = [e["t"] for e in res.events if e["kind"] == "contact_made" and e["t"] > 16.5]
    assert lost and made and made[0] > lost[0]  # it left (λ_d < 0 from t = 16.08 s) and came back
    assert res["phi"].max() > 5e-3  # it really went away (m)
    assert res["lambda"].min() >= 0.0  # never pulls
    sep = (res.t > lost[0] + 0.02) & (res.t < made[0] - 0.02)
    assert np.all(res["lambda"][sep] == 0.0)
    assert np.all(res["F"][sep] == 0.0)


def test_bad_compliant_input_names_the_key():
    for override, key in [("plant={type: compliant, stiffness: -1.0e6}", "plant.stiffness"),
                          ("plant={type: compliant, damping: -1}", "plant.damping"),
                          ("plant={type: compliant, friction: -0.1}", "plant.friction"),
                          ("plant={type: compliant, h: 0.002}", "timing.T"),
                          ("plant={type: compliant, stiffnes: 1.0e6}", "plant.stiffnes")]:
        with pytest.raises(ScenarioError) as exc:
            load_scenario("a465-paper", [override])
        assert key in [p for p, _ in exc.value.problems], (override, exc.value.problems)
    r, c, q0 = _robot()
    with pytest.raises(ModelError, match="stiffness"):
        CompliantContactPlant(r, c, q0, stiffness=-1.0)
    with pytest.raises(ModelError, match="whole multiple"):
        CompliantContactPlant(r, c, q0, h=5e-4).step(np.zeros(3), 0.0012)


def test_truth_reports_penetration_as_drift_not_distance():
    r, c, q0 = _robot()
    qa = r.inverse_kinematics(np.array([0.5, 0.0, 0.585]), branch="elbow_up")
    p = CompliantContactPlant(r, c, qa)
    s = p.truth()
    assert s.phi[0] == pytest.approx(0.126, abs=1e-9)  # signed distance
    assert s.extra["drift"] == 0.0 and s.lam[0] == 0.0


def test_plane_fast_path_is_the_general_law():
    """The scalar path for a plane and the general m-constraint path give the same run (pull-away scenario:
    contact, friction, loss, impacts): q within 1e-8 rad, λ within 1e-3 N, identical events."""
    from forcectl.sim.experiment import build

    runs = []
    for general in (False, True):
        exp = build(_pull_away(t_end=17.7))
        if general:
            p = exp.plant
            p._accel = CompliantContactPlant._accel.__get__(p)
            p._plane = False
        runs.append(exp.simulate())
    a, b = runs
    assert np.abs(a["q"] - b["q"]).max() < 1e-8
    assert np.abs(a["lambda"] - b["lambda"]).max() < 1e-3
    assert [(round(e["t"], 6), e["kind"]) for e in a.events] == [(round(e["t"], 6), e["kind"]) for e in b.events]


# ----------------------- the wall law, the dynamics and one RK4 step against equations written here
Q0 = np.array([0.1, 0.6, 0.9])


def _surfaces(robot):
    x0 = robot.contact_point(Q0)
    return {
        "plane": Plane([-0.9, 0.3, -0.2], x0),
        "sphere": Sphere(x0 + [0.15, -0.05, 0.02], 0.16),
        "planes": PlaneSet([[-1.0, 0.1, 0.0], [0.1, 0.2, -1.0]], [x0, x0]),
    }


def _rk4_reference(f, q, v, tau, h, n):
    for _ in range(n):
        k1q, k1v = v, f(q, v, tau)
        k2q, k2v = v + h / 2 * k1v, f(q + h / 2 * k1q, v + h / 2 * k1v, tau)
        k3q, k3v = v + h / 2 * k2v, f(q + h / 2 * k2q, v + h / 2 * k2v, tau)
        k4q, k4v = v + h * k3v, f(q + h * k3q, v + h * k3v, tau)
        q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return q, v


def _contact_force_reference(surf, k, c, mu, veps, x, xdot):
    """λ, F_s of the Kelvin–Voigt wall with regularised Coulomb friction, from the module's equations;
    the tangential velocity by an orthogonal projection built with lstsq."""
    phi = np.asarray(surf.value(x), float)
    G = np.atleast_2d(surf.gradient(x))
    lam = np.where(phi < 0, np.maximum(0.0, -k * phi - c * (G @ xdot)), 0.0)
    F = G.T @ lam
    if mu > 0 and (phi < 0).any():
        vn = G.T @ np.linalg.lstsq(G.T, xdot, rcond=None)[0]
        vt = xdot - vn
        F = F - mu * lam.sum() * vt / math.sqrt(vt @ vt + veps ** 2)
    return lam, phi, F


@pytest.mark.parametrize("kind", ["plane", "sphere", "planes"])
def test_compliant_contact_force_is_the_wall_law(a465, kind):
    robot = a465.copy()
    surf = _surfaces(robot)[kind]
    cons = Constraint(robot, surf)
    plant = CompliantContactPlant(robot, cons, Q0, stiffness=2e5, damping=300.0, friction=0.4,
                                  friction_velocity=2e-3)
    x0 = robot.contact_point(Q0)
    G0 = np.atleast_2d(surf.gradient(x0))
    inward = -G0.sum(axis=0)
    for depth, xdot in ((1e-4, np.array([0.02, -0.01, 0.03])), (2e-4, np.array([0.0, 0.05, 0.0])),
                        (-1e-4, np.array([0.1, 0.0, 0.0])), (1e-4, 0.5 * G0.sum(axis=0))):  # out; rebounding fast
        x = x0 + depth * inward / np.linalg.norm(inward)
        lam, phi, F = plant.contact_force(x, xdot)
        lam_r, phi_r, F_r = _contact_force_reference(surf, 2e5, 300.0, 0.4, 2e-3, x, xdot)
        assert np.allclose(phi, phi_r, rtol=0, atol=1e-16) and np.all(lam >= 0)
        assert np.allclose(lam, lam_r, rtol=1e-12, atol=1e-12) and np.allclose(F, F_r, rtol=1e-12, atol=1e-12)
    x = x0 + 1e-4 * inward / np.linalg.norm(inward)
    assert plant.contact_force(x, np.zeros(3))[0].sum() > 0  # penetrating at rest: pushes
    nofric = CompliantContactPlant(robot, cons, Q0, stiffness=2e5, damping=300.0, friction=0.0)
    lam, _, F = nofric.contact_force(x, np.array([0.02, -0.01, 0.03]))
    assert np.allclose(F, np.atleast_2d(surf.gradient(x)).T @ lam, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("kind", ["plane", "sphere", "planes"])
@pytest.mark.parametrize("coulomb", [False, True])
def test_compliant_accel_satisfies_the_dynamics(a465, rng, kind, coulomb):
    """RNEA(q, q̇, q̈) + Dq̇ + τ_c − τ = J_xᵀF_s with F_s of the wall law at x(q), J_x q̇ (1e-9 of the scale);
    on a plane this checks the scalar fast path."""
    robot = a465.copy()
    robot.coulomb_friction = np.array([0.7, 1.3, 0.4])
    surf = _surfaces(robot)[kind]
    cons = Constraint(robot, surf)
    plant = CompliantContactPlant(robot, cons, Q0, stiffness=2e5, damping=300.0, friction=0.4, friction_velocity=2e-3,
                                  coulomb=coulomb, coulomb_velocity=0.05)
    assert plant._plane == (kind == "plane")
    data = robot.model.createData()
    n_contact = 0
    for _ in range(10):
        q = Q0 + 0.003 * rng.standard_normal(3)
        v, tau = 0.2 * rng.standard_normal(3), 10.0 * rng.standard_normal(3)
        qdd = plant._accel(q, v, tau)
        x, Jx = robot.contact_point(q), robot.contact_jacobian(q)
        lam, _, F = _contact_force_reference(surf, 2e5, 300.0, 0.4, 2e-3, x, Jx @ v)
        n_contact += bool(lam.sum() > 0)
        tc = robot.coulomb_friction * np.tanh(v / 0.05) if coulomb else 0.0
        res = pin.rnea(robot.model, data, q, v, qdd) + robot.damping * v + tc - tau - Jx.T @ F
        assert np.abs(res).max() < 1e-9 * (1.0 + np.abs(tau).max() + np.abs(F).max())
    assert n_contact > 0 and (kind == "planes" or n_contact < 10)  # in (and, on one surface, out of) contact


def test_compliant_step_is_classical_rk4_and_truth(a465):
    robot = a465.copy()
    surf = _surfaces(robot)["sphere"]
    cons = Constraint(robot, surf)
    v0 = np.array([0.05, -0.02, 0.03])
    tau = np.array([3.0, -20.0, 8.0])
    kw = dict(h=1e-4, stiffness=2e5, damping=300.0, friction=0.3)
    plant = CompliantContactPlant(robot, cons, Q0, v0, t0=2.0, **kw)
    r2 = robot.copy()
    ref = CompliantContactPlant(r2, Constraint(r2, surf), Q0, v0, **kw)
    q, v = _rk4_reference(ref._accel, Q0.copy(), v0.copy(), tau, 1e-4, 4)
    plant.step(tau, 4e-4)
    assert np.allclose(plant.q, q, rtol=0, atol=1e-14) and np.allclose(plant.qdot, v, rtol=0, atol=1e-12)
    assert plant.t == pytest.approx(2.0004, abs=1e-15) and np.array_equal(plant.tau, tau)
    x, Jx = robot.contact_point(plant.q), robot.contact_jacobian(plant.q)
    lam, phi, F = _contact_force_reference(surf, 2e5, 300.0, 0.3, 1e-3, x, Jx @ plant.qdot)
    tr = plant.truth()
    assert np.allclose(tr.lam, lam, rtol=1e-12, atol=1e-12) and np.allclose(tr.phi, phi, rtol=0, atol=1e-16)
    assert np.allclose(tr.force, -F, rtol=1e-12, atol=1e-12) and np.allclose(tr.x, x, rtol=0, atol=1e-15)
    pen = max(0.0, -float(phi.min()))
    assert tr.extra == {"drift": pytest.approx(pen, abs=1e-16), "penetration": pytest.approx(pen, abs=1e-16)}
    assert tr.t == plant.t and np.array_equal(tr.q, plant.q) and np.array_equal(tr.qdot, plant.qdot)
    assert np.array_equal(plant.in_contact, phi < 0)
    ic = plant.in_contact
    ic[:] = ~ic
    assert not np.array_equal(plant.in_contact, ic)  # a copy
    meas = plant.measure()
    assert np.array_equal(meas.q, plant.q) and np.array_equal(meas.force, plant.lam)
    meas.q[0] += 1
    meas.force[...] += 1
    assert meas.q[0] != plant.q[0] and meas.force[0] != plant.lam[0]


def test_compliant_contact_events_are_interpolated_and_worded():
    p = CompliantContactPlant.__new__(CompliantContactPlant)
    p.h, p.m, p.events, p._contact = 1e-3, 1, [], np.array([False])
    p._log_contact(np.array([1e-6]), np.array([-3e-6]), 0.01)  # crosses at a quarter of the step, 4 mm/s
    p._log_contact(np.array([-3e-6]), np.array([-1e-6]), 0.011)  # still in contact: nothing
    p._log_contact(np.array([-1e-6]), np.array([1e-6]), 0.012)  # out at half the step, 2 mm/s
    assert [(e.kind, e.detail) for e in p.events] == [("contact_made", "contact made at 4 mm/s into the surface"),
                                                     ("contact_lost", "contact lost: separating at 2 mm/s")]
    assert p.events[0].t == pytest.approx(0.00925, abs=1e-15) and p.events[1].t == pytest.approx(0.0115, abs=1e-15)
    assert not p._contact[0]
    q = CompliantContactPlant.__new__(CompliantContactPlant)
    q.h, q.m, q.events, q._contact = 1e-3, 2, [], np.array([False, True])
    q._log_contact(np.array([2e-6, -1e-6]), np.array([-2e-6, -1e-6]), 0.5)  # constraint 0 made; equal φ: none
    q._log_contact(np.array([-2e-6, -1e-6]), np.array([-2e-6, 1e-6]), 0.6)  # constraint 1 lost
    assert [(e.kind, e.detail) for e in q.events] == [
        ("contact_made", "contact made (constraint 0) at 4 mm/s into the surface"),
        ("contact_lost", "contact lost (constraint 1): separating at 2 mm/s")]
    assert q.events[0].t == pytest.approx(0.4995, abs=1e-15) and q.events[1].t == pytest.approx(0.5995, abs=1e-15)
    r = CompliantContactPlant.__new__(CompliantContactPlant)
    r.h, r.m, r.events, r._contact = 1e-3, 1, [], np.array([True])
    r._log_contact(np.array([-5e-7]), np.array([-5e-7 + 0.0]), 1.0)  # no change of sign: nothing
    r._contact = np.array([False])
    r._log_contact(np.array([-1e-6]), np.array([-1e-6]), 1.0)  # a = b (entered exactly at the step's end): t_b
    assert r.events[0].t == pytest.approx(1.0, abs=1e-15) and r.events[0].kind == "contact_made"
    r._contact = np.array([False])
    r._log_contact(np.array([-1e-6]), np.array([-2e-6]), 2.0)  # frac = −1 is clamped to the step's start
    assert r.events[1].t == pytest.approx(2.0 - 1e-3, abs=1e-15)
    r._contact = np.array([False])
    r._log_contact(np.array([-2e-6]), np.array([-1e-6]), 3.0)  # frac = 2 is clamped to the step's end
    assert r.events[2].t == pytest.approx(3.0, abs=1e-15)


def test_compliant_arguments_defaults_and_critical_damping(a465):
    cons = Constraint(a465, _surfaces(a465)["plane"])
    p = CompliantContactPlant(a465, cons, Q0)
    assert (p.h, p.k, p.c, p.mu, p.v_eps2, p._vc, p.t) == (5e-4, 1e7, 5e3, 0.1, 1e-6, 1e-3, 0.0)
    assert p._Fc is None and np.array_equal(p.qdot, np.zeros(3)) and np.array_equal(p.tau, np.zeros(3))
    assert np.array_equal(CompliantContactPlant(a465, cons, Q0, coulomb=True)._Fc, a465.coulomb_friction)
    for name, bad, req in (("h", 0.0, "> 0"), ("stiffness", -1.0, "> 0"), ("damping", -1e-9, "≥ 0"),
                           ("friction", -0.1, "≥ 0"), ("friction_velocity", 0.0, "> 0"), ("stiffness", np.inf, "> 0"),
                           ("damping", np.nan, "≥ 0")):
        with pytest.raises(ModelError, match=rf"^compliant plant: {name} = {bad} is out of range \({req} required\)$"):
            CompliantContactPlant(a465, cons, Q0, **{name: bad})
    CompliantContactPlant(a465, cons, Q0, damping=0.0, friction=0.0)  # the bounds of the ≥ 0 ones: accepted
    with pytest.raises(ModelError, match=r"^the plant's constraint must be built on the plant's own robot model$"):
        CompliantContactPlant(a465.copy(), cons, Q0)
    H = pin.crba(a465.model, a465.model.createData(), Q0)
    H = np.triu(H) + np.triu(H, 1).T
    j = cons.jacobian(Q0)[0]
    m_n = 1.0 / (j @ np.linalg.solve(H, j))
    assert critical_damping(a465, cons, Q0, 1e6) == pytest.approx(2 * math.sqrt(1e6 * m_n), rel=1e-12)
    assert critical_damping(a465, cons, Q0, 1e6, ratio=0.3) == pytest.approx(0.6 * math.sqrt(1e6 * m_n), rel=1e-12)


class _FlatNeedsPoint(Plane):
    """A plane whose gradient and value need a point of R³ (as a user's flat surface may)."""

    def gradient(self, x):
        return super().gradient(x) + 0.0 * np.asarray(x, dtype=float).reshape(1, 3)

    def value(self, x):
        return super().value(np.asarray(x, dtype=float).reshape(3))


class _ScaledPlane(Plane):
    """ψ(x) = 2nᵀ(x − p): flat, with a gradient of length 2 (not a signed distance), reading its point."""

    def value(self, x):
        return 2.0 * super().value(np.asarray(x, dtype=float).reshape(3))

    def gradient(self, x):
        return 2.0 * super().gradient(x) + 0.0 * np.asarray(x, dtype=float).reshape(1, 3)


@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_compliant_plane_path_with_a_gradient_that_is_not_unit_length(a465, mu):
    """The plane fast path (and the general law at the end of a step) for ∇ψ = 2n: q̈ from Pinocchio's ABA
    with the reference wall force, λ and F_s from the module's equations written in the test."""
    k, c, veps = 2e5, 300.0, 1e-3
    x0 = a465.contact_point(Q0)
    n = np.array([-0.9, 0.3, -0.2]) / np.linalg.norm([-0.9, 0.3, -0.2])
    surf = _ScaledPlane(n, x0 + 1e-4 * n)  # Q0 is 0.1 mm inside
    plant = CompliantContactPlant(a465, Constraint(a465, surf), Q0, h=1e-4, stiffness=k, damping=c, friction=mu)
    assert plant._plane and plant.robot is a465 and plant.constraint.surface is surf
    data = a465.model.createData()
    for v in (np.array([0.05, -0.02, 0.03]), np.array([-0.3, 0.1, 0.2])):
        tau = np.array([3.0, -20.0, 8.0])
        x, Jx = a465.contact_point(Q0), a465.contact_jacobian(Q0)
        lam, phi, F = _contact_force_reference(surf, k, c, mu, veps, x, Jx @ v)
        assert phi[0] < 0 and lam[0] > 0
        want = pin.aba(a465.model, data, Q0, v, tau - a465.damping * v + Jx.T @ F)
        assert np.allclose(plant._accel(Q0, v, tau), want, rtol=1e-12, atol=1e-9)
        got = plant.contact_force(x, Jx @ v)
        assert np.allclose(got[0], lam, rtol=1e-12) and np.allclose(got[2], F, rtol=1e-12, atol=1e-12)


def test_compliant_state_types_flags_and_zero_penetration(a465):
    x0 = a465.contact_point(Q0)
    n = np.array([-1.0, 0.0, 0.0])
    wall = Plane(n, x0 + [0.05, 0.0, 0.0])  # Q0 is 5 cm away, on the free side
    p = CompliantContactPlant(a465, Constraint(a465, wall), [0, 1, 1], [0, 0, 1], tau0=[1, 2, 3], stiffness=0.5)
    assert p.q.dtype == p.qdot.dtype == p.tau.dtype == float and p.tau.tolist() == [1.0, 2.0, 3.0]
    assert p.measure().q.dtype == float and p.k == 0.5
    p.step([1, 2, 3], 1e-3)
    assert p.tau.dtype == float and p.tau.tolist() == [1.0, 2.0, 3.0]
    free = CompliantContactPlant(a465, Constraint(a465, wall), Q0)
    assert not free.in_contact[0]
    free.step(np.zeros(3), 1e-3)
    assert free.events == []  # in free space 5 cm off the wall: no contact change to log
    # exactly on the surface (φ = 0): not penetrating, no force whatever the speed into it
    on = np.array(wall.point, dtype=float)
    assert wall.value(on)[0] == 0.0
    lam, phi, F = free.contact_force(on, np.array([0.5, 0.0, 0.0]))
    assert lam.tolist() == [0.0] and F.tolist() == [0.0, 0.0, 0.0]
    odd = CompliantContactPlant(a465, Constraint(a465, _FlatNeedsPoint(n, x0 + [0.05, 0.0, 0.0])), Q0)
    assert odd._plane and np.allclose(odd._n, n, rtol=0, atol=1e-16) and odd._psi0 == pytest.approx(wall.value(np.zeros(3))[0])


def test_compliant_contact_events_do_not_depend_on_the_hold_interval(a465):
    """The same approach to a wall integrated with holds of 1, N and M steps h: the contact event is
    found at the same time, whichever substep of a hold it falls in (the last one included)."""
    x0 = a465.contact_point(Q0)
    wall = Plane([-1.0, 0.0, 0.0], x0 + [0.002, 0.0, 0.0])  # 2 mm ahead along +x
    J = a465.contact_jacobian(Q0)
    v0 = np.linalg.lstsq(J, [0.2, 0.0, 0.0], rcond=None)[0]  # 0.2 m/s towards the wall
    h = 1e-4

    def events(k, steps):
        p = CompliantContactPlant(a465, Constraint(a465, wall), Q0, v0, h=h, stiffness=1e5, damping=50.0)
        tau = a465.gravity(Q0)
        for _ in range(steps):
            p.step(tau, k * h)
        return [(e.kind, e.t) for e in p.events]

    ref = events(1, 160)
    assert ref and ref[0][0] == "contact_made"
    K = int(round((ref[0][1] - 0.0) / h - 0.5))  # the h-step in which φ changes sign
    last = next(N for N in range(2, 15) if K % N == N - 1)  # the crossing in the last substep of a hold
    mid = next(N for N in range(2, 15) if K % N not in (0, N - 1))  # in the middle of a hold
    for N in (last, mid):
        got = events(N, 160 // N + 1)
        assert got[0][0] == "contact_made" and got[0][1] == pytest.approx(ref[0][1], abs=1e-12), N


def test_compliant_event_speed_in_mm_per_s_to_three_digits():
    p = CompliantContactPlant.__new__(CompliantContactPlant)
    p.h, p.m, p.events, p._contact = 1e-3, 1, [], np.array([False])
    p._log_contact(np.array([1e-9]), np.array([1e-9 - 1.2345e-4]), 0.01)  # 123.45 mm/s in
    p._log_contact(np.array([-1e-9]), np.array([-1e-9 + 2.3445e-4]), 0.02)  # 234.45 mm/s out
    assert [e.detail for e in p.events] == ["contact made at 123 mm/s into the surface",
                                            "contact lost: separating at 234 mm/s"]
