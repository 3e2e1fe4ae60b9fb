"""The hot paths' fast branches agree with their general branches (issue 2, part 9).

Each fast branch (m = 1 scalar-A controller update, flat-surface plant dynamics, the warm-started
square IK of the joint reference, the fused divergence screen, V by kinetic energies) is checked
against the general code it stands beside, on random states, to round-off tolerances stated per test.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains
from forcectl.sim.experiment import sample_times
from forcectl.sim.loop import Limits, _check, _Screen
from forcectl.plants.base import PlantState
from forcectl.plants.rigid import RigidContactPlant
from forcectl.task.reference import CirclePath, ConstantForce, JointReference, SineForce
from forcectl.task.surfaces import Constraint, Plane, Sphere

from conftest import random_config


def _pair_of_controllers(robot, surface, jref, rng):
    """Two identical controllers, the second forced onto the general branch."""
    gains = ObserverGains(Lambda=20.0, K_R=20.0, k_d=60.0, k_f=10.0, xi=0.001, beta=10.0)
    q_hat0 = jref(15.0)[0] - 0.01
    out = []
    for fast in (True, False):
        c = HybridObserverController(robot, Constraint(robot, surface), jref, SineForce(45.0, 30.0, 40.0, 15.0),
                                     gains, 0.007, q_hat0=q_hat0)
        c._fast_m1 = fast
        out.append(c)
    return out


@pytest.mark.parametrize("surface_kind", ["plane", "sphere"])
def test_controller_m1_fast_branch_equals_general_branch(a465, rng, surface_kind):
    """Same τ, q̇_r, q̈̂_r and next state from both branches over 50 samples (relative 1e-11)."""
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 55.0)
    jref = JointReference(a465, path, branch="elbow_up")
    x0 = path.sample(15.0)[0]
    surface = Plane([-1.0, 0.0, 0.0], [0.626, 0.0, 0.0]) if surface_kind == "plane" else \
        Sphere(x0 + np.array([0.2, 0.0, 0.0]), 0.2, outside=True)
    fast, general = _pair_of_controllers(a465, surface, jref, rng)
    q = jref(15.0)[0].copy()
    for k in range(50):
        t = 15.0 + 0.007 * k
        q = q + 1e-3 * rng.standard_normal(3)
        f = np.array([45.0 + rng.standard_normal()])
        tau_f = fast.update(t, q, f)
        tau_g = general.update(t, q, f)
        for name in ("tau", "qdot_r", "qddot_r_hat", "qdot_o", "delta_lambda"):
            a, b = getattr(fast, name), getattr(general, name)
            assert np.allclose(a, b, rtol=1e-11, atol=1e-11 * max(1.0, np.abs(b).max())), (name, k, a, b)
        assert np.allclose(tau_f, tau_g, rtol=1e-11, atol=1e-10)
        for key in ("q_hat", "v_o", "delta_F"):
            assert np.allclose(fast.state[key], general.state[key], rtol=1e-11, atol=1e-12), key


def test_lyapunov_by_kinetic_energy_equals_quadratic_form(a465, rng):
    """V = ½sᵀHs + ½rᵀHr + ½ΔFᵀξΔF with H symmetrised from CRBA (relative 1e-13)."""
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 55.0)
    jref = JointReference(a465, path, branch="elbow_up")
    c, _ = _pair_of_controllers(a465, Plane([-1.0, 0.0, 0.0], [0.626, 0.0, 0.0]), jref, rng)
    q = jref(15.0)[0]
    c.update(15.0, q, np.array([40.0]))
    c.update(15.007, q + 1e-3, np.array([41.0]))
    for _ in range(10):
        qt = q + 0.05 * rng.standard_normal(3)
        qdot = rng.standard_normal(3)
        V, nx = c.lyapunov(qt, qdot)
        H = a465.inertia(qt)
        s, r, dF = qdot - c.qdot_r, qdot - c.qdot_o, c.delta_F
        V_ref = 0.5 * (s @ H @ s + r @ H @ r + dF @ (c.gains.xi * dF))
        assert V == pytest.approx(V_ref, rel=1e-13)
        assert nx == pytest.approx(math.sqrt(s @ s + r @ r + dF @ dF), rel=1e-14)


@pytest.mark.parametrize("surface_kind", ["plane", "sphere"])
def test_plant_flat_fast_path_equals_general_path(a465, rng, surface_kind):
    """q̈ and λ of the flat-surface branch equal the general branch at random states (1e-12)."""
    q0 = np.array([0.1, 0.6, 0.9])
    x0 = a465.contact_point(q0)
    surface = Plane([-1.0, 0.0, 0.0], x0) if surface_kind == "plane" else Sphere(x0 + [0.1, 0.0, 0.0], 0.1)
    fast = RigidContactPlant(a465, Constraint(a465, surface), q0)
    other = a465.copy()
    general = RigidContactPlant(other, Constraint(other, surface), q0)
    general._G6 = None  # the general branch (∇ψ, ψ and ∇²ψ evaluated per call)
    for _ in range(20):
        q = random_config(a465, rng)
        v, tau = rng.standard_normal(3), 5.0 * rng.standard_normal(3)
        a_f, a_g = fast._accel(q, v, tau), general._accel(q, v, tau)
        assert np.allclose(a_f, a_g, rtol=1e-12, atol=1e-12 * np.abs(a_g).max())
        assert np.allclose(fast._d.lambda_c, general._d.lambda_c, rtol=1e-12, atol=1e-12)


def test_plant_kkt_matches_the_multiplier_formula(a465, rng):
    """forwardDynamics' q̈, λ equal λ = (J_φH⁻¹J_φᵀ)⁻¹(γ − J_φa₀), q̈ = a₀ + H⁻¹J_φᵀλ (1e-11)."""
    q0 = np.array([0.1, 0.6, 0.9])
    surface = Plane([-1.0, 0.0, 0.0], a465.contact_point(q0))
    cons = Constraint(a465, surface)
    plant = RigidContactPlant(a465, cons, q0, baumgarte=50.0)
    alpha = 50.0
    for _ in range(10):
        q = q0 + 0.02 * rng.standard_normal(3)
        v, tau = rng.standard_normal(3), 5.0 * rng.standard_normal(3)
        qdd = plant._accel(q, v, tau)
        lam = np.array(plant._d.lambda_c)
        J = cons.jacobian(q)
        phi = cons.phi(q)
        gamma = -cons.jacobian_dot(q, v) @ v - 2 * alpha * (J @ v) - alpha ** 2 * phi
        a0 = a465.forward_dynamics(q, v, tau - a465.damping * v)
        Hi = a465.inertia_inverse(q)
        lam_ref = np.linalg.solve(J @ Hi @ J.T, gamma - J @ a0)
        assert np.allclose(lam, lam_ref, rtol=1e-11, atol=1e-9)
        assert np.allclose(qdd, a0 + Hi @ J.T @ lam_ref, rtol=1e-11, atol=1e-9)


def test_joint_reference_square_newton_equals_least_squares_path(a465):
    """Warm-started Newton (n = 3) and the general IK + pseudo-inverse give the same reference:
    q_d within 1e-10 rad (both meet |x(q_d) − x_d| < 1e-12 m), q̇_d, q̈_d within 1e-12."""
    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 25.0)
    times = sample_times(15.0, 25.0, 0.007)
    fast = JointReference(a465, path, branch="elbow_up")
    general = JointReference(a465, path, branch="elbow_up")
    general._square = False
    fast.precompute(times)
    general.precompute(times)
    for t in times[::7]:
        t = float(t)
        (q1, qd1, qdd1), (q2, qd2, qdd2) = fast(t), general(t)
        assert np.abs(q1 - q2).max() < 1e-10
        assert np.abs(qd1 - qd2).max() < 1e-12
        assert np.abs(qdd1 - qdd2).max() < 1e-12
        assert np.linalg.norm(a465.contact_point(q1) - path.sample(t)[0]) < 1e-12
        assert np.array_equal(fast.cartesian(t), path.sample(t)[0])


def test_joint_reference_far_sample_and_unreachable_point_take_the_general_path(a465):
    """A sample far in time from the last one is still right; an unreachable one raises as before."""
    from forcectl.errors import UnreachableError

    path = CirclePath([0.626, 0.0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 15.0, 25.0)
    jref = JointReference(a465, path, branch="elbow_up")
    jref(15.0)
    q = jref(22.0)[0]  # 7 s later: beyond the warm-start horizon
    assert np.linalg.norm(a465.contact_point(q) - path.sample(22.0)[0]) < 1e-12
    far = CirclePath([3.0, 0.0, 0.5], 0.05, [0, 1, 0], [0, 0, 1], 0.0, 1.0)
    bad = JointReference(a465, far, branch="elbow_up")
    with pytest.raises(UnreachableError):
        bad(0.0)


def test_divergence_screen_passes_exactly_when_check_finds_nothing(rng):
    """On random values (finite, beyond bounds, NaN, inf) the screen passes only if _check is None."""
    limits = Limits()

    class C:
        pass

    passed = 0
    for trial in range(400):
        n, m = 3, 1
        bound = {"tau": limits.max_torque, "qdot": limits.max_velocity, "lam": limits.max_force,
                 "phi": limits.max_drift, "vel": limits.max_velocity, "z": limits.max_observation_error}
        size = {"tau": n, "qdot": n, "lam": m, "phi": m, "vel": n, "z": n}
        # values around their bound: |u| up to 1.02 bound, so each part is out of bounds now and then
        vals = {k: bound[k] * rng.uniform(-1.02, 1.02, size[k]) for k in bound}
        for k in vals:
            if rng.random() < 0.02:
                vals[k][rng.integers(vals[k].size)] = rng.choice([np.nan, np.inf, -np.inf])
        extra = {"drift": float(limits.max_drift * rng.uniform(-1.02, 1.02))} if trial % 3 == 0 else {}
        truth = PlantState(t=0.0, q=np.zeros(n), qdot=vals["qdot"], lam=vals["lam"], phi=vals["phi"],
                           x=np.zeros(3), force=np.zeros(3), extra=extra)
        ctrl = C()
        if trial % 2:
            ctrl.z = vals["z"]
        screen = _Screen(limits)
        if screen.passes(truth, ctrl, vals["tau"], vals["vel"]):
            passed += 1
            assert _check(0.0, truth, ctrl, vals["tau"], vals["vel"], limits) is None
    assert passed > 50  # the screen does pass ordinary samples (the test is not vacuous)


def test_figures_drawn_in_parallel_are_the_same_files(tmp_path):
    """save_all with forked children writes byte-identical PNGs to the one-process drawing."""
    import os

    from forcectl.results import figures
    from forcectl.sim.experiment import build
    from forcectl.scenario import load_scenario

    if not hasattr(os, "fork"):
        pytest.skip("no os.fork on this platform")
    result = build(load_scenario("a465-paper", ["timing.t_end=16"])).simulate()
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    serial.mkdir()
    parallel.mkdir()
    a = figures.save_all(result, serial, jobs=1)
    b = figures.save_all(result, parallel, jobs=3)
    assert [p.name for p in a] == [p.name for p in b] == ["fig2.png", "fig3.png", "forces.png", "lyapunov.png"]
    for pa, pb in zip(a, b):
        assert pa.read_bytes() == pb.read_bytes(), pa.name
    assert figures.figure_jobs(1, 3) == 1 and figures.figure_jobs(8, 3) == 3


def test_a_figure_drawer_started_before_the_run_writes_the_same_files(tmp_path):
    """FigureDrawer: a child forked before the run (Matplotlib imported there) draws the result handed
    to it; its files are byte-identical to save_all's in this process. A child that was let go draws
    nothing and exits cleanly; a child that died makes draw() answer False (the caller draws)."""
    import os
    import signal

    from forcectl.results import figures
    from forcectl.results.drawer import FigureDrawer
    from forcectl.sim.experiment import build
    from forcectl.scenario import load_scenario

    if not hasattr(os, "fork"):
        pytest.skip("no os.fork on this platform")
    os.environ["FORCECTL_FIGURE_JOBS"] = "2"  # the drawer whatever the machine's cores
    try:
        drawer = FigureDrawer.start()
        idle = FigureDrawer.start()
        dead = FigureDrawer.start()
    finally:
        del os.environ["FORCECTL_FIGURE_JOBS"]
    assert drawer is not None and idle is not None and dead is not None
    result = build(load_scenario("a465-paper", ["timing.t_end=15.5"])).simulate()
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    there.mkdir()
    a = figures.save_all(result, here, jobs=1)
    assert drawer.draw(result, there) and drawer.status == 0
    assert sorted(p.name for p in a) == sorted(p.name for p in there.iterdir()) and len(a) == 4
    for p in a:
        assert p.read_bytes() == (there / p.name).read_bytes(), p.name
    idle.close()
    idle.close()  # idempotent
    assert idle.status == 0
    os.kill(dead.pid, signal.SIGKILL)
    gone = tmp_path / "gone"
    gone.mkdir()
    assert not dead.draw(result, gone) and not list(gone.iterdir())
    with pytest.raises(ValueError, match="FORCECTL_FIGURE_JOBS"):
        os.environ["FORCECTL_FIGURE_JOBS"] = "two"
        try:
            FigureDrawer.start()
        finally:
            del os.environ["FORCECTL_FIGURE_JOBS"]
    os.environ["FORCECTL_FIGURE_JOBS"] = "1"
    try:
        assert FigureDrawer.start() is None  # one process asked for: no child
    finally:
        del os.environ["FORCECTL_FIGURE_JOBS"]
