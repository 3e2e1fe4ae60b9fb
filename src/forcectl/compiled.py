"""A compiled (Numba) path for the two hot loops: the rigid plant's RK4 step and the m = 1 update
of the paper's controller. Same equations as the Pinocchio path beside them, to round-off.

Why: a 7 ms sample of the A465 reference costs 28 constrained-dynamics evaluations (7 RK4 steps of
1 ms, 4 stages each) and one controller update. Each Pinocchio call is 1–4 µs of compiled work, but
from Python every one of them, and every small NumPy operation around them (~170 ``dot`` calls
per sample), costs its interpreter overhead; profiling (cProfile, per-call timings in
``benchmarks/speed.py``) puts ≈ 80 % of a sample in ``RigidContactPlant._accel``/``step`` and most of
that in overhead, not arithmetic. Here a whole ``step`` (all RK4 stages) and a whole controller
update are one call each into machine code.

What is compiled, for a serial chain of revolute joints (``RX``/``RY``/``RZ``/unaligned; every
other model keeps the Pinocchio path):

* Newton–Euler (RNEA) in the world frame, with the base acceleration −g for gravity and the
  reflected motor inertia (armature) on the joint accelerations — τ = H q̈ + C(q, q̇)q̇ + g;
  H column by column from RNEA with q̇ = 0, g = 0 (so H includes the armature, as Pinocchio's);
* the contact point x(q), its Jacobian J_x (LOCAL_WORLD_ALIGNED, linear rows) and J̇_x[w]
  (the time derivative of J_x along the joint velocity w, column j:
  (ω_j × z_j) × (x − o_j) + z_j × (ẋ − ȯ_j));
* the surface ψ, ∇ψ, ∇²ψ of a plane or a sphere (the m = 1 surfaces); the constrained dynamics
  as the rigid plant's KKT system, λ = −(γ_p + j·a₀)/(j H⁻¹ jᵀ), q̈ = a₀ + H⁻¹jᵀλ with
  a₀ = H⁻¹(τ − Dq̇ − τ_c − Cq̇ − g) (one Cholesky factorisation), and RK4 exactly as
  :meth:`forcectl.plants.rigid.RigidContactPlant.step`;
* the m = 1 branch of :meth:`forcectl.control.hybrid_observer.HybridObserverController.update`
  term by term ((9), (19), (22), (26)).

The pure-Python path (Pinocchio) stays, and is what runs when Numba is not installed or
``FORCECTL_COMPILED=0``; ``tests/test_compiled.py`` checks both give the same numbers (1e-12 per
evaluation, 1e-9 relative over a closed-loop run). Numba compiles once per machine (``cache=True``,
a few seconds) and loads from its cache afterwards.
"""
from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

__all__ = ["available", "ChainParams", "chain_params", "surface_params"]

try:  # pragma: no cover - exercised by whichever environment runs the tests
    if os.environ.get("FORCECTL_COMPILED", "1").strip().lower() in ("0", "false", "no", "off"):
        raise ImportError("disabled by FORCECTL_COMPILED")
    import numba as _nb

    njit = _nb.njit(cache=True, fastmath=False, nogil=True)
    _AVAILABLE = True
except ImportError:  # the pure-Python path only
    _nb = None
    _AVAILABLE = False

    def njit(f):  # type: ignore[no-redef]
        return f


def available() -> bool:
    """True when the compiled path can be used (Numba installed, not disabled)."""
    return _AVAILABLE


# ----------------------------------------------------------------------------- model extraction
class ChainParams:
    """The arrays the kernels need of a :class:`~forcectl.robot.RobotModel` (a serial revolute chain)."""

    def __init__(self, R0, p0, axis, mass, com, Ic, armature, gravity, Rf, pf, fjoint) -> None:
        self.R0, self.p0, self.axis = R0, p0, axis
        self.mass, self.com, self.Ic = mass, com, Ic
        self.armature, self.gravity = armature, gravity
        self.Rf, self.pf, self.fjoint = Rf, pf, fjoint

    def args(self) -> tuple:
        return (self.R0, self.p0, self.axis, self.mass, self.com, self.Ic, self.armature, self.gravity,
                self.Rf, self.pf, self.fjoint)

    def refresh_inertias(self, robot: Any) -> None:
        """Re-read the mass, centre of mass, rotational inertia and armature of ``robot``'s bodies into
        these arrays, *in place* (so every tuple of :meth:`args` already handed out sees them).

        For a model whose inertial parameters were rewritten after this object was built (the
        adaptive variant writes its estimate θ̂ into the controller's model at every sample); the
        kinematics (placements, axes, frame) are not re-read.
        """
        m = robot.model
        for i in range(self.mass.shape[0]):
            Y = m.inertias[i + 1]
            self.mass[i] = Y.mass
            self.com[i] = Y.lever
            self.Ic[i] = Y.inertia
        self.armature[:] = m.armature


_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


def chain_params(robot: Any) -> ChainParams | None:
    """The kernels' arrays of ``robot``, or None when it is not a serial chain of revolute joints."""
    if not _AVAILABLE:
        return None
    m = robot.model
    n = m.nv
    if m.nq != n or m.njoints != n + 1:
        return None
    R0 = np.zeros((n, 3, 3))
    p0 = np.zeros((n, 3))
    axis = np.zeros((n, 3))
    mass = np.zeros(n)
    com = np.zeros((n, 3))
    Ic = np.zeros((n, 3, 3))
    for i in range(1, n + 1):
        if m.parents[i] != i - 1:
            return None
        j = m.joints[i]
        name = j.shortname()
        if name in _AXES:
            ax = np.array(_AXES[name])
        elif name == "JointModelRevoluteUnaligned":
            ax = np.array(j.extract().axis, dtype=float).reshape(3)
        else:
            return None
        R0[i - 1] = m.jointPlacements[i].rotation
        p0[i - 1] = m.jointPlacements[i].translation
        axis[i - 1] = ax / np.linalg.norm(ax)
        Y = m.inertias[i]
        mass[i - 1] = Y.mass
        com[i - 1] = Y.lever
        Ic[i - 1] = Y.inertia
    f = m.frames[robot.frame_id]
    return ChainParams(R0, p0, axis, mass, com, Ic, np.array(m.armature, dtype=float).copy(),
                       np.array(m.gravity.linear, dtype=float).copy(), np.array(f.placement.rotation, dtype=float),
                       np.array(f.placement.translation, dtype=float), int(f.parentJoint) - 1)


def surface_params(surface: Any) -> np.ndarray | None:
    """[kind, ...] of a plane (kind 0: ∇ψ, ψ(0)) or a sphere (kind 1: c, ρ, sign); None otherwise."""
    from .surfaces import Plane, Sphere

    if isinstance(surface, Plane):
        g = np.asarray(surface.gradient(np.zeros(3)), dtype=float).reshape(3)
        return np.array([0.0, *g, float(np.asarray(surface.value(np.zeros(3))).reshape(-1)[0]), 0.0])
    if isinstance(surface, Sphere):
        return np.array([1.0, *surface.center, surface.radius, surface.sign])
    return None


# ----------------------------------------------------------------------------- kernels
# Written allocation-free and without BLAS calls (explicit loops over 3-vectors and the n joints):
# for these sizes a heap allocation or a BLAS dispatch costs more than the arithmetic around it.
# One workspace (:func:`_workspace`) is allocated per kernel call and reused by every stage.

@njit
def _workspace(n):
    return (np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3, 3)),
            np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3)), np.eye(3), np.zeros(3),  # Rw o z c Iw x Rj Rq eye 0
            np.zeros((8, 3)), np.zeros((n, 3)), np.zeros((n, 3)),  # RNEA scratch, f, nn
            np.zeros((n, n)), np.zeros((n, n)), np.zeros(n), np.zeros(n),  # H, L, e_k, zeros(n)
            np.zeros((3, n)), np.zeros((3, n)), np.zeros((4, 3)),  # J_x, dJ_x, Jacobian scratch
            np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),  # b, a0, H^-1 j, j, column
            np.zeros(3), np.zeros((3, 3)), np.zeros(3))  # ∇ψ, ∇²ψ, gravity off


@njit
def _cross_to(a, b, out):
    o0 = a[1] * b[2] - a[2] * b[1]
    o1 = a[2] * b[0] - a[0] * b[2]
    o2 = a[0] * b[1] - a[1] * b[0]
    out[0] = o0
    out[1] = o1
    out[2] = o2


@njit
def _rot_to(axis, angle, R):
    """Rotation about a unit axis (Rodrigues) into R."""
    x, y, z = axis[0], axis[1], axis[2]
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    R[0, 0] = c + x * x * C
    R[0, 1] = x * y * C - z * s
    R[0, 2] = x * z * C + y * s
    R[1, 0] = y * x * C + z * s
    R[1, 1] = c + y * y * C
    R[1, 2] = y * z * C - x * s
    R[2, 0] = z * x * C - y * s
    R[2, 1] = z * y * C + x * s
    R[2, 2] = c + z * z * C


@njit
def _kinematics(q, R0, p0, axis, com, Ic, pf, fjoint, ws):
    """World rotations, joint origins o, axes z, centres of mass c, world inertias Iw, contact point x."""
    Rw, o, z, c, Iw, x, Rj, Rq, eye, zero3 = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], ws[6], ws[7], ws[8], ws[9]
    n = q.shape[0]
    for i in range(n):
        Rp = eye if i == 0 else Rw[i - 1]
        op = zero3 if i == 0 else o[i - 1]
        for r in range(3):
            for k in range(3):
                Rj[r, k] = Rp[r, 0] * R0[i, 0, k] + Rp[r, 1] * R0[i, 1, k] + Rp[r, 2] * R0[i, 2, k]
        for r in range(3):
            o[i, r] = op[r] + Rp[r, 0] * p0[i, 0] + Rp[r, 1] * p0[i, 1] + Rp[r, 2] * p0[i, 2]
            z[i, r] = Rj[r, 0] * axis[i, 0] + Rj[r, 1] * axis[i, 1] + Rj[r, 2] * axis[i, 2]
        _rot_to(axis[i], q[i], Rq)
        for r in range(3):
            for k in range(3):
                Rw[i, r, k] = Rj[r, 0] * Rq[0, k] + Rj[r, 1] * Rq[1, k] + Rj[r, 2] * Rq[2, k]
        for r in range(3):
            c[i, r] = Rw[i, r, 0] * com[i, 0] + Rw[i, r, 1] * com[i, 1] + Rw[i, r, 2] * com[i, 2]
        for r in range(3):  # Rq ← Rw Ic, then Iw = Rq Rwᵀ
            for k in range(3):
                Rq[r, k] = Rw[i, r, 0] * Ic[i, 0, k] + Rw[i, r, 1] * Ic[i, 1, k] + Rw[i, r, 2] * Ic[i, 2, k]
        for r in range(3):
            for k in range(3):
                Iw[i, r, k] = Rq[r, 0] * Rw[i, k, 0] + Rq[r, 1] * Rw[i, k, 1] + Rq[r, 2] * Rw[i, k, 2]
    for r in range(3):
        x[r] = o[fjoint, r] + Rw[fjoint, r, 0] * pf[0] + Rw[fjoint, r, 1] * pf[1] + Rw[fjoint, r, 2] * pf[2]


@njit
def _rnea(v, a, mass, armature, g, ws, tau):
    """τ = H(q)a + C(q, v)v + g(q) into ``tau`` (g: the gravity vector; zero for H columns), armature
    included; world-frame Newton–Euler with the base acceleration −g."""
    o, z, c, Iw = ws[1], ws[2], ws[3], ws[4]
    s3, f, nn = ws[10], ws[11], ws[12]
    w, dw, acc, r, t1, t2, F, N = s3[0], s3[1], s3[2], s3[3], s3[4], s3[5], s3[6], s3[7]
    n = v.shape[0]
    for k in range(3):
        w[k] = 0.0
        dw[k] = 0.0
        acc[k] = -g[k]
    for i in range(n):
        if i > 0:  # origin acceleration of body i from its parent's motion
            for k in range(3):
                r[k] = o[i, k] - o[i - 1, k]
            _cross_to(dw, r, t1)
            _cross_to(w, r, t2)
            _cross_to(w, t2, r)
            for k in range(3):
                acc[k] += t1[k] + r[k]
        for k in range(3):
            t1[k] = z[i, k] * v[i]
        _cross_to(w, t1, t2)
        for k in range(3):
            dw[k] += z[i, k] * a[i] + t2[k]
            w[k] += t1[k]
        ci = c[i]
        _cross_to(dw, ci, t1)
        _cross_to(w, ci, t2)
        _cross_to(w, t2, r)
        for k in range(3):
            f[i, k] = mass[i] * (acc[k] + t1[k] + r[k])
        for k in range(3):
            t1[k] = Iw[i, k, 0] * w[0] + Iw[i, k, 1] * w[1] + Iw[i, k, 2] * w[2]
        _cross_to(w, t1, t2)
        for k in range(3):
            nn[i, k] = Iw[i, k, 0] * dw[0] + Iw[i, k, 1] * dw[1] + Iw[i, k, 2] * dw[2] + t2[k]
    for k in range(3):
        F[k] = 0.0
        N[k] = 0.0
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            for k in range(3):
                r[k] = o[i + 1, k] - o[i, k]
            _cross_to(r, F, t1)
            for k in range(3):
                N[k] += t1[k]
        _cross_to(c[i], f[i], t1)
        for k in range(3):
            N[k] += nn[i, k] + t1[k]
            F[k] += f[i, k]
        tau[i] = z[i, 0] * N[0] + z[i, 1] * N[1] + z[i, 2] * N[2] + armature[i] * a[i]


@njit
def _mass_matrix(mass, armature, ws):
    """H(q) (armature included) column by column: RNEA with v = 0, g = 0, a = e_k; symmetrised."""
    H, e, zn, col, g0 = ws[13], ws[15], ws[16], ws[24], ws[27]
    n = H.shape[0]
    for k in range(n):
        for i in range(n):
            e[i] = 0.0
        e[k] = 1.0
        _rnea(zn, e, mass, armature, g0, ws, col)
        for i in range(n):
            H[i, k] = col[i]
    for i in range(n):
        for k in range(i):
            s = 0.5 * (H[i, k] + H[k, i])
            H[i, k] = s
            H[k, i] = s


@njit
def _jacobians(w, fjoint, ws):
    """J_x and J̇_x[w] (3×n, world-aligned) of the contact point into ws[17], ws[18]."""
    o, z, x = ws[1], ws[2], ws[5]
    J, dJ, s = ws[17], ws[18], ws[19]
    xdot, om, odot, t = s[0], s[1], s[2], s[3]
    n = z.shape[0]
    for j in range(n):
        for k in range(3):
            J[k, j] = 0.0
            dJ[k, j] = 0.0
    for j in range(fjoint + 1):
        for k in range(3):
            t[k] = x[k] - o[j, k]
        _cross_to(z[j], t, xdot)
        for k in range(3):
            J[k, j] = xdot[k]
    for k in range(3):
        xdot[k] = 0.0
        om[k] = 0.0
        odot[k] = 0.0
        for j in range(n):
            xdot[k] += J[k, j] * w[j]
    for j in range(fjoint + 1):
        if j > 0:
            for k in range(3):
                t[k] = o[j, k] - o[j - 1, k]
            _cross_to(om, t, t)
            for k in range(3):
                odot[k] += t[k]
        for k in range(3):
            om[k] += z[j, k] * w[j]
        # column j: (ω_j × z_j) × (x − o_j) + z_j × (ẋ − ȯ_j)
        _cross_to(om, z[j], t)
        a0 = t[1] * (x[2] - o[j, 2]) - t[2] * (x[1] - o[j, 1])
        a1 = t[2] * (x[0] - o[j, 0]) - t[0] * (x[2] - o[j, 2])
        a2 = t[0] * (x[1] - o[j, 1]) - t[1] * (x[0] - o[j, 0])
        for k in range(3):
            t[k] = xdot[k] - odot[k]
        _cross_to(z[j], t, t)
        dJ[0, j] = a0 + t[0]
        dJ[1, j] = a1 + t[1]
        dJ[2, j] = a2 + t[2]
    return xdot


@njit
def _surface(sp, x, ws):
    """ψ(x); ∇ψ into ws[25], ∇²ψ into ws[26] (a plane: sp[0] = 0; a sphere: sp[0] = 1)."""
    G, Hs = ws[25], ws[26]
    if sp[0] == 0.0:
        for k in range(3):
            G[k] = sp[1 + k]
            for i in range(3):
                Hs[k, i] = 0.0
        return G[0] * x[0] + G[1] * x[1] + G[2] * x[2] + sp[4]
    d0, d1, d2 = x[0] - sp[1], x[1] - sp[2], x[2] - sp[3]
    r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    s = sp[5]
    u = (d0 / r, d1 / r, d2 / r)
    for i in range(3):
        G[i] = s * u[i]
        for k in range(3):
            Hs[i, k] = s * ((1.0 if i == k else 0.0) - u[i] * u[k]) / r
    return s * (r - sp[4])


@njit
def _cholesky(H, L):
    n = H.shape[0]
    for i in range(n):
        for k in range(i + 1):
            s = H[i, k]
            for p in range(k):
                s -= L[i, p] * L[k, p]
            L[i, k] = math.sqrt(s) if i == k else s / L[k, k]
        for k in range(i + 1, n):
            L[i, k] = 0.0


@njit
def _chol_solve(L, b, out):
    """out = H⁻¹b with H = LLᵀ (out may be b)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for p in range(i):
            s -= L[i, p] * out[p]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for p in range(i + 1, n):
            s -= L[p, i] * out[p]
        out[i] = s / L[i, i]


@njit
def _plant_accel(q, v, tau, D, Fc, veps, alpha, sp, R0, p0, axis, mass, com, Ic, armature, g, pf, fjoint, ws, qdd):
    """q̈ (into ``qdd``) and λ of the rigid plant's constrained dynamics (m = 1), as ``RigidContactPlant._accel``."""
    n = q.shape[0]
    _kinematics(q, R0, p0, axis, com, Ic, pf, fjoint, ws)
    H, L, b, a0, Hij, j = ws[13], ws[14], ws[20], ws[21], ws[22], ws[23]
    _mass_matrix(mass, armature, ws)
    _rnea(v, ws[16], mass, armature, g, ws, b)  # C q̇ + g (ws[16] = zeros(n))
    xdot = _jacobians(v, fjoint, ws)
    J, dJ = ws[17], ws[18]
    psi = _surface(sp, ws[5], ws)
    G, Hs = ws[25], ws[26]
    gamma = alpha * alpha * psi
    for k in range(3):
        dJv = 0.0
        for i in range(n):
            dJv += dJ[k, i] * v[i]
        gamma += G[k] * (dJv + 2.0 * alpha * xdot[k]) + xdot[k] * (Hs[k, 0] * xdot[0] + Hs[k, 1] * xdot[1]
                                                                   + Hs[k, 2] * xdot[2])
    for i in range(n):
        j[i] = G[0] * J[0, i] + G[1] * J[1, i] + G[2] * J[2, i]
        t = tau[i] - D[i] * v[i]
        if Fc.shape[0]:
            t -= Fc[i] * math.tanh(v[i] / veps)
        a0[i] = t - b[i]
        Hij[i] = j[i]
    _cholesky(H, L)
    _chol_solve(L, a0, a0)
    _chol_solve(L, Hij, Hij)
    ja0 = 0.0
    jHj = 0.0
    for i in range(n):
        ja0 += j[i] * a0[i]
        jHj += j[i] * Hij[i]
    lam = -(gamma + ja0) / jHj
    for i in range(n):
        qdd[i] = a0[i] + Hij[i] * lam
    return lam


@njit
def plant_accel(q, v, tau, D, Fc, veps, alpha, sp, R0, p0, axis, mass, com, Ic, armature, g, Rf, pf, fjoint):
    """(q̈, λ, x) of the rigid plant's constrained dynamics (m = 1) at (q, q̇) with torque τ."""
    ws = _workspace(q.shape[0])
    qdd = np.zeros(q.shape[0])
    lam = _plant_accel(q, v, tau, D, Fc, veps, alpha, sp, R0, p0, axis, mass, com, Ic, armature, g, pf, fjoint, ws,
                       qdd)
    return qdd, lam, ws[5].copy()


@njit
def plant_rk4(q, v, tau, nsteps, h, D, Fc, veps, alpha, sp, R0, p0, axis, mass, com, Ic, armature, g, Rf, pf,
              fjoint):
    """``nsteps`` RK4 steps of h with τ held, as ``RigidContactPlant.step`` (the same stage algebra)."""
    n = q.shape[0]
    ws = _workspace(n)
    q = q.copy()
    v = v.copy()
    a1, a2, a3, a4 = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    qs, vs = np.zeros(n), np.zeros(n)
    h2 = 0.5 * h
    w1, w2, wq = h / 6.0, h / 3.0, h * h / 6.0
    for _ in range(nsteps):
        _plant_accel(q, v, tau, D, Fc, veps, alpha, sp, R0, p0, axis, mass, com, Ic, armature, g, pf, fjoint, ws, a1)
        for i in range(n):
            vs[i] = v[i] + h2 * a1[i]
            qs[i] = q[i] + h2 * v[i]
        _plant_accel(qs, vs, tau, D, Fc, veps, alpha, sp, R0, p0, axis, mass, com, Ic, armature, g, pf, fjoint, ws,
                     a2)  # stage 2 at (q + h/2 v, v2)
        for i in range(n):
            qs[i] = q[i] + h2 * vs[i]  # q + h/2 v2
            vs[i] = v[i] + h2 * a2[i]  # v3
        _plant_accel(qs, vs, tau, D, Fc, veps, alpha, sp, R0, p0, axis, mass, com, Ic, armature, g, pf, fjoint, ws, a3)
        for i in range(n):
            qs[i] = q[i] + h * vs[i]  # q + h v3
            vs[i] = v[i] + h * a3[i]  # v4
        _plant_accel(qs, vs, tau, D, Fc, veps, alpha, sp, R0, p0, axis, mass, com, Ic, armature, g, pf, fjoint, ws, a4)
        for i in range(n):
            dv = w1 * a1[i] + w2 * a2[i] + w2 * a3[i] + w1 * a4[i]
            dq = wq * a1[i] + wq * a2[i] + wq * a3[i]
            q[i] = q[i] + h * v[i] + dq
            v[i] = v[i] + dv
    return q, v


@njit
def observer_update_m1(q, z, qdot_o, a, u, f_meas, lam_d, dF0, kdLam, KR, DKR, kf, beta, xi, sp, R0, p0, axis,
                       mass, com, Ic, armature, g, Rf, pf, fjoint):
    """The m = 1 branch of the paper's update: (τ (22), q̇_r (9), q̈̂_r (19), v̇_o (26), Δλ, J_φ (a row)).

    Term by term as ``HybridObserverController.update`` (fast branch); ``a``, ``u`` are
    q̇_d − Λ(q̂ − q_d) and q̈_d − Λ(q̇̂ − q̇_d).
    """
    n = q.shape[0]
    ws = _workspace(n)
    _kinematics(q, R0, p0, axis, com, Ic, pf, fjoint, ws)
    xdot = _jacobians(qdot_o, fjoint, ws)  # ẋ = J_x q̇_o
    J, dJ = ws[17], ws[18]
    psi = _surface(sp, ws[5], ws)
    G, Hs = ws[25], ws[26]
    Hx0 = Hs[0, 0] * xdot[0] + Hs[0, 1] * xdot[1] + Hs[0, 2] * xdot[2]
    Hx1 = Hs[1, 0] * xdot[0] + Hs[1, 1] * xdot[1] + Hs[1, 2] * xdot[2]
    Hx2 = Hs[2, 0] * xdot[0] + Hs[2, 1] * xdot[1] + Hs[2, 2] * xdot[2]
    j = np.zeros(n)
    jd = np.zeros(n)
    for i in range(n):
        j[i] = G[0] * J[0, i] + G[1] * J[1, i] + G[2] * J[2, i]
        jd[i] = (G[0] * dJ[0, i] + G[1] * dJ[1, i] + G[2] * dJ[2, i]) + (Hx0 * J[0, i] + Hx1 * J[1, i]
                                                                        + Hx2 * J[2, i])
    jj = ja = jqo = ju = jda = jdj = 0.0
    for i in range(n):
        jj += j[i] * j[i]
        ja += j[i] * a[i]
        jqo += j[i] * qdot_o[i]
        ju += j[i] * u[i]
        jda += jd[i] * a[i]
        jdj += jd[i] * j[i]
    iA = 1.0 / jj
    dl0 = f_meas - lam_d
    Ae = iA * (xi * dF0 - beta * psi - ja)
    c2 = iA * (xi * dl0 - beta * jqo - ju - jda - 2.0 * jdj * Ae)
    qdot_r = np.zeros(n)
    qddot_r = np.zeros(n)
    for i in range(n):
        qdot_r[i] = a[i] + Ae * j[i]
        qddot_r[i] = u[i] + Ae * jd[i] + c2 * j[i]
    tau = np.zeros(n)
    _rnea(qdot_r, qddot_r, mass, armature, g, ws, tau)
    fj = lam_d - kf * dF0
    for i in range(n):
        tau[i] = tau[i] + DKR[i] * qdot_r[i] - KR[i] * qdot_o[i] - fj * j[i]
    _mass_matrix(mass, armature, ws)
    H, L, Hij = ws[13], ws[14], ws[22]
    _cholesky(H, L)
    _chol_solve(L, j, Hij)
    vo_dot = np.zeros(n)
    kk = dl0 + kf * dF0
    for i in range(n):
        vo_dot[i] = qddot_r[i] + kdLam[i] * z[i] + kk * Hij[i]
    return tau, qdot_r, qddot_r, vo_dot, dl0, j


@njit
def observer_step_m1(q, qh, vo, q_d, qdot_d, qddot_d, f_meas, lam_d, dF0, T, Lam, Lkd, kd, kdLam, KR, DKR, kf, beta,
                     xi, sp, R0, p0, axis, mass, com, Ic, armature, g, Rf, pf, fjoint):
    """One whole m = 1 sample of the paper's controller, (6)–(26), as ``HybridObserverController.update``.

    Returns (z, q̇̂, q̇_o, q̇_r, q̈̂_r, τ, q̂ next, v_o next, Δλ, J_φ): z = q − q̂ (6), q̇̂ = v_o + (Λ + k_d)z (25),
    q̇_o = v_o + k_d z (16), a = q̇_d − Λ(q̂ − q_d), u = q̈_d − Λ(q̇̂ − q̇_d), then
    :func:`observer_update_m1`, and explicit Euler over T of (25)–(26).
    """
    n = q.shape[0]
    z = np.empty(n)
    qdot_hat = np.empty(n)
    qdot_o = np.empty(n)
    a = np.empty(n)
    u = np.empty(n)
    for i in range(n):
        z[i] = q[i] - qh[i]
        qdot_hat[i] = vo[i] + Lkd[i] * z[i]
        qdot_o[i] = vo[i] + kd * z[i]
        a[i] = qdot_d[i] - Lam[i] * (qh[i] - q_d[i])
        u[i] = qddot_d[i] - Lam[i] * (qdot_hat[i] - qdot_d[i])
    tau, qdot_r, qddot_r, vo_dot, dl0, j = observer_update_m1(q, z, qdot_o, a, u, f_meas, lam_d, dF0, kdLam, KR, DKR,
                                                           kf, beta, xi, sp, R0, p0, axis, mass, com, Ic, armature,
                                                           g, Rf, pf, fjoint)
    qh_next = np.empty(n)
    vo_next = np.empty(n)
    for i in range(n):
        qh_next[i] = qh[i] + T * qdot_hat[i]
        vo_next[i] = vo[i] + T * vo_dot[i]
    return z, qdot_hat, qdot_o, qdot_r, qddot_r, tau, qh_next, vo_next, dl0, j
