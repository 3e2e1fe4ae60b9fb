"""The adaptive controller's compiled update (forcectl.kernels.adaptive_update, issue 25) against its NumPy path.

The kernel does what :meth:`AdaptiveHybridObserverController.update` does after the inner law, in the
order NumPy's BLAS and einsum kernels evaluate it (the comment above ``adaptive_update`` in
``forcectl/kernels.py``), so on the 3-joint A465 the two paths give the same numbers bit for bit: the same
closed-loop run computed both ways has identical τ, q, λ, θ̂, μ̂ and inner-kernel inertias at every
sample, in contact and in free motion, for every ``force_component``, both ``coulomb_on`` and ``subspace``
values, with and without the dead zone and μ̂, on a plane and on a sphere, with the projection clipping
eigenvalues and boxes. (The bit identity relies on OpenBLAS's Haswell/Zen kernels and NumPy's SSE2 einsum,
what the development machine runs; another BLAS build may sum in another order, so the tests assert agreement
to round-off — θ̂, μ̂ and the inertias within 1e-11 of their scale, τ, q, λ within 1e-10 — which bit identity
meets and a wrong term does not; with 4 or more joints the kernel's sums are plain left-to-right ones, checked
on the UR5 the same way.)
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from forcectl import kernels as K
from forcectl.model.inertia import pseudo_inertia
from forcectl.scenario import load_scenario
from forcectl.sim.experiment import build

pytestmark = pytest.mark.skipif(not K.available(), reason="numba not installed (the pure-Python path runs)")

# the test bed on a short timeline: 1 s of free-motion approach, the switch to the wall at 1.5 s, 0.6 s on it
SHORT = ["reference.t_i=1.5", "reference.t_f=10", "approach.duration=1", "timing.t_end=2.1",
         "controller.type=hybrid_observer_adaptive"]
A = "controller.adaptation."


def _close(a: np.ndarray, b: np.ndarray, rel: float) -> bool:
    """``a`` and ``b`` agree within ``rel`` of ``a``'s scale (bit identity passes; a wrong term does not)."""
    return bool(np.abs(a - b).max() <= rel * max(np.abs(a).max(), 1e-300))


def _run(scenario: str, over: list[str], compiled: bool):
    exp = build(load_scenario(scenario, over))
    ctrl = exp.controller
    ctrl.compiled_update = compiled
    rows, clipped = [], [0]
    update = ctrl.update

    def record(t, q, f):
        tau = update(t, q, f)
        p = ctrl.params
        rows.append(np.concatenate([ctrl.theta, [ctrl.mu_hat], ctrl.inner._kC]))
        w = np.linalg.eigvalsh(pseudo_inertia(p.split()["inertial"]))
        lo, hi = p.eig_lo[:, None], p.eig_hi[:, None]
        jp = np.stack([p.split()[k] for k in ("armature", "viscous", "coulomb")], axis=1)
        if np.any(np.abs(w - lo) <= 1e-12 * hi) or np.any(np.abs(w - hi) <= 1e-12 * hi) or np.any(jp == 0.0) \
                or np.any(jp == p.joint_max):
            clipped[0] += 1
        return tau

    ctrl.update = record
    res = exp.simulate()
    return res, np.array(rows), clipped[0], ctrl


MODES = [
    [],  # the defaults: inertial_removed, μ̂, the quantisation dead zone, relative gains
    [A + "force_component=removed", A + "inertial_gain=uniform"],
    [A + "force_component=friction_removed", A + "coulomb_on=desired"],
    [A + "force_component=kept", A + "subspace=full", A + "gamma_contact=0"],
    [A + "in_free_motion=true", A + "dead_zone=0"],
]


@pytest.mark.parametrize("over", MODES, ids=["defaults", "removed", "friction_removed", "kept", "free_motion"])
def test_compiled_adaptive_update_equals_the_numpy_path_on_the_a465(over):
    """Each mode on the test bed (compliant wall, sensors, friction): the compiled and the NumPy update give the
    same τ, q, λ (closed loop), θ̂, μ̂ and the inner kernel's inertias at every sample (bit for bit on OpenBLAS's
    Haswell/Zen kernels; asserted to round-off); the estimate
    moved and the projection was active (an eigenvalue or a box at its bound) on many samples."""
    (ra, ta, ca, cpy), (rb, tb, cb, ccomp) = (_run("a465-testbed", SHORT + over, f) for f in (False, True))
    assert not cpy.compiled_update and ccomp.compiled_update
    assert _close(ta, tb, 1e-11), ("first differing sample", int(np.argmax(np.any(ta != tb, axis=1))))
    for key in ("tau", "q", "lambda"):
        assert _close(ra[key], rb[key], 1e-10), (key, np.abs(ra[key] - rb[key]).max())
    n = cpy.params.n
    assert np.abs(tb[-1, :13 * n] - tb[0, :13 * n]).max() > 1e-2  # θ̂ adapted
    assert abs(ca - cb) <= 2 and cb > 50, (ca, cb)  # the projection's bounds were reached (a tie may flip)
    if "in_free_motion=true" in " ".join(over):
        k_free = int(np.argmax(ra["lambda"][:, 0] != 0)) if np.any(ra["lambda"] != 0) else len(tb)
        assert np.abs(tb[k_free // 2, :13 * n] - tb[0, :13 * n]).max() > 0  # adapted already in free motion
    else:
        assert ccomp.mu_hat > 0 or "gamma_contact=0" in " ".join(over)


def test_compiled_adaptive_update_on_a_sphere_equals_the_numpy_path():
    """The A465 inside a sphere (a465-bowl, rigid, m = 1, the gradient changes with x): to round-off."""
    over = ["controller.type=hybrid_observer_adaptive", "timing.t_end=16"]
    (ra, ta, _, _), (rb, tb, _, _) = (_run("a465-bowl", over, f) for f in (False, True))
    assert _close(ta, tb, 1e-11) and _close(ra["tau"], rb["tau"], 1e-10)
    assert np.abs(tb[-1, :39] - tb[0, :39]).max() > 1e-2


def test_compiled_adaptive_update_on_six_joints_equals_to_round_off():
    """The UR5 (n = 6: OpenBLAS's AVX2 kernels sum in an order the kernel does not reproduce): θ̂, μ̂ within 1e-11
    of their scale and τ within 1e-10 of its scale over 0.5 s of closed loop on the wall."""
    over = ["controller.type=hybrid_observer_adaptive", "timing.t_end=2.5"]
    (ra, ta, _, _), (rb, tb, _, _) = (_run("ur5-table-testbed", over, f) for f in (False, True))
    assert np.abs(ta - tb).max() <= 1e-11 * np.abs(ta).max()
    assert np.abs(ra["tau"] - rb["tau"]).max() <= 1e-10 * np.abs(ra["tau"]).max()
    assert np.abs(tb[-1, :78] - tb[0, :78]).max() > 1e-3


def test_kernel_inertias_equal_pinocchios(rng):
    """The inertias the kernel packs for the inner law from θ̂ (mass, c = h/m, I_c) are those of
    ``pin.Inertia.FromDynamicParameters``, bit for bit, for random physically consistent bodies."""
    n = 1
    C = np.zeros(29 * n + 7)
    _, _, _, cm, ccom, cIc, _, _, _, _ = K._clay(n)
    for _ in range(200):
        M = rng.standard_normal((3, 3))
        Y = pin.Inertia(rng.uniform(0.1, 10), 0.2 * rng.standard_normal(3), M @ M.T + 0.1 * np.eye(3))
        th = Y.toDynamicParameters() * (1 + 1e-3 * rng.standard_normal(10))
        K._ad_inertia(th, 0, C, cm, ccom, cIc, 0)
        Z = pin.Inertia.FromDynamicParameters(th)
        assert C[cm] == Z.mass and np.array_equal(C[ccom:ccom + 3], Z.lever)
        assert np.array_equal(C[cIc:cIc + 9].reshape(3, 3), Z.inertia)


def test_two_constraints_keep_the_numpy_path():
    """m = 2 (a465-groove) is not compiled: the update takes the NumPy path and gives its numbers."""
    over = ["controller.type=hybrid_observer_adaptive", "timing.t_end=0.3"]
    (ra, ta, _, _), (rb, tb, _, c) = (_run("a465-groove", over, f) for f in (False, True))
    assert c.inner.m == 2 and c.compiled_update
    assert np.array_equal(ta, tb) and np.array_equal(ra["tau"], rb["tau"])
