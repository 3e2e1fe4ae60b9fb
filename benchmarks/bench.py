"""Performance benchmark of forcectl (issue 2, part 9). A script, not a test.

    python benchmarks/bench.py [--samples 3000] [--repeat 3] [--skip-reproduce]

Prints, with the targets beside the numbers:

(a) the median wall time (µs) of ``HybridObserverController.update`` on the ``a465-paper``
    scenario, measured on every sample of a running closed loop (a few thousand samples, the joint
    reference already precomputed and cached, as in a real run) — the loop's sample-by-sample path
    (``FORCECTL_FAST_LOOP=0``), where the update is a method call; the standard case otherwise runs
    in compiled blocks (``forcectl.kernels.loop_samples``) that make no such call;
(b) the rigid plant's real-time factor (simulated seconds per wall second), counting plant stepping
    only (``RigidContactPlant.step``, on the same sample-by-sample run) and counting the whole loop
    (``loop.simulate`` as it runs by default);
(c) the wall time of ``forcectl reproduce --quiet`` run as a subprocess (the whole command: interpreter
    start, imports, reference, loop, metrics, CSV, figures), median of ``--repeat`` runs, and an
    in-process breakdown of the same work: import, reference IK precompute, the rest of the build,
    loop, metrics, CSV, figures (matplotlib import included), metrics.json + scenario.yaml.

Targets (issue 2, part 9, on the 2-core machine): update ≤ 50 µs; the 40 s reproduce ≤ 4 s.
The machine may be shared with other work: wall times then include waiting for a core. Beside the
wall times the script prints CPU times (the process's own user + system time, which waiting does not
inflate), and the minimum of the repeats; per-call medians are robust to occasional preemption.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import record_calls, sample_loop  # noqa: E402

UPDATE_TARGET_US = 50.0
REPRODUCE_TARGET_S = 4.0

# run in a child interpreter: the import cost of what `forcectl reproduce` imports before it simulates
def _median_min(xs: list[float]) -> tuple[float, float]:
    return statistics.median(xs), min(xs)


def bench_hot_paths(samples: int) -> dict[str, Any]:
    """(a) and (b, plant only): time every update and every plant step of a running loop."""
    from forcectl.sim.experiment import build
    from forcectl.scenario import load_scenario

    sc = load_scenario("a465-paper")
    T = sc.timing.T
    t_end = sc.timing.t_start + (samples - 1) * T
    sc = load_scenario("a465-paper", [f"timing.t_end={t_end!r}"])
    exp = build(sc)  # precomputes (and caches) the joint reference at every sample
    ctrl, plant = exp.controller, exp.plant
    (upd_ns,) = record_calls(ctrl, "update")  # instance attributes shadow the methods for this run only
    step_ns, step_cpu_ns = record_calls(plant, "step", time.perf_counter_ns, time.thread_time_ns)
    with sample_loop():  # the methods are called once per sample there (not inside compiled blocks)
        exp.simulate()
    upd_us = sorted(x / 1e3 for x in upd_ns)
    step_s = sum(step_ns) / 1e9
    sim_s = len(step_ns) * T
    n_sub = int(round(T / plant.h))
    step_med_s = statistics.median(step_ns) / 1e9
    return {
        "plant_rtf_median_step": T / step_med_s,
        "plant_rtf_cpu": sim_s / (sum(step_cpu_ns) / 1e9),
        "samples": len(upd_ns),
        "update_median_us": statistics.median(upd_us),
        "update_p10_us": upd_us[len(upd_us) // 10],
        "update_p90_us": upd_us[(9 * len(upd_us)) // 10],
        "plant_step_median_us": statistics.median(step_ns) / 1e3,
        "plant_substeps_per_sample": n_sub,
        "plant_rtf": sim_s / step_s,
        "plant_us_per_rk4_step": step_s / (len(step_ns) * n_sub) * 1e6,
    }


class _Clock:
    """Wall and CPU time of consecutive segments."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._t, self._c = time.perf_counter(), time.process_time()

    def lap(self, name: str) -> None:
        t, c = time.perf_counter(), time.process_time()
        self.wall[name] = self.wall.get(name, 0.0) + t - self._t
        self.cpu[name] = self.cpu.get(name, 0.0) + c - self._c
        self._t, self._c = t, c


_IMPORT_PROBE_CPU = r"""
import time
t0, c0 = time.perf_counter(), time.process_time()
import forcectl.cli.main
from forcectl import scenario
from forcectl.sim import experiment
print(time.perf_counter() - t0, time.process_time() - c0)
"""


def bench_breakdown() -> dict[str, Any]:
    """In-process breakdown of what `forcectl reproduce` does (imports measured in a child)."""
    imports = []
    for _ in range(3):
        probe = subprocess.run([sys.executable, "-c", _IMPORT_PROBE_CPU], capture_output=True, text=True, check=True)
        imports.append(tuple(float(x) for x in probe.stdout.split()))
    starts = []
    for _ in range(3):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        starts.append((time.perf_counter() - t0, r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime))

    from forcectl.task import reference as reference_mod
    from forcectl.sim.experiment import build
    from forcectl.results.result import _jsonable, compute_metrics
    from forcectl.scenario import load_scenario

    ik: list[tuple[float, float]] = []
    orig = reference_mod.JointReference.precompute

    def timed_precompute(self, times, *args, **kwargs):
        t0, c0 = time.perf_counter(), time.process_time()
        orig(self, times, *args, **kwargs)
        ik.append((time.perf_counter() - t0, time.process_time() - c0))

    clk = _Clock()
    sc = load_scenario("a465-paper")
    clk.lap("load scenario")
    reference_mod.JointReference.precompute = timed_precompute
    try:
        exp = build(sc)
    finally:
        reference_mod.JointReference.precompute = orig
    clk.lap("build")
    result = exp.simulate()
    clk.lap("loop (simulate)")
    result.metrics = compute_metrics(result, v_tolerance=sc.metrics.v_tolerance)
    clk.lap("metrics")
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        clk.lap("-")
        result.to_csv(folder / "timeseries.csv")
        clk.lap("CSV (timeseries.csv)")
        from forcectl.results import figures

        clk.lap("figures: import matplotlib")
        figures.save_all(result, folder)
        clk.lap("figures: draw and save PNGs")
        doc = {"meta": result.meta, "metrics": result.metrics, "events": result.events}
        (folder / "metrics.json").write_text(json.dumps(_jsonable(doc), indent=2))
        (folder / "scenario.yaml").write_text(sc.to_yaml())
        clk.lap("metrics.json + scenario.yaml")
    ikw, ikc = sum(w for w, _ in ik), sum(c for _, c in ik)
    wall = {"interpreter start": min(w for w, _ in starts),
            "import (cli + scenario + experiment)": min(w for w, _ in imports)}
    cpu = {"interpreter start": min(c for _, c in starts),
           "import (cli + scenario + experiment)": min(c for _, c in imports)}
    for k in clk.wall:
        if k == "-":
            continue
        if k == "build":
            wall["reference IK precompute"], cpu["reference IK precompute"] = ikw, ikc
            wall["rest of build (models, controller, plant)"] = clk.wall[k] - ikw
            cpu["rest of build (models, controller, plant)"] = clk.cpu[k] - ikc
            continue
        wall[k], cpu[k] = clk.wall[k], clk.cpu[k]
    sim = sc.timing.t_end - sc.timing.t_start
    return {"wall": wall, "cpu": cpu, "simulated_s": sim, "loop": wall["loop (simulate)"],
            "loop_rtf": sim / wall["loop (simulate)"], "loop_rtf_cpu": sim / cpu["loop (simulate)"]}


def bench_reproduce(repeat: int) -> tuple[list[float], list[float]]:
    """(c): wall and CPU time of the whole `forcectl reproduce --quiet` command, as a user runs it."""
    walls, cpus = [], []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as d:
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "forcectl", "reproduce", "--quiet", "--out", d],
                           check=True, stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
    return walls, cpus


def _mark(ok: bool) -> str:
    return "meets target" if ok else "ABOVE TARGET"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=3000, help="controller samples for (a) and (b) (default 3000)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of `forcectl reproduce` for (c) (default 3)")
    ap.add_argument("--skip-reproduce", action="store_true", help="skip (c) and the breakdown")
    ap.add_argument("--json", help="also write the numbers to this JSON file")
    args = ap.parse_args(argv)

    res: dict[str, Any] = {}
    hp = bench_hot_paths(args.samples)
    res["hot_paths"] = hp
    print(f"(a) HybridObserverController.update, a465-paper, {hp['samples']} samples of a running loop")
    print(f"    median {hp['update_median_us']:7.1f} us   (p10 {hp['update_p10_us']:.1f}, p90 {hp['update_p90_us']:.1f})"
          f"   target <= {UPDATE_TARGET_US:.0f} us: {_mark(hp['update_median_us'] <= UPDATE_TARGET_US)}")
    print("(b) rigid plant real-time factor (simulated s per wall s)")
    print(f"    plant stepping only  {hp['plant_rtf']:7.1f} x   ({hp['plant_us_per_rk4_step']:.1f} us per 1 ms RK4 step, "
          f"{hp['plant_step_median_us']:.0f} us median per {hp['plant_substeps_per_sample']}-step sample; "
          f"{hp['plant_rtf_median_step']:.1f} x from the median, {hp['plant_rtf_cpu']:.1f} x on CPU time)")
    if not args.skip_reproduce:
        bd = bench_breakdown()
        res["breakdown"] = bd
        print(f"    whole loop           {bd['loop_rtf']:7.1f} x   ({bd['simulated_s']:g} s simulated in {bd['loop']:.2f} s, "
              f"controller + plant + logging + checks + Lyapunov; {bd['loop_rtf_cpu']:.1f} x on CPU time)")
        walls, cpus = bench_reproduce(args.repeat)
        res["reproduce_wall_s"] = walls
        res["reproduce_cpu_s"] = cpus
        med, lo = _median_min(walls)
        cmed, clo = _median_min(cpus)
        print(f"(c) `forcectl reproduce --quiet` ({bd['simulated_s']:g} s simulated), subprocess")
        print(f"    wall median {med:6.2f} s   (min {lo:.2f} s of {len(walls)})   target <= {REPRODUCE_TARGET_S:.0f} s: "
              f"{_mark(med <= REPRODUCE_TARGET_S)}")
        print(f"    CPU  median {cmed:6.2f} s   (min {clo:.2f} s)   load average now {os.getloadavg()[0]:.2f} on "
              f"{os.cpu_count()} cores")
        total_w, total_c = sum(bd["wall"].values()), sum(bd["cpu"].values())
        print("    breakdown (in process; interpreter start and imports in child interpreters, best of 3):")
        print(f"      {'':44s} {'wall':>8s} {'':>7s} {'CPU':>8s}")
        for name, w in bd["wall"].items():
            print(f"      {name:44s} {w:7.3f} s {100 * w / total_w:5.1f} % {bd['cpu'][name]:7.3f} s")
        print(f"      {'sum':44s} {total_w:7.3f} s {'':7s} {total_c:7.3f} s")
    else:
        print("    whole loop: skipped (--skip-reproduce)")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
