"""Peak memory of a run's setup against its number of samples, up to the sample cap (issue 23).

    python benchmarks/setup_memory.py [--samples 1e6,1e7] [--scenario a465-paper] [--src DIR ...]

The setup (:func:`forcectl.sim.experiment.build`: the reference IK at every sample, the check that
the path lies on the surface at every sample, the cache key of the solved reference) walks every
sample time. Each size is one fresh Python process that builds the scenario with
``timing.t_end = t_start + (samples - 1) T`` and reports its peak resident set size (``ru_maxrss``)
and the wall time of the setup. ``--src`` runs the same sizes on other source trees (e.g. an older
checkout's ``src``) in the same invocation, old and new side by side. Printed: one line per size and
tree, and the ratio of each peak to the first (smallest) size of its tree. The target is a ratio
<= 1.3 for 1e7 samples against 1e6. Not a test: the IK alone takes about 0.2 ms per sample, so 1e7
samples take over half an hour.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
from forcectl.scenario import load_scenario
from forcectl.sim.experiment import build
name, samples = sys.argv[1], int(float(sys.argv[2]))
sc = load_scenario(name)
tm = sc.timing
sc = load_scenario(name, [f"timing.t_end={tm.t_start + (samples - 1) * tm.T!r}"])
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t0 = time.perf_counter()
build(sc)
print(json.dumps({"setup_s": time.perf_counter() - t0, "before_mb": before,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def measure(src: str | None, scenario: str, samples: float) -> dict:
    env = dict(os.environ)
    if src:
        env["PYTHONPATH"] = str(Path(src).resolve())
    p = subprocess.run([sys.executable, "-c", CHILD, scenario, repr(samples)], capture_output=True, text=True,
                       env=env)
    last = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else ""
    try:
        return json.loads(last)
    except ValueError:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1], "code": p.returncode}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", default="1e6,1e7", help="sample counts, comma-separated (default 1e6,1e7)")
    ap.add_argument("--scenario", default="a465-paper")
    ap.add_argument("--src", action="append", default=[],
                    help="also measure this source tree (a folder holding the forcectl package; repeatable)")
    args = ap.parse_args()
    sizes = [float(x) for x in args.samples.split(",")]
    for src in [None, *args.src]:
        label = src or "this environment"
        first = None
        for n in sizes:
            r = measure(src, args.scenario, n)
            if "error" in r:
                print(f"{label}: {n:.0e} samples: failed ({r['code']}): {r['error']}", flush=True)
                continue
            first = first or r["peak_mb"]
            print(f"{label}: {n:9.0e} samples: peak RSS {r['peak_mb']:7.1f} MB (after the imports "
                  f"{r['before_mb']:6.1f} MB), ratio to the first size {r['peak_mb'] / first:5.3f}, setup "
                  f"{r['setup_s']:7.1f} s", flush=True)


if __name__ == "__main__":
    main()
