"""Performance benchmark of forcectl (issue 2, part 9). A script, not a test.

    /work/venv/bin/python benchmarks/bench.py [--samples 3000] [--repeat 3] [--skip-reproduce]

Prints, with the targets beside the numbers:

(a) the median wall time (µs) of ``HybridObserverController.update`` on the ``a465-paper``
    scenario, measured on every sample of a running closed loop (a few thousand samples, the joint
    reference already precomputed and cached, as in a real run);
(b) the rigid plant's real-time factor (simulated seconds per wall second), counting plant stepping
    only (``RigidContactPlant.step``) and counting the whole loop (``loop.simulate``);
(c) the wall time of ``forcectl reproduce --quiet`` run as a subprocess (the whole command: interpreter
    start, imports, reference, loop, metrics, CSV, figures), median of ``--repeat`` runs, and an
    in-process breakdown of the same work: import, reference IK precompute, the rest of the build,
    loop, metrics, CSV, figures (matplotlib import included), metrics.json + scenario.yaml.

Targets (issue 2, part 9, on the 2-core machine): update ≤ 50 µs; the 40 s reproduce ≤ 4 s.
The machine may be shared: timings are noisy, so the minimum of the repeats is printed too.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

UPDATE_TARGET_US = 50.0
REPRODUCE_TARGET_S = 4.0

# run in a child interpreter: the import cost of what `forcectl reproduce` imports before it simulates
_IMPORT_PROBE = r"""
import time
t0 = time.perf_counter()
import forcectl.cli
t1 = time.perf_counter()
from forcectl import experiment, scenario  # what `reproduce` imports lazily before the run
t2 = time.perf_counter()
print(t1 - t0, t2 - t0)
"""


def _median_min(xs: list[float]) -> tuple[float, float]:
    return statistics.median(xs), min(xs)


def bench_hot_paths(samples: int) -> dict[str, Any]:
    """(a) and (b, plant only): time every update and every plant step of a running loop."""
    from forcectl.experiment import build
    from forcectl.scenario import load_scenario

    sc = load_scenario("a465-paper")
    T = sc.timing.T
    t_end = sc.timing.t_start + (samples - 1) * T
    sc = load_scenario("a465-paper", [f"timing.t_end={t_end!r}"])
    exp = build(sc)  # precomputes (and caches) the joint reference at every sample
    ctrl, plant = exp.controller, exp.plant
    update, step = ctrl.update, plant.step
    upd_ns: list[int] = []
    step_ns: list[int] = []
    clock = time.perf_counter_ns

    def timed_update(t, q, f):
        t0 = clock()
        tau = update(t, q, f)
        upd_ns.append(clock() - t0)
        return tau

    def timed_step(tau, dt):
        t0 = clock()
        step(tau, dt)
        step_ns.append(clock() - t0)

    ctrl.update = timed_update  # instance attributes shadow the methods for this run only
    plant.step = timed_step
    exp.simulate()
    upd_us = sorted(x / 1e3 for x in upd_ns)
    step_s = sum(step_ns) / 1e9
    sim_s = len(step_ns) * T
    n_sub = int(round(T / plant.h))
    return {
        "samples": len(upd_ns),
        "update_median_us": statistics.median(upd_us),
        "update_p10_us": upd_us[len(upd_us) // 10],
        "update_p90_us": upd_us[(9 * len(upd_us)) // 10],
        "plant_step_median_us": statistics.median(step_ns) / 1e3,
        "plant_substeps_per_sample": n_sub,
        "plant_rtf": sim_s / step_s,
        "plant_us_per_rk4_step": step_s / (len(step_ns) * n_sub) * 1e6,
    }


def bench_breakdown() -> dict[str, Any]:
    """In-process breakdown of what `forcectl reproduce` does (imports measured in a child)."""
    probe = subprocess.run([sys.executable, "-c", _IMPORT_PROBE], capture_output=True, text=True, check=True)
    imp_cli, imp_all = (float(x) for x in probe.stdout.split())
    t_bare = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        t_bare.append(time.perf_counter() - t0)

    from forcectl import reference as reference_mod
    from forcectl.experiment import build
    from forcectl.results import compute_metrics
    from forcectl.scenario import load_scenario

    out: dict[str, Any] = {"interpreter_start": min(t_bare), "import_cli": imp_cli, "import": imp_all}
    ik: list[float] = []
    orig = reference_mod.JointReference.precompute

    def timed_precompute(self, times):
        t0 = time.perf_counter()
        orig(self, times)
        ik.append(time.perf_counter() - t0)

    t0 = time.perf_counter()
    sc = load_scenario("a465-paper")
    out["load_scenario"] = time.perf_counter() - t0
    reference_mod.JointReference.precompute = timed_precompute
    try:
        t0 = time.perf_counter()
        exp = build(sc)
        build_s = time.perf_counter() - t0
    finally:
        reference_mod.JointReference.precompute = orig
    out["reference_ik_precompute"] = sum(ik)
    out["build_other"] = build_s - sum(ik)
    t0 = time.perf_counter()
    result = exp.simulate()
    out["loop"] = time.perf_counter() - t0
    sim = sc.timing.t_end - sc.timing.t_start
    out["loop_rtf"] = sim / out["loop"]
    t0 = time.perf_counter()
    result.metrics = compute_metrics(result, v_tolerance=sc.metrics.v_tolerance)
    out["metrics"] = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        t0 = time.perf_counter()
        result.to_csv(folder / "timeseries.csv")
        out["csv"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        from forcectl import figures

        out["figures_import"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        figures.save_all(result, folder)
        out["figures_draw"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        from forcectl.results import _jsonable

        doc = {"meta": result.meta, "metrics": result.metrics, "events": result.events}
        (folder / "metrics.json").write_text(json.dumps(_jsonable(doc), indent=2))
        (folder / "scenario.yaml").write_text(sc.to_yaml())
        out["json_yaml"] = time.perf_counter() - t0
    out["simulated_s"] = sim
    return out


def bench_reproduce(repeat: int) -> list[float]:
    """(c): wall time of the whole `forcectl reproduce --quiet` command, as a user runs it."""
    walls = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "forcectl", "reproduce", "--quiet", "--out", d],
                           check=True, stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
    return walls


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
          f"{hp['plant_step_median_us']:.0f} us per {hp['plant_substeps_per_sample']}-step sample)")
    if not args.skip_reproduce:
        bd = bench_breakdown()
        res["breakdown"] = bd
        print(f"    whole loop           {bd['loop_rtf']:7.1f} x   ({bd['simulated_s']:g} s simulated in {bd['loop']:.2f} s, "
              f"controller + plant + logging + checks + Lyapunov)")
        walls = bench_reproduce(args.repeat)
        res["reproduce_wall_s"] = walls
        med, lo = _median_min(walls)
        print(f"(c) `forcectl reproduce --quiet` ({bd['simulated_s']:g} s simulated), subprocess wall time")
        print(f"    median {med:6.2f} s   (min {lo:.2f} s of {len(walls)})   target <= {REPRODUCE_TARGET_S:.0f} s: "
              f"{_mark(med <= REPRODUCE_TARGET_S)}")
        rows = [
            ("interpreter start", bd["interpreter_start"]),
            ("import (cli + scenario + experiment)", bd["import"] - 0.0),
            ("load scenario", bd["load_scenario"]),
            ("reference IK precompute", bd["reference_ik_precompute"]),
            ("rest of build (models, controller, plant)", bd["build_other"]),
            ("loop (simulate)", bd["loop"]),
            ("metrics", bd["metrics"]),
            ("CSV (timeseries.csv)", bd["csv"]),
            ("figures: import matplotlib", bd["figures_import"]),
            ("figures: draw and save 3 PNG", bd["figures_draw"]),
            ("metrics.json + scenario.yaml", bd["json_yaml"]),
        ]
        total = sum(v for _, v in rows)
        print("    breakdown (in process; imports in a child interpreter):")
        for name, v in rows:
            print(f"      {name:44s} {v:6.3f} s  {100 * v / total:5.1f} %")
        print(f"      {'sum':44s} {total:6.3f} s")
    else:
        print("    whole loop: skipped (--skip-reproduce)")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
