"""``forcectl gains``: Theorem 3.1's conditions for a scenario, a gain suggestion, and a gain map.

    forcectl gains check SCENARIO [--radius a] [--suggest] [--margin m] [--require theorem|practical]
                                  [--json FILE] [--set k=v]
    forcectl gains map SCENARIO --grid K_R=10,20,40,70 --grid k_d=8,30,60,120
                                [--t-end T] [--out DIR] [--workers N] [--scheduler ADDRESS] [--radius a]
                                [--set k=v]

``check`` prints every quantity of :mod:`forcectl.theory` and every condition with both sides and
the margin. Exit status: 0 when the required conditions hold, 1 when one fails (``--require
theorem``, the default: (43) and (44) of Theorem 3.1; ``--require practical``: k_d·λ_min(H) >
λ_max(K_R) at the reference poses, a stable frozen-pose linearisation, T(k_d + λ_max(Λ)) < 2 and
T λ_max(H⁻¹(K_R + D)) < 2),
2 on bad input. ``map`` simulates every (K_R, k_d) pair (short runs, in parallel) and writes
``gains_map.csv``, ``gains_map.png`` and ``gains_map_summary.json``; exit status 0 unless the
input is bad.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from forcectl.cli.common import whole_number

__all__ = ["register"]


def _cmd_check(args: argparse.Namespace) -> int:
    from forcectl.theory import PRACTICAL_KEYS, check_gains, format_report, format_suggestion, save_report, suggest_gains

    rep = check_gains(args.scenario, radius=args.radius, overrides=args.set)
    print(format_report(rep))
    sug = None
    if args.suggest:
        sug = suggest_gains(args.scenario, margin=args.margin, report=rep)
        print()
        print(format_suggestion(sug))
    if args.json:
        from forcectl.cli.common import closing_line

        save_report(rep, args.json, sug)
        print(closing_line(args.json))
    ok = rep.theorem_holds if args.require == "theorem" else rep.practical_holds
    if not ok:
        failed = [c.key for c in rep.failed() if (c.required if args.require == "theorem" else
                                                  c.key in PRACTICAL_KEYS)]
        print(f"{args.require} conditions fail: {', '.join(failed)}", file=sys.stderr)
    return 0 if ok else 1


def _cmd_map(args: argparse.Namespace) -> int:
    from forcectl.util import interrupt
    from forcectl.cli.common import _out_folder
    from forcectl.errors import Interrupted, exit_status
    from forcectl.studies.gain_map import gain_map, parse_grid
    from forcectl.scenario import load_scenario

    grid = parse_grid(args.grid)
    sc = load_scenario(args.scenario, args.set)  # bad input first, then the output folder, then the runs
    out = _out_folder(args, f"{sc.name}-gains-map", "gains map")
    stopped = None
    try:
        gm = gain_map(sc, grid["K_R"], grid["k_d"], t_end=args.t_end, jobs=args.jobs, radius=args.radius,
                      scheduler=args.scheduler)
    except Interrupted as exc:
        if exc.result is None:
            raise
        gm, stopped = exc.result, exc
    with interrupt.deferred():
        paths = gm.save(out)
    if stopped is not None:
        done = sum(c.status != "interrupted" for c in gm.cells)
        print(f"{stopped}: {done} of {len(gm.cells)} cells finished; the map so far is in {out} (the others "
              f"marked interrupted)", file=sys.stderr)
        return exit_status(stopped)
    print(f"gain map of {gm.scenario}: {len(gm.cells)} runs of {gm.meta['duration']:g} s in {gm.meta['wall_s']:.1f} s wall")
    print(f"{'K_R':>8s} {'k_d':>8s}  {'status':10s} {'||x|| final':>11s} {'max|z|':>10s} {'max|dlam|':>10s}  "
          f"(43)-(44) practical frozen  T(k_d+Lam) T KDR/h")
    for c in gm.cells:
        print(f"{c.K_R:8g} {c.k_d:8g}  {c.status:10s} {c.norm_x_final:11.3e} {c.max_z_final:10.3e} "
              f"{c.max_delta_lambda_final:10.3e}  {'yes' if c.theorem else 'no':9s} "
              f"{'yes' if c.practical_reference else 'no':9s} {'yes' if c.frozen_abscissa < 0 else 'no':6s} "
              f"{c.sample_time_ratio:10.3f} {c.sample_time_velocity_ratio:7.3f}")
    s = gm.summary()
    print(f"converged {s['converged']}, diverged {s['diverged']}, bounded {s['bounded']}, errors {s['errors']}; "
          f"(43)-(44) hold in {s['theorem_cells']} cells and certify {100 * s['converged_certified_by_43_44']:.0f} % "
          f"of the converged ones")
    print(f"outcome predicted by: frozen linearisation + sample-time figures {100 * s['agreement_frozen']:.0f} %, "
          f"k_d min lambda_min(H(q_d)) > K_R {100 * s['agreement_practical_reference']:.0f} %, "
          f"(43)-(44) {100 * s['agreement_theorem']:.0f} % of the cells")
    from forcectl.cli.common import closing_line

    print(closing_line(out, [Path(p).name for p in paths]))
    return 0


#: --workers of gains map and compare: a whole number >= 1
_positive_int = whole_number(1, not_int="must be a whole number >= 1")


def _finite(minimum: float | None = None, strict: bool = True):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if minimum is not None and (v <= minimum if strict else v < minimum):
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {minimum:g}, got {v:g}")
        return v

    return parse


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``forcectl gains check|map`` to the CLI (listed in :data:`forcectl.cli.main.COMMANDS`)."""
    sp = subparsers.add_parser("gains", help="Theorem 3.1's conditions, gain suggestion, gain map",
                               description="Stability conditions (43)-(49) of the paper for a scenario, and a "
                                           "simulated map of (K_R, k_d).")
    sub = sp.add_subparsers(dest="gains_command", required=True)

    c = sub.add_parser("check", help="compute every quantity and condition of Theorem 3.1 for a scenario",
                       description="Exit status 0 when the required conditions hold, 1 when one fails.")
    c.add_argument("scenario", help="YAML file or built-in scenario name")
    c.add_argument("--radius", type=_finite(0.0), default=None, metavar="a",
                   help="region radius a of (33) (default: ||x(0)|| of the scenario)")
    c.add_argument("--suggest", action="store_true", help="print the smallest K_R = kI and k_d satisfying the conditions")
    c.add_argument("--margin", type=_finite(0.0, strict=False), default=0.2, help="relative margin of --suggest (default 0.2)")
    c.add_argument("--require", choices=["theorem", "practical"], default="theorem",
                   help="which conditions decide the exit status (default: theorem, (43)-(44))")
    c.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    c.set_defaults(func=_cmd_check)

    m = sub.add_parser("map", help="simulate a grid of (K_R, k_d) and overlay the theory",
                       description="Short runs of the scenario for every (K_R, k_d) pair, in parallel; writes "
                                   "gains_map.csv, gains_map.png and gains_map_summary.json.")
    m.add_argument("scenario", help="YAML file or built-in scenario name")
    m.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="grid values of K_R or k_d (give both)")
    m.add_argument("--t-end", type=_finite(), default=None, dest="t_end",
                   help="end time of each run, s (default: t_start + 3 s)")
    m.add_argument("--out", help="output folder (default runs/<scenario>-gains-map)")
    m.add_argument("--overwrite", action="store_true",
                   help="allow --out to be a folder holding other files or another run (they are removed first)")
    m.add_argument("--workers", "--jobs", type=_positive_int, default=None, dest="jobs", metavar="N",
                   help="local worker processes, >= 1 (default: local cores); --jobs is the old spelling")
    m.add_argument("--radius", type=_finite(0.0), default=None, metavar="a",
                   help="region radius a for the theory overlay")
    m.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="an existing Dask scheduler (tcp://host:8786 or a scheduler file); default: Dask's "
                        "scheduler-address configuration, else a local cluster")
    m.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    m.set_defaults(func=_cmd_map)
