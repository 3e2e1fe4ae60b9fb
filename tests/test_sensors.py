"""Sensor and actuator models (sensors.py) on synthetic signals, and their scenario errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.errors import ModelError, ScenarioError
from forcectl.plants.base import Measurement, PlantState
from forcectl.scenario import load_scenario
from forcectl.plants.sensors import (ActuatorModel, EncoderModel, FirstOrderLowPass, ForceSensorModel, SensorSuite,
                              delay_samples)
from forcectl.task.surfaces import Plane

T = 0.007
WALL = Plane(normal=[-1.0, 0.0, 0.0], point=[0.626, 0.0, 0.0])  # ψ = 0.626 − x: λ = F_x
X = np.array([0.626, 0.0, 0.585])


def _sensor(**kw) -> ForceSensorModel:
    return ForceSensorModel(WALL, T, rng=np.random.default_rng(kw.pop("seed", 0)), **kw)


# ---------------------------------------------------------------------- encoders
def test_encoder_quantisation_to_the_a465_resolution():
    rho = 1.571e-5
    enc = EncoderModel(3, resolution=rho)
    q = np.random.default_rng(1).uniform(-3.0, 3.0, size=(2000, 3))
    r = np.array([enc.read(x) for x in q])
    counts = r / rho
    assert np.max(np.abs(counts - np.round(counts))) < 1e-6  # whole counts
    assert np.max(np.abs(r - q)) <= rho / 2 + 1e-15  # rounding: error at most half a count
    # the error is uniform on [−ρ/2, ρ/2]: its RMS is ρ/√12 (within 5 % for 6000 values)
    assert np.sqrt(np.mean((r - q) ** 2)) == pytest.approx(rho / math.sqrt(12), rel=0.05)


def test_encoder_per_joint_resolution_and_ideal_joint():
    enc = EncoderModel(3, resolution=[0.0, 1e-3, 1e-2])
    q = np.array([0.12345678, 0.12345678, 0.12345678])
    r = enc.read(q)
    assert r[0] == q[0]  # ρ = 0: exact
    assert r[1] == pytest.approx(0.123, abs=1e-12)
    assert r[2] == pytest.approx(0.12, abs=1e-12)


def test_encoder_noise_statistics():
    sigma, N = 1e-3, 20000
    enc = EncoderModel(2, noise=sigma, rng=np.random.default_rng(3))
    q = np.array([0.4, -1.0])
    e = np.array([enc.read(q) for _ in range(N)]) - q
    assert np.std(e, axis=0) == pytest.approx([sigma, sigma], rel=0.03)
    assert np.all(np.abs(np.mean(e, axis=0)) < 4 * sigma / math.sqrt(N))


# ---------------------------------------------------------------------- force sensor
def test_force_noise_gives_sigma_on_the_normal_component():
    sigma, N = 0.2, 20000
    s = _sensor(noise=sigma, seed=5)
    F = np.array([30.0, 1.0, -2.0])
    lam = np.array([s.read(F, X)[0] for _ in range(N)])
    assert np.std(lam) == pytest.approx(sigma, rel=0.03)
    assert abs(np.mean(lam) - 30.0) < 4 * sigma / math.sqrt(N)


def test_force_resolution_quantises_each_axis():
    s = _sensor(resolution=0.025)
    for fx in np.linspace(10.0, 11.0, 97):
        F = np.array([fx, 0.3333, -0.7777])
        lam = s.read(F, X)[0]
        assert abs(lam / 0.025 - round(lam / 0.025)) < 1e-9
        assert abs(lam - fx) <= 0.0125 + 1e-12
    assert np.allclose(s.last_force / 0.025, np.round(s.last_force / 0.025), atol=1e-9)


def test_force_bias_is_a_constant_offset():
    N, sigma = 10000, 0.2
    s = _sensor(noise=sigma, bias=[0.5, -0.3, 0.1], seed=7)
    F = np.array([45.0, 0.0, 0.0])
    lam = np.array([s.read(F, X)[0] for _ in range(N)])
    assert abs(np.mean(lam) - 45.5) < 4 * sigma / math.sqrt(N)  # λ = F_x: only b_x shows in λ
    assert s.last_tangential[1] == pytest.approx(-0.3, abs=5 * sigma)


def test_force_delay_shifts_by_whole_samples():
    d = delay_samples(0.021, T)
    assert d == 3
    s = _sensor(delay=d)
    u = np.where(np.arange(30) >= 10, 40.0, 5.0)
    y = np.array([s.read(np.array([v, 0.0, 0.0]), X)[0] for v in u])
    assert np.array_equal(y[:13], np.full(13, 5.0))  # the buffer starts full of the first reading
    assert np.array_equal(y[13:], np.full(17, 40.0))  # the step appears exactly d = 3 samples late
    assert np.array_equal(y[3:], u[:-3])


@pytest.mark.parametrize("delay", [0.01, 0.0035, -0.007])
def test_delay_must_be_a_whole_nonnegative_number_of_samples(delay):
    with pytest.raises(ModelError):
        delay_samples(delay, T)


def test_lowpass_step_response_is_the_sampled_first_order_lag():
    fc = 5.0
    lp = FirstOrderLowPass(fc, T)
    lp(np.zeros(1))  # state starts at the first input (0)
    y = np.array([lp(np.ones(1))[0] for _ in range(200)])
    k = np.arange(1, 201)
    assert np.max(np.abs(y - (1.0 - np.exp(-2 * math.pi * fc * k * T)))) < 1e-12


def test_lowpass_gain_at_the_cutoff():
    fc = 10.0
    s = _sensor(cutoff=fc)
    t = T * np.arange(4000)
    u = 40.0 + 10.0 * np.sin(2 * math.pi * fc * t)
    y = np.array([s.read(np.array([v, 0.0, 0.0]), X)[0] for v in u])
    tail = y[2000:] - 40.0
    gain = (tail.max() - tail.min()) / 20.0
    # the exact gain of the sampled filter α/|1 − (1−α)e^{−jωT}| (within 1 %, sampling of the peak) ...
    a = s.filter.alpha
    exact = a / abs(1 - (1 - a) * np.exp(-2j * math.pi * fc * T))
    assert gain == pytest.approx(exact, rel=0.01)
    # ... which is the continuous filter's 1/√2 within 3 % at f_c·T = 0.07
    assert gain == pytest.approx(1 / math.sqrt(2), rel=0.03)
    assert np.mean(tail) == pytest.approx(0.0, abs=0.05)  # DC gain 1


def test_tangential_components_are_kept():
    s = _sensor()
    lam = s.read(np.array([30.0, 2.0, -1.0]), X)
    assert lam[0] == pytest.approx(30.0)
    assert s.last_tangential == pytest.approx([0.0, 2.0, -1.0])


def test_same_seed_same_readings_other_seed_other_readings():
    def readings(seed: int) -> np.ndarray:
        s = _sensor(noise=0.2, resolution=0.025, seed=seed)
        e = EncoderModel(3, resolution=1.571e-5, noise=1e-5, rng=np.random.default_rng(seed + 100))
        return np.array([[*s.read(np.array([40.0, 1, 2]), X), *e.read(np.full(3, 0.3))] for _ in range(50)])

    assert np.array_equal(readings(1), readings(1))
    assert not np.array_equal(readings(1), readings(2))


# ---------------------------------------------------------------------- actuators and the suite
def test_actuator_saturation_and_saturated_time():
    act = ActuatorModel([1.0, 2.0, 3.0], T)
    out = act.apply(0.0, np.array([5.0, -1.0, -4.0]))
    assert out.tolist() == [1.0, -1.0, -3.0]
    act.apply(T, np.array([0.5, 0.5, 0.5]))
    act.apply(2 * T, np.array([0.5, 2.5, 0.5]))
    rep = act.report(t_from=T)
    assert rep["saturated_time"] == pytest.approx(2 * T)
    assert rep["saturated_time_per_joint"] == pytest.approx([T, T, T])
    assert rep["saturated_time_after_transient"] == pytest.approx(T)
    assert rep["first_saturation"] == {"t": 0.0, "joints": [1, 3]}


def test_suite_feeds_the_controller_measured_values_only():
    suite = SensorSuite(encoder=EncoderModel(3, resolution=0.01), force=_sensor(resolution=0.5))
    truth = PlantState(t=0.0, q=np.array([0.123, 0.456, 0.789]), qdot=np.zeros(3), lam=np.array([44.9]),
                       phi=np.zeros(1), x=X, force=np.array([44.9, 0.2, 0.1]))
    meas = suite.measure(0.0, Measurement(q=truth.q.copy(), force=truth.lam.copy()), truth)
    assert meas.q == pytest.approx([0.12, 0.46, 0.79])
    assert meas.force == pytest.approx([45.0])
    assert suite.actuate(0.0, np.array([100.0, 0.0, 0.0])).tolist() == [100.0, 0.0, 0.0]  # no actuator: as is


# ---------------------------------------------------------------------- scenario errors name the key
@pytest.mark.parametrize("override, key", [
    ("sensors={force: {delay: 0.01}}", "sensors.force.delay"),
    ("sensors={force: {noise: -0.2}}", "sensors.force.noise"),
    ("sensors={force: {resolution: -1}}", "sensors.force.resolution"),
    ("sensors={force: {cutoff: 0}}", "sensors.force.cutoff"),
    ("sensors={force: {bias: [1, 2]}}", "sensors.force.bias"),
    ("sensors={encoder: {resolution: -1.0e-5}}", "sensors.encoder.resolution"),
    ("sensors={encoder: {noise: [0, -1, 0]}}", "sensors.encoder.noise"),
    ("sensors={seed: -1}", "sensors.seed"),
    ("actuators={torque_limits: [10, -1, 10]}", "actuators.torque_limits"),
])
def test_bad_sensor_input_names_the_key(override, key):
    with pytest.raises(ScenarioError) as exc:
        load_scenario("a465-paper", [override])
    assert key in [p for p, _ in exc.value.problems], exc.value.problems


def test_bad_sizes_found_at_build_name_the_key():
    from forcectl.sim.experiment import build

    sc = load_scenario("a465-paper", ["sensors={encoder: {resolution: [1.0e-5, 1.0e-5]}}"])
    with pytest.raises(ScenarioError) as exc:
        build(sc)
    assert exc.value.problems[0][0] == "sensors.encoder"
    sc = load_scenario("a465-paper", ["actuators={torque_limits: [10, 10]}"])
    with pytest.raises(ScenarioError) as exc:
        build(sc)
    assert exc.value.problems[0][0] == "actuators.torque_limits"


def test_saturation_in_a_run_is_applied_and_reported():
    """Limits of 8 N·m (below the ~13 N·m the push needs): τ is clipped and the saturated time is in the metrics."""
    from forcectl.sim.experiment import run

    res = run(scenario=load_scenario("a465-paper", ["timing.t_end=15.7", "metrics.transient=0.2",
                                                    "actuators={torque_limits: [8.0, 8.0, 8.0]}"]))
    assert np.abs(res["tau"]).max() <= 8.0 + 1e-12  # the logged torque is the applied one
    m = res.metrics
    assert m["saturated_time"] > 0.0 and m["saturated_time"] <= 0.7 + T
    assert 0.0 < m["saturated_fraction_after_transient"] <= 1.0
    assert res.meta["sensors"]["actuator"]["torque_limits"] == [8.0, 8.0, 8.0]
