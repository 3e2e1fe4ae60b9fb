"""``forcectl compare``: the paper's controller and the baselines on one scenario
(:func:`forcectl.studies.compare.compare`)."""
from __future__ import annotations

import sys

from forcectl.cli.common import _load, _out_folder, closing_line, log
from forcectl.cli.gains import _positive_int  # the same --workers as gains map
from forcectl.errors import ForcectlError, Interrupted
from forcectl.scenario import COMPARE_ENTRIES, PLANT_SPECS
from forcectl.studies.compare import compare


def _cmd_compare(args) -> int:
    from forcectl.sim.loop import Progress

    sc = _load(args, args.scenario)
    names = None
    if args.controllers is not None:
        names = [s.strip() for s in args.controllers.split(",") if s.strip()]
        if not names:
            raise ForcectlError(f"--controllers {args.controllers!r} names no controller; known controllers: "
                                f"{', '.join(COMPARE_ENTRIES)}")
    out = _out_folder(args, f"{sc.name}-compare", "compare")

    def progress(name: str, total: float):
        if not args.quiet:
            log.info(f"  {name} ...")
        return Progress(total, enabled=not args.quiet)

    try:
        cmp = compare(scenario=sc, controllers=names, out=out, progress=progress, scheduler=args.scheduler,
                      workers=args.workers, figures=not args.no_figures,
                      run_figures=args.run_figures)
    except Interrupted as exc:
        from forcectl.errors import exit_status

        done = [r["controller"] for r in exc.result.rows] if exc.result is not None else []
        if done and (out / "compare.csv").is_file():
            print(f"{exc}: compare.csv and the figures in {out} hold the runs so far ({', '.join(done)}; "
                  f"the stopped ones marked interrupted)", file=sys.stderr)
        else:
            print(f"{exc} before any controller's run had a result: no compare.csv written (run the same "
                  f"command again to compare)", file=sys.stderr)
        return exit_status(exc)
    if not args.quiet:
        walls = ", ".join(f"{n} {w:.1f} s" for n, w in cmp.wall_time.items())
        log.info(f"wall time: {walls}")
    print(cmp.table())
    figs = [] if args.no_figures else ["compare_*.png"]
    print(closing_line(out, ["compare.csv", *figs, *(f"{r['controller']}/" for r in cmp.rows)]))
    if getattr(args, "report", False):
        from forcectl.cli.common import report_after

        report_after(out)
    diverged = [r for r in cmp.rows if r["diverged"]]
    if diverged:  # the comparison is written; the exit status says that a run diverged (as for run)
        print(f"diverged: {len(diverged)} of {len(cmp.rows)} controllers: "
              + ", ".join(f"{r['controller']} at t = {r['diverged_at']:.4f} s" for r in diverged)
              + f" (partial results in {out}/<controller>)")
        return 1
    return 0


def register(subparsers) -> None:
    """Add ``forcectl compare`` to the CLI (listed in :data:`forcectl.cli.main.COMMANDS`)."""
    sp = subparsers.add_parser(
        "compare", help="run the paper's controller and the baselines on one scenario, side by side",
        description="Run each controller on the same scenario (same plant, sensors, seed) and write "
                    "compare.csv, overlaid figures and one run folder per controller. Exit status 1 when a "
                    "controller diverged (everything is still written; the last line names it).")
    sp.add_argument("scenario", help="YAML file or built-in scenario name")
    sp.add_argument("--controllers", metavar="A,B,...",
                    help=f"comma-separated controller types (default: the scenario's compare.controllers, "
                         f"i.e. all of {', '.join(COMPARE_ENTRIES)})")
    sp.add_argument("--out", help="output folder (default runs/<scenario name>-compare)")
    sp.add_argument("--overwrite", action="store_true",
                    help="allow --out to be a folder holding other files or another run (they are removed first)")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key, e.g. --set compare.overrides.dirty_derivative.cutoff_hz=30")
    sp.add_argument("--plant", choices=sorted(PLANT_SPECS), default=None,
                    help="run every controller on this plant instead of the scenario's (as for `forcectl run`)")
    sp.add_argument("--quiet", "-q", action="store_true", help="no progress bar or timing lines")
    sp.add_argument("--no-figures", action="store_true", dest="no_figures",
                    help="write compare.csv and the run folders without figures")
    sp.add_argument("--run-figures", action="store_true", dest="run_figures",
                    help="also draw each run's own figures into its folder (fig2.png, fig3.png, forces.png, "
                         "lyapunov.png: about a CPU second per run; by default only the overlaid compare_*.png)")
    sp.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="run the controllers on an existing Dask scheduler (tcp://host:8786 or a scheduler "
                         "file; the output folder must be shared with its workers); default: Dask's "
                         "scheduler-address configuration, else a local cluster")
    sp.add_argument("--workers", type=_positive_int, default=None,
                    help="local Dask worker processes (default: one per core, at most one per controller; "
                         "1: one after another in this process, with a progress bar per run)")
    sp.add_argument("--report", action="store_true",
                    help="also write <out>/report.html: the controllers overlaid (forcectl report)")
    sp.set_defaults(func=_cmd_compare)
