"""Each numerical method checked by its own property (issue 14, §2).

- plant integrators by their convergence order: halving h divides the error by ≈ 2⁴ (RK4);
- event times to the sample: a contact is timed inside the plant step that holds the crossing and
  within O(h²) of it; a scheduled switch acts at the first sample t_k ≥ t_switch, not one early or late;
- the MuJoCo plant's contact force on a wall that is not axis-aligned is λ along −n;
- sensor noise streams are reproducible (same seed) and independent (one sensor's noise does not
  shift another's stream; the streams are uncorrelated);
- every validator at its bound (radius 0, period 0, T = 0, t_end = t_start, ...): the bound itself
  rejected with the key named, the nearest valid value accepted;
- the defaults of the schema equal the defaults of the objects they build.
"""
from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from forcectl.errors import ModelError, ScenarioError
from forcectl.sim.loop import Limits, Switch, simulate
from forcectl.plants.base import substeps
from forcectl.plants.compliant import CompliantContactPlant
from forcectl.plants.rigid import RigidContactPlant
from forcectl.scenario import load_scenario
from forcectl.plants.sensors import make_sensor_suite
from forcectl.task.surfaces import Constraint, Plane, Sphere

START = np.array([0.626, 0.0, 0.585])
WALL = Plane([-1.0, 0.0, 0.0], [0.626, 0.0, 0.0])


# ------------------------------------------------------------------------------------ convergence order
def _observed_orders(make, tau, span, hs):
    """log2(e(h)/e(h/2)) of the final state over ``span`` s against a run at the smallest h / 4."""
    def final(h):
        p = make(h)
        p.step(tau, span)
        return np.concatenate([p.q, p.qdot])

    ref = final(hs[-1] / 4)
    errs = [float(np.linalg.norm(final(h) - ref)) for h in hs]
    return [math.log2(a / b) for a, b in zip(errs[:-1], errs[1:])], errs


def test_rigid_plant_rk4_is_fourth_order(a465, rng):
    """On the paper's wall with a tangential start velocity and a non-equilibrium torque."""
    con = Constraint(a465, WALL)
    q0 = a465.inverse_kinematics(START)
    P = con.projector(q0)
    qd0 = P @ np.array([0.4, -0.3, 0.5])
    tau = a465.gravity(q0) + np.array([1.5, -2.0, 1.0]) - con.jacobian(q0).T @ np.array([30.0])

    def make(h):
        return RigidContactPlant(a465, con, q0, qd0, h=h, baumgarte=20.0)

    orders, errs = _observed_orders(make, tau, 0.064, [8e-3, 4e-3, 2e-3])
    assert errs[-1] > 1e-13  # still above round-off: the ratios measure truncation
    assert all(3.6 < p < 4.4 for p in orders), (orders, errs)


def test_compliant_plant_rk4_is_fourth_order_in_free_space(a465, rng):
    """Away from the wall (smooth dynamics), with viscous and Coulomb friction on."""
    con = Constraint(a465, WALL)
    q0 = a465.inverse_kinematics(START - np.array([0.1, 0.0, 0.0]))
    tau = a465.gravity(q0) + np.array([2.0, -1.0, 1.5])

    def make(h):
        return CompliantContactPlant(a465, con, q0, np.array([0.3, 0.2, -0.4]), h=h, coulomb=True,
                                     coulomb_velocity=0.5)

    orders, errs = _observed_orders(make, tau, 0.128, [1.6e-2, 8e-3, 4e-3])
    assert errs[-1] > 1e-13
    assert all(3.6 < p < 4.4 for p in orders), (orders, errs)


# ------------------------------------------------------------------------------------ event times
def test_contact_event_is_timed_inside_its_step(a465):
    """contact_made lies in the plant step holding the crossing, within 1 % of h of the crossing time
    found from a run at h/64 (linear interpolation of φ is O(h²))."""
    con = Constraint(a465, WALL)
    q0 = a465.inverse_kinematics(START - np.array([0.004, 0.0, 0.0]))
    J = a465.contact_jacobian(q0)
    qd0 = np.linalg.solve(J, np.array([0.15, 0.0, 0.0]))  # 0.15 m/s toward the wall
    tau = a465.gravity(q0)
    h = 1e-3

    def crossing(hh):
        p = CompliantContactPlant(a465, con, q0, qd0, h=hh, stiffness=1e5, damping=50.0, friction=0.0)
        phis, ts = [float(p.truth().phi[0])], [p.t]
        while phis[-1] > 0:
            p.step(tau, hh)
            phis.append(float(p.truth().phi[0]))
            ts.append(p.t)
        a, b = phis[-2], phis[-1]
        return ts[-2] + hh * a / (a - b)

    t_true = crossing(h / 64)
    plant = CompliantContactPlant(a465, con, q0, qd0, h=h, stiffness=1e5, damping=50.0, friction=0.0)
    for _ in range(10):
        plant.step(tau, 0.007)  # seven substeps per call: the event is found inside a call, not at its end
    made = [e for e in plant.events if e.kind == "contact_made"]
    assert len(made) == 1
    t_ev = made[0].t
    k = math.floor(t_true / h)
    assert k * h <= t_ev <= (k + 1) * h
    assert abs(t_ev - t_true) < 0.01 * h, (t_ev, t_true)


class _Recorder:
    """A controller that records the samples it sees and the mode a switch set."""

    def __init__(self, T, tau):
        self.T, self._tau, self.mode, self.seen = T, tau, "free", []

    def update(self, t, q, f):
        self.seen.append((t, self.mode))
        return self._tau

    def signals(self):
        return {}


@pytest.mark.parametrize("t_switch, expect_k", [(0.0345, 5), (0.028, 4), (0.021, 3), (0.0, 0), (0.0701, 11)])
def test_switch_acts_at_the_first_sample_at_or_after_its_time(a465, t_switch, expect_k):
    """T = 7 ms: a switch at 34.5 ms acts at k = 5 (35 ms); one exactly at a sample time (28 ms = 4T,
    21 ms = 3T with 3·0.007 = 0.021000000000000001) acts at that sample, not the next."""
    con = Constraint(a465, WALL)
    q0 = a465.inverse_kinematics(START)
    tau = a465.gravity(q0) - con.jacobian(q0).T @ np.array([20.0])
    plant = RigidContactPlant(a465, con, q0, h=1e-3, tau0=tau)
    ctl = _Recorder(0.007, tau)

    class Ref:
        def joint(self, t):
            return q0, np.zeros(3), np.zeros(3)

        def cartesian(self, t):
            return START

        def force(self, t):
            return np.array([20.0])

    def act():
        ctl.mode = "contact"

    res = simulate(controller=ctl, plant=plant, reference=Ref(), t_start=0.0, t_end=0.1, lyapunov=False,
                   switches=[Switch(t_switch, "force_control", act)])
    ks = [k for k, (t, mode) in enumerate(ctl.seen) if mode == "contact"]
    assert ks[0] == expect_k
    assert ctl.seen[expect_k][0] == pytest.approx(expect_k * 0.007, abs=1e-15)
    ev = [e for e in res.events if e["kind"] == "force_control"]
    assert len(ev) == 1 and ev[0]["t"] == pytest.approx(expect_k * 0.007, abs=1e-15)
    # the samples are exactly t_start + kT, both ends included (0.1 s = 14.28 T → 15 samples)
    assert len(ctl.seen) == 15 and np.allclose(res.t, 0.007 * np.arange(15), rtol=0, atol=1e-15)


# ------------------------------------------------------------------------------------ MuJoCo tilted wall
def test_mujoco_contact_force_on_a_tilted_wall(a465):
    """Holding τ = g − J_φᵀλ_d on a wall with normal n = (−0.8, 0.36, −0.48): λ → λ_d and the force on
    the surface is −λ_d n (no tangential part), penetration below 1 µm."""
    pytest.importorskip("mujoco")
    from forcectl.plants.mujoco import MujocoContactPlant

    n = np.array([-0.8, 0.36, -0.48])
    n /= np.linalg.norm(n)
    wall = Plane(n, START)
    con = Constraint(a465, wall)
    q0 = a465.inverse_kinematics(START)
    assert abs(con.phi(q0)[0]) < 1e-9
    tau = a465.gravity(q0) - con.jacobian(q0).T @ np.array([40.0])
    plant = MujocoContactPlant(a465, con, q0, tau0=tau)
    for _ in range(100):
        q = plant.q
        plant.step(a465.gravity(q) - con.jacobian(q).T @ np.array([40.0]), 0.007)
    s = plant.truth()
    assert s.lam[0] == pytest.approx(40.0, abs=0.05)
    assert np.allclose(s.force, -s.lam[0] * n, atol=1e-6), (s.force, -s.lam[0] * n)
    assert -1e-6 < s.phi[0] < 0.0
    assert plant.measure().force[0] == pytest.approx(s.lam[0], rel=1e-12)


# ------------------------------------------------------------------------------------ sensor streams
def _suite(sensors_yaml):
    sc = load_scenario("a465-paper", [f"sensors={sensors_yaml}"])
    return make_sensor_suite(sc.sensors, None, n=3, T=0.007, surface=WALL, torque_limits=np.full(3, 50.0))


def _readings(suite, N=400):
    from forcectl.plants.base import Measurement, PlantState

    q = np.array([0.1, 0.6, 1.0])
    F = np.array([45.0, 0.0, 0.0])
    truth = PlantState(t=0.0, q=q, qdot=np.zeros(3), lam=np.array([45.0]), phi=np.zeros(1), x=START, force=F)
    enc, frc = [], []
    for k in range(N):
        m = suite.measure(0.007 * k, Measurement(q=q, force=np.array([45.0])), truth)
        enc.append(m.q - q)
        frc.append(m.force - 45.0)
    return np.array(enc), np.array(frc)


def test_sensor_noise_streams_reproducible_and_independent():
    e1, f1 = _readings(_suite("{seed: 7, encoder: {noise: 1.0e-4}, force: {noise: 0.5}}"))
    e2, f2 = _readings(_suite("{seed: 7, encoder: {noise: 1.0e-4}, force: {noise: 0.5}}"))
    assert np.array_equal(e1, e2) and np.array_equal(f1, f2)  # same seed, same run, bit for bit
    e3, f3 = _readings(_suite("{seed: 8, encoder: {noise: 1.0e-4}, force: {noise: 0.5}}"))
    assert not np.allclose(e1, e3) and not np.allclose(f1, f3)
    # the encoder's stream does not depend on whether the force sensor draws noise, and vice versa
    e4, f4 = _readings(_suite("{seed: 7, encoder: {noise: 1.0e-4}}"))
    assert np.array_equal(e1, e4) and np.all(f4 == 0.0)
    e5, f5 = _readings(_suite("{seed: 7, force: {noise: 0.5}}"))
    assert np.array_equal(f1, f5) and np.all(e5 == 0.0)
    # uncorrelated: the encoder's first-joint noise against the force noise, and joint against joint
    z_e, z_f = e1[:, 0] / 1e-4, f1[:, 0] / 0.5
    assert abs(np.corrcoef(z_e, z_f)[0, 1]) < 4 / math.sqrt(len(z_e))
    assert abs(np.corrcoef(e1[:, 0], e1[:, 1])[0, 1]) < 4 / math.sqrt(len(z_e))
    # and with the stated σ (4 standard errors)
    for z in (z_e, z_f):
        assert abs(z.std() - 1.0) < 4 / math.sqrt(2 * len(z))


# ------------------------------------------------------------------------------------ validators at their bound
BOUNDS = [
    # (override at the bound, the key that must be named, nearest valid override)
    ("timing.T=0", "timing.T", "timing.T=0.001"),
    ("timing.t_end=15", "timing.t_end", None),  # t_end = t_start (a465-paper starts at 15 s)
    ("reference.t_f=15", "reference.t_f", "reference.t_f=15.5"),  # t_f = t_i
    ("reference.path.radius=0", "reference.path.radius", "reference.path.radius=0.001"),
    ("reference.force={type: sine, mean: 45, amplitude: 30, period: 0}", "reference.force.period",
     "reference.force={type: sine, mean: 45, amplitude: 30, period: 0.001}"),
    ("surface={type: sphere, center: [0.8, 0, 0.6], radius: 0}", "surface.radius",
     "surface={type: sphere, center: [0.8, 0, 0.6], radius: 0.001}"),
    ("controller.k_d=0", "controller.k_d", "controller.k_d=1.0e-9"),
    ("controller.beta=0", "controller.beta", "controller.beta=1.0e-9"),
    ("controller.xi=0", "controller.xi", "controller.xi=1.0e-9"),
    ("plant.h=0", "plant.h", None),
    ("plant.baumgarte=0", "plant.baumgarte", "plant.baumgarte=1.0e-9"),
    ("limits.max_drift=0", "limits.max_drift", "limits.max_drift=1.0e-9"),
    ("metrics.transient=-1.0e-12", "metrics.transient", "metrics.transient=0"),
    ("sensors={force: {noise: -1.0e-12}}", "sensors.force.noise", "sensors={force: {noise: 0}}"),
    ("sensors={force: {cutoff: 0}}", "sensors.force.cutoff", "sensors={force: {cutoff: 1.0e-9}}"),
    ("sensors={force: {delay: -1.0e-12}}", "sensors.force.delay", "sensors={force: {delay: 0}}"),
    ("sensors={seed: -1}", "sensors.seed", "sensors={seed: 0}"),
    # the non-zero vectors: norm < 1e-12 rejected, 1e-11 accepted (normalised later)
    ("surface.normal=[0, 0, 0]", "surface.normal", "surface.normal=[1.0e-11, 0, 0]"),
    ("surface={type: cylinder, point: [0.7, 0, 0], axis: [0, 0, 1.0e-13], radius: 0.1}", "surface.axis",
     "surface={type: cylinder, point: [0.7, 0, 0], axis: [0, 0, 1.0e-11], radius: 0.1}"),
    ("reference.orientation={axis: [0, 0, 0]}", "reference.orientation.axis",
     "reference.orientation={axis: [0, 0, 1.0e-11]}"),
    ("reference.orientation={direction: [0, 0, 0]}", "reference.orientation.direction",
     "reference.orientation={direction: [0, 0, -1.0e-11]}"),
]


@pytest.mark.parametrize("bad, key, good", BOUNDS, ids=[b[1] for b in BOUNDS])
def test_validator_at_its_bound(bad, key, good):
    with pytest.raises(ScenarioError) as exc:
        load_scenario("a465-paper", [bad])
    keys = [p for p, _ in exc.value.problems]
    assert key in keys, exc.value.problems
    if good is not None:
        load_scenario("a465-paper", [good])


def test_timing_one_sample_is_the_shortest_run():
    """t_end must leave at least one control sample after t_start: one T is valid, a hair less names the key."""
    sc = load_scenario("a465-paper", ["timing.t_end=15.007"])
    assert sc.timing.t_end - sc.timing.t_start == pytest.approx(sc.timing.T)
    with pytest.raises(ScenarioError) as ei:
        load_scenario("a465-paper", ["timing.t_end=15.000000001"])
    assert [k for k, _ in ei.value.problems] == ["timing.t_end"]


def test_object_validators_at_their_bound(a465):
    """The library's own checks (for Python users who bypass the schema)."""
    from forcectl.control.backward_difference import BackwardDifference
    from forcectl.control.dirty_derivative import DirtyDerivative
    from forcectl.control.hybrid_law import HybridGains
    from forcectl.plants.sensors import FirstOrderLowPass, delay_samples

    with pytest.raises(ModelError):
        Sphere([0, 0, 0], 0.0)
    Sphere([0, 0, 0], 1e-12)
    with pytest.raises(ModelError):
        Plane([0, 0, 0], [0, 0, 0])
    for bad in (0.0, -1e-12, math.inf, math.nan):
        with pytest.raises(ModelError):
            BackwardDifference(bad, np.zeros(3))
        with pytest.raises(ModelError):
            DirtyDerivative(0.007, bad, np.zeros(3))
        with pytest.raises(ModelError):
            FirstOrderLowPass(bad, 0.007)
    BackwardDifference(1e-12, np.zeros(3))
    DirtyDerivative(0.007, 1e-12, np.zeros(3))
    for name in ("Lambda", "K_R", "xi"):
        with pytest.raises(ModelError, match=name):
            HybridGains(**{name: 0.0}).resolved(3, 1)
    with pytest.raises(ModelError):
        HybridGains(k_f=0.0).resolved(3, 1)
    with pytest.raises(ModelError):
        HybridGains(beta=0.0).resolved(3, 1)
    HybridGains(Lambda=1e-12, K_R=1e-12, xi=1e-12, k_f=1e-12, beta=1e-12).resolved(3, 1)
    assert delay_samples(0.0, 0.007) == 0 and delay_samples(0.014, 0.007) == 2
    with pytest.raises(ModelError):
        delay_samples(-1e-15, 0.007)
    with pytest.raises(ModelError):
        delay_samples(0.0105, 0.007)
    assert substeps(0.007, 0.007) == 1 and substeps(0.007, 0.001) == 7
    for dt, h in ((0.0005, 0.001), (0.0075, 0.001), (0.0, 0.001)):
        with pytest.raises(ModelError):
            substeps(dt, h)
    con = Constraint(a465, WALL)
    q0 = a465.inverse_kinematics(START)
    with pytest.raises(ModelError):
        RigidContactPlant(a465, con, q0, h=0.0)
    for kw in ({"h": 0.0}, {"stiffness": 0.0}, {"damping": -1e-12}, {"friction": -1e-12},
               {"friction_velocity": 0.0}):
        with pytest.raises(ModelError):
            CompliantContactPlant(a465, con, q0, **kw)
    CompliantContactPlant(a465, con, q0, damping=0.0, friction=0.0)


# ------------------------------------------------------------------------------------ schema defaults
def _defaults(fn):
    return {k: p.default for k, p in inspect.signature(fn).parameters.items()
            if p.default is not inspect.Parameter.empty}


def _spec_defaults(spec_cls):
    return {k: f.default for k, f in spec_cls.model_fields.items() if not f.is_required()}


def _pairs():
    from dataclasses import fields

    from forcectl import scenario as S
    from forcectl.control.backward_difference import BackwardDifferenceController
    from forcectl.control.dirty_derivative import DirtyDerivativeController
    from forcectl.control.full_state import FullStateController
    from forcectl.control.hybrid_law import HybridGains
    from forcectl.control.hybrid_observer import ObserverGains
    from forcectl.control.impedance import ImpedanceController
    from forcectl.control.parallel import ParallelController
    from forcectl.plants.sensors import EncoderModel, ForceSensorModel

    def dc(cls):
        return {f.name: f.default for f in fields(cls)}

    out = [
        ("HybridObserverSpec/ObserverGains", S.HybridObserverSpec, dc(ObserverGains), ()),
        ("FullStateSpec/HybridGains", S.FullStateSpec, dc(HybridGains), ()),
        ("BackwardDifferenceSpec/HybridGains", S.BackwardDifferenceSpec, dc(HybridGains), ()),
        ("DirtyDerivativeSpec/HybridGains", S.DirtyDerivativeSpec,
         {**dc(HybridGains), **_defaults(DirtyDerivativeController.__init__)}, ()),
        ("ImpedanceSpec", S.ImpedanceSpec, _defaults(ImpedanceController.__init__), ()),
        ("ParallelSpec", S.ParallelSpec, _defaults(ParallelController.__init__), ()),
        ("RigidPlantSpec", S.RigidPlantSpec, _defaults(RigidContactPlant.__init__), ()),
        ("CompliantPlantSpec", S.CompliantPlantSpec, _defaults(CompliantContactPlant.__init__), ()),
        ("LimitsSpec/Limits", S.LimitsSpec, dc(Limits), ()),
        ("EncoderSpec", S.EncoderSpec, _defaults(EncoderModel.__init__), ()),
        ("ForceSensorSpec", S.ForceSensorSpec, _defaults(ForceSensorModel.__init__), ()),
    ]
    try:
        from forcectl.plants.mujoco import DEFAULT_SOLIMP, DEFAULT_SOLREF, MujocoContactPlant

        d = _defaults(MujocoContactPlant.__init__)
        d["solimp"] = list(DEFAULT_SOLIMP)
        d["dampratio"] = DEFAULT_SOLREF[1]
        out.append(("MujocoPlantSpec", S.MujocoPlantSpec, d, ()))
    except ImportError:  # pragma: no cover - mujoco is in the test extra
        pass
    del FullStateController, BackwardDifferenceController
    return out


@pytest.mark.parametrize("label, spec, obj_defaults, skip", _pairs(), ids=lambda v: v if isinstance(v, str) else "")
def test_schema_defaults_equal_object_defaults(label, spec, obj_defaults, skip):
    sd = _spec_defaults(spec)
    common = sorted(set(sd) & set(obj_defaults) - set(skip))
    assert common, f"{label}: no field in common"
    diff = {k: (sd[k], obj_defaults[k]) for k in common if not np.array_equal(np.asarray(sd[k], dtype=object),
                                                                            np.asarray(obj_defaults[k], dtype=object))}
    assert not diff, f"{label}: schema default ≠ object default: {diff}"


def test_default_scenario_defaults_reach_the_built_objects():
    """A scenario that omits optional keys builds objects with the schema defaults (solref = (2h, ζ))."""
    from forcectl.sim.experiment import build

    sc = load_scenario("a465-paper", ["timing.t_end=15.1"])
    parts = build(sc)
    p = parts.plant if hasattr(parts, "plant") else parts["plant"]
    assert p.h == sc.plant.h and p.alpha == sc.plant.baumgarte
    c = parts.controller if hasattr(parts, "controller") else parts["controller"]
    assert c.T == sc.timing.T
    assert np.allclose(c.gains.Lambda, sc.controller.Lambda) and c.gains.k_d == sc.controller.k_d


def test_duration_text_changes_unit_at_two_minutes_and_two_hours():
    from forcectl.util.human import duration_text

    assert [duration_text(s) for s in (0.4, 119.4, 120.0, 7199.0, 7200.0, 36000.0)] == [
        "0 s", "119 s", "2 min", "120 min", "2.0 h", "10.0 h"]
    assert duration_text(3_600_000.0) == "1000.0 h" and duration_text(5940.0) == "99 min"  # 1000 h by hand
