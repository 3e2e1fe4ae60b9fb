"""Cost linear in the run length (issue 25): past ``JointReference.cache_limit`` samples the reference
is solved as the loop asks for it, once per sample, continuing the chain of solutions of ``precompute``
(so the numbers are those of a run whose reference fits the cache), and an unreachable point there
stops the run with every sample before it kept."""
from __future__ import annotations

import numpy as np
import pytest

from forcectl.errors import DivergenceError
from forcectl.scenario import load_scenario
from forcectl.sim.experiment import build
from forcectl.task import refcache
from forcectl.task.reference import JointReference


def _run(monkeypatch, limit: int, fast: bool, t_end: float = 17.0, path_hook=None):
    refcache.clear()
    monkeypatch.setenv("FORCECTL_FAST_LOOP", "1" if fast else "0")
    monkeypatch.setattr(JointReference, "cache_limit", limit)
    solves: list[float] = []
    real = JointReference._solve

    def counted(self, t):
        solves.append(t)
        return real(self, t)

    monkeypatch.setattr(JointReference, "_solve", counted)
    e = build(load_scenario("a465-paper", [f"timing.t_end={t_end}"]))
    if path_hook is not None:
        path_hook(e.controller.joint_reference)
    try:
        r, err = e.simulate(), None
    except DivergenceError as exc:
        r, err = exc.result, exc
    monkeypatch.setattr(JointReference, "_solve", real)
    refcache.clear()
    return e, r, err, solves


@pytest.mark.parametrize("fast", [True, False])
def test_a_run_longer_than_the_cache_solves_each_sample_once_and_gives_the_same_numbers(monkeypatch, fast):
    """286 samples with a cache of 100: the reference holds 100 solved samples, every sample is solved
    exactly once, and the run equals the one whose whole reference was cached, bit for bit."""
    e_small, small, _, n_small = _run(monkeypatch, 100, fast)
    e_big, big, _, n_big = _run(monkeypatch, 20_000, fast)
    assert len(small.t) == 286
    assert len(e_small.controller.joint_reference._cache) == 100
    assert sorted(n_small) == sorted(n_big) and len(set(n_small)) == len(n_small) == 286
    for k in big.signals:
        assert np.array_equal(small.signals[k], big.signals[k], equal_nan=True), k
    assert small.meta == big.meta


def test_an_unreachable_point_past_the_cache_stops_the_run_keeping_what_was_computed(monkeypatch):
    """The path leaves the workspace at t = 16 s, past the 100 solved samples: the run stops at the first
    sample at or after 16 s, with the reference named and the samples before it kept."""
    def hook(ref):
        sample = ref.path.sample

        def far(t):
            x, xd, xdd = sample(t)
            return (x + np.array([5.0, 0.0, 0.0]) if t >= 16.0 else x), xd, xdd

        ref.path.sample = far

    for fast in (True, False):
        _, r, err, _ = _run(monkeypatch, 100, fast, path_hook=hook)
        assert err is not None and "inverse kinematics" in err.quantity
        assert r.meta["status"] == "diverged"
        assert len(r.t) == 143 and r.t[-1] < 16.0 <= r.t[-1] + 0.007 + 1e-9  # samples 0 … 142 (t < 16 s)
        assert np.isfinite(r["q"]).all() and np.isfinite(r["tau"]).all()
