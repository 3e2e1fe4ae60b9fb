"""An independent oracle for the hybrid law (9), (19), (22) and the observer (25)–(26) (issue 14, §1).

Every controller that uses the hybrid law — the paper's observer controller (its m = 1 fast branch
and its general branch), ``full_state``, ``backward_difference`` and ``dirty_derivative`` — is driven
through its public interface, ``update(t, q_measured, force_measured)``, at random states *off* the
nominal trajectory (q̂ ≠ q, q̇_o ≠ q̇̂, ΔF ≠ 0, Δλ ≠ 0, φ(q) ≠ 0, q_d not on the surface, distinct
diagonal gains), and what it returns is compared with the law rebuilt here term by term, to 1e-9
relative.

The oracle shares no algebra with the code it checks:

- H, C(q, ·), g come from Pinocchio called directly (``crba`` symmetrised from its upper triangle,
  ``computeCoriolisMatrix``, ``computeGeneralizedGravity``) and are checked against RNEA identities;
- ψ is written here from the surface's parameters (plane nᵀx − d, sphere ±(‖x − c‖ − ρ)); J_φ is
  ∇ψᵀJ_x with J_x from Pinocchio's frame Jacobian, and checked against a finite difference of φ;
- J⁺ and Q are formed from J_φ by SVD (``numpy.linalg.pinv``), not by J_φᵀ(J_φJ_φᵀ)⁻¹;
- J̇⁺[w] and Q̇[w] are *time derivatives by definition*: a 4th-order Richardson central difference of
  q ↦ J⁺(q), q ↦ Q(q) along w. The curvature term of J̇_φ on a sphere, the sign of Ȧ inside J̇⁺ and
  the velocity the derivatives are taken along are therefore not written anywhere in the oracle —
  a mistake in any of them in the controller shows up as a mismatch;
- the velocity estimates are rebuilt from the estimator's definition (q̇̂ = v_o + (Λ + k_d)z,
  q̇_o = v_o + k_d z; backward difference; first-order filter with α = exp(−2π f_c T)).
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from forcectl.control.backward_difference import BackwardDifferenceController
from forcectl.control.dirty_derivative import DirtyDerivativeController
from forcectl.control.full_state import FullStateController
from forcectl.control.hybrid_law import HybridGains
from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains
from forcectl.model.robot import load_robot
from forcectl.task.surfaces import Constraint, Plane, PlaneSet, Sphere

RTOL = 1e-9
T = 0.01
SAMPLES = 6
Q0 = np.array([0.1, 0.55, 1.0])  # A465 elbow-up, tool near the paper's wall; well away from singularities

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


# ----------------------------------------------------------------------------- oracle building blocks
class Oracle:
    """Model quantities at q straight from Pinocchio and ψ written from the surface's parameters."""

    def __init__(self, robot, kind: str, params: dict) -> None:
        self.model = robot.model.copy()
        self.data = self.model.createData()
        self.fid = self.model.getFrameId(robot.contact_frame)
        self.D = np.array(robot.damping, dtype=float)
        self.kind, self.p = kind, params
        self.n = self.model.nv

    # ψ and ∇ψ, written here
    def psi(self, x):
        p = self.p
        if self.kind == "free":
            return np.zeros(0)
        if self.kind == "planes":
            N = np.asarray(p["normals"], float)
            N = N / np.linalg.norm(N, axis=1, keepdims=True)
            return N @ x - np.einsum("ij,ij->i", N, np.asarray(p["points"], float))
        d = x - np.asarray(p["center"], float)
        return np.array([p["sign"] * (math.sqrt(d @ d) - p["radius"])])

    def grad_psi(self, x):
        p = self.p
        if self.kind == "free":
            return np.zeros((0, 3))
        if self.kind == "planes":
            N = np.asarray(p["normals"], float)
            return N / np.linalg.norm(N, axis=1, keepdims=True)
        d = x - np.asarray(p["center"], float)
        return (p["sign"] * d / math.sqrt(d @ d)).reshape(1, 3)

    def x(self, q):
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.fid).translation.copy()

    def Jx(self, q):
        return pin.computeFrameJacobian(self.model, self.data, q, self.fid, _LWA)[:3].copy()

    def phi(self, q):
        return self.psi(self.x(q))

    def J(self, q):
        return self.grad_psi(self.x(q)) @ self.Jx(q)

    def pinv(self, q):
        J = self.J(q)
        return np.linalg.pinv(J) if J.size else np.zeros((self.n, 0))

    def Q(self, q):
        return np.eye(self.n) - self.pinv(q) @ self.J(q)

    def H(self, q):
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    def C(self, q, v):
        return np.array(pin.computeCoriolisMatrix(self.model, self.data, q, v))

    def g(self, q):
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, q))


def ddt(f, q, w, h=2e-3):
    """d/dt f(q(t)) with q̇ = w: central differences at h, h/2, h/4 Richardson-extrapolated to 6th order.

    The step is taken along the unit direction of w (error ≲ 1e-11 relative for the A465's J⁺ near
    a sphere of radius 0.2 m, where it varies fastest).
    """
    nw = float(np.linalg.norm(w))
    if nw == 0.0:
        return np.zeros_like(f(q))
    u = w / nw

    def central(s):
        return (f(q + s * u) - f(q - s * u)) / (2 * s)

    d1, d2, d4 = central(h), central(h / 2), central(h / 4)
    r1, r2 = (4 * d2 - d1) / 3, (4 * d4 - d2) / 3
    return nw * (16 * r2 - r1) / 15


def oracle_law(o: Oracle, gains, q, q_hat, qdot_o, qdot_hat, q_d, qdot_d, qddot_d, lam_d, dlam, dF):
    """(9), (19), (22) term by term (docs/method.md §2), p_d = ṗ_d = p̈_d = 0."""
    Lam, K_R = np.asarray(gains["Lambda"], float), np.asarray(gains["K_R"], float)
    a = qdot_d - Lam * (q_hat - q_d)
    u = qddot_d - Lam * (qdot_hat - qdot_d)
    if o.kind == "free":
        qdot_r, qddot_r = a, u
        JT_force = np.zeros(o.n)
    else:
        xi, beta, k_f = np.asarray(gains["xi"], float), gains["beta"], gains["k_f"]
        J, Jp, Q = o.J(q), o.pinv(q), o.Q(q)
        Qdot, Jpdot = ddt(o.Q, q, qdot_o), ddt(o.pinv, q, qdot_o)
        b = -beta * o.phi(q) + xi * dF                                     # ṗ_d − βΔp + ξΔF
        qdot_r = Q @ a + Jp @ b                                            # (9)
        qddot_r = (Qdot @ a + Jpdot @ b + Q @ u
                   + Jp @ (-beta * (J @ qdot_o) + xi * dlam))              # (19)
        JT_force = J.T @ (lam_d - k_f * dF)
    tau = (o.H(q) @ qddot_r + o.C(q, qdot_r) @ qdot_r + o.D * qdot_r + o.g(q)
           - K_R * (qdot_o - qdot_r) - JT_force)                           # (22)
    return qdot_r, qddot_r, tau


def close(actual, expected, what):
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    scale = max(float(np.linalg.norm(expected)), 1e-300)
    err = float(np.linalg.norm(actual - expected))
    assert err <= RTOL * scale, f"{what}: |Δ| = {err:.3g}, relative {err / scale:.3g} > {RTOL:g}\n{actual}\n{expected}"


# ----------------------------------------------------------------------------- cases
SURFACES = {
    # the paper's wall ψ = b − x, tilted a little so no component is special
    "plane": ("planes", {"normals": [[-0.93, 0.12, -0.35]], "points": [[0.62, 0.0, 0.6]]}),
    "sphere": ("sphere", {"center": [0.85, 0.05, 0.58], "radius": 0.22, "sign": 1.0}),
    "sphere-inside": ("sphere", {"center": [0.45, -0.02, 0.62], "radius": 0.2, "sign": -1.0}),
    "m2": ("planes", {"normals": [[-1.0, 0.1, 0.0], [0.15, -0.05, -1.0]], "points": [[0.62, 0.0, 0.0],
                                                                                   [0.0, 0.0, 0.6]]}),
    "free": ("free", {}),
}


def build_surface(kind, p):
    if kind == "free":
        return None
    if kind == "sphere":
        return Sphere(p["center"], p["radius"], outside=p["sign"] > 0)
    if len(p["normals"]) == 1:
        return Plane(p["normals"][0], p["points"][0])
    return PlaneSet(p["normals"], p["points"])


def random_gains(rng, m):
    """Distinct diagonal gains per joint (a swapped or mis-indexed gain changes the result)."""
    return {
        "Lambda": rng.uniform(5.0, 30.0, 3), "K_R": rng.uniform(10.0, 60.0, 3),
        "k_d": float(rng.uniform(20.0, 80.0)), "k_f": float(rng.uniform(2.0, 15.0)),
        "xi": rng.uniform(0.05, 0.5, max(m, 1))[: max(m, 1)], "beta": float(rng.uniform(3.0, 20.0)),
    }


class Script:
    """Random, off-nominal inputs of one run: measured q, λ and the references at each sample."""

    def __init__(self, rng, m):
        self.t = [0.3 + T * k for k in range(SAMPLES)]
        self.q = [Q0 + rng.uniform(-0.15, 0.15, 3) for _ in self.t]
        # q_d is *not* on the surface and not consistent with q̇_d, q̈_d: the law must not assume it
        self.ref = {t: (Q0 + rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.8, 0.8, 3), rng.uniform(-3, 3, 3))
                    for t in self.t}
        self.lam_d = {t: rng.uniform(20.0, 70.0, m) for t in self.t}
        self.f = [self.lam_d[t] + rng.uniform(-25.0, 25.0, m) for t in self.t]  # Δλ ≠ 0
        self.tacho = [rng.uniform(-1.0, 1.0, 3) for _ in self.t]

    def joint_reference(self, t):
        return tuple(v.copy() for v in self.ref[t])

    def force_reference(self, t):
        return self.lam_d[t].copy()


@pytest.fixture(scope="module")
def robot():
    return load_robot("a465_3dof")


@pytest.fixture(params=list(SURFACES))
def case(request, robot):
    name = request.param
    kind, p = SURFACES[name]
    surface = build_surface(kind, p)
    m = 0 if surface is None else surface.m
    rng = np.random.default_rng(1400 + list(SURFACES).index(name))
    return name, kind, p, surface, m, rng


# ----------------------------------------------------------------------------- the oracle's own checks
@pytest.mark.parametrize("name", ["plane", "sphere", "sphere-inside", "m2"])
def test_oracle_blocks_against_independent_checks(robot, name):
    """The oracle's J_φ against a finite difference of φ, its H, C, g against RNEA, its J⁺, Q by identity."""
    kind, p = SURFACES[name]
    o = Oracle(robot, kind, p)
    surface = build_surface(kind, p)
    con = Constraint(robot, surface)
    rng = np.random.default_rng(7)
    for _ in range(4):
        q = Q0 + rng.uniform(-0.15, 0.15, 3)
        v, acc = rng.standard_normal(3), rng.standard_normal(3)
        # ψ as written here equals the library's surface (values only: a shared definition of ψ)
        assert np.allclose(o.phi(q), con.phi(q), rtol=0, atol=1e-14)
        # J_φ = dφ/dq by a Richardson difference per column
        J_fd = np.column_stack([ddt(o.phi, q, e) for e in np.eye(3)])
        close(o.J(q), J_fd, "oracle J_phi vs d(phi)/dq")
        # and the library's Constraint methods against the same independent differences
        close(con.jacobian(q), J_fd, "Constraint.jacobian")
        close(con.jacobian_dot(q, v), ddt(o.J, q, v), "Constraint.jacobian_dot")
        close(con.pinv(q), o.pinv(q), "Constraint.pinv vs SVD")
        close(con.projector(q), o.Q(q), "Constraint.projector")
        close(con.pinv_dot(q, v), ddt(o.pinv, q, v), "Constraint.pinv_dot")
        close(con.projector_dot(q, v), ddt(o.Q, q, v), "Constraint.projector_dot")
        # J⁺ (SVD) and Q: J J⁺ = I, Q J⁺ = 0, J Q = 0, Q² = Q
        J, Jp, Q = o.J(q), o.pinv(q), o.Q(q)
        m = J.shape[0]
        assert np.allclose(J @ Jp, np.eye(m), atol=1e-12)
        assert np.allclose(Q @ Jp, 0, atol=1e-12) and np.allclose(J @ Q, 0, atol=1e-12)
        assert np.allclose(Q @ Q, Q, atol=1e-12)
        # H a + C(q, v) v + g = RNEA(q, v, a);  H symmetric positive definite;  Ḣ − 2C skew
        H, C, g = o.H(q), o.C(q, v), o.g(q)
        rnea = pin.rnea(o.model, o.data, q, v, acc)
        assert np.allclose(H @ acc + C @ v + g, rnea, rtol=0, atol=1e-10)
        assert np.allclose(H, H.T) and np.linalg.eigvalsh(H)[0] > 0
        Hdot = ddt(o.H, q, v)
        S = Hdot - 2 * C
        assert np.allclose(S, -S.T, atol=1e-9)


# ----------------------------------------------------------------------------- the controllers
def _observer_run(robot, case, branch):
    name, kind, p, surface, m, rng = case
    gains = random_gains(rng, m)
    s = Script(rng, m)
    o = Oracle(robot, kind, p)
    con = None if surface is None else Constraint(robot, surface)
    q_hat0 = s.q[0] + rng.uniform(-0.05, 0.05, 3)
    qdot_o0 = rng.uniform(-0.5, 0.5, 3)
    og = ObserverGains(Lambda=gains["Lambda"], K_R=gains["K_R"], k_d=gains["k_d"], k_f=gains["k_f"],
                       xi=gains["xi"], beta=gains["beta"])
    c = HybridObserverController(robot, con, s.joint_reference, s.force_reference if m else None, og, T,
                                 q_hat0=q_hat0, qdot_o0=qdot_o0)
    assert hasattr(c, "_fast_m1") and hasattr(c, "compiled"), "the branch switches of hybrid_observer have moved"
    if branch == "general":
        c._fast_m1 = False
    if branch == "compiled":
        if not (c.compiled and m == 1 and c._ksp is not None):
            pytest.skip("the compiled m = 1 kernel is not available (Numba not installed, or FORCECTL_COMPILED=0)")
    else:  # the Pinocchio path, whether or not Numba is installed
        c.compiled = False
    Lam, kd = gains["Lambda"], gains["k_d"]
    # the observer's state, rebuilt here by (25)–(26) and (11) (explicit Euler over T)
    q_hat, v_o, dF = q_hat0.copy(), None, np.zeros(m)
    seen_offnominal = False
    for k, t in enumerate(s.t):
        q, f = s.q[k], s.f[k]
        z = q - q_hat                                                      # (6)
        if v_o is None:
            v_o = qdot_o0 - kd * z                                         # q̇_o(0) = qdot_o0
        else:  # the controller's public state agrees with the oracle's before the update
            st = c.state
            close(st["q_hat"], q_hat, f"{name} k={k} state q_hat")
            close(st["v_o"], v_o, f"{name} k={k} state v_o")
            if m:
                close(st["delta_F"], dF, f"{name} k={k} state delta_F")
        qdot_hat = v_o + (Lam + kd) * z                                    # (25)
        qdot_o = v_o + kd * z                                              # (16)
        q_d, qdot_d, qddot_d = s.ref[t]
        lam_d = s.lam_d[t] if m else np.zeros(0)
        dlam = f - lam_d if m else np.zeros(0)
        qdot_r, qddot_r, tau = oracle_law(o, gains, q, q_hat, qdot_o, qdot_hat, q_d, qdot_d, qddot_d,
                                          lam_d, dlam, dF)
        tau_c = c.update(t, q.copy(), f.copy())
        close(tau_c, tau, f"{name} k={k} tau (22)")
        close(c.qdot_r, qdot_r, f"{name} k={k} qdot_r (9)")
        close(c.qddot_r_hat, qddot_r, f"{name} k={k} qddot_r_hat (19)")
        close(c.qdot_o, qdot_o, f"{name} k={k} qdot_o (16)")
        close(c.qdot_hat, qdot_hat, f"{name} k={k} qdot_hat (25)")
        close(c.z, z, f"{name} k={k} z (6)")
        if m:
            close(c.delta_lambda, dlam, f"{name} k={k} delta_lambda (8)")
            close(c.delta_F, dF, f"{name} k={k} delta_F used (11)")
        seen_offnominal |= bool(np.linalg.norm(z) > 1e-3 and np.linalg.norm(qdot_o - qdot_hat) > 1e-3
                                and (m == 0 or (np.all(np.abs(dF) > 1e-3) and np.all(np.abs(dlam) > 1e-3))))
        # the observer's update over one sample (25)–(26), H⁻¹ by a dense inverse of CRBA's H
        vo_dot = qddot_r + kd * Lam * z
        if m:
            vo_dot = vo_dot + np.linalg.solve(o.H(q), o.J(q).T @ (dlam + gains["k_f"] * dF))
        q_hat = q_hat + T * qdot_hat
        v_o = v_o + T * vo_dot
        dF = dF + T * dlam
    st = c.state
    close(st["q_hat"], q_hat, f"{name} final q_hat (25)")
    close(st["v_o"], v_o, f"{name} final v_o (26)")
    if m:
        close(st["delta_F"], dF, f"{name} final delta_F (11)")
    assert seen_offnominal, "the random states never left the nominal trajectory"


def _m(name: str) -> int:
    surface = build_surface(*SURFACES[name])
    return 0 if surface is None else surface.m


#: the controller's branches: the fast/general/compiled switch exists for m = 1; m ≠ 1 has one branch
_BRANCHES = [(n, b) for n in SURFACES for b in ("fast", "general", "compiled") if b == "fast" or _m(n) == 1]


@pytest.mark.parametrize("case, branch", _BRANCHES, indirect=["case"])
def test_hybrid_observer_matches_oracle(robot, case, branch):
    """The paper's controller: τ, q̇_r, q̈̂_r, q̇_o, q̇̂ at each sample and q̂, v_o, ΔF after it, to 1e-9.

    ``fast``: the m = 1 scalar branch on the Pinocchio path; ``general``: the shared law of
    hybrid_law.py; ``compiled``: the Numba kernel of forcectl.kernels (from the second sample on;
    skipped where Numba is not installed)."""
    name, kind, p, surface, m, rng = case
    _observer_run(robot, case, branch)


BASELINES = ["full_state", "backward_difference", "dirty_derivative"]


@pytest.mark.parametrize("kind_c", BASELINES)
def test_given_velocity_baselines_match_oracle(robot, case, kind_c):
    """q̂ = q and q̇_o = q̇̂ = v from the baseline's estimator, rebuilt here by its definition."""
    name, kind, p, surface, m, rng = case
    gains = random_gains(rng, m)
    s = Script(rng, m)
    o = Oracle(robot, kind, p)
    con = None if surface is None else Constraint(robot, surface)
    hg = HybridGains(Lambda=gains["Lambda"], K_R=gains["K_R"], k_f=gains["k_f"], xi=gains["xi"],
                     beta=gains["beta"])
    qdot0 = rng.uniform(-0.5, 0.5, 3)
    cutoff = 7.0
    k_now = [0]
    fref = s.force_reference if m else None
    if kind_c == "full_state":
        c = FullStateController(robot, con, s.joint_reference, fref, hg, T,
                                tachometer=lambda: s.tacho[k_now[0]].copy())
    elif kind_c == "backward_difference":
        c = BackwardDifferenceController(robot, con, s.joint_reference, fref, hg, T, qdot0=qdot0)
    else:
        c = DirtyDerivativeController(robot, con, s.joint_reference, fref, hg, T, cutoff_hz=cutoff, qdot0=qdot0)
    alpha = math.exp(-2 * math.pi * cutoff * T)
    dF = np.zeros(m)
    v_filt = qdot0.copy()
    for k, t in enumerate(s.t):
        k_now[0] = k
        q, f = s.q[k], s.f[k]
        if kind_c == "full_state":
            v = s.tacho[k]
        elif k == 0:
            v = qdot0
        elif kind_c == "backward_difference":
            v = (q - s.q[k - 1]) / T
        else:
            v_filt = alpha * v_filt + (1 - alpha) * (q - s.q[k - 1]) / T
            v = v_filt
        q_d, qdot_d, qddot_d = s.ref[t]
        lam_d = s.lam_d[t] if m else np.zeros(0)
        dlam = f - lam_d if m else np.zeros(0)
        qdot_r, qddot_r, tau = oracle_law(o, gains, q, q, v, v, q_d, qdot_d, qddot_d, lam_d, dlam, dF)
        tau_c = c.update(t, q.copy(), f.copy())
        close(tau_c, tau, f"{kind_c}/{name} k={k} tau (22)")
        close(c.qdot_r, qdot_r, f"{kind_c}/{name} k={k} qdot_r (9)")
        close(c.qddot_r_hat, qddot_r, f"{kind_c}/{name} k={k} qddot_r_hat (19)")
        close(c.qdot_o, v, f"{kind_c}/{name} k={k} velocity estimate")
        if m:
            close(c.delta_F, dF, f"{kind_c}/{name} k={k} delta_F (11)")
            assert k == 0 or np.all(np.abs(dF) > 1e-3)
        dF = dF + T * dlam
