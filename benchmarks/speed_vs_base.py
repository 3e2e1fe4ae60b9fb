"""Old against new in one run (issue 25): the test bed, long runs, ``reproduce``, the figures, ``gains map``.

    python benchmarks/speed_vs_base.py --base OLD_SRC [--repeat 3] [--only NAME ...] [--json FILE]

``OLD_SRC`` is the ``src`` folder of a checkout of the code to compare with (e.g. a worktree of main's
commit: ``git worktree add --detach ../base main``, then ``--base ../base/src``); the new code is the
``src`` beside this script. Every measurement runs in a fresh child process with ``PYTHONPATH`` set to
one tree or the other, the two trees interleaved (old, new, old, new, …), and reports medians and the
ratio old/new. The machine may be shared: CPU times (``time.process_time`` in the child, or the
children's rusage for whole commands) are the robust figures, wall times include waiting for a core.

Cases (``--only``):

* ``testbed`` — ``a465-testbed`` for 25 s (the free-motion approach, the switch at 15 s, 10 s of force
  control on the compliant wall with the sensors, friction and torque limits): CPU per 7 ms sample of
  ``simulate`` (a short run first loads the compiled kernels);
* ``adaptive`` — the adaptive controller's ``update`` on ``a465-testbed`` (25 s: 15 s of free motion, 10 s on
  the wall), the median of this thread's CPU time per call in contact and in free motion, and the whole
  loop's CPU per sample;
* ``paper`` — ``a465-paper`` (55 s, the standard case): CPU per sample of ``simulate``, unchanged work;
* ``m2`` — two constraints against one: CPU per 7 ms sample of ``simulate`` for ``a465-groove`` (m = 2,
  22 s) and ``a465-paper`` (m = 1, 55 s) in the same child, and their ratio (target m = 2 ≤ 2× m = 1);
* ``length`` — ``a465-paper`` stretched to a 40 s and to a 400 s circle (``reference.t_f``, ``timing.t_end``):
  CPU of ``build`` + ``simulate`` per simulated second, and the ratio 400 s / 40 s;
* ``reproduce`` — ``forcectl reproduce --quiet`` as a user runs it: wall, CPU of it and its children, and
  CPU of its main process alone (the serial part: on a quiet 2-core machine the forked figure processes
  run beside it);
* ``baselines`` — ``a465-testbed`` (55 s) with each hybrid-law baseline (``full_state``,
  ``backward_difference``, ``dirty_derivative``, as ``forcectl compare`` derives them): CPU of ``simulate``;
* ``compare`` — ``forcectl compare a465-testbed --workers 2 --quiet`` as a user runs it: wall, and CPU of it
  and its children (the Dask workers);
* ``figures`` — the four figures of a reproduce run drawn in one process (``save_all(jobs=1)``): CPU;
* ``gainsmap`` — ``forcectl gains map a465-paper`` on a 3×3 grid, ``--jobs 1`` and the default (two
  workers on a 2-core machine): wall of each.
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

NEW = Path(__file__).resolve().parents[1] / "src"

# the child's measurement, one per case: prints one JSON line
CHILD = r'''
import json, sys, time, os
P = time.process_time
case, arg = sys.argv[1], sys.argv[2]
from forcectl.sim.experiment import build
from forcectl.scenario import load_scenario
if case == "testbed":
    build(load_scenario("a465-testbed", ["timing.t_end=15.05"])).simulate()  # load the kernels
    e = build(load_scenario("a465-testbed", ["timing.t_end=25.0"]))
    c = P(); r = e.simulate(); c = P() - c
    print(json.dumps({"us_per_sample": 1e6 * c / len(r.t), "samples": len(r.t)}))
elif case == "paper":
    build(load_scenario("a465-paper", ["timing.t_end=15.05"])).simulate()
    e = build(load_scenario("a465-paper"))
    c = P(); r = e.simulate(); c = P() - c
    print(json.dumps({"us_per_sample": 1e6 * c / len(r.t), "samples": len(r.t)}))
elif case == "m2":  # two constraints (a465-groove, 22 s) against one (a465-paper, 55 s), CPU per sample
    build(load_scenario("a465-groove", ["timing.t_end=0.2"])).simulate()  # load the kernels
    build(load_scenario("a465-paper", ["timing.t_end=15.05"])).simulate()
    out = {}
    for name in ("a465-groove", "a465-paper"):
        e = build(load_scenario(name))
        c = P(); r = e.simulate(); c = P() - c
        out[name] = 1e6 * c / len(r.t)
    print(json.dumps({"groove": out["a465-groove"], "paper": out["a465-paper"],
                      "m2_over_m1": out["a465-groove"] / out["a465-paper"]}))
elif case == "length":
    build(load_scenario("a465-paper", ["timing.t_end=15.05"])).simulate()
    seconds = float(arg)
    ov = [f"reference.t_f={15.0 + seconds!r}", f"timing.t_end={15.0 + seconds!r}"]
    c = P(); e = build(load_scenario("a465-paper", ov)); r = e.simulate(); c = P() - c
    import resource
    print(json.dumps({"cpu_s": c, "cpu_per_s": c / seconds, "samples": len(r.t),
                      "maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
elif case == "baseline":  # one hybrid-law baseline on the whole test bed, as `forcectl compare` runs it
    from forcectl.studies.compare import _scenario_for
    sc = load_scenario("a465-testbed")
    build(_scenario_for(load_scenario("a465-testbed", ["timing.t_end=15.05"]), arg)).simulate()
    e = build(_scenario_for(sc, arg))
    c = P(); r = e.simulate(); c = P() - c
    print(json.dumps({"cpu_s": c, "us_per_sample": 1e6 * c / len(r.t), "samples": len(r.t)}))
elif case == "figures":
    import pickle
    from forcectl.results import figures
    res = pickle.load(open(arg, "rb"))
    with __import__("tempfile").TemporaryDirectory() as d:
        figures.save_all(res, d, jobs=1)  # imports and fonts once
        c = P(); figures.save_all(res, d, jobs=1); c = P() - c
    print(json.dumps({"cpu_s": c}))
elif case == "adaptive":  # the adaptive controller's update (issue 25), timed per call on this thread's CPU clock
    import statistics
    ov = ["controller.type=hybrid_observer_adaptive", "timing.t_end=" + arg]
    build(load_scenario("a465-testbed", ["controller.type=hybrid_observer_adaptive", "timing.t_end=15.05"])).simulate()
    e = build(load_scenario("a465-testbed", ov))
    f, clock, free, contact = e.controller.update, time.thread_time_ns, [], []
    def timed(t, q, fm):
        t0 = clock(); out = f(t, q, fm); dt = clock() - t0
        (contact if e.controller.inner.m > 0 else free).append(dt)
        return out
    e.controller.update = timed
    c = P(); r = e.simulate(); c = P() - c
    print(json.dumps({"contact_us": statistics.median(contact[5:]) / 1e3, "free_us": statistics.median(free[5:]) / 1e3,
                      "us_per_sample": 1e6 * c / len(r.t), "samples": len(r.t)}))
elif case == "make_result":
    import pickle
    e = build(load_scenario("a465-paper"))
    pickle.dump(e.simulate(), open(arg, "wb"))
    print("{}")
'''


def _child(src: Path, case: str, arg: str = "") -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run([sys.executable, "-c", CHILD, case, arg], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


# ``forcectl ARGV`` as the console script runs it, and at its exit (the atexit handlers run before the
# process ends: cli.main._leave) the CPU of this process alone, without its children, into a file
WRAP = r'''
import atexit, json, os, resource, sys
def _report():
    r = resource.getrusage(resource.RUSAGE_SELF)
    with open(os.environ["FORCECTL_BENCH_SELF"], "w") as f:
        json.dump({"self_cpu_s": r.ru_utime + r.ru_stime}, f)
atexit.register(_report)
sys.argv = ["forcectl", *sys.argv[1:]]
from forcectl.cli.main import main
sys.exit(main())
'''


def _command(src: Path, argv: list[str], cwd: Path) -> dict:
    """Wall time of ``forcectl ARGV``, the CPU of it and its children, and the CPU of its main process
    alone (``main_cpu_s``: the serial part, what a quiet 2-core machine waits for at least when the
    children draw on the other core)."""
    env = dict(os.environ, PYTHONPATH=str(src), FORCECTL_BENCH_SELF=str(cwd / "self_cpu.json"))
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", WRAP, *argv], env=env, check=True, cwd=cwd,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    main_cpu = json.loads((cwd / "self_cpu.json").read_text())["self_cpu_s"]
    return {"wall_s": wall, "cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), "main_cpu_s": main_cpu}


def _interleave(base: Path, repeat: int, fn) -> dict:
    """fn(src) for the old and the new tree, alternating, ``repeat`` times each: the list of results per tree."""
    runs: dict = {"old": [], "new": []}
    for _ in range(repeat):
        for name, src in (("old", base), ("new", NEW)):
            runs[name].append(fn(src))
    return runs


def _med(runs: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def _pair(runs: dict, key: str) -> dict:
    old, new = _med(runs["old"], key), _med(runs["new"], key)
    return {"old": old, "new": new, "ratio": old / new if new else float("nan")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, type=Path, help="the src folder of the old code")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=["testbed", "paper", "length", "reproduce", "figures", "gainsmap"])
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    base = args.base.resolve()
    if not (base / "forcectl").is_dir():
        ap.error(f"--base {base}: no forcectl package there")
    load0 = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, load average {load0:.1f} at the start; old/new ratios of medians "
          f"of {args.repeat} interleaved runs")
    out: dict = {"load_average_start": load0}
    rep = args.repeat
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "testbed" in args.only:
            r = _interleave(base, rep, lambda s: _child(s, "testbed"))
            out["testbed"] = p = _pair(r, "us_per_sample")
            print(f"testbed   a465-testbed, 25 s: {p['old']:7.1f} -> {p['new']:6.1f} us CPU per sample "
                  f"({p['ratio']:.1f}x; target <= 100 us)")
        if "paper" in args.only:
            r = _interleave(base, rep, lambda s: _child(s, "paper"))
            out["paper"] = p = _pair(r, "us_per_sample")
            print(f"paper     a465-paper, 55 s:   {p['old']:7.1f} -> {p['new']:6.1f} us CPU per sample ({p['ratio']:.2f}x)")
        if "m2" in args.only:
            r = _interleave(base, rep, lambda s: _child(s, "m2"))
            out["m2"] = {k: _pair(r, k) for k in ("groove", "paper", "m2_over_m1")}
            g, p, q = out["m2"]["groove"], out["m2"]["paper"], out["m2"]["m2_over_m1"]
            print(f"m2        a465-groove (m = 2), 22 s: {g['old']:7.1f} -> {g['new']:6.1f} us CPU per sample "
                  f"({g['ratio']:.1f}x); a465-paper (m = 1): {p['old']:6.1f} -> {p['new']:6.1f} us ({p['ratio']:.2f}x)")
            print(f"          m = 2 / m = 1 per sample: {q['old']:.2f} -> {q['new']:.2f} (target <= 2)")
        if "adaptive" in args.only:
            r = _interleave(base, rep, lambda s: _child(s, "adaptive", "25.0"))
            out["adaptive"] = {k: _pair(r, k) for k in ("contact_us", "free_us", "us_per_sample")}
            c, f, w = (out["adaptive"][k] for k in ("contact_us", "free_us", "us_per_sample"))
            print(f"adaptive  a465-testbed, adaptive controller, 25 s: update in contact {c['old']:6.1f} -> {c['new']:5.1f} us "
                  f"CPU median ({c['ratio']:.1f}x; target <= 30 us), in free motion {f['old']:5.1f} -> {f['new']:5.1f} us "
                  f"({f['ratio']:.2f}x); whole loop {w['old']:6.1f} -> {w['new']:6.1f} us per sample ({w['ratio']:.2f}x)")
        if "length" in args.only:
            res = {}
            for seconds in (40.0, 400.0):
                r = _interleave(base, rep, lambda s: _child(s, "length", repr(seconds)))
                res[seconds] = {k: _pair(r, k) for k in ("cpu_per_s", "maxrss_mib")}
            g_old = res[400.0]["cpu_per_s"]["old"] / res[40.0]["cpu_per_s"]["old"]
            g_new = res[400.0]["cpu_per_s"]["new"] / res[40.0]["cpu_per_s"]["new"]
            out["length"] = {"40": res[40.0], "400": res[400.0], "growth_old": g_old, "growth_new": g_new}
            for s in (40.0, 400.0):
                c, m = res[s]["cpu_per_s"], res[s]["maxrss_mib"]
                print(f"length    {s:3.0f} s circle: build + simulate {1e3 * c['old']:6.1f} -> {1e3 * c['new']:6.1f} ms CPU "
                      f"per simulated second ({c['ratio']:.2f}x); peak RSS {m['old']:.0f} -> {m['new']:.0f} MiB")
            print(f"          per-second cost of 400 s / 40 s: {g_old:.2f} -> {g_new:.2f} (target <= 1.1)")
        if "baselines" in args.only:
            out["baselines"] = {}
            for name in ("full_state", "backward_difference", "dirty_derivative"):
                r = _interleave(base, rep, lambda s: _child(s, "baseline", name))
                out["baselines"][name] = p = _pair(r, "cpu_s")
                print(f"baseline  a465-testbed, 55 s, {name:19s}: {p['old']:5.2f} -> {p['new']:5.2f} s CPU of simulate "
                      f"({p['ratio']:.2f}x)")
        if "compare" in args.only:
            r = _interleave(base, rep, lambda s: _command(s, ["compare", "a465-testbed", "--workers", "2", "--quiet",
                                                               "--out", str(tmp / "cmp"), "--overwrite"], tmp))
            out["compare"] = {k: _pair(r, k) for k in ("wall_s", "cpu_s", "main_cpu_s")}
            w, c = out["compare"]["wall_s"], out["compare"]["cpu_s"]
            print(f"compare   forcectl compare a465-testbed --workers 2: {w['old']:.1f} -> {w['new']:.1f} s wall "
                  f"({w['ratio']:.2f}x), {c['old']:.1f} -> {c['new']:.1f} s CPU with its children ({c['ratio']:.2f}x); "
                  f"target <= 10 s on 2 cores")
        if "reproduce" in args.only:
            r = _interleave(base, rep, lambda s: _command(s, ["reproduce", "--out", str(tmp / "rp"), "--quiet",
                                                               "--overwrite"], tmp))
            out["reproduce"] = {k: _pair(r, k) for k in ("wall_s", "cpu_s", "main_cpu_s")}
            w, c, m = (out["reproduce"][k] for k in ("wall_s", "cpu_s", "main_cpu_s"))
            print(f"reproduce forcectl reproduce --quiet: {w['old']:.2f} -> {w['new']:.2f} s wall ({w['ratio']:.2f}x), "
                  f"{c['old']:.2f} -> {c['new']:.2f} s CPU with its children ({c['ratio']:.2f}x), "
                  f"{m['old']:.2f} -> {m['new']:.2f} s CPU of the main process alone ({m['ratio']:.2f}x); "
                  f"target <= 2 s wall on a quiet machine")
        if "figures" in args.only:
            pkl = tmp / "result.pkl"
            _child(NEW, "make_result", str(pkl))
            r = _interleave(base, rep, lambda s: _child(s, "figures", str(pkl)))
            out["figures"] = p = _pair(r, "cpu_s")
            print(f"figures   the four figures of reproduce in one process: {p['old']:.2f} -> {p['new']:.2f} s CPU "
                  f"({p['ratio']:.2f}x)")
        if "gainsmap" in args.only:
            grid = ["gains", "map", "a465-paper", "--grid", "K_R=10,20,40", "--grid", "k_d=30,60,120", "--out"]
            res = {}
            for label, extra in (("jobs1", ["--jobs", "1"]), ("default", [])):
                r = _interleave(base, rep, lambda s: _command(s, grid + [str(tmp / "gm"), *extra], tmp))
                res[label] = {k: _pair(r, k) for k in ("wall_s", "cpu_s")}
            out["gainsmap"] = res
            for label in ("jobs1", "default"):
                w = res[label]["wall_s"]
                print(f"gainsmap  3x3, {'--jobs 1' if label == 'jobs1' else 'default jobs'}: {w['old']:.2f} -> "
                      f"{w['new']:.2f} s wall ({w['ratio']:.2f}x)")
            print(f"          default / --jobs 1: old {res['default']['wall_s']['old'] / res['jobs1']['wall_s']['old']:.2f}, "
                  f"new {res['default']['wall_s']['new'] / res['jobs1']['wall_s']['new']:.2f} (target <= 1)")
    out["load_average_end"] = os.getloadavg()[0]
    print(f"load average at the end {out['load_average_end']:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
