"""Speed of the simulation core and of a study (issue 10, part 5). A script, not a test.

    python benchmarks/speed.py [--seconds 5] [--repeat 3] [--study-runs 40] [--json FILE]

Everything is measured in this one run, as ratios, because the machine may be shared (wall times
then include waiting for a core; CPU times of this thread are printed beside them):

(a) the single-run loop (``loop.simulate`` of the A465 reference, ``--seconds`` simulated) on the
    plane and on a sphere through the same circle, on the compiled path (``forcectl.kernels``) and
    on the pure-Python path (Pinocchio from Python: the code as it was before, still the fallback),
    interleaved, median of ``--repeat`` runs each; the ratio is the speed-up; beside them the
    compiled kernels called sample by sample (``FORCECTL_FAST_LOOP=0``), the loop before its
    standard case ran in compiled blocks;
(b) the controller update (``HybridObserverController.update``): median per call on both paths, in
    the sample-by-sample loop (the compiled blocks make no method call to time);
(c) unchanged results: the whole 40 s reference run both ways, the largest difference of every
    logged signal relative to its column's scale;
(d) the 1000-run study of 40 s A465 runs (``a465-robustness``: rigid wall, sensors, random model
    error) on 2 local cores: ``forcectl sweep`` itself on a local Dask cluster of 2 workers, the
    whole command timed (cluster start, table and all), with ``--study-runs 1000`` the shipped study,
    fewer runs (``--set samples=N``) extrapolated.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import record_calls, sample_loop  # noqa: E402

SPHERE = "surface={type: sphere, center: [0.826, 0.0, 0.535], radius: 0.206155281280883, outside: true}"


def _exp(surface: str, t_end: float, compiled: bool):
    from forcectl.sim.experiment import build
    from forcectl.scenario import load_scenario

    ov = [f"timing.t_end={t_end!r}"] + ([SPHERE] if surface == "sphere" else [])
    e = build(load_scenario("a465-paper", ov))
    if not compiled:
        e.plant._kargs = None
        e.controller.compiled = False
    return e


def bench_loop(seconds: float, repeat: int) -> dict:
    """The loop three ways, interleaved: pure Python; the compiled kernels called sample by sample
    (``FORCECTL_FAST_LOOP=0``: the controller update and the plant step as methods, sensors, log and
    screen in Python); and as it runs by default (the standard case in compiled blocks of samples)."""
    import contextlib

    out: dict = {}
    t_end = 15.0 + seconds
    variants = (("python", False, False), ("kernels_per_sample", True, False), ("compiled", True, True))
    for surface in ("plane", "sphere"):
        _exp(surface, 15.1, True).simulate()  # compile / load the kernels once
        walls: dict = {v[0]: [] for v in variants}
        cpus: dict = {v[0]: [] for v in variants}
        for _ in range(repeat):
            for name, compiled, blocks in variants:
                e = _exp(surface, t_end, compiled)
                with contextlib.nullcontext() if blocks else sample_loop():
                    c0, t0 = time.thread_time(), time.perf_counter()
                    r = e.simulate()
                    walls[name].append(time.perf_counter() - t0)
                    cpus[name].append(time.thread_time() - c0)
        n = len(r.t)
        res = {k: {"wall_s": statistics.median(walls[k]), "cpu_s": statistics.median(cpus[k]),
                   "us_per_sample_cpu": 1e6 * statistics.median(cpus[k]) / n} for k, _, _ in variants}
        res["speedup_wall"] = res["python"]["wall_s"] / res["compiled"]["wall_s"]
        res["speedup_cpu"] = res["python"]["cpu_s"] / res["compiled"]["cpu_s"]
        res["blocks_vs_per_sample_cpu"] = res["kernels_per_sample"]["cpu_s"] / res["compiled"]["cpu_s"]
        res["samples"] = n
        out[surface] = res
    return out


def bench_update(samples: int = 2000) -> dict:
    """Median per call of ``HybridObserverController.update`` in a running loop, both paths: wall
    time (``perf_counter_ns``) and, in a second run, this thread's CPU time (``thread_time_ns``: not
    inflated by waiting for a core on a shared machine)."""
    out: dict = {}
    for compiled in (False, True):
        name = "compiled" if compiled else "python"
        for clock, label in ((time.perf_counter_ns, ""), (time.thread_time_ns, "_cpu")):
            e = _exp("plane", 15.0 + samples * 0.007, compiled)
            (ns,) = record_calls(e.controller, "update", clock)
            with sample_loop():  # the update as a method call at every sample
                e.simulate()
            out[name + label] = statistics.median(ns[1:]) / 1e3
    out["speedup"] = out["python"] / out["compiled"]
    out["speedup_cpu"] = out["python_cpu"] / out["compiled_cpu"]
    return out


def bench_unchanged() -> dict:
    a = _exp("plane", 55.0, True).simulate()
    b = _exp("plane", 55.0, False).simulate()
    rel = {}
    for k, y in b.signals.items():
        if np.all(np.isnan(y)):
            continue
        y2, x2 = y.reshape(len(y), -1), a.signals[k].reshape(len(y), -1)
        scale = np.nanmax(np.abs(y2), axis=0)
        scale[scale == 0] = 1.0
        rel[k] = float(np.nanmax(np.abs(x2 - y2) / scale))
    return {"samples": len(a.t), "max_rel": rel, "phi_abs": float(np.max(np.abs(a["phi"] - b["phi"])))}


def bench_study(runs: int, workers: int = 2) -> dict:
    """``forcectl sweep a465-robustness`` (``--set samples=RUNS`` below 1000) on a local cluster of
    ``workers`` processes, as a user runs it: wall time of the whole command (cluster start and the
    table included) and the CPU time of it and all its worker processes."""
    import resource
    import subprocess
    import tempfile

    import pandas as pd

    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-m", "forcectl", "sweep", "a465-robustness", "--out", d, "--workers", str(workers),
               "-q", "--no-figures"] + ([] if runs >= 1000 else ["--set", f"samples={runs}"])
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        doc = json.loads((Path(d) / "study.json").read_text())
        df = pd.read_parquet(Path(d) / "runs.parquet")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    n = len(df)
    return {"runs": n, "workers": workers, "wall_s": wall, "cpu_s": cpu, "cpu_per_run_s": cpu / n,
            "study_wall_s": doc["wall_s"], "run_wall_s_median": float(df["wall_s"].median()),
            "extrapolated_1000_runs_min": 1000 * wall / n / 60.0, "counts": doc["counts"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per loop run (default 5)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--study-runs", type=int, default=40, dest="study_runs",
                    help="a465-robustness runs for (d) (default 40; 1000: the whole study as shipped)")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    from forcectl import kernels as compiled

    if not compiled.available():
        print("the compiled path is not available (numba missing or FORCECTL_COMPILED=0)")
        return 1
    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, load average {load:.1f} at the start (shared: ratios, not absolutes)")
    out: dict = {"load_average_start": load}
    lp = bench_loop(args.seconds, args.repeat)
    out["loop"] = lp
    print(f"(a) the loop, {args.seconds:g} s of the A465 reference ({lp['plane']['samples']} samples), median of "
          f"{args.repeat}:")
    for s, target in (("plane", 2.0), ("sphere", 3.0)):
        r = lp[s]
        print(f"    {s:6s} pure Python {r['python']['wall_s']:6.2f} s wall ({r['python']['us_per_sample_cpu']:6.0f} us CPU"
              f"/sample)   compiled {r['compiled']['wall_s']:6.2f} s ({r['compiled']['us_per_sample_cpu']:6.0f} us)   "
              f"speed-up {r['speedup_wall']:.2f}x wall, {r['speedup_cpu']:.2f}x CPU   (target >= {target:g}x)")
        print(f"           the kernels called sample by sample (FORCECTL_FAST_LOOP=0): "
              f"{r['kernels_per_sample']['us_per_sample_cpu']:6.0f} us CPU/sample; the compiled blocks "
              f"{r['blocks_vs_per_sample_cpu']:.2f}x faster on CPU")
    up = bench_update()
    out["update_us"] = up
    print(f"(b) controller update, median per call: pure Python {up['python']:.1f} us wall ({up['python_cpu']:.1f} us CPU), "
          f"compiled {up['compiled']:.1f} us wall ({up['compiled_cpu']:.1f} us CPU); {up['speedup']:.2f}x wall, "
          f"{up['speedup_cpu']:.2f}x CPU (target <= 20 us)")
    un = bench_unchanged()
    out["unchanged"] = un
    worst = max(v for k, v in un["max_rel"].items() if k not in ("phi", "F_t"))
    print(f"(c) unchanged results, 40 s reference ({un['samples']} samples): max |compiled - python| / column scale "
          f"{worst:.2e} (target <= 1e-9); drift phi {un['phi_abs']:.1e} m absolute")
    st = bench_study(args.study_runs) if args.study_runs > 0 else None
    out["study"] = st
    if st is None:
        print("(d) skipped (--study-runs 0)")
    else:
        print(f"(d) forcectl sweep a465-robustness, {st['runs']} runs of 40 s on a local Dask cluster of "
              f"{st['workers']} workers: {st['wall_s']:.1f} s wall for the whole command ({st['wall_s'] / 60:.1f} min; "
              f"the study itself {st['study_wall_s']:.1f} s), {st['cpu_s']:.1f} s CPU of it and its workers "
              f"({st['cpu_per_run_s']:.2f} s per run, median run {st['run_wall_s_median']:.2f} s wall on its worker); "
              + ("" if st["runs"] >= 1000 else f"1000 runs extrapolated: {st['extrapolated_1000_runs_min']:.1f} min; ")
              + f"(target <= 10 min for 1000); outcomes {st['counts']}")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
