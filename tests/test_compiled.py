"""The compiled kernels (forcectl.kernels, issue 10 part 5) give the numbers of the Pinocchio path.

Per evaluation against Pinocchio itself (RNEA, H, x, J_x, J̇_x, the constrained dynamics and λ), the
controller's compiled sample against its pure-Python branch, and a closed-loop run of the A465
reference computed both ways in this test: every logged signal within 1e-9 of its column's scale.
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from forcectl import kernels as C
from forcectl.sim.experiment import build
from forcectl.plants.rigid import RigidContactPlant
from forcectl.scenario import load_scenario
from forcectl.task.surfaces import Constraint, Plane, Sphere

pytestmark = pytest.mark.skipif(not C.available(), reason="numba not installed (the pure-Python path runs)")
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_SPHERE = "surface={type: sphere, center: [0.826, 0.0, 0.535], radius: 0.206155281280883, outside: true}"


def test_kernels_equal_pinocchio(a465, rng):
    """RNEA (armature included), H, x, J_x and J̇_x[w] at random states: 1e-13 of their scale."""
    P = C.chain_params(a465).packed()
    m, d = a465.model, a465.model.createData()
    for _ in range(20):
        q, v, a = rng.uniform(-2, 2, 3), rng.standard_normal(3), rng.standard_normal(3)
        x, tau, H_c, J_c, dJ_c = C.chain_terms(q, v, a, P)
        assert np.allclose(x, a465.contact_point(q), rtol=0, atol=1e-14)
        ref = pin.rnea(m, d, q, v, a)
        assert np.allclose(tau, ref, rtol=0, atol=1e-13 * np.abs(ref).max())
        H = pin.crba(m, d, q)
        assert np.allclose(H_c, 0.5 * (H + H.T), rtol=0, atol=1e-14 * np.abs(H).max())
        pin.computeJointJacobiansTimeVariation(m, d, q, v)
        pin.updateFramePlacements(m, d)
        J = pin.getFrameJacobian(m, d, a465.frame_id, _LWA)[:3]
        dJ = pin.getFrameJacobianTimeVariation(m, d, a465.frame_id, _LWA)[:3]
        assert np.allclose(J_c, J, rtol=0, atol=1e-14)
        assert np.allclose(dJ_c, dJ, rtol=0, atol=1e-13 * max(1.0, np.abs(dJ).max()))


@pytest.mark.parametrize("surface_kind", ["plane", "sphere"])
@pytest.mark.parametrize("coulomb", [False, True])
def test_plant_kernel_equals_pinocchio_kkt(a465, rng, surface_kind, coulomb):
    """q̈ and λ of the compiled dynamics equal the Pinocchio KKT path (1e-12 of their scale); seven
    RK4 steps of each from the same state agree to 1e-12."""
    q0 = np.array([0.1, 0.6, 0.9])
    x0 = a465.contact_point(q0)
    surf = Plane([-1.0, 0.0, 0.0], x0) if surface_kind == "plane" else Sphere(x0 + [0.1, 0.0, 0.0], 0.1)
    fast = RigidContactPlant(a465, Constraint(a465, surf), q0, coulomb=coulomb)
    slow = RigidContactPlant(a465, Constraint(a465, surf), q0, coulomb=coulomb, compiled=False)
    assert fast._kargs is not None and slow._kargs is None
    for _ in range(10):
        q, v, tau = q0 + 0.05 * rng.standard_normal(3), rng.standard_normal(3), 5 * rng.standard_normal(3)
        a_ref = slow._accel(q, v, tau)
        lam_ref = float(slow._d.lambda_c[0])
        a_c, lam_c, x_c = C.plant_accel(q, v, tau, *fast._kargs)
        assert np.allclose(a_c, a_ref, rtol=0, atol=1e-12 * np.abs(a_ref).max())
        assert lam_c == pytest.approx(lam_ref, rel=1e-12, abs=1e-12)
        assert np.allclose(x_c, a465.contact_point(q), atol=1e-14)
    tau = np.array([1.0, -2.0, 0.5])
    fast.step(tau, 0.007)
    slow.step(tau, 0.007)
    assert np.allclose(fast.q, slow.q, rtol=0, atol=1e-13)
    assert np.allclose(fast.qdot, slow.qdot, rtol=0, atol=1e-12)
    assert np.allclose(fast.lam, slow.lam, rtol=1e-12)


def _max_rel(a, b) -> dict[str, float]:
    """max |a − b| / (column scale) per signal (columns that are identically zero: absolute)."""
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


@pytest.mark.parametrize("surface", ["plane", "sphere"])
def test_closed_loop_compiled_equals_pure_python(surface):
    """The A465 reference (1.4 s, 200 samples) run compiled and on the pure-Python path in this test:
    every signal within 1e-9 of its column scale; the drift φ (≈ 1e-13 m, round-off of ψ(x) at
    x ≈ 0.6 m) within 1e-14 m, a few ulps of the coordinates it is computed from; the tangential
    force F_t of the frictionless wall (≈ 1e-14 N, round-off) within 1e-9 of the scale of the force F."""
    ov = ["timing.t_end=16.4"] + ([_SPHERE] if surface == "sphere" else [])
    sc = load_scenario("a465-paper", ov)
    fast = build(sc)
    slow = build(sc)
    slow.plant._kargs = None
    slow.controller.compiled = False
    assert fast.plant._kargs is not None and fast.controller.compiled
    a, b = fast.simulate(), slow.simulate()
    assert len(a.t) == len(b.t) == 201
    rel = _max_rel(a, b)
    phi_abs = float(np.max(np.abs(a["phi"] - b["phi"])))
    rel.pop("phi")
    if "F_t" in rel:
        ft = float(np.max(np.abs(a["F_t"] - b["F_t"])))
        assert ft <= 1e-9 * float(np.max(np.abs(b["F"]))), ft
        rel.pop("F_t")
    assert max(rel.values()) <= 1e-9, rel
    assert phi_abs <= 1e-14, phi_abs
    for key in ("tau", "qhat", "lambda"):  # and in practice far below: round-off
        assert rel[key] < 1e-11, (key, rel[key])


def test_the_pure_python_fallback_when_disabled():
    """FORCECTL_COMPILED=0: no kernel is used, and the run gives the compiled run's numbers (1e-9)."""
    code = ("import json; from forcectl import compiled; from forcectl.sim.experiment import build, run;"
            "from forcectl.scenario import load_scenario;"
            "sc = load_scenario('a465-paper', ['timing.t_end=15.7']); e = build(sc);"
            "r = run(scenario=sc, figures=False);"
            "print(json.dumps([compiled.available(), e.plant._kargs is None, e.controller.compiled,"
            " r.metrics['rms_delta_lambda'], r.metrics['rms_z']]))")
    env = dict(os.environ, FORCECTL_COMPILED="0")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    import json

    avail, no_plant_kernel, ctrl_compiled, dl, z = json.loads(out.stdout.strip().splitlines()[-1])
    assert (avail, no_plant_kernel, ctrl_compiled) == (False, True, False)
    from forcectl.sim.experiment import run

    r = run(scenario=load_scenario("a465-paper", ["timing.t_end=15.7"]), figures=False)
    assert r.metrics["rms_delta_lambda"] == pytest.approx(dl, rel=1e-9)
    assert r.metrics["rms_z"] == pytest.approx(z, rel=1e-9)
