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
import copy
from types import SimpleNamespace
from forcectl.plants.sensors import make_sensor_suite
from forcectl.task.surfaces import PlaneSet, Sphere, Surface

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


# --------- every sensor's reading from its definition, the actuator, the suite and its noise blocks
def test_encoder_reading_is_quantised_noisy_angle():
    rho = np.array([1e-3, 0.0, 2.5e-4])
    sig = np.array([1e-3, 2e-4, 0.0])
    rng = np.random.default_rng(7)
    enc = EncoderModel(3, rho, sig, rng)
    twin = copy.deepcopy(rng)
    q = np.array([0.12345, -0.54321, 1.00049])
    for _ in range(4):
        x = q + sig * twin.standard_normal(3)
        want = x.copy()
        want[0] = 1e-3 * np.round(x[0] / 1e-3)
        want[2] = 2.5e-4 * np.round(x[2] / 2.5e-4)
        assert np.allclose(enc.read(q), want, rtol=0, atol=1e-15)
    ideal = EncoderModel(2)
    assert np.array_equal(ideal.read([0.1, 0.2]), [0.1, 0.2]) and ideal.read([1, 2]).dtype == float
    assert not ideal._noisy and enc._noisy and ideal.n == 2
    assert EncoderModel(2, 0.5).read([0.74, -0.76]).tolist() == [0.5, -1.0]
    assert enc.describe() == {"resolution": rho.tolist(), "noise": sig.tolist()}
    assert EncoderModel(2, 1e-3, 0.0).describe() == {"resolution": [1e-3, 1e-3], "noise": [0.0, 0.0]}
    with pytest.raises(ModelError, match=r"^encoder resolution: 2 values given, 3 expected$"):
        EncoderModel(3, [1e-3, 1e-3])
    with pytest.raises(ModelError, match=r"^encoder noise: must be ≥ 0 \(got \[0\.0, -1e-06\]\)$"):
        EncoderModel(2, 0.0, [0.0, -1e-6])
    with pytest.raises(ModelError, match=r"^encoder resolution: must be ≥ 0 \(got \[nan, nan\]\)$"):
        EncoderModel(2, float("nan"))
    r0, r1 = EncoderModel(1, 0, 1e-3).rng, EncoderModel(1, 0, 1e-3).rng  # default: seeded 0
    assert r0.standard_normal() == r1.standard_normal() == np.random.default_rng(0).standard_normal()


def test_lowpass_is_the_sampled_first_order_lag():
    T, fc = 0.007, 5.0
    f = FirstOrderLowPass(fc, T)
    a = 1.0 - math.exp(-2 * math.pi * fc * T)
    assert f.alpha == pytest.approx(a, rel=1e-15) and f.cutoff == 5.0 and f.y is None
    assert np.array_equal(f(np.array([2.0, 0.0])), [2.0, 0.0])  # starts at the first input
    y = np.array([2.0, 0.0])
    for _ in range(5):
        u = np.array([-1.0, 3.0])
        y = y + a * (u - y)
        out = f(u)
        assert np.allclose(out, y, rtol=1e-15, atol=1e-15)
    out[0] = 99.0
    assert f.y[0] != 99.0  # a copy
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ModelError, match=rf"^cutoff = {bad} Hz must be > 0$"):
            FirstOrderLowPass(bad, T)
    FirstOrderLowPass(1e-9, T)


def test_force_sensor_reading_filter_delay_bias_noise_resolution():
    """F_meas,k = quantise(y_{k−d} + b + n), recomputed step by step."""
    T = 0.007
    rng = np.random.default_rng(3)
    twin = copy.deepcopy(rng)
    fs = ForceSensorModel(WALL, T, noise=0.2, resolution=0.05, bias=[1.0, -0.5, 0.25], cutoff=8.0, delay=2, rng=rng)
    a = 1.0 - math.exp(-2 * math.pi * 8.0 * T)
    forces = [np.array([-40.0 - k, 2.0 * k, 0.5]) for k in range(7)]
    y, hist = None, []
    for F in forces:
        y = F.copy() if y is None else y + a * (F - y)
        hist.append(y.copy())
        delayed = hist[max(len(hist) - 1 - 2, 0)]
        want = delayed + [1.0, -0.5, 0.25] + 0.2 * twin.standard_normal(3)
        want = 0.05 * np.round(want / 0.05)
        assert np.allclose(fs.read_vector(F), want, rtol=0, atol=1e-12)
    plain = ForceSensorModel(WALL, T)
    assert np.array_equal(plain.read_vector([-3.0, 1.0, 2.0]), [-3.0, 1.0, 2.0])
    assert plain.filter is None and plain.delay == 0 and plain._buffer.maxlen == 1
    assert np.array_equal(plain.last_force, np.zeros(3)) and np.array_equal(plain.last_tangential, np.zeros(3))
    d1 = ForceSensorModel(WALL, T, delay=1)
    assert d1.read_vector([1.0, 0, 0])[0] == 1.0 and d1.read_vector([2.0, 0, 0])[0] == 1.0
    assert d1.read_vector([3.0, 0, 0])[0] == 2.0
    assert ForceSensorModel(WALL, T, bias=2.0).bias.tolist() == [2.0, 2.0, 2.0]
    assert ForceSensorModel(WALL, T, bias=-1e9).bias.tolist() == [-1e9] * 3  # any sign
    assert ForceSensorModel(WALL, T).rng.standard_normal() == np.random.default_rng(0).standard_normal()


def test_force_sensor_errors_and_describe():
    T = 0.007
    for kw, msg in ((dict(noise=-0.1), r"^force sensor noise = -0\.1 N must be ≥ 0$"),
                    (dict(noise=float("inf")), r"^force sensor noise = inf N must be ≥ 0$"),
                    (dict(resolution=-1.0), r"^force sensor resolution = -1\.0 N must be ≥ 0$"),
                    (dict(resolution=float("nan")), r"^force sensor resolution = nan N must be ≥ 0$"),
                    (dict(delay=1.5), r"^force sensor delay = 1\.5 must be a whole number of samples ≥ 0$"),
                    (dict(delay=-1), r"^force sensor delay = -1 must be a whole number of samples ≥ 0$"),
                    (dict(bias=[1.0, 2.0]), r"^force sensor bias: 2 values given, 3 expected$")):
        with pytest.raises(ModelError, match=msg):
            ForceSensorModel(WALL, T, **kw)
    ForceSensorModel(WALL, T, noise=0.0, resolution=0.0, delay=0)
    fs = ForceSensorModel(WALL, T, noise=0.3, resolution=0.01, bias=[1, 2, 3], cutoff=12.0, delay=3)
    assert fs.describe() == {"noise": 0.3, "resolution": 0.01, "bias": [1.0, 2.0, 3.0], "cutoff": 12.0,
                             "delay_samples": 3, "delay": pytest.approx(0.021, rel=1e-15)}
    assert ForceSensorModel(WALL, T).describe()["cutoff"] is None


@pytest.mark.parametrize("surface", [Plane([-0.8, 0.36, -0.48], [0.6, 0, 0.5]), Sphere([0.6, 0.1, 0.4], 0.2),
                                     PlaneSet([[-1, 0.1, 0], [0.1, 0.2, -1]], [[0.6, 0, 0], [0, 0, 0.5]])],
                         ids=["plane", "sphere", "planes"])
def test_normal_and_tangential_components(surface):
    """λ = −(GGᵀ)⁻¹GF solves min ‖F + Gᵀλ‖ (least squares written with lstsq); the tangential rest is
    orthogonal to every normal."""
    fs = ForceSensorModel(surface, 0.007)
    x = np.array([0.61, 0.02, 0.52])
    G = np.atleast_2d(surface.gradient(x))
    F = np.array([-30.0, 4.0, -7.0])
    lam = fs.read(F, x)
    want = np.linalg.lstsq(G.T, -F, rcond=None)[0]
    assert np.allclose(lam, want, rtol=1e-12, atol=1e-12) and lam.shape == (surface.m,)
    assert np.array_equal(fs.last_force, F)
    assert np.allclose(fs.last_tangential, F + G.T @ want, rtol=0, atol=1e-12)
    assert np.allclose(G @ fs.last_tangential, 0, atol=1e-11)
    assert np.allclose(fs.normal_components(F, x), want, rtol=1e-12, atol=1e-12)


def test_actuator_saturation_record_and_report():
    act = ActuatorModel([10.0, 20.0, np.inf], 0.01)
    assert np.array_equal(act.apply(0.0, [5.0, -5.0, 1e6]), [5.0, -5.0, 1e6])
    assert np.array_equal(act.apply(0.01, [15.0, -25.0, 0.0]), [10.0, -20.0, 0.0])
    assert np.array_equal(act.apply(0.02, [10.0, 20.0, 0.0]), [10.0, 20.0, 0.0])  # at the limit: not saturated
    assert np.array_equal(act.apply(0.03, [-11.0, 0.0, 0.0]), [-10.0, 0.0, 0.0])
    assert list(act.times) == [0.0, 0.01, 0.02, 0.03]
    r = act.report()
    assert r == {"saturated_time": pytest.approx(0.02, rel=1e-15), "saturated_time_per_joint": [0.02, 0.01, 0.0],
                 "first_saturation": {"t": 0.01, "joints": [1, 2]}}
    r2 = act.report(t_from=0.02)
    assert r2["saturated_time_after_transient"] == pytest.approx(0.01, rel=1e-15)
    assert r2["saturated_fraction_after_transient"] == pytest.approx(0.5, rel=1e-15)
    assert act.report(t_from=0.02 + 1e-13)["saturated_time_after_transient"] == pytest.approx(0.01)  # 1e-12 slack
    assert act.report(t_from=0.021)["saturated_fraction_after_transient"] == 1.0
    assert act.report(t_from=1.0)["saturated_fraction_after_transient"] == 0.0
    assert act.describe() == {"torque_limits": [10.0, 20.0, math.inf]}
    quiet = ActuatorModel([1.0], 0.1)
    quiet.apply(0.0, [0.5])
    assert "first_saturation" not in quiet.report() and quiet.report()["saturated_time"] == 0.0
    for bad, shown in (([1.0, 0.0], "[1.0, 0.0]"), ([-1.0], "[-1.0]"), ([float("nan")], "[nan]")):
        with pytest.raises(ModelError, match=rf"^torque limits must be > 0 \(got {__import__('re').escape(shown)}\)$"):
            ActuatorModel(bad, 0.1)


def test_delay_samples_at_and_off_the_grid():
    assert delay_samples(0.0, 0.007) == 0 and delay_samples(0.021, 0.007) == 3 and delay_samples(7.0, 0.007) == 1000
    assert delay_samples(0.007 * (1 + 5e-10), 0.007) == 1
    assert delay_samples(7.0 * (1 + 5e-10), 0.007) == 1000  # the 1e-9 tolerance scales with k
    with pytest.raises(ModelError, match=r"^delay = 0\.01 s is not a whole number of samples of T = 0\.007 s "
                                         r"\(1\.429 samples; use 0\.007 or 0\.014 s\)$"):
        delay_samples(0.01, 0.007)
    for bad in (-0.007, float("nan"), float("inf")):
        with pytest.raises(ModelError, match=rf"^delay = {bad} s must be ≥ 0$"):
            delay_samples(bad, 0.007)


def _truth(force, x):
    return PlantState(t=0.0, q=np.zeros(3), qdot=np.zeros(3), lam=np.array([1.0]), phi=np.zeros(1), x=np.asarray(x),
                      force=np.asarray(force, dtype=float))


def test_suite_measure_actuate_metrics_describe():
    enc = EncoderModel(3, 0.01)
    fs = ForceSensorModel(WALL, 0.007, bias=[0.5, 0, 0])
    act = ActuatorModel([5.0, 5.0, 5.0], 0.007)
    s = SensorSuite(encoder=enc, force=fs, actuator=act, seed=4)
    meas = Measurement(q=np.array([0.123, 0.456, 0.789]), force=np.array([99.0]))
    out = s.measure(0.0, meas, _truth([40.0, 1.0, 0.0], [0.626, 0, 0.5]))  # pushing on the wall x = 0.626
    assert np.allclose(out.q, [0.12, 0.46, 0.79], rtol=0, atol=1e-15)
    assert np.allclose(out.force, [40.5], rtol=1e-15)  # the sensor's (with its bias), not the plant's ideal 99 N
    assert np.array_equal(s.actuate(0.0, [6.0, -1.0, 0.0]), [5.0, -1.0, 0.0])
    assert s.metrics()["saturated_time"] == pytest.approx(0.007) and "saturated_time_after_transient" in s.metrics(0.0)
    assert s.describe() == {"seed": 4, "encoder": enc.describe(), "force": fs.describe(), "actuator": act.describe()}
    ideal = SensorSuite()
    o2 = ideal.measure(0.0, meas, _truth([-40.0, 1.0, 0.0], [0.626, 0, 0.5]))
    assert np.array_equal(o2.q, meas.q) and np.array_equal(o2.force, [99.0])
    tau = np.array([60.0, 0.0, 0.0])
    assert ideal.actuate(0.0, tau) is tau and ideal.metrics() == {} and ideal.metrics(1.0) == {}
    assert ideal.describe() == {"seed": None, "encoder": None, "force": None, "actuator": None}


def _specs(**force):
    f = dict(noise=0.0, resolution=0.0, bias=0.0, cutoff=None, delay=0.0) | force
    return SimpleNamespace(seed=11, encoder=SimpleNamespace(resolution=1e-4, noise=1e-5), force=SimpleNamespace(**f))


def test_make_sensor_suite_streams_limits_and_keys():
    s = make_sensor_suite(_specs(noise=0.5, delay=0.014), SimpleNamespace(saturate=True, torque_limits=None),
                          n=3, T=0.007, surface=WALL, torque_limits=np.array([50.0, 60.0, 70.0]))
    e_seq, f_seq = np.random.SeedSequence(11).spawn(2)
    assert s.seed == 11 and s.force.delay == 2 and s.force.noise == 0.5 and s.force.surface is WALL
    assert s.encoder.rng.standard_normal() == np.random.default_rng(e_seq).standard_normal()
    assert s.force.rng.standard_normal() == np.random.default_rng(f_seq).standard_normal()
    assert np.array_equal(s.encoder.resolution, [1e-4] * 3) and np.array_equal(s.encoder.noise, [1e-5] * 3)
    assert s.actuator.limits.tolist() == [50.0, 60.0, 70.0] and s.actuator.T == 0.007
    s2 = make_sensor_suite(None, SimpleNamespace(saturate=True, torque_limits=[1.0, 2.0, 3.0]), n=3, T=0.007,
                           surface=WALL, torque_limits=np.array([50.0, 60.0, 70.0]))
    assert s2.encoder is None and s2.force is None and s2.seed is None and s2.actuator.limits.tolist() == [1, 2, 3]
    s3 = make_sensor_suite(None, SimpleNamespace(saturate=True, torque_limits=4.0), n=3, T=0.007, surface=WALL,
                           torque_limits=np.ones(3))
    assert s3.actuator.limits.tolist() == [4.0, 4.0, 4.0]
    assert make_sensor_suite(None, SimpleNamespace(saturate=False, torque_limits=[1, 2, 3]), n=3, T=0.007,
                             surface=WALL, torque_limits=np.ones(3)).actuator is None
    assert make_sensor_suite(None, None, n=3, T=0.007, surface=WALL, torque_limits=np.ones(3)) == SensorSuite()
    cases = [(_specs(delay=0.01), "sensors.force.delay", "delay = 0.01 s is not a whole number"),
             (_specs(noise=-1.0), "sensors.force", "force sensor noise = -1.0 N must be ≥ 0"),
             (SimpleNamespace(seed=1, encoder=SimpleNamespace(resolution=[1, 2], noise=0.0), force=_specs().force),
              "sensors.encoder", "encoder resolution: 2 values given, 3 expected")]
    for spec, key, msg in cases:
        with pytest.raises(ScenarioError) as ei:
            make_sensor_suite(spec, None, n=3, T=0.007, surface=WALL, torque_limits=np.ones(3))
        (path, text), = ei.value.problems
        assert path == key and text.startswith(msg)
    for lim in ([1.0, 0.0, 1.0], [1.0, 1.0]):
        with pytest.raises(ScenarioError) as ei:
            make_sensor_suite(None, SimpleNamespace(saturate=True, torque_limits=lim), n=3, T=0.007, surface=WALL,
                              torque_limits=np.ones(3))
        (path, text), = ei.value.problems
        assert path == "actuators.torque_limits"
        assert text == ("torque limits: must be > 0 (got [1.0, 0.0, 1.0])" if len(lim) == 3
                        else "torque limits: 2 values given, 3 expected")


class _ScaledWall(Surface):
    """ψ(x) = 2 nᵀ(x − p): flat, with a gradient of length 2 (not a signed distance)."""

    flat = True

    def __init__(self, normal, point):
        self.n, self.p = np.asarray(normal, dtype=float), np.asarray(point, dtype=float)

    def value(self, x):
        return np.array([2.0 * self.n @ (np.asarray(x) - self.p)])

    def gradient(self, x):
        return 2.0 * self.n.reshape(1, 3) + 0.0 * np.asarray(x, dtype=float).reshape(1, 3)  # a point is needed

    def hessian(self, x):
        return np.zeros((1, 3, 3))

    def describe(self):
        return {"type": "scaled"}


class _Ball(_ScaledWall):
    """ψ(x) = |x − c|² − r²: curved, gradient 2(x − c)."""

    flat = False

    def value(self, x):
        return np.array([(np.asarray(x) - self.p) @ (np.asarray(x) - self.p) - 0.25])

    def gradient(self, x):
        return 2.0 * (np.asarray(x, dtype=float) - self.p).reshape(1, 3)

    def hessian(self, x):
        return 2.0 * np.eye(3).reshape(1, 3, 3)


def test_normal_component_of_a_gradient_that_is_not_unit_length():
    F = np.array([-30.0, 4.0, 2.0])
    flat = ForceSensorModel(_ScaledWall([-1.0, 0.0, 0.0], [0.6, 0.0, 0.0]), 0.007)
    # λ = −(GGᵀ)⁻¹GF with G = (−2, 0, 0): G·F = 60, G·G = 4, λ = −15
    lam = flat.read(F, np.zeros(3))
    assert lam.tolist() == [-(2.0 * 30.0) / 4.0] and lam[0] == -15.0
    assert np.allclose(flat.last_tangential, F + np.array([-2.0, 0, 0]) * -15.0, rtol=0, atol=1e-15)
    ball = ForceSensorModel(_Ball([0, 0, 0], [0.1, 0.0, 0.0]), 0.007)
    x = np.array([0.4, 0.3, 0.0])  # G = 2(x − c) = (0.6, 0.6, 0): G·F = −15.6, G·G = 0.72, λ = 15.6/0.72
    want = 15.6 / 0.72
    assert ball.normal_components(F, x) == pytest.approx([want], rel=1e-14)
    suite = SensorSuite(force=ball)
    out = suite.measure(0.0, Measurement(q=np.zeros(3), force=np.array([0.0])), _truth(F, x))
    assert out.force == pytest.approx([want], rel=1e-14)


def test_integer_inputs_give_float_readings():
    assert EncoderModel(2, [1, 2]).resolution.dtype == float and EncoderModel(2, 0, [1, 2]).noise.dtype == float
    f = FirstOrderLowPass(5.0, 0.007)
    y0 = f(np.array([2, 0]))
    assert y0.dtype == float and y0.tolist() == [2.0, 0.0]
    act = ActuatorModel([1, 2], 0.007)
    assert act.limits.dtype == float
    out = act.apply(0.0, [1, 1])
    assert out.dtype == float and out.tolist() == [1.0, 1.0]
    nested = ActuatorModel([[1.0, 2.0]], 0.007)
    assert nested.limits.shape == (2,) and nested.apply(0.0, [3.0, -3.0]).tolist() == [1.0, -2.0]
    fs = ForceSensorModel(WALL, 0.007)
    r = fs.read_vector(np.array([[1.0, 2.0, 3.0]]))
    assert r.shape == (3,) and r.tolist() == [1.0, 2.0, 3.0]


def test_noiseless_force_sensor_draws_nothing():
    fs = ForceSensorModel(WALL, 0.007, rng=np.random.default_rng(3))
    fs.read([1.0, 2.0, 3.0], np.zeros(3))
    assert fs.rng.standard_normal() == np.random.default_rng(3).standard_normal()
    fs = ForceSensorModel(WALL, 0.007, rng=np.random.default_rng(3), delay=2)
    fs.read_vector([1.0, 2.0, 3.0])
    assert fs.rng.standard_normal() == np.random.default_rng(3).standard_normal()


def test_actuator_report_empty_and_after_transient_edges():
    act = ActuatorModel([1.0, 1.0], 0.5)
    assert act.report() == {"saturated_time": 0.0, "saturated_time_per_joint": [0.0, 0.0]}
    assert act.report(0.25) == {"saturated_time": 0.0, "saturated_time_per_joint": [0.0, 0.0],
                                "saturated_time_after_transient": 0.0, "saturated_fraction_after_transient": 0.0}
    for t, tau in ((0.0, [2.0, 0.0]), (0.5, [0.0, 0.0]), (1.0, [2.0, 2.0]), (1.5, [0.0, -2.0])):
        act.apply(t, tau)
    # from t_from = 0.5 + 1e-12: the sample at 0.5 is within 1e-12 of it and counts
    assert (0.5 + 1e-12) - 1e-12 == 0.5
    rep = act.report(0.5 + 1e-12)
    assert rep["saturated_time_after_transient"] == 1.0 and rep["saturated_fraction_after_transient"] == 2 / 3
    assert rep["saturated_time"] == 1.5 and rep["saturated_time_per_joint"] == [1.0, 1.0]
    assert rep["first_saturation"] == {"t": 0.0, "joints": [1]}


def test_delay_tolerance_is_relative_to_one_sample_at_least():
    T = 0.01
    assert delay_samples(T * (1 + 0.5e-9), T) == 1
    with pytest.raises(ModelError, match=r"^delay = 0\.01 s is not a whole number of samples of T = 0\.01 s "):
        delay_samples(T * (1 + 1.5e-9), T)


def test_make_sensor_suite_passes_every_force_setting():
    s = make_sensor_suite(_specs(noise=0.25, resolution=0.5, bias=[1.0, -2.0, 0.5], cutoff=30.0, delay=0.007), None,
                          n=3, T=0.007, surface=WALL, torque_limits=np.ones(3))
    assert s.force.describe() == {"noise": 0.25, "resolution": 0.5, "bias": [1.0, -2.0, 0.5], "cutoff": 30.0,
                                  "delay_samples": 1, "delay": 0.007}
    assert s.force.filter.alpha == pytest.approx(1.0 - math.exp(-2 * math.pi * 30.0 * 0.007), rel=1e-15)


def test_noise_blocks_are_the_per_sample_draws():
    from forcectl.plants.sensors import _NoiseBlocks

    twin = np.random.default_rng(5)
    nb = _NoiseBlocks(np.random.default_rng(5), 3)
    got = [nb.next() for _ in range(3)]
    rows = nb.take(600)  # across a block boundary (512 per request)
    nb.unread(4)
    again = [nb.next() for _ in range(4)]
    want = [twin.standard_normal(3) for _ in range(603)]
    assert all(np.array_equal(g, w) for g, w in zip(got, want[:3]))
    assert rows.shape == (600, 3) and np.array_equal(rows, np.array(want[3:]))
    assert all(np.array_equal(a, w) for a, w in zip(again, want[599:603]))
    legacy = _NoiseBlocks(np.random.RandomState(2), 2)  # not a Generator: one request per sample
    ref = np.random.RandomState(2)
    assert np.array_equal(legacy.next(), ref.standard_normal(2))
    t = legacy.take(3)
    assert t.shape == (3, 2) and np.array_equal(t, np.array([ref.standard_normal(2) for _ in range(3)]))
    legacy.unread(0)
    with pytest.raises(ValueError, match=r"^draws of this generator cannot be given back$"):
        legacy.unread(1)


@pytest.mark.parametrize("cutoff, delay", [(None, 0), (5.0, 0), (None, 2), (5.0, 1)])
def test_quantised_force_sensor_on_a_plane_every_path(cutoff, delay):
    """F_meas = ρ·round((y_{k−d} + b + σn)/ρ), y the low-pass of F (or F), λ = −n·F_meas: on a plane with
    ρ > 0 (the inline path when there is no filter and no delay), from a twin of the generator."""
    T, rho, sig, b = 0.007, 0.01, 0.3, np.array([0.5, -0.25, 0.125])
    fs = ForceSensorModel(WALL, T, noise=sig, resolution=rho, bias=b, cutoff=cutoff, delay=delay,
                          rng=np.random.default_rng(9))
    twin = np.random.default_rng(9)
    alpha = 1.0 - math.exp(-2 * math.pi * cutoff * T) if cutoff else 1.0
    forces = [np.array([-40.0 - k, 1.0 + 0.5 * k, -2.0]) for k in range(6)]
    y, hist = None, []
    for F in forces:
        y = F.copy() if y is None else y + alpha * (F - y)
        hist.append(y.copy())
        yd = hist[max(0, len(hist) - 1 - delay)]
        want = rho * np.round((yd + b + sig * twin.standard_normal(3)) / rho)
        lam = fs.read(F, np.zeros(3))
        assert np.allclose(fs.last_force, want, rtol=0, atol=1e-12)
        assert lam == pytest.approx([want[0]], abs=1e-12)  # n = (−1, 0, 0): λ = −n·F = F_x
        assert np.allclose(fs.last_tangential, want * [0, 1, 1], rtol=0, atol=1e-12)
    quiet = ForceSensorModel(WALL, T, resolution=rho, rng=np.random.default_rng(3))
    assert quiet.read(np.array([-12.3456, 0.0, 0.0]), np.zeros(3)).tolist() == [-12.35]
    assert quiet.rng.standard_normal() == np.random.default_rng(3).standard_normal()  # noiseless: nothing drawn


@pytest.mark.parametrize("first, count", [(3, 510), (3, 1025), (3, 509)])
def test_noise_blocks_take_across_a_block_edge(first, count):
    from forcectl.plants.sensors import _NoiseBlocks

    twin = np.random.default_rng(8)
    nb = _NoiseBlocks(np.random.default_rng(8), 2)
    for _ in range(first):
        nb.next()
    rows = nb.take(count)
    want = np.array([twin.standard_normal(2) for _ in range(first + count + 1)])
    assert rows.shape == (count, 2) and np.array_equal(rows, want[first:first + count])
    assert np.array_equal(nb.next(), want[first + count])


def test_inline_force_path_with_a_scaled_normal_and_a_nested_force():
    fs = ForceSensorModel(_ScaledWall([-1.0, 0.0, 0.0], [0.6, 0.0, 0.0]), 0.007, resolution=0.5, bias=[0.3, 0, 0])
    lam = fs.read(np.array([[-30.0, 4.0, 2.0]]), np.zeros(3))  # nested (1, 3): read as a 3-vector
    F = np.array([-29.5, 4.0, 2.0])  # 0.5·round((F + b)/0.5)
    assert fs.last_force.tolist() == F.tolist() and lam.tolist() == [-(2.0 * 29.5) / 4.0]
    one = ForceSensorModel(WALL, 0.007, resolution=0.01, delay=1)  # a delay without a filter: not inline
    assert one.read([-10.0, 0, 0], np.zeros(3)).tolist() == [-10.0]
    assert one.read([-20.0, 0, 0], np.zeros(3)).tolist() == [-10.0]  # one sample late
    assert one.read([-30.0, 0, 0], np.zeros(3)).tolist() == [-20.0]
