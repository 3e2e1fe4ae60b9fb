"""Peak memory against the simulated duration: the time series streams to disk (issue 9 §5).

    python benchmarks/memory.py [--durations 40,400,3600] [--scenario a465-paper]

Each duration is one ``forcectl run SCENARIO --set timing.t_end=<t_start + d> --out <tmp>`` in a
fresh Python process (figures drawn in that process: FORCECTL_FIGURE_JOBS=1), which reports its own
peak resident set size (``ru_maxrss``) and wall time at the end. Printed: one line per duration and
the ratio of each peak to the first (shortest) one. The target is a ratio ≤ 1.3 for a 1-hour run
against a 40 s run. Not a test: a 1-hour run takes minutes.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, resource, sys, time
from forcectl.cli.main import main
t0 = time.perf_counter()
code = main(sys.argv[1:])
print(json.dumps({"code": code, "wall_s": time.perf_counter() - t0,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def measure(scenario: str, duration: float, t_start: float, folder: str) -> dict:
    env = {**os.environ, "FORCECTL_FIGURE_JOBS": "1"}
    argv = ["run", scenario, "--set", f"timing.t_end={t_start + duration!r}", "--out", folder, "-q",
            "--overwrite"]
    p = subprocess.run([sys.executable, "-c", CHILD, *argv], capture_output=True, text=True, env=env)
    last = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else "{}"
    try:
        out = json.loads(last)
    except ValueError:
        raise SystemExit(f"run failed ({p.returncode}):\n{p.stderr}") from None
    out["duration"] = duration
    out["csv_mb"] = os.path.getsize(os.path.join(folder, "timeseries.csv")) / 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--durations", default="40,400,3600", help="simulated durations in s, comma-separated")
    ap.add_argument("--scenario", default="a465-paper")
    args = ap.parse_args()
    from forcectl.scenario import load_scenario

    t_start = load_scenario(args.scenario).timing.t_start
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for d in [float(x) for x in args.durations.split(",")]:
            r = measure(args.scenario, d, t_start, os.path.join(tmp, f"run{len(rows)}"))
            rows.append(r)
            print(f"{d:8.0f} s simulated: peak RSS {r['peak_mb']:7.1f} MB, ratio to the first "
                  f"{r['peak_mb'] / rows[0]['peak_mb']:5.3f}, wall {r['wall_s']:7.1f} s, timeseries.csv "
                  f"{r['csv_mb']:8.1f} MB, exit {r['code']}", flush=True)


if __name__ == "__main__":
    main()
