"""Start-up and timing of `forcectl serve` + `forcectl deploy` at the shipped defaults (T = 7 ms, deadline T/2,
5 misses): how many of ``--starts`` sessions reach the end without the robot braking, and the jitter, with and
without ``--realtime`` (which reports what the OS granted).

    python benchmarks/deploy_startup.py [--starts 5] [--t-end 16] [--realtime]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

FORCECTL = [sys.executable, "-m", "forcectl"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=5)
    ap.add_argument("--t-end", type=float, default=16.0)
    ap.add_argument("--realtime", action="store_true")
    a = ap.parse_args()
    rt = ["--realtime"] if a.realtime else []
    sets = ["--set", f"timing.t_end={a.t_end}"]
    ok = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.starts):
            srv = subprocess.Popen(FORCECTL + ["serve", "a465-paper", "--port", "0", "--once"] + sets + rt,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            url = srv.stdout.readline().split()[-1]
            out = Path(tmp) / f"d{i}"
            p = subprocess.run(FORCECTL + ["deploy", "a465-paper", "--robot", url, "--no-figures", "-q", "--out",
                                           str(out)] + sets + rt, capture_output=True, text=True)
            srv.wait(60)
            doc = json.loads((out / "metrics.json").read_text())
            tm = doc["metrics"]["timing"]
            good = doc["meta"]["status"] == "ok"
            ok += good
            print(f"start {i + 1}: exit {p.returncode} status {doc['meta']['status']}; held {tm['deadline_misses']} "
                  f"of {tm['samples']}, lost {tm['lost_measurements']}, jitter p99 {1e6 * tm['jitter_p99_abs']:.0f} us, "
                  f"compute p99 {1e6 * tm['compute_p99']:.0f} us, warm-up {doc['meta']['deploy']['warm_up_s']:.2f} s"
                  + ("" if not p.stderr.strip() else f"\n   {p.stderr.strip().splitlines()[0]}"))
    print(f"{ok} of {a.starts} starts ran to the end at T = 7 ms (load {os.getloadavg()[0]:.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
