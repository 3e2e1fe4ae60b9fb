"""The rigid-contact plant (forcectl.plants.rigid) and the plant records (forcectl.plants.base).

The rigid plant's q̈ and λ are checked by the two equations they must satisfy, each written here
from Pinocchio's RNEA and the constraint's J_φ, J̇_φ (themselves checked against finite differences
in tests/test_oracle_hybrid_law.py), not by the plant's KKT algebra; one step is compared with a
classical RK4 on the state (q, q̇) written here.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from forcectl.errors import ModelError
from forcectl.plants.base import Measurement, PlantEvent, PlantState, substeps
from forcectl.plants.rigid import RigidContactPlant
from forcectl.task.surfaces import Constraint, Plane, PlaneSet, Sphere


Q0 = np.array([0.1, 0.6, 0.9])


def _surfaces(robot):
    x0 = robot.contact_point(Q0)
    return {
        "plane": Plane([-0.9, 0.3, -0.2], x0),
        "sphere": Sphere(x0 + [0.15, -0.05, 0.02], 0.16),
        "planes": PlaneSet([[-1.0, 0.1, 0.0], [0.1, 0.2, -1.0]], [x0, x0]),
    }


def _residuals(robot, cons, alpha, q, v, tau, qdd, lam, Fc=None, veps=1e-3):
    data = robot.model.createData()
    tc = np.zeros(robot.n) if Fc is None else Fc * np.tanh(v / veps)
    dyn = pin.rnea(robot.model, data, q, v, qdd) + robot.damping * v + tc - tau - cons.jacobian(q).T @ lam
    J = cons.jacobian(q)
    bg = J @ qdd + cons.jacobian_dot(q, v) @ v + 2 * alpha * (J @ v) + alpha ** 2 * cons.phi(q)
    return dyn, bg


@pytest.mark.parametrize("kind", ["plane", "sphere", "planes"])
@pytest.mark.parametrize("coulomb", [False, True])
def test_rigid_accel_satisfies_dynamics_and_baumgarte(a465, rng, kind, coulomb):
    """At random states off the constraint (φ ≠ 0, φ̇ ≠ 0), both residuals < 1e-9 of the torque scale."""
    robot = a465.copy()
    robot.coulomb_friction = np.array([0.7, 1.3, 0.4])
    cons = Constraint(robot, _surfaces(robot)[kind])
    alpha = 37.0
    plant = RigidContactPlant(robot, cons, Q0, baumgarte=alpha, coulomb=coulomb, coulomb_velocity=0.05,
                              compiled=False)
    for _ in range(6):
        q = Q0 + 0.05 * rng.standard_normal(3)
        v, tau = 0.3 * rng.standard_normal(3), 10.0 * rng.standard_normal(3)
        qdd = plant._accel(q, v, tau)
        lam = np.array(plant._d.lambda_c)
        assert lam.shape == (cons.m,)
        dyn, bg = _residuals(robot, cons, alpha, q, v, tau, qdd, lam, robot.coulomb_friction if coulomb else None, 0.05)
        scale = 1.0 + np.abs(tau).max() + np.abs(lam).max()
        assert np.abs(dyn).max() < 1e-9 * scale
        assert np.abs(bg).max() < 1e-9 * (1.0 + np.abs(qdd).max() + alpha ** 2 * np.abs(cons.phi(q)).max())


def _rk4_reference(f, q, v, tau, h, n):
    for _ in range(n):
        k1q, k1v = v, f(q, v, tau)
        k2q, k2v = v + h / 2 * k1v, f(q + h / 2 * k1q, v + h / 2 * k1v, tau)
        k3q, k3v = v + h / 2 * k2v, f(q + h / 2 * k2q, v + h / 2 * k2v, tau)
        k4q, k4v = v + h * k3v, f(q + h * k3q, v + h * k3v, tau)
        q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return q, v


@pytest.mark.parametrize("kind", ["plane", "sphere", "planes"])
def test_rigid_step_is_classical_rk4_and_truth_is_consistent(a465, kind):
    """One hold of 3 steps equals the textbook RK4 (1e-13), t advances by dt, and the truth/measurement
    are λ, φ(q), x(q), force = −∇ψᵀλ at the new state."""
    robot = a465.copy()
    surf = _surfaces(robot)[kind]
    cons = Constraint(robot, surf)
    v0 = np.array([0.2, -0.1, 0.3])
    tau = np.array([3.0, -20.0, 8.0])
    plant = RigidContactPlant(robot, cons, Q0, v0, h=2e-3, baumgarte=20.0, t0=1.5, compiled=False)
    r2 = robot.copy()
    ref = RigidContactPlant(r2, Constraint(r2, surf), Q0, v0, h=2e-3, baumgarte=20.0, compiled=False)
    q, v = _rk4_reference(ref._accel, Q0.copy(), v0.copy(), tau, 2e-3, 3)
    plant.step(tau, 6e-3)
    assert np.allclose(plant.q, q, rtol=0, atol=1e-13) and np.allclose(plant.qdot, v, rtol=0, atol=1e-12)
    assert plant.t == pytest.approx(1.506, abs=1e-15) and np.array_equal(plant.tau, tau)
    plant.step(tau, 6e-3)  # the cached number of substeps of the same dt
    q, v = _rk4_reference(ref._accel, q, v, tau, 2e-3, 3)
    assert np.allclose(plant.q, q, rtol=0, atol=1e-12) and plant.t == pytest.approx(1.512, abs=1e-15)
    plant.step(tau, 2e-3)  # another dt: one substep
    q, v = _rk4_reference(ref._accel, q, v, tau, 2e-3, 1)
    assert np.allclose(plant.q, q, rtol=0, atol=1e-12) and plant.t == pytest.approx(1.514, abs=1e-15)
    tr = plant.truth()
    ref._accel(plant.q, plant.qdot, tau)
    lam = np.array(ref._d.lambda_c)
    x = robot.contact_point(plant.q)
    assert tr.t == plant.t and np.array_equal(tr.q, plant.q) and np.array_equal(tr.qdot, plant.qdot)
    assert np.allclose(tr.lam, lam, rtol=1e-12, atol=1e-9) and np.allclose(tr.x, x, rtol=0, atol=1e-15)
    assert np.allclose(tr.phi, cons.phi(plant.q), rtol=0, atol=1e-15)
    assert np.allclose(tr.force, -(surf.gradient(x).T @ lam), rtol=1e-12, atol=1e-9)
    meas = plant.measure()
    assert isinstance(meas, Measurement) and np.array_equal(meas.q, plant.q) and np.array_equal(meas.force, tr.lam)
    meas.q[0] += 1.0
    meas.force[0] += 1.0
    assert plant.q[0] != meas.q[0] and plant.lam[0] != meas.force[0]  # copies


def test_rigid_initial_state_defaults_and_held_torque(a465):
    surf = _surfaces(a465)["plane"]
    cons = Constraint(a465, surf)
    p = RigidContactPlant(a465, cons, [0.1, 0.6, 0.9], compiled=False)
    assert p.h == 1e-3 and p.alpha == 50.0 and p.t == 0.0 and p._veps == 1e-3 and p._Fc is None
    assert np.array_equal(p.qdot, np.zeros(3)) and np.array_equal(p.tau, np.zeros(3)) and p.q.dtype == float
    assert p.n == 3 and p.m == 1 and p.robot is a465 and p.constraint is cons and p.events == []
    tau0 = np.array([1.0, -30.0, 5.0])
    p2 = RigidContactPlant(a465, cons, Q0, tau0=tau0, compiled=False)
    p2._accel(Q0, np.zeros(3), tau0)
    assert np.allclose(p2.truth().lam, np.array(p2._d.lambda_c), rtol=1e-13)  # λ at t0 sees τ0
    assert p2.truth().t == 0.0 and not np.allclose(p2.truth().lam, p.truth().lam)
    q0 = np.array([0.1, 0.6, 0.9])
    p3 = RigidContactPlant(a465, cons, q0, compiled=False)
    q0[0] = 5.0
    assert p3.q[0] == 0.1  # the plant keeps its own copy
    pc = RigidContactPlant(a465, cons, Q0, coulomb=True, compiled=False)
    assert np.array_equal(pc._Fc, a465.coulomb_friction) and pc._Fc is not a465.coulomb_friction
    assert np.array_equal(p._D, a465.damping) and p._D is not a465.damping
    pi = RigidContactPlant(a465, cons, [0, 1, 1], [0, 0, 0], tau0=[0, 0, 0], compiled=False)  # integers in
    assert pi.q.dtype == float and pi.qdot.dtype == float and pi.tau.dtype == float
    pi.step([0, 0, 0], 1e-3)
    assert pi.tau.dtype == float
    pb = RigidContactPlant(a465, cons, Q0, h=0.5, compiled=False)  # a first hold of exactly 1 s: two steps
    pb.step(np.zeros(3), 1.0)
    assert pb.t == 1.0 and not np.array_equal(pb.q, Q0) and pb._last_n == 2
    with pytest.raises(ModelError, match=r"^plant step h must be positive$"):
        RigidContactPlant(a465, cons, Q0, h=0.0)
    RigidContactPlant(a465, cons, Q0, h=1e-9, compiled=False)  # just above 0: accepted
    with pytest.raises(ModelError, match=r"^the plant's constraint must be built on the plant's own robot model$"):
        RigidContactPlant(a465.copy(), cons, Q0)


@pytest.mark.parametrize("compiled", [False, True])
def test_rigid_separation_events_are_logged_once_per_change(a465, compiled):
    """At rest on the wall τ = g + cJ_φᵀ gives λ = −c exactly (γ = 0, φ = 0): a light push (c = −0.5)
    logs nothing, a pull (c = 37.1234567) logs lambda_negative with λ rounded to 4 digits, the push
    back (c = −40) logs lambda_positive, and holding either logs nothing more; the Pinocchio plant and the
    compiled one alike."""
    cons = Constraint(a465, Plane([-1.0, 0.0, 0.0], a465.contact_point(Q0)))
    g = pin.computeGeneralizedGravity(a465.model, a465.model.createData(), Q0)
    J = cons.jacobian(Q0)[0]
    light, pull, push = g - 0.5 * J, g + 37.1234567 * J, g - 40.0 * J
    p = RigidContactPlant(a465, cons, Q0, tau0=light, compiled=compiled)
    assert (p._kargs is not None) == compiled  # the Pinocchio path, or the m = 1 kernel (plant_rk4)
    assert p.truth().lam[0] == pytest.approx(0.5, rel=1e-9) and p.events == []
    p.step(light, 1e-3)
    assert p.events == [] and 0.0 < p.lam[0] < 1.0
    p.step(pull, 1e-3)
    lam_pull = p.lam.copy()
    assert lam_pull[0] == pytest.approx(-37.1234567, rel=1e-3)
    p.step(pull, 1e-3)
    p.step(push, 1e-3)
    p.step(push, 1e-3)
    assert [e.kind for e in p.events] == ["lambda_negative", "lambda_positive"]
    e0, e1 = p.events
    assert isinstance(e0, PlantEvent) and e0.t == pytest.approx(2e-3, abs=1e-15) and e1.t == pytest.approx(4e-3)
    assert e0.detail == f"λ = {[round(float(lam_pull[0]), 4)]} N < 0: a real contact would separate"
    assert len(str(round(float(lam_pull[0]), 4)).split(".")[1]) == 4  # the digits shown are 4
    assert e1.detail == "λ ≥ 0 again"


def test_substeps_and_plant_records():
    assert substeps(7e-3, 1e-3) == 7 and substeps(1e-3, 1e-3) == 1 and substeps(0.021, 0.007) == 3
    assert substeps(7e-3 * (1 + 5e-10), 1e-3) == 7  # within 1e-9 relative: accepted
    assert substeps(1e-3 * (1 + 0.9e-9), 1e-3) == 1  # k ≈ 1: the bound is 1e-9 absolute
    with pytest.raises(ModelError, match=r"is not a whole multiple"):
        substeps(1e-3 * (1 + 1.5e-9), 1e-3)
    for dt, h in ((7.5e-3, 1e-3), (0.4e-3, 1e-3), (0.0, 1e-3), (7e-3 * (1 + 3e-9), 1e-3)):
        with pytest.raises(ModelError, match=rf"^plant step: dt = {dt} s is not a whole multiple of h = {h} s$"):
            substeps(dt, h)
    assert substeps(2.0, 1e-3) == 2000 and substeps(2000.0, 1.0) == 2000
    assert substeps(2000.0 * (1 + 5e-10), 1.0) == 2000  # |k − n| = 1e-6 < 1e-9·k: the bound scales with k
    with pytest.raises(ModelError):
        substeps(2000.5, 1.0)  # k = 2000.5: the tolerance scales with k, 0.5 is far outside
    s = PlantState(t=0.0, q=np.zeros(2), qdot=np.zeros(2), lam=np.zeros(0), phi=np.zeros(0), x=np.zeros(3),
                   force=np.zeros(3))
    s2 = PlantState(t=0.0, q=np.zeros(2), qdot=np.zeros(2), lam=np.zeros(0), phi=np.zeros(0), x=np.zeros(3),
                    force=np.zeros(3))
    assert s.extra == {} and s.extra is not s2.extra


class _FlatNeedsPoint(Plane):
    """A plane whose gradient and value need a point of R³ (as a user's flat surface may)."""

    def gradient(self, x):
        return super().gradient(x) + 0.0 * np.asarray(x, dtype=float).reshape(1, 3)

    def value(self, x):
        return super().value(np.asarray(x, dtype=float).reshape(3))


def test_rigid_flat_surface_read_at_the_origin(a465):
    """The flat fast path evaluates ∇ψ and ψ(0) at the point 0 of R³: a surface that needs the point works,
    and gives the plain plane's numbers."""
    x0 = a465.contact_point(Q0)
    plain = RigidContactPlant(a465, Constraint(a465, Plane([-0.9, 0.3, -0.2], x0)), Q0, compiled=False)
    odd = RigidContactPlant(a465, Constraint(a465, _FlatNeedsPoint([-0.9, 0.3, -0.2], x0)), Q0, compiled=False)
    tau = np.array([1.0, -2.0, 3.0])
    for p in (plain, odd):
        p.step(tau, 0.004)
    assert np.allclose(odd.q, plain.q, rtol=0, atol=1e-15) and np.allclose(odd.lam, plain.lam, rtol=0, atol=1e-12)


def test_rigid_compiled_glue_state_time_force_and_events(a465):
    """With the kernels on: which plants take them, and the state, time, λ, x, force and events they
    hand back equal the Pinocchio path's (to 1e-10), with coulomb friction too."""
    from forcectl import kernels as C

    if not C.available():
        pytest.skip("numba not installed or FORCECTL_COMPILED=0: the pure-Python path runs")
    x0 = a465.contact_point(Q0)
    plane = Constraint(a465, Plane([-0.9, 0.3, -0.2], x0))
    assert RigidContactPlant(a465, plane, Q0)._kargs is not None  # the default: compiled
    assert RigidContactPlant(a465, plane, Q0, compiled=True)._kargs is not None
    assert RigidContactPlant(a465, plane, Q0, compiled=False)._kargs is None
    two = Constraint(a465, PlaneSet([[-1.0, 0.1, 0.0], [0.1, 0.2, -1.0]], [x0, x0]))
    assert RigidContactPlant(a465, two, Q0)._kargs is not None  # m = 2 rows of a plane set: compiled too
    assert RigidContactPlant(a465, two, Q0, compiled=False)._kargs is None  # (tests/test_compiled_m2.py)
    v0 = [0.1, -0.2, 0.3]
    for coulomb in (False, True):
        # λ(τ) is affine at a state: pick τ with λ = 0.4 N (0 < λ < 1: no separation event)
        base = RigidContactPlant(a465, plane, Q0, v0, coulomb=coulomb, compiled=False).lam[0]
        d = RigidContactPlant(a465, plane, Q0, v0, tau0=[1.0, 0.0, 0.0], coulomb=coulomb, compiled=False).lam[0] - base
        tau0 = np.array([(0.4 - base) / d, 0.0, 0.0])
        fast = RigidContactPlant(a465, plane, Q0, v0, tau0=tau0, coulomb=coulomb, t0=0.5)
        slow = RigidContactPlant(a465, plane, Q0, v0, tau0=tau0, coulomb=coulomb, t0=0.5, compiled=False)
        assert fast._kargs is not None and fast.lam.shape == (1,)
        assert abs(fast.lam[0] - 0.4) < 1e-9 and fast.events == [] and slow.events == []
        for tau in (tau0, tau0 + [0.0, 3.0, -1.0]):
            for p in (fast, slow):
                p.step(tau, 0.004)
            a, b = fast.truth(), slow.truth()
            assert fast.t == slow.t == pytest.approx(0.5 + 0.004 * (1 + (tau is not tau0)), abs=1e-15)
            assert a.lam.shape == (1,) and np.allclose(a.lam, b.lam, rtol=0, atol=1e-9)
            for k in ("q", "qdot", "x", "phi", "force"):
                assert np.allclose(getattr(a, k), getattr(b, k), rtol=0, atol=1e-10), k
            assert np.allclose(a.x, a465.contact_point(fast.q), rtol=0, atol=1e-12)
        assert [e.kind for e in fast.events] == [e.kind for e in slow.events]


def test_rigid_plant_on_a_surface_without_a_kernel_takes_the_pinocchio_path(a465):
    """A cylinder (m = 1, neither a plane nor a sphere) has no compiled kernel: the plant steps on the Pinocchio
    path, exactly as the plant asked for it (compiled=False)."""
    from forcectl.task.surfaces import Cylinder

    q0 = np.array([0.1, 0.6, 0.9])
    x0 = a465.contact_point(q0)
    cyl = Cylinder(x0 + np.array([0.3, 0.0, 0.0]), [0.0, 0.0, 1.0], 0.3, outside=True)
    con = Constraint(a465, cyl)
    auto, slow = RigidContactPlant(a465, con, q0), RigidContactPlant(a465, con, q0, compiled=False)
    assert auto._kargs is None
    tau = np.array([1.0, -2.0, 0.5])
    auto.step(tau, 0.007)
    slow.step(tau, 0.007)
    for name in ("q", "qdot", "lam", "phi", "x", "force"):
        assert np.array_equal(getattr(auto.truth(), name), getattr(slow.truth(), name)), name


@pytest.mark.parametrize("m", [1, 2])
def test_rigid_compiled_plant_before_its_first_step_is_the_pinocchio_plants(a465, m):
    """At t₀, before any step (the kernel's evaluation alone, no RK4 step), λ, x, φ and the force of a compiled
    plant (a plane, or two planes) are the Pinocchio plant's to round-off, with q̇(0) ≠ 0 so that a step
    would move them."""
    q0 = np.array([0.1, 0.6, 0.9])
    x0 = a465.contact_point(q0)
    surf = Plane([-1.0, 0.1, 0.0], x0) if m == 1 else PlaneSet([[-1.0, 0.1, 0.0], [0.1, 0.2, -1.0]], [x0, x0])
    con = Constraint(a465, surf)
    qd0 = np.array([0.3, -0.2, 0.4])
    fast = RigidContactPlant(a465, con, q0, qdot0=qd0)
    slow = RigidContactPlant(a465, con, q0, qdot0=qd0, compiled=False)
    assert fast._kargs is not None and slow._kargs is None
    a, b = fast.truth(), slow.truth()
    assert a.t == b.t and np.array_equal(a.q, b.q)
    for name in ("lam", "x", "phi", "force"):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-10), name


@pytest.mark.parametrize("compiled", [True, False])
def test_rigid_two_row_separation_event_when_any_multiplier_turns_negative(a465, compiled):
    """Two planes through the contact point, at rest: τ = g + J_φᵀc gives λ = −c exactly (γ = 0, φ = 0).
    A push on both rows logs nothing; one row pulled and the other pushed (c = (37.1234567, −40)) is a
    separation (any λ_i < 0): lambda_negative with both λ to 4 digits; both pushed again, lambda_positive.
    The compiled plant (plant_rk4_m) and the Pinocchio plant alike."""
    x0 = a465.contact_point(Q0)
    cons = Constraint(a465, PlaneSet([[-1.0, 0.1, 0.0], [0.1, 0.2, -1.0]], [x0, x0]))
    g = pin.computeGeneralizedGravity(a465.model, a465.model.createData(), Q0)
    J = cons.jacobian(Q0)
    light, mixed = g - J.T @ [0.5, 0.7], g + J.T @ [37.1234567, -40.0]
    p = RigidContactPlant(a465, cons, Q0, tau0=light, compiled=compiled)
    assert (p._kargs is not None) == compiled and p.m == 2
    assert np.allclose(p.truth().lam, [0.5, 0.7], rtol=1e-9) and p.events == []
    p.step(light, 1e-3)
    assert p.events == []
    p.step(mixed, 1e-3)
    lam = p.lam.copy()
    assert lam[0] == pytest.approx(-37.1234567, rel=1e-3) and lam[1] == pytest.approx(40.0, rel=1e-3)
    p.step(mixed, 1e-3)
    p.step(light, 1e-3)
    p.step(light, 1e-3)
    assert [e.kind for e in p.events] == ["lambda_negative", "lambda_positive"]
    e0, e1 = p.events
    assert e0.t == pytest.approx(2e-3, abs=1e-15) and e1.t == pytest.approx(4e-3, abs=1e-15)
    assert e0.detail == f"λ = {[round(float(v), 4) for v in lam]} N < 0: a real contact would separate"


def test_rigid_at_rest_with_the_gravity_torque_is_in_contact_not_separating(a465):
    """At rest on the wall (φ = 0, q̇ = 0) with τ = g(q) the wall carries nothing: the Pinocchio plant's λ is
    0.0 exactly, and λ = 0 is contact (a separation is λ < 0): no event."""
    cons = Constraint(a465, Plane([-1.0, 0.0, 0.0], a465.contact_point(Q0)))
    g = pin.computeGeneralizedGravity(a465.model, a465.model.createData(), Q0)
    p = RigidContactPlant(a465, cons, Q0, tau0=g, compiled=False)
    assert p.truth().lam[0] == 0.0 and p.truth().phi[0] == 0.0
    assert p.events == [] and not p._separating
