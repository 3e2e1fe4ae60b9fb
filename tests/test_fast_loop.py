"""The compiled loop (forcectl.sim.loop._Fast, forcectl.kernels.loop_samples) against the sample loop.

The standard case of a run (the paper's controller with m = 1, the rigid plant, the test bed's
sensors) is computed in compiled code block by block. It must give the sample loop's numbers
exactly (the same operations in the same order: every logged signal bit for bit, the events, the
status) and leave the controller, the plant and the sensors as the sample loop leaves them. Each
test runs the same scenario twice in this process, once with ``FORCECTL_FAST_LOOP=0``.
"""
from __future__ import annotations

import numpy as np
import pytest

from forcectl import kernels as compiled

from forcectl.util import interrupt

from forcectl.sim import loop
from forcectl.errors import DivergenceError, Interrupted
from forcectl.sim.experiment import build
from forcectl.scenario import load_scenario
from forcectl.plants.sensors import _NoiseBlocks

pytestmark = pytest.mark.skipif(not compiled.available(), reason="numba not installed (the pure-Python path runs)")

_SPHERE = "surface={type: sphere, center: [0.826, 0.0, 0.535], radius: 0.206155281280883, outside: true}"
_BED = "sensors={seed: 7, encoder: {resolution: 1.571e-5}, force: {noise: 0.2, resolution: 0.025}}"
_NOISY = ("sensors={seed: 3, encoder: {resolution: [1.571e-5, 0.0, 2e-5], noise: 1e-5}, "
          "force: {noise: 0.3, resolution: 0.0, bias: [0.5, -0.2, 0.1]}}")


def _run(overrides, fast: bool, monkeypatch, calls=None, **kw):
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1" if fast else "0")
    e = build(load_scenario("a465-paper", overrides))
    if calls is not None:
        real = compiled.loop_samples

        def counted(*a):
            calls.append(a[1])
            return real(*a)

        monkeypatch.setattr(compiled, "loop_samples", counted)
    try:
        res, err = e.simulate(**kw), None
    except DivergenceError as exc:
        res, err = exc.result, exc
    monkeypatch.setattr(compiled, "loop_samples", compiled.loop_samples)
    return e, res, err


def _same(a, b):
    assert np.array_equal(a.t, b.t)
    assert set(a.signals) == set(b.signals)
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k], equal_nan=True), k
    assert a.events == b.events
    assert a.meta == b.meta


def _same_objects(e1, e2):
    c1, c2, p1, p2 = e1.controller, e2.controller, e1.plant, e2.plant
    for name in ("q_hat", "z", "qdot_hat", "qdot_o", "qdot_r", "qddot_r_hat", "tau", "delta_F", "delta_lambda",
                 "lambda_d", "J_phi", "_qhat", "_vo", "_dF"):
        assert np.array_equal(getattr(c1, name), getattr(c2, name)), name
    assert p1.t == p2.t and p1._separating == p2._separating
    for name in ("q", "qdot", "lam", "tau", "_x", "_phi"):
        assert np.array_equal(getattr(p1, name), getattr(p2, name)), name
    t1, t2 = p1.truth(), p2.truth()
    for name in ("q", "qdot", "lam", "phi", "x", "force"):
        assert np.array_equal(getattr(t1, name), getattr(t2, name)), name
    s1, s2 = e1.sensors, e2.sensors
    if s1 is not None:
        assert np.array_equal(s1.force.last_force, s2.force.last_force)
        assert np.array_equal(s1.force.last_tangential, s2.force.last_tangential)
        for a, b in ((s1.force, s2.force), (s1.encoder, s2.encoder)):  # the next noise draws agree too
            assert np.array_equal(a._draws.take(5), b._draws.take(5))


@pytest.mark.parametrize("case", ["plane", "sphere", "bed", "noisy", "saturated"])
def test_the_compiled_loop_gives_the_sample_loops_numbers(case, monkeypatch):
    """2 s of the reference (286 samples, several blocks): every signal bit for bit, and the objects after."""
    ov = {"plane": [], "sphere": [_SPHERE], "bed": [_BED], "noisy": [_NOISY],
          "saturated": [_BED, "actuators={saturate: true, torque_limits: [15.0, 60.0, 12.0]}"]}[case]
    ov = ["timing.t_end=17.0"] + ov
    calls: list[int] = []
    e1, a, _ = _run(ov, True, monkeypatch, calls)
    e2, b, _ = _run(ov, False, monkeypatch)
    assert len(a.t) == 286 and sum(calls) == 284  # all but the first two samples in compiled blocks
    _same(a, b)
    _same_objects(e1, e2)


def test_streamed_in_small_chunks_and_interrupted(monkeypatch, tmp_path):
    """A streamed run (chunks of 50 rows, not a multiple of the block) stopped by a signal: the same
    rows both ways up to where each stopped, the fast one at most one block later, every row complete."""
    from forcectl.results.stream import TimeSeriesWriter
    from forcectl.results.result import Result

    monkeypatch.setattr(loop, "CHUNK_ROWS", 50)
    seen = []

    def stop_at(t):
        seen.append(t)
        if t >= 1.0 and interrupt.received is None:
            interrupt.received = 15

    out = {}
    for fast in (True, False):
        monkeypatch.setenv("FORCECTL_FAST_LOOP", "1" if fast else "0")
        e = build(load_scenario("a465-paper", ["timing.t_end=20.0", _BED]))
        sink = TimeSeriesWriter(tmp_path / f"ts{fast}.csv", 716)
        try:
            with pytest.raises(Interrupted) as info:
                e.simulate(progress=stop_at, sink=sink)
        finally:
            interrupt.received = None
        out[fast] = (info.value.result, Result.from_csv(tmp_path / f"ts{fast}.csv"))
    (fa, fa_csv), (sl, sl_csv) = out[True], out[False]
    n_slow, n_fast = len(sl.t), len(fa.t)
    assert n_slow == 144  # samples 0 … 143: the signal came with the progress call of sample 143 (1.001 s)
    assert n_slow <= n_fast <= n_slow + loop.FAST_BLOCK
    assert len(fa_csv.t) == n_fast and np.allclose(np.diff(fa_csv.t), 0.007)
    for k in ("q", "tau", "lambda_meas", "F_t", "V"):
        assert np.array_equal(fa[k][:n_slow], sl[k], equal_nan=True), k
        assert np.array_equal(fa_csv[k], fa[k], equal_nan=True), k


def test_a_diverging_run_stops_at_the_same_sample(monkeypatch):
    """k_d below condition (44): the screen fails inside a compiled block; the same divergence
    (time, quantity, value, hint) and the same partial result both ways."""
    ov = ["timing.t_end=40.0", "controller.k_d=2.0"]
    e1, a, ea = _run(ov, True, monkeypatch)
    e2, b, eb = _run(ov, False, monkeypatch)
    assert ea is not None and eb is not None
    assert (ea.time, ea.quantity, ea.value, ea.hint) == (eb.time, eb.quantity, eb.value, eb.hint)
    assert a.status == "diverged" and len(a.t) > 10
    _same(a, b)
    _same_objects(e1, e2)


def test_cases_outside_the_kernel_take_the_sample_loop(monkeypatch):
    """A filtered force sensor and a force sensor on a curved surface are not in the kernel: the run
    does not call it (the actuators' saturation is: tests/test_compiled_testbed.py)."""
    for ov in (["timing.t_end=15.5", "sensors={seed: 1, force: {noise: 0.1, cutoff: 30.0}}"],
               ["timing.t_end=15.5", _SPHERE, _BED]):
        calls: list[int] = []
        _run(ov, True, monkeypatch, calls)
        assert calls == [], ov
    calls = []
    _run(["timing.t_end=15.5"], True, monkeypatch, calls)
    assert sum(calls) > 0


def test_noise_blocks_give_the_per_sample_stream():
    """next / take / unread return exactly rng.standard_normal(size) called once per sample."""
    ref = np.random.default_rng(11)
    want = np.array([ref.standard_normal(3) for _ in range(1300)])
    nb = _NoiseBlocks(np.random.default_rng(11), 3)
    got = [nb.next() for _ in range(7)]
    got += list(nb.take(600))
    nb.unread(100)  # 100 of them not used: handed back
    got = got[:-100]
    got += [nb.next() for _ in range(3)]
    got += list(nb.take(1300 - len(got)))
    assert np.array_equal(np.array(got), want)
