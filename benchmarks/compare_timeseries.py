"""Compare two ``timeseries.csv`` files column by column (used to prove an optimisation changed nothing).

    python benchmarks/compare_timeseries.py BEFORE.csv AFTER.csv [--tol 1e-9]
    python benchmarks/compare_timeseries.py --dump OUT.npz [--set timing.t_end=20]
    python benchmarks/compare_timeseries.py BEFORE.npz AFTER.npz

``timeseries.csv`` holds 10 significant digits, so a CSV comparison cannot see below ~1e-9 of a
column's scale (a flipped last digit); ``--dump`` runs ``a465-paper`` in process and saves the same
columns at full precision (``.npz``) for a sharper comparison.

For every column the maximum absolute difference is divided by the column's scale, the largest
|value| of the physical quantity the column belongs to (all joint angles share one scale, all
velocities one, all positions — x, y, z, x_d, y_d, z_d and φ — one, all forces one, all torques
one; V and ‖x‖ their own), so that a column that is pure round-off (φ ≈ 1e-13 m, F_y = 0) is judged
on the scale of its quantity and not on its own noise. Exit status 1 when any ratio exceeds ``--tol``
or the columns/rows differ.
"""
from __future__ import annotations

import argparse
import re
import sys

import numpy as np

_GROUPS = [
    ("angle", r"^(q|qd|qhat|q_meas)\d+$"),
    ("velocity", r"^(qdot|qdot_o)\d+$"),
    ("position", r"^(x|y|z|xd|yd|zd|phi\d*)$"),
    ("force", r"^(lambda|lambda_d|lambda_meas|Fx|Fy|Fz)\d*$"),
    ("torque", r"^tau\d+$"),
]


def _group(name: str) -> str:
    for g, pat in _GROUPS:
        if re.match(pat, name):
            return g
    return name


def load(path: str) -> tuple[list[str], np.ndarray]:
    if path.endswith(".npz"):
        z = np.load(path)
        names = list(z.files)
        return names, np.column_stack([z[k] for k in names])
    with open(path) as f:
        header = f.readline().strip().split(",")
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def compare(before: str, after: str, tol: float) -> int:
    hb, b = load(before)
    ha, a = load(after)
    if hb != ha:
        print(f"columns differ:\n  before {hb}\n  after  {ha}")
        return 1
    if b.shape != a.shape:
        print(f"shapes differ: before {b.shape}, after {a.shape}")
        return 1
    scale: dict[str, float] = {}
    for j, name in enumerate(hb):
        g = _group(name)
        col = np.abs(b[:, j][np.isfinite(b[:, j])])
        scale[g] = max(scale.get(g, 0.0), float(col.max()) if col.size else 0.0)
    worst = 0.0
    bad = []
    print(f"{'column':>12s} {'max|diff|':>11s} {'scale':>10s} {'ratio':>10s}")
    for j, name in enumerate(hb):
        d = np.abs(a[:, j] - b[:, j])
        nan_mismatch = bool(np.any(np.isnan(a[:, j]) != np.isnan(b[:, j])))
        dmax = float(np.nanmax(d)) if np.any(np.isfinite(d)) else 0.0
        s = scale[_group(name)] or 1.0
        r = dmax / s
        worst = max(worst, r)
        flag = ""
        if r > tol or nan_mismatch:
            bad.append(name)
            flag = "  <-- " + ("NaN pattern differs" if nan_mismatch else "exceeds tolerance")
        print(f"{name:>12s} {dmax:11.3e} {s:10.3e} {r:10.2e}{flag}")
    print(f"worst ratio {worst:.2e} (tolerance {tol:g}); {len(b)} rows")
    if bad:
        print("FAIL:", ", ".join(bad))
        return 1
    print("OK: unchanged within tolerance")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="compare two timeseries.csv files")
    ap.add_argument("before", nargs="?")
    ap.add_argument("after", nargs="?")
    ap.add_argument("--tol", type=float, default=1e-9, help="max |diff| / column scale (default 1e-9)")
    ap.add_argument("--dump", metavar="OUT.npz", help="run a465-paper and save its columns at full precision")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override for --dump")
    args = ap.parse_args(argv)
    if args.dump:
        from forcectl.sim.experiment import build
        from forcectl.scenario import load_scenario

        result = build(load_scenario("a465-paper", args.set)).simulate()
        np.savez(args.dump, **result.columns())
        print(f"wrote {args.dump} ({len(result.t)} rows)")
        return 0
    if not (args.before and args.after):
        ap.error("give BEFORE and AFTER (or --dump OUT.npz)")
    return compare(args.before, args.after, args.tol)


if __name__ == "__main__":
    sys.exit(main())
