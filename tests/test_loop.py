"""The sample loop (forcectl.sim.loop) and its compiled form.

The loop is driven by a scripted plant, controller and reference written here, whose every value is
a known function of the sample index, so each logged signal, the order of measure → update → log →
step, the zero-order hold, the switches, the divergence stop and the metadata are checked exactly.
"""
from __future__ import annotations

import io
import math

import numpy as np
import pytest

from forcectl.errors import DivergenceError
from forcectl.plants.base import Measurement, PlantEvent, PlantState
from forcectl.sim.loop import Limits, Progress, Switch, _check, _hint, _n_samples, _reference_poses, simulate
from forcectl.task.surfaces import Plane


T = 0.01


class ScriptPlant:
    """1 joint, 1 constraint; the state after j steps is q = j/10, q̇ = j/100, λ = 5 + j."""

    def __init__(self, constraint=None, extra=None):
        self.t, self.j = 0.0, 0
        self.events: list[PlantEvent] = [PlantEvent(0.025, "contact", "late event")]
        self.steps: list[tuple[np.ndarray, float]] = []
        self.constraint = constraint
        self.extra = extra or {}

    def step(self, tau, dt):
        self.steps.append((np.array(tau, float), dt))
        self.j += 1
        self.t += dt

    def truth(self):
        j = self.j
        return PlantState(t=self.t, q=np.array([j / 10]), qdot=np.array([j / 100]), lam=np.array([5.0 + j]),
                          phi=np.array([1e-4 * j]), x=np.array([0.6, 0.0, 0.1 * j]), force=np.array([5.0 + j, 0, 0]),
                          extra=dict(self.extra))

    def measure(self):
        j = self.j
        return Measurement(q=np.array([j / 10 + 0.5]), force=np.array([5.0 + j + 0.25]))


class ScriptController:
    """τ = 100q_meas + f_meas; logs what it was given; z, q_hat, q̇_o from the sample count."""

    def __init__(self, T=T, blow_up_at=None, blow_what="tau"):
        self.T = T
        self.calls: list[tuple[float, float, float]] = []
        self.z = np.zeros(1)
        self.q_hat = np.zeros(1)
        self.blow_up_at, self.blow_what = blow_up_at, blow_what
        self.mode = "free"

    def update(self, t, q, f):
        self.calls.append((t, float(q[0]), float(f[0])))
        k = len(self.calls) - 1
        self.z = np.array([1e-3 * k])
        self.q_hat = np.array([q[0] - 1e-3 * k])
        tau = np.array([100 * q[0] + f[0]])
        if self.blow_up_at is not None and k >= self.blow_up_at:
            if self.blow_what == "tau":
                tau = np.array([2e5])
            elif self.blow_what == "z":
                self.z = np.array([0.7])
            elif self.blow_what == "nan":
                tau = np.array([np.nan])
        return tau

    def velocity_estimate(self):
        return np.array([0.5 * len(self.calls)])

    def lyapunov(self, q, qdot):
        return float(q[0] ** 2 + qdot[0] ** 2), float(abs(q[0]))


class ScriptReference:
    def joint(self, t):
        return np.array([2 * t]), np.zeros(1), np.zeros(1)

    def cartesian(self, t):
        return np.array([t, 2 * t, 3 * t])

    def force(self, t):
        return np.array([40.0 + t])


def test_every_signal_is_logged_at_its_sample_and_tau_is_held():
    plant, ctrl = ScriptPlant(), ScriptController()
    res = simulate(controller=ctrl, plant=plant, reference=ScriptReference(), t_start=0.5, t_end=0.55,
                   meta={"name": "x"})
    N = 6
    k = np.arange(N)
    t = 0.5 + k * T
    assert np.array_equal(res.t, t) and len(ctrl.calls) == N and len(plant.steps) == N
    assert [c[0] for c in ctrl.calls] == t.tolist()
    assert np.allclose([c[1] for c in ctrl.calls], k / 10 + 0.5, rtol=0, atol=1e-15)  # measured before the step
    assert np.allclose(res["q"][:, 0], k / 10) and np.allclose(res["qdot"][:, 0], k / 100)
    assert np.allclose(res["q_meas"][:, 0], k / 10 + 0.5) and np.allclose(res["lambda_meas"][:, 0], 5.25 + k)
    assert np.allclose(res["lambda"][:, 0], 5.0 + k) and np.allclose(res["phi"][:, 0], 1e-4 * k)
    assert np.allclose(res["x"][:, 2], 0.1 * k) and np.allclose(res["F"][:, 0], 5.0 + k)
    assert np.allclose(res["qd"][:, 0], 2 * t) and np.allclose(res["xd"], np.c_[t, 2 * t, 3 * t])
    assert np.allclose(res["lambda_d"][:, 0], 40.0 + t)
    tau = 100 * (k / 10 + 0.5) + 5.25 + k
    assert np.allclose(res["tau"][:, 0], tau) and np.allclose([s[0][0] for s in plant.steps], tau)
    assert all(s[1] == T for s in plant.steps)
    assert np.allclose(res["qdot_o"][:, 0], 0.5 * (k + 1)) and np.allclose(res["qhat"][:, 0], k / 10 + 0.5 - 1e-3 * k)
    assert np.allclose(res["V"], (k / 10) ** 2 + (k / 100) ** 2) and np.allclose(res["norm_x"], k / 10)
    assert np.isnan(res["F_t"]).all() and np.isnan(res["F_d"]).all()  # no surface: no split
    assert res.meta == {"name": "x", "t_start": 0.5, "t_end": 0.55, "T": T, "n": 1, "m": 1, "status": "ok"}
    assert res.events == [{"t": 0.025, "kind": "contact", "detail": "late event"}]


def test_force_split_sensors_and_lyapunov_off():
    wall = Plane([-1.0, 0.0, 0.0], [0.6, 0, 0])
    plant = ScriptPlant(constraint=type("C", (), {"surface": wall})())

    class Sensors:
        def __init__(self):
            self.seen = []

        def measure(self, t, meas, truth):
            self.seen.append((t, truth.lam[0]))
            return Measurement(q=meas.q * 0 + 7.0, force=meas.force + 1.0)

        def actuate(self, t, tau):
            return np.clip(tau, -600.0, 600.0)

    sens = Sensors()
    ctrl = ScriptController()
    res = simulate(controller=ctrl, plant=plant, reference=ScriptReference(), t_start=0.0, t_end=0.03, sensors=sens,
                   lyapunov=False)
    k = np.arange(4)
    assert [c[1] for c in ctrl.calls] == [7.0] * 4 and np.allclose([c[2] for c in ctrl.calls], 6.25 + k)
    assert np.allclose(res["lambda_meas"][:, 0], 6.25 + k) and np.allclose(res["q_meas"][:, 0], 7.0)
    assert [s[0] for s in sens.seen] == pytest.approx([0.0, 0.01, 0.02, 0.03])
    assert np.allclose(res["tau"][:, 0], 600.0) and all(s[0][0] == 600.0 for s in plant.steps)  # the applied τ
    assert np.isnan(res["V"]).all() and np.isnan(res["norm_x"]).all()
    assert np.allclose(res["F_d"], np.c_[40.0 + res.t, 0 * k, 0 * k]) and np.allclose(res["F_t"], 0.0)


def test_switches_act_before_the_update_at_their_first_sample():
    plant, ctrl = ScriptPlant(), ScriptController()
    seen = []

    def act(label):
        return lambda: seen.append((label, len(ctrl.calls)))

    sw = [Switch(0.0349, "b", act("b"), "second"), Switch(0.02 - 1e-13, "a", act("a"), "first"),
          Switch(0.02, "a2", act("a2"))]
    res = simulate(controller=ctrl, plant=plant, reference=ScriptReference(), t_start=0.0, t_end=0.05, switches=sw)
    assert seen == [("a", 2), ("a2", 2), ("b", 4)]  # before the update of samples 2 and 4
    kinds = [(e["kind"], e["t"], e["detail"]) for e in res.events]
    assert kinds == [("a", 0.02, "first"), ("a2", 0.02, ""), ("contact", 0.025, "late event"), ("b", 0.04, "second")]
    assert len(sw) == 3  # the caller's list is not consumed


@pytest.mark.parametrize("what, at, quantity, value", [("tau", 3, "torque command |tau|", 2e5),
                                                       ("z", 2, "observation error |z|", 0.7),
                                                       ("nan", 4, "torque command |tau|", None)])
def test_divergence_stops_keeps_the_rows_and_names_the_quantity(what, at, quantity, value):
    plant, ctrl = ScriptPlant(), ScriptController(blow_up_at=at, blow_what=what)
    with pytest.raises(DivergenceError) as ei:
        simulate(controller=ctrl, plant=plant, reference=ScriptReference(), t_start=1.0, t_end=2.0, meta={"a": 1})
    e = ei.value
    t_stop = 1.0 + at * T
    assert e.time == pytest.approx(t_stop, abs=1e-15) and e.quantity == quantity
    assert (math.isnan(e.value) if value is None else e.value == pytest.approx(value))
    assert e.hint == "gains too aggressive for the sample time, or a model mismatch"
    r = e.result
    assert r.t.size == at + 1 and len(plant.steps) == at  # the diverged sample is logged, not integrated
    assert r.meta["status"] == "diverged" and r.meta["t_end"] == pytest.approx(t_stop) and r.meta["a"] == 1
    assert r.meta["divergence"] == {"time": e.time, "quantity": quantity, "value": e.value, "hint": e.hint}
    assert r.meta["t_start"] == 1.0 and r.meta["T"] == T


def test_drift_limit_and_plant_defined_drift():
    plant, ctrl = ScriptPlant(), ScriptController()
    with pytest.raises(DivergenceError) as ei:
        simulate(controller=ctrl, plant=plant, reference=ScriptReference(), t_start=0.0, t_end=1.0,
                 limits=Limits(max_drift=2.5e-4))
    assert ei.value.quantity == "constraint drift |phi|" and ei.value.time == pytest.approx(0.03)
    assert ei.value.value == pytest.approx(3e-4) and ei.value.hint.startswith("the plant left the surface")
    # a plant's own drift (a compliant plant's penetration) replaces |φ|
    res = simulate(controller=ScriptController(), plant=ScriptPlant(extra={"drift": 1e-5}), reference=ScriptReference(),
                   t_start=0.0, t_end=0.05, limits=Limits(max_drift=2.5e-4))
    assert res.meta["status"] == "ok"


def test_check_order_bounds_and_non_finite():
    lim = Limits()
    assert (lim.max_observation_error, lim.max_velocity, lim.max_drift, lim.max_force, lim.max_torque) == (
        0.5, 20.0, 0.01, 1e4, 1e5)
    tr = PlantState(t=0.0, q=np.zeros(2), qdot=np.array([1.0, -2.0]), lam=np.array([10.0]), phi=np.array([1e-3]),
                    x=np.zeros(3), force=np.zeros(3))
    c = type("C", (), {"z": np.array([0.1, -0.2])})()
    tau, vel = np.array([5.0, -7.0]), np.array([3.0, 4.0])
    assert _check(0.0, tr, c, tau, vel, lim) is None
    assert _check(0.0, tr, c, tau, vel, Limits(max_observation_error=0.2)) is None  # at the bound: inside
    assert _check(0.0, tr, c, tau, vel, Limits(max_observation_error=0.19)) == ("observation error |z|", 0.2)
    assert _check(0.0, tr, c, tau, vel, Limits(max_torque=6.9)) == ("torque command |tau|", 7.0)
    assert _check(0.0, tr, c, tau, vel, Limits(max_velocity=1.9)) == ("velocity |qdot|", 2.0)
    assert _check(0.0, tr, c, tau, vel, Limits(max_force=9.0)) == ("contact force |lambda|", 10.0)
    assert _check(0.0, tr, c, tau, vel, Limits(max_drift=5e-4)) == ("constraint drift |phi|", 1e-3)
    assert _check(0.0, tr, c, tau, np.array([3.0, 25.0]), lim) == ("velocity estimate |qdot_o|", 25.0)
    assert _check(0.0, tr, c, tau, np.array([np.nan, 25.0]), lim) is None  # no estimate: not checked
    assert _check(0.0, tr, object(), tau, vel, Limits(max_observation_error=0.0)) is None  # no z
    free = PlantState(t=0.0, q=np.zeros(2), qdot=np.zeros(2), lam=np.zeros(0), phi=np.zeros(0), x=np.zeros(3),
                      force=np.zeros(3))
    assert _check(0.0, free, c, tau, vel, Limits(max_force=0.0, max_drift=0.0)) is None  # m = 0: 0 ≤ 0
    assert _check(0.0, tr, c, np.array([np.inf, 0.0]), vel, lim)[0] == "torque command |tau|"
    tr_nan = PlantState(t=0.0, q=np.zeros(2), qdot=np.array([np.nan, 0.0]), lam=np.array([1.0]), phi=np.zeros(1),
                        x=np.zeros(3), force=np.zeros(3))
    assert _check(0.0, tr_nan, c, tau, vel, lim)[0] == "velocity |qdot|"
    drift = PlantState(t=0.0, q=np.zeros(2), qdot=np.zeros(2), lam=np.ones(1), phi=np.array([1.0]), x=np.zeros(3),
                       force=np.zeros(3), extra={"drift": 0.02})
    assert _check(0.0, drift, c, tau, vel, lim) == ("constraint drift |phi|", 0.02)


def test_sample_count_reference_poses_and_hints():
    assert _n_samples(0.0, 1.0, 0.1) == 11 and _n_samples(0.0, 0.0, 0.1) == 1 and _n_samples(0.0, 0.0999, 0.1) == 1
    assert _n_samples(15.0, 55.0, 0.007) == 5715 and _n_samples(0.0, 0.3, 0.1) == 4  # 0.3/0.1 = 2.9999999999999996
    ref = ScriptReference()
    poses = _reference_poses(ref, 1.0, 2.0, 0.1)  # N = 11: k = 0, 1, 2, 4, 5, 6, 8, 9, 10 (rounded, deduplicated)
    assert [float(p[0]) for p in poses] == pytest.approx([2 * (1.0 + 0.1 * k) for k in (0, 1, 2, 4, 5, 6, 8, 9, 10)])
    assert len(_reference_poses(ref, 0.0, 0.0, 0.1)) == 1 and len(_reference_poses(ref, 0.0, 1.0, 0.1, count=3)) == 3

    class Partial(ScriptReference):
        def joint(self, t):
            if t > 1.5:
                raise ValueError("outside")
            return super().joint(t)

    assert len(_reference_poses(Partial(), 1.0, 2.0, 0.1)) == 5  # the ones it can evaluate
    q = np.zeros(1)
    assert _hint(object(), q, "velocity |qdot|") == "gains too aggressive for the sample time, or a model mismatch"
    assert _hint(object(), q, "constraint drift |phi|") == "the plant left the surface: contact force or Baumgarte settings"
    own = type("C", (), {"stability_hint": lambda self, q: f"own hint at {q.tolist()}"})()
    assert _hint(own, q, "velocity |qdot|") == "own hint at [0.0]"
    empty = type("C", (), {"stability_hint": lambda self, q: ""})()
    assert _hint(empty, q, "velocity |qdot|").startswith("gains too aggressive")


def test_progress_bar_only_on_a_terminal_after_its_delay():
    """A tqdm bar in simulated seconds on a terminal, cleared at the end; nothing elsewhere or for a
    run shorter than the delay."""
    class Tty(io.StringIO):
        def isatty(self):
            return True

    s = Tty()
    p = Progress(10.0, stream=s, after=0.0)
    p(5.0)
    assert p.shown and p._bar.n == 5.0
    p(20.0)
    assert p._bar.n == 10.0  # clipped to the run
    p._bar.refresh()
    assert "  simulating: 100.0%|" in s.getvalue() and "10/10 s" in s.getvalue()
    p.close()
    assert s.getvalue().endswith("\r") and p._bar is None  # the line cleared
    quiet = io.StringIO()
    p2 = Progress(10.0, stream=quiet, after=0.0)
    p2(5.0)
    p2.close()
    assert quiet.getvalue() == "" and not p2.enabled  # not a terminal
    s3 = Tty()
    p3 = Progress(10.0, stream=s3, after=3600.0)
    p3(5.0)
    p3.close()
    assert s3.getvalue() == ""  # a short run shows nothing
    s4 = Tty()
    p4 = Progress(0.0, stream=s4, after=0.0)
    p4(1.0)
    p4._bar.refresh()
    assert "100.0%" in s4.getvalue()
    off = Progress(10.0, enabled=False, stream=Tty(), after=0.0)
    off(5.0)
    assert not off.enabled and off.total == 10.0 and off.after == 0.0 and off._bar is None


def test_progress_phases_chunk_size_and_force_estimate_columns(monkeypatch):
    from forcectl.sim.loop import _chunk_rows

    class Tty(io.StringIO):
        def isatty(self):
            return True

    s = Tty()
    p = Progress(10.0, stream=s, after=0.0)
    q = p.sub("reference IK", 4.0)
    assert (q.label, q.total, q.enabled, q.after, q.stream) == ("reference IK", 4.0, True, 0.0, s)
    q(2.0)
    q._bar.refresh()
    assert "  reference IK:  50.0%|" in s.getvalue() and "2/4 samples" in s.getvalue() and q.shown
    q.close()
    p.announce("figures")
    assert "  figures:" in s.getvalue().rsplit("\r", 1)[-1] and p.shown
    p.close()
    assert not Progress(1.0, enabled=False, stream=Tty()).sub("x", 1.0).enabled
    quiet = Tty()
    off = Progress(1.0, enabled=False, stream=quiet)
    off.announce("figures")
    assert quiet.getvalue() == "" and not off.shown
    for value, want in (("100", 100), ("0", 1), ("-5", 1), ("lots", 7)):
        monkeypatch.setenv("FORCECTL_STREAM_CHUNK", value)
        assert _chunk_rows(7) == want
    monkeypatch.delenv("FORCECTL_STREAM_CHUNK")
    assert _chunk_rows() == 4096

    class Estimating(ScriptController):
        def update(self, t, q, f):
            tau = super().update(t, q, f)
            k = len(self.calls) - 1
            self.lambda_hat = np.array([7.0 + 2 * k]) if k >= 2 else np.zeros(0)  # force control from sample 2
            return tau

    ctrl = Estimating()
    ctrl.lambda_hat = np.zeros(0)
    res = simulate(controller=ctrl, plant=ScriptPlant(), reference=ScriptReference(), t_start=0.0, t_end=0.05)
    k = np.arange(6)
    assert np.isnan(res["lambda_hat"][:2]).all() and np.isnan(res["lambda_hat_error"][:2]).all()
    assert np.array_equal(res["lambda_hat"][2:, 0], 7.0 + 2 * k[2:])
    assert np.array_equal(res["lambda_hat_error"][2:, 0], 7.0 + 2 * k[2:] - (5.0 + k[2:]))


def test_streamed_log_hands_each_full_chunk_to_the_sink(monkeypatch):
    import forcectl.sim.loop as loop_mod

    class Sink:
        def __init__(self):
            self.chunks = []

        def append(self, t, signals, meta):
            self.chunks.append((t.copy(), signals["q"][:, 0].copy(), meta))

        def finish(self, meta, events, shapes):
            return ("done", meta["status"], shapes["q"], shapes["F"], [e["kind"] for e in events])

    monkeypatch.setattr(loop_mod, "CHUNK_ROWS", 2)
    sink = Sink()
    out = simulate(controller=ScriptController(), plant=ScriptPlant(), reference=ScriptReference(), t_start=0.0,
                   t_end=0.04, sink=sink, meta={"name": "s"})
    assert out == ("done", "ok", (1,), (3,), ["contact"])
    assert [c[0].tolist() for c in sink.chunks] == [[0.0, 0.01], [0.02, 0.03], [0.04]]
    assert np.allclose(np.concatenate([c[1] for c in sink.chunks]), [0.0, 0.1, 0.2, 0.3, 0.4], rtol=0, atol=1e-15)
    assert all(c[2]["name"] == "s" for c in sink.chunks)
    # one row per chunk; and without a sink every row stays in memory whatever the chunk size
    monkeypatch.setattr(loop_mod, "CHUNK_ROWS", 1)
    one = Sink()
    simulate(controller=ScriptController(), plant=ScriptPlant(), reference=ScriptReference(), t_start=0.0,
             t_end=0.02, sink=one)
    assert [c[0].tolist() for c in one.chunks] == [[0.0], [0.01], [0.02]]
    res = simulate(controller=ScriptController(), plant=ScriptPlant(), reference=ScriptReference(), t_start=0.0,
                   t_end=0.04)
    assert len(res.t) == 5 and np.allclose(res["q"][:, 0], [0.0, 0.1, 0.2, 0.3, 0.4], rtol=0, atol=1e-15)


def test_progress_fraction_of_a_short_total_and_the_default_delay():
    """A total below 1 s is its own fraction; tqdm is told the delay (default 1 s) before it shows the bar
    (its rate limit and delay are tqdm's)."""
    class Tty(io.StringIO):
        def isatty(self):
            return True

    s = Tty()
    p = Progress(0.5, stream=s, after=0.0)
    p(0.25)
    p._bar.refresh()
    assert " 50.0%|" in s.getvalue() and "0.25/0.5 s" in s.getvalue()
    p.close()
    d = Progress(10.0, stream=Tty())
    assert d.after == 1.0
    d(1.0)
    assert d._bar.delay == 1.0
    d.close()


def test_plant_without_constraint_switch_at_its_tolerance_actuator_time_and_progress_values():
    class Bare(ScriptPlant):
        def __init__(self):
            super().__init__()
            del self.constraint

    res = simulate(controller=ScriptController(), plant=Bare(), reference=ScriptReference(), t_start=0.0, t_end=0.02)
    assert res.meta["status"] == "ok" and len(res.t) == 3
    t2 = 0.5 + 2 * T
    acted = []
    ctrl = ScriptController()
    sw = Switch(t=t2 + 1e-12, action=lambda: acted.append(len(ctrl.calls)), kind="switch", detail="")
    simulate(controller=ctrl, plant=ScriptPlant(), reference=ScriptReference(), t_start=0.5, t_end=0.54,
             switches=[sw])
    assert acted == [2]  # 1e-12 after sample 2 still acts at sample 2, before its update

    class Sensors:
        def __init__(self):
            self.times = []

        def measure(self, t, meas, truth):
            return meas

        def actuate(self, t, tau):
            self.times.append(t)
            return tau

    sens, seen = Sensors(), []
    simulate(controller=ScriptController(), plant=ScriptPlant(), reference=ScriptReference(), t_start=0.5,
             t_end=0.53, sensors=sens, progress=seen.append)
    assert sens.times == [0.5 + k * T for k in range(4)]
    assert np.allclose(seen, [k * T for k in range(4)], rtol=0, atol=1e-15)


def test_check_order_with_z_and_non_finite_velocity_and_poses_skip_a_failing_sample():
    from types import SimpleNamespace

    truth = PlantState(t=0.0, q=np.zeros(1), qdot=np.array([0.2]), lam=np.array([1.0]), phi=np.zeros(1),
                       x=np.zeros(3), force=np.zeros(3))
    lim = Limits(max_torque=10.0, max_velocity=0.5, max_force=100.0, max_drift=1.0, max_observation_error=0.1)
    ctrl = SimpleNamespace(z=np.array([0.3]))
    # z and τ both out of bounds: the observation error is named first
    assert _check(0.0, truth, ctrl, np.array([50.0]), np.array([0.1]), lim) == ("observation error |z|", 0.3)
    # a velocity estimate that is not finite is not a velocity out of bounds (0 is checked)
    assert _check(0.0, truth, SimpleNamespace(), np.array([1.0]), np.array([np.nan]), lim) is None

    class Partial:
        def joint(self, t):
            if 0.2 < t < 0.5:
                raise ValueError("not here")
            return np.array([t]), np.zeros(1), np.zeros(1)

    poses = _reference_poses(Partial(), 0.0, 0.8, 0.1)  # 9 poses at 0.0, 0.1, ..., 0.8; 0.3 and 0.4 fail
    assert [float(p[0]) for p in poses] == pytest.approx([0.0, 0.1, 0.2, 0.5, 0.6, 0.7, 0.8], abs=1e-12)





def test_which_runs_take_the_compiled_loop(monkeypatch):
    """The standard case (the paper's controller, m = 1, the rigid plant, the test bed's sensors) takes
    the compiled loop; FORCECTL_FAST_LOOP=0/false/no/off (any case), switches, an estimated force, another
    controller or plant, a sensor suite with actuators or a filtered force sensor take the sample loop."""
    from types import SimpleNamespace

    from forcectl import kernels as compiled

    from forcectl.sim import loop as L
    from forcectl.sim.experiment import build
    from forcectl.scenario import load_scenario

    if not compiled.available():
        pytest.skip("numba not installed or FORCECTL_COMPILED=0: the pure-Python path runs")
    bed = "sensors={seed: 7, encoder: {resolution: 1.571e-5}, force: {noise: 0.2, resolution: 0.025}}"

    def make(e, switches=(), lhat=False, sensors="same", plant=None):
        log = L._Log(4, e.plant.n, 1, e.plant.constraint.surface)
        if lhat:
            log.add_force_estimate()
        s = e.sensors if sensors == "same" else sensors
        return L._Fast.make(e.controller, plant or e.plant, s, e.reference, list(switches), log, True)

    monkeypatch.delenv("FORCECTL_FAST_LOOP", raising=False)
    e = build(load_scenario("a465-paper", [bed]))
    assert make(e) is not None and make(e, sensors=None) is not None
    for off in ("0", "false", "No", " OFF "):
        monkeypatch.setenv("FORCECTL_FAST_LOOP", off)
        assert make(e) is None, off
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1")
    assert make(e) is not None
    assert make(e, switches=[L.Switch(1.0, "switch", lambda: None)]) is not None  # blocks stop before a switch
    # the block before a switch at t = 1 s (T = 7 ms from 0): samples 0 … 142 (t = 0.994 s) run, 143 is the switch's
    sw = [L.Switch(1.0, "switch", lambda: None)]
    assert L._before_switch(0, sw, 0.0, 0.007) == 143 and L._before_switch(140, sw, 0.0, 0.007) == 3
    assert L._before_switch(143, sw, 0.0, 0.007) == 0 and L._before_switch(5, [], 0.0, 0.007) > 10 ** 6
    assert L._before_switch(0, [L.Switch(0.994 + 1e-13, "s", lambda: None)], 0.0, 0.007) == 142  # within 1e-12
    assert make(e, lhat=True) is None
    assert make(e, sensors=SimpleNamespace(encoder=None, force=None, actuator=None)) is None  # not a SensorSuite
    filt = build(load_scenario("a465-paper", ["sensors={seed: 7, force: {cutoff: 30.0}}"]))
    assert make(filt) is None
    sat = build(load_scenario("a465-paper", ["actuators={saturate: true}"]))
    assert sat.sensors is not None and sat.sensors.actuator is not None and make(sat) is not None
    comp = build(load_scenario("a465-paper", ["plant={type: compliant}"]))
    assert make(comp) is not None
    comp.plant._kargs = None  # the compliant plant on its Pinocchio path
    assert make(comp) is None
    # the hybrid-law baselines take it (tests/test_fast_baselines.py), full_state only with the experiment's
    # tachometer (the plant's true q̇); impedance (not the hybrid law) does not
    fs = build(load_scenario("a465-paper", ["controller={type: full_state}"]))
    assert make(fs) is not None
    fs.controller.tachometer = lambda: fs.plant.truth().qdot  # a tachometer the kernel cannot vouch for
    assert make(fs) is None
    for kind in ("backward_difference", "dirty_derivative"):
        assert make(build(load_scenario("a465-paper", [f"controller={{type: {kind}}}"]))) is not None, kind
    imp = build(load_scenario("a465-paper", ["controller={type: impedance}"]))
    assert make(imp) is None


# ------------------------------------------------------------------ interruption, optional parts
class _Sink:
    """A streamed log's sink that keeps every chunk it is handed."""

    def __init__(self):
        self.chunks = []

    def append(self, t, signals, meta):
        self.chunks.append(t.copy())

    def finish(self, meta, events, shapes):
        from forcectl.results.result import Result

        return Result(t=np.zeros(0), signals={}, meta=meta, events=events)


def test_an_interrupted_run_keeps_its_rows_and_names_the_signal():
    """Ctrl-C without forcectl's handlers (KeyboardInterrupt), a second signal (Interrupted) and a
    signal received before the first sample: the rows computed so far, status and time, the signal."""
    from forcectl.util import interrupt
    from forcectl.errors import Interrupted

    class Stops(ScriptController):
        def __init__(self, exc):
            super().__init__()
            self.exc = exc

        def update(self, t, q, f):
            if len(self.calls) == 3:  # the update of sample 3 is interrupted
                raise self.exc
            return super().update(t, q, f)

    for exc, signum, name in ((KeyboardInterrupt(), 2, "SIGINT"), (Interrupted(15), 15, "SIGTERM")):
        with pytest.raises(Interrupted) as ei:
            simulate(controller=Stops(exc), plant=ScriptPlant(), reference=ScriptReference(), t_start=0.5,
                     t_end=0.6, meta={"name": "i"})
        r = ei.value.result
        t2 = 0.5 + 2 * T  # the last sample logged
        assert ei.value.signum == signum and len(r.t) == 3 and np.allclose(r["q"][:, 0], [0.0, 0.1, 0.2])
        assert r.meta["status"] == "interrupted" and r.meta["t_end"] == pytest.approx(t2, abs=1e-15)
        assert r.meta["interrupted"] == {"time": pytest.approx(t2, abs=1e-15), "signal": name}
        assert r.meta["name"] == "i" and "divergence" not in r.meta
        assert [e["kind"] for e in r.events] == ["contact"]
    # a signal already received: stopped before sample 0, nothing logged, nothing streamed
    sink, plant = _Sink(), ScriptPlant()
    interrupt.received = 15
    try:
        with pytest.raises(Interrupted) as ei:
            simulate(controller=ScriptController(), plant=plant, reference=ScriptReference(), t_start=0.5,
                     t_end=0.6, sink=sink)
    finally:
        interrupt.reset()
    md = ei.value.result.meta
    assert sink.chunks == [] and plant.steps == []
    assert md["status"] == "interrupted" and md["t_end"] == 0.5 and md["interrupted"] == {"time": 0.5, "signal": "SIGTERM"}
    with pytest.raises(Interrupted) as ei:
        interrupt.received = 2
        try:
            simulate(controller=ScriptController(), plant=ScriptPlant(), reference=ScriptReference(), t_start=0.5,
                     t_end=0.6)
        finally:
            interrupt.reset()
    assert len(ei.value.result.t) == 0 and ei.value.result["q"].shape == (0, 1)


def test_optional_parts_absent_sensors_without_actuators_plant_without_events_controller_without_q_hat():
    class Measures:  # a sensor model without an actuator model
        def measure(self, t, meas, truth):
            return Measurement(q=meas.q + 1.0, force=meas.force)

    class NoEvents(ScriptPlant):
        def __init__(self):
            super().__init__()
            del self.events

    class NoHat(ScriptController):
        def __init__(self):
            super().__init__()
            del self.q_hat

        def update(self, t, q, f):
            tau = super().update(t, q, f)
            del self.q_hat
            return tau

    res = simulate(controller=NoHat(), plant=NoEvents(), reference=ScriptReference(), t_start=0.0, t_end=0.03,
                   sensors=Measures())
    k = np.arange(4)
    assert res.events == [] and res.meta["status"] == "ok"
    assert np.allclose(res["q_meas"][:, 0], k / 10 + 1.5) and np.allclose(res["qhat"][:, 0], k / 10 + 1.5)  # q_meas
    assert np.allclose(res["tau"][:, 0], 100 * (k / 10 + 1.5) + 5.25 + k)  # no actuator model: τ as commanded


def test_screen_uses_the_plants_own_drift_and_a_zero_bound_raises_no_warning():
    """A drift the plant defines (0.02 m) beyond max_drift while |φ| is small: the run stops at sample 0
    (the screen must test the plant's drift, not |φ|); a bound of 0 makes the screen divide by zero silently."""
    import warnings

    plant = ScriptPlant(extra={"drift": 0.02})
    with pytest.raises(DivergenceError) as ei:
        simulate(controller=ScriptController(), plant=plant, reference=ScriptReference(), t_start=0.0, t_end=0.1)
    assert (ei.value.quantity, ei.value.value, ei.value.time) == ("constraint drift |phi|", 0.02, 0.0)
    assert plant.steps == []
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="divide by zero")  # 1/0 = inf is the screen's bound
        warnings.filterwarnings("ignore", message="invalid value")  # 0·inf = NaN at sample 0: _check decides
        with pytest.raises(DivergenceError) as ei:  # z = 0 at sample 0 (inside the bound 0), 1e-3 at sample 1
            simulate(controller=ScriptController(), plant=ScriptPlant(), reference=ScriptReference(), t_start=0.0,
                     t_end=0.1, limits=Limits(max_observation_error=0.0))
    assert (ei.value.quantity, ei.value.time) == ("observation error |z|", 0.01)
    assert ei.value.value == pytest.approx(1e-3, abs=1e-15)


def test_a_run_ending_between_samples_keeps_its_t_end():
    """t_end = 0.035 s with T = 0.01 s: samples 0 … 0.03 s; a finished run's t_end is the one asked."""
    res = simulate(controller=ScriptController(), plant=ScriptPlant(), reference=ScriptReference(), t_start=0.0,
                   t_end=0.035)
    assert len(res.t) == 4 and res.t[-1] == pytest.approx(0.03, abs=1e-15)
    assert res.meta["t_end"] == 0.035 and res.meta["status"] == "ok"


# ------------------------------------------------------------------ the compiled loop (loop._Fast)
# Each run is the sample loop's (FORCECTL_FAST_LOOP=0) or the compiled blocks'; the two must agree on every
# logged column, the events, the metadata and the objects after the run. The force reference is made to
# cross zero (λ_d a fast sine around 0 or 2 N), so that the rigid plant's λ changes sign inside the
# compiled blocks (the lambda_negative / lambda_positive events the block rebuilds).
_NOISY = ("sensors={seed: 3, encoder: {resolution: [1.571e-5, 0.0, 2e-5], noise: 1e-5}, "
          "force: {noise: 0.3, resolution: 0.0, bias: [0.5, -0.2, 0.1]}}")


_QUIET = "sensors={seed: 5, encoder: {resolution: 1.571e-5}, force: {resolution: 0.025}}"  # no noise


# λ_d that changes sign: the rigid plant (bilateral) then pulls and λ changes sign at nearly every
# sample, the densest stream of the plant's sign events. A scenario may not ask for a pulling force on
# the rigid plant (the check names it), so these are loaded with mean + 20 N and the mean is set after
# validation (:func:`_experiment`); the events themselves also occur in ordinary transients.
_FAST_SINE = ("reference.force={type: sine, mean: 20.0, amplitude: 20.0, period: 0.04}", 0.0)


_SLOW_SINE = ("reference.force={type: sine, mean: 22.0, amplitude: 20.0, period: 0.3}", 2.0)


def _compiled():
    from forcectl import kernels as compiled

    if not compiled.available():
        pytest.skip("numba not installed or FORCECTL_COMPILED=0: the pure-Python path runs")
    return compiled


def _experiment(overrides):
    """a465-paper to t = 15.6 s with ``overrides``; a ``(override, mean)`` pair sets the sine force's mean
    after validation (a pulling λ_d, see _FAST_SINE)."""
    from forcectl.sim.experiment import build
    from forcectl.scenario import load_scenario

    means = [o[1] for o in overrides if isinstance(o, tuple)]
    sc = load_scenario("a465-paper", ["timing.t_end=15.6", *(o[0] if isinstance(o, tuple) else o for o in overrides)])
    for mean in means:
        sc.reference.force.mean = mean
    return build(sc)


def _simulate(e, fast, monkeypatch, kernel=None, **kw):
    """Run ``e`` on the compiled blocks (``fast``) or the sample loop; ``kernel`` wraps the compiled kernel."""
    compiled = _compiled()
    real = compiled.loop_samples
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1" if fast else "0")
    if kernel is not None:
        monkeypatch.setattr(compiled, "loop_samples", kernel(real))
    try:
        return e.simulate(**kw), None
    except DivergenceError as exc:
        return exc.result, exc
    finally:
        monkeypatch.setattr(compiled, "loop_samples", real)


def _calls(log):
    """A kernel wrapper that records (first sample, count asked, samples done, failed) of every call."""
    def wrap(real):
        def kernel(*a):
            done, failed = real(*a)
            log.append((a[0], a[1], done, failed))
            return done, failed
        return kernel
    return wrap


def _same_run(a, b):
    assert np.array_equal(a.t, b.t) and set(a.signals) == set(b.signals)
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k], equal_nan=True), k
    assert a.events == b.events and a.meta == b.meta


def _same_state(e1, e2):
    """The controller, the plant and the sensors as the sample loop leaves them (and their next noise draws)."""
    c1, c2, p1, p2 = e1.controller, e2.controller, e1.plant, e2.plant
    for name in ("q_hat", "z", "qdot_hat", "qdot_o", "qdot_r", "qddot_r_hat", "tau", "delta_F", "delta_lambda",
                 "lambda_d", "J_phi", "_qhat", "_vo", "_dF"):
        a, b = getattr(c1, name), getattr(c2, name)
        assert np.shape(a) == np.shape(b) and np.array_equal(a, b), name
    assert p1.t == p2.t and p1._separating == p2._separating
    for name in ("q", "qdot", "lam", "tau", "_x", "_phi", "_grad"):
        assert np.array_equal(getattr(p1, name), getattr(p2, name)), name
    t1, t2 = p1.truth(), p2.truth()
    assert t1.t == t2.t
    for name in ("q", "qdot", "lam", "phi", "x", "force"):
        assert np.array_equal(getattr(t1, name), getattr(t2, name)), name
    assert [(e.t, e.kind, e.detail) for e in p1.events] == [(e.t, e.kind, e.detail) for e in p2.events]
    s1, s2 = e1.sensors, e2.sensors
    if s1 is not None:
        assert np.array_equal(s1.force.last_force, s2.force.last_force)
        assert np.array_equal(s1.force.last_tangential, s2.force.last_tangential)
        for a, b in ((s1.force, s2.force), (s1.encoder, s2.encoder)):
            assert np.array_equal(a._draws.take(3), b._draws.take(3))


def _sign_events(res):
    """The λ sign events the log implies: at each sample whose λ has the other sign than the last event's."""
    out, negative = [], False
    for t, lam in zip(res.t, res["lambda"][:, 0]):
        if (lam < 0.0) != negative:
            negative = lam < 0.0
            out.append((float(t), "lambda_negative" if negative else "lambda_positive"))
    return out


def test_lambda_sign_changes_inside_compiled_blocks_are_the_plants_events(monkeypatch):
    """λ_d = 20 sin(2πt/0.04) N with noisy sensors: 31 sign changes in 86 samples. The compiled blocks
    record them (each at the sample whose logged λ has the new sign) and hand back when their buffer of
    16 events is full, so the first block ends at the sample of its 16th event; the noise draws it
    did not use are given back."""
    calls = []
    e1, e2 = _experiment([_FAST_SINE, _NOISY]), _experiment([_FAST_SINE, _NOISY])
    a, _ = _simulate(e1, True, monkeypatch, _calls(calls))
    b, _ = _simulate(e2, False, monkeypatch)
    _same_run(a, b)
    _same_state(e1, e2)
    want = _sign_events(a)
    got = [(e["t"], e["kind"]) for e in a.events]
    assert len(got) == len(want) == 31
    assert all(k1 == k2 and t1 == pytest.approx(t2, abs=1e-9) for (t1, k1), (t2, k2) in zip(got, want))
    k0, count, done, failed = calls[0]
    assert (k0, count, failed) == (2, 64, False) and done < count
    t_first, t_last = 15.0 + (k0 + 1) * 0.007, 15.0 + (k0 + done) * 0.007
    inside = [t for t, _ in got if t_first - 1e-9 <= t <= t_last + 1e-9]
    assert len(inside) == 16 and inside[-1] == pytest.approx(t_last, abs=1e-9)
    assert sum(c[2] for c in calls) == 84 and calls[1][0] == k0 + done


def test_compiled_blocks_handing_back_early_give_the_sample_loops_run(monkeypatch):
    """The kernel asked for 1, then 2, 1, 3 samples (as when its event buffer fills), then a block whose
    screen fails at its first sample although no bound is exceeded (the screen made 1e6 times tighter
    for that call: _check finds nothing and the run goes on), then whole blocks; λ < 0 when the
    first block starts. Every column, event and object as the sample loop's, and the progress reported
    after each block is the time of its last sample."""
    calls, seen_fast, seen_slow = [], [], []
    plan = iter([1, 2, 1, 3, "tight", 1])

    def wrap(real):
        def kernel(*a):
            a = list(a)
            what = next(plan, None)
            if what == "tight":
                a[23] = a[23] * 1e6  # the screen's 1/bound
            elif what is not None:
                a[1] = what
            done, failed = real(*a)
            calls.append((a[0], a[1], done, failed))
            return done, failed
        return kernel

    e1, e2 = _experiment([_SLOW_SINE, _NOISY]), _experiment([_SLOW_SINE, _NOISY])
    a, _ = _simulate(e1, True, monkeypatch, wrap, progress=seen_fast.append)
    b, _ = _simulate(e2, False, monkeypatch, progress=seen_slow.append)
    assert a.t[1] < 15.008 and a["lambda"][1, 0] < 0.0  # separating when the first block starts (sample 2)
    _same_run(a, b)
    _same_state(e1, e2)
    assert [c[1:] for c in calls[:6]] == [(1, 1, False), (2, 2, False), (1, 1, False), (3, 3, False),
                                          (64, 0, True), (1, 1, False)]
    assert calls[5][0] == calls[4][0] + 1  # the sample of the failed screen was finished by the sample loop
    N = len(b.t)
    assert N == 86 and seen_slow == pytest.approx([k * 0.007 for k in range(N)], abs=1e-12)
    ends = [0, 1] + [c[0] + c[2] - 1 for c in calls if c[2]] + [calls[4][0]]
    assert sorted(seen_fast) == pytest.approx(sorted(k * 0.007 for k in ends), abs=1e-12)
    assert seen_fast[-1] == pytest.approx((N - 1) * 0.007, abs=1e-12)


def test_a_noisy_run_diverging_inside_a_block_and_at_a_blocks_first_sample(monkeypatch):
    """k_d = 2 (condition (44) violated) with noisy sensors stops inside a compiled block; a bound of
    0.05 rad/s on q̇ stops the run at sample 2, the first sample of the first block (|q̇| = 0.070 rad/s
    there, 0.035 at sample 1). The same stop, message and partial run both ways, the objects after it."""
    from forcectl.sim.loop import Limits as L

    for ov, limits, when, quantity in (
            (["timing.t_end=40.0", "controller.k_d=2.0", _NOISY], None, None, "velocity estimate |qdot_o|"),
            ([_NOISY], L(max_velocity=0.05), 15.014, "velocity |qdot|")):
        e1, e2 = _experiment(ov), _experiment(ov)
        if limits is not None:
            e1.limits = e2.limits = limits
        calls = []
        a, ea = _simulate(e1, True, monkeypatch, _calls(calls))
        b, eb = _simulate(e2, False, monkeypatch)
        assert ea is not None and (ea.time, ea.quantity, ea.value, ea.hint) == (eb.time, eb.quantity, eb.value, eb.hint)
        assert ea.quantity == quantity and calls[-1][3] is True
        # the divergence message checks the stop pose and the 9 reference poses
        assert ea.hint.startswith("practical checks at 10 poses (the current one and the reference's)")
        _same_run(a, b)
        _same_state(e1, e2)
        if when is not None:
            assert ea.time == pytest.approx(when, abs=1e-12) and calls == [(2, 64, 0, True)]
            assert ea.value == pytest.approx(0.0702, abs=1e-4) and len(a.t) == 3
            assert np.abs(a["qdot"][1]).max() < 0.05 < np.abs(a["qdot"][2]).max()
        else:
            assert calls[-1][2] > 0 and a.meta["status"] == "diverged"


class _Counted:
    """A joint or force reference that counts its evaluations (and passes cartesian on)."""

    def __init__(self, fn, offset=0.0):
        self.fn, self.offset, self.count = fn, offset, 0

    def __call__(self, t):
        self.count += 1
        out = self.fn(t)
        return (out[0] + self.offset, *out[1:]) if isinstance(out, tuple) else out + self.offset

    def cartesian(self, t):
        return self.fn.cartesian(t) + self.offset


def test_the_logs_reference_when_it_is_not_the_controllers(monkeypatch):
    """The log's q_d, x_d, λ_d come from the reference bundle, the controller's from its own references:
    a bundle without the attributes of PaperReference, and a PaperReference of other functions, both
    offset from the controller's (q_d + 1e-3 rad, x_d + 1e-3 m, λ_d + 1.5 N), are logged as they are;
    the other columns and the objects are the sample loop's. When the bundle holds the controller's own
    references, the compiled blocks evaluate each once per sample."""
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

    runs = []
    for kind, fast in (("bundle", True), ("bundle", False), ("paper", True)):
        e = _experiment([_QUIET])
        jr, fr = e.controller.joint_reference, e.controller.force_reference
        e.reference = (Bundle(jr, fr) if kind == "bundle" else
                       PaperReference(_Counted(jr, 1e-3), _Counted(fr, 1.5)))
        res, err = _simulate(e, fast, monkeypatch)
        assert err is None
        qd = np.array([jr(t)[0] for t in res.t]) + 1e-3
        xd = np.array([jr.cartesian(t) for t in res.t]) + 1e-3
        ld = np.array([fr(t) for t in res.t]) + 1.5
        assert np.allclose(res["qd"], qd, rtol=0, atol=1e-15) and np.allclose(res["xd"], xd, rtol=0, atol=1e-15)
        assert np.allclose(res["lambda_d"], ld, rtol=0, atol=1e-13)
        assert np.abs(res["lambda_d"] - res["lambda_meas"]).max() > 1.0  # not the controller's λ_d (≈ λ)
        runs.append((e, res))
    _same_run(runs[0][1], runs[1][1])
    _same_state(runs[0][0], runs[1][0])
    for name in ("q", "tau", "lambda", "qhat", "V"):  # the controller's run does not depend on the log's reference
        assert np.array_equal(runs[2][1][name], runs[1][1][name], equal_nan=True)
    # shared: one evaluation per sample in the compiled blocks, two (controller, log) in the sample loop
    for fast in (True, False):
        e = _experiment([_QUIET])
        jr, fr = _Counted(e.controller.joint_reference), _Counted(e.controller.force_reference)
        e.controller.joint_reference, e.controller.force_reference = jr, fr
        e.reference = PaperReference(jr, fr)
        res, _ = _simulate(e, fast, monkeypatch)
        N = len(res.t)
        assert (jr.count, fr.count) == ((N + 2, N + 2) if fast else (2 * N, 2 * N)), (fast, jr.count, fr.count)


def test_which_runs_take_the_compiled_loop_one_condition_at_a_time(monkeypatch):
    """Each condition of _Fast.make alone: the controller's compiled path off, its kernel arguments
    missing, the plant's kernel arguments missing, an encoder of another class, a noise generator that
    cannot draw in blocks (numpy's RandomState) for noisy encoders or force sensors — sample loop;
    a noise-free force sensor with such a generator, and one without noise — compiled loop."""
    from forcectl.sim import loop as L
    from forcectl.plants.sensors import EncoderModel, _NoiseBlocks

    _compiled()
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1")
    e = _experiment([_NOISY])

    def make():
        log = L._Log(4, e.plant.n, 1, e.plant.constraint.surface)
        return L._Fast.make(e.controller, e.plant, e.sensors, e.reference, [], log, True)

    assert make() is not None
    for obj, name, value in ((e.controller, "compiled", False), (e.plant, "_kargs", None)):
        keep = getattr(obj, name)
        setattr(obj, name, value)
        assert make() is None, name
        setattr(obj, name, keep)
    assert make() is not None
    # the controller's mode is checked before every block (it may switch): no compiled m = 1 surface, no block
    c, n = e.controller, e.plant.n
    scr = L._Screen(L.Limits())
    scr._inv, scr._key = np.ones(4 * n + 2), (4 * n + 2, 1)
    keep = (c._vo, c._kP)
    c._vo, c._kP = np.zeros(n), np.zeros(1)
    f = make()
    assert f.ready(scr)
    ksp, c._ksp = c._ksp, None
    assert not f.ready(scr)
    c._ksp = ksp
    c._vo, c._kP = keep
    enc, frc = e.sensors.encoder, e.sensors.force

    class Encoder(EncoderModel):
        pass

    other = Encoder.__new__(Encoder)
    other.__dict__.update(enc.__dict__)
    e.sensors.encoder = other
    assert make() is None
    e.sensors.encoder = enc
    old = (enc._draws, frc._draws)
    enc._draws = _NoiseBlocks(np.random.RandomState(1), enc.n)
    assert enc._noisy and make() is None
    enc._draws = old[0]
    frc._draws = _NoiseBlocks(np.random.RandomState(1), 3)
    assert frc.noise == 0.3 and make() is None
    frc.noise = 0.0
    assert make() is not None  # no noise: the generator is never asked
    frc._draws = old[1]
    assert make() is not None


def test_a_streamed_compiled_run_to_its_end_and_a_run_with_a_switch(monkeypatch, tmp_path):
    """Streamed in chunks of 50 rows (the last chunk of 36 rows has room for more than the run has
    left): 286 rows, the sample loop's. A scheduled switch sends a run of the standard case to the
    sample loop, which acts on it at its sample."""
    from forcectl.sim import loop as L
    from forcectl.results.result import Result
    from forcectl.results.stream import TimeSeriesWriter

    monkeypatch.setattr(L, "CHUNK_ROWS", 50)
    e1, e2 = _experiment(["timing.t_end=17.0", _QUIET]), _experiment(["timing.t_end=17.0", _QUIET])
    calls = []
    _simulate(e1, True, monkeypatch, _calls(calls), sink=TimeSeriesWriter(tmp_path / "ts.csv", 286))
    b, _ = _simulate(e2, False, monkeypatch)
    a = Result.from_csv(tmp_path / "ts.csv")
    assert len(a.t) == len(b.t) == 286 and sum(c[2] for c in calls) == 284
    for k in b.signals:
        assert np.array_equal(a[k], b[k], equal_nan=True), k
    _same_state(e1, e2)
    # a switch at 15.1 s: acted on once, before the update of sample 15 (t = 15.105 s), by the sample loop;
    # compiled blocks run up to it (samples 2 … 14) and after it (16 … 28), the same numbers as the sample loop
    e = _experiment([_QUIET])
    acted = []
    sw = L.Switch(15.1, "mark", lambda: acted.append(e.plant.t), "a mark")
    calls = []
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1")
    compiled = _compiled()
    real = compiled.loop_samples
    monkeypatch.setattr(compiled, "loop_samples", _calls(calls)(real))
    res = L.simulate(controller=e.controller, plant=e.plant, reference=e.reference, t_start=15.0, t_end=15.2,
                     sensors=e.sensors, switches=[sw])
    monkeypatch.setattr(compiled, "loop_samples", real)
    assert calls == [(2, 13, 13, False), (16, 13, 13, False)] and acted == [pytest.approx(15.105, abs=1e-9)]
    assert [(ev["kind"], ev["detail"]) for ev in res.events] == [("mark", "a mark")]
    assert res.events[0]["t"] == pytest.approx(15.105, abs=1e-12)
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "0")
    e2 = _experiment([_QUIET])
    sw2 = L.Switch(15.1, "mark", lambda: None, "a mark")
    slow = L.simulate(controller=e2.controller, plant=e2.plant, reference=e2.reference, t_start=15.0, t_end=15.2,
                      sensors=e2.sensors, switches=[sw2])
    _same_run(res, slow)
