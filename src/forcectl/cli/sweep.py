"""``forcectl sweep STUDY``: run a study (a file or a built-in name) on Dask, resumably.

    forcectl sweep STUDY [--out DIR] [--overwrite] [--scheduler ADDRESS] [--workers N] [--set key=value]
                         [--timeseries] [--no-figures] [--quiet]
    forcectl sweep --list

The study folder is checked and locked before anything runs; it resumes the same study and refuses
anything else (another command's output, a changed study, other files) without ``--overwrite``.

Exit status: 0 when every run finished (diverged and failed runs are results, counted in the
summary), 2 on bad input (also a study over the size cap, ``--workers`` < 1, a ``--scheduler`` that is
not one), 3 when the folder cannot be used, 130 / 143 when interrupted by SIGINT / SIGTERM, 1 when the Dask scheduler
was lost (in both cases what finished is kept, the rest is pending, and the same command resumes).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from forcectl.cli.common import whole_number

__all__ = ["register"]


def _summary(res) -> str:
    df = res.table
    c = res.counts
    lines = [f"study {res.study.name}: {len(df)} runs -- ok {c['ok']}, diverged {c['diverged']}, failed {c['failed']}"
             + (f", pending {c['pending']}" if c.get("pending") else "")
             + f"; {res.computed} computed now, {res.kept} kept from before, {res.wall_s:.1f} s wall on {res.engine}"]
    ok = df[df["status"] == "ok"]
    for col, label in (("rms_delta_lambda", "RMS d_lambda [N]"), ("rms_cartesian_error", "RMS |x - x_d| [m]"),
                       ("rms_z", "RMS z [rad]")):
        if col in ok and len(ok):
            v = ok[col].dropna()
            if len(v):
                q = v.quantile([0.5, 0.95]).tolist()
                lines.append(f"  {label:22s} median {q[0]:.3e}   95th percentile {q[1]:.3e}   max {v.max():.3e}")
    div = df[df["status"] == "diverged"]
    if len(div):
        causes = div["divergence_quantity"].value_counts()
        lines.append("  diverged on: " + ", ".join(f"{k} ({v})" for k, v in causes.items()))
    fail = df[df["status"] == "failed"]
    if len(fail):
        lines.append(f"  first failure (run {int(fail['run'].iloc[0])}): {fail['error'].iloc[0]}")
    return "\n".join(lines)


def _study_folder(args: argparse.Namespace, study) -> Path:
    """The study folder, checked and locked before anything runs (:func:`forcectl.util.outdir.prepare`).

    Default ``runs/<study name>`` (``runs/<name>-set-<hash>`` with ``--set``). The folder's marker
    records the study's runs (their content keys, in order): the same study again resumes in it; a
    folder holding anything else (another command's output, a study with other runs, other files)
    is refused unless ``--overwrite`` (which empties it first), so two studies never mix."""
    from forcectl.util import outdir

    explicit = bool(args.out)
    folder = Path(args.out) if explicit else outdir.default_folder("runs", study.name, args.set or [])
    from forcectl.studies.sweep import study_key

    key = study_key(study)
    return outdir.prepare(folder, key=key, command="forcectl sweep", explicit=explicit, overwrite=args.overwrite,
                          resume=True)


#: --workers: a whole number >= 1
_workers = whole_number(1, not_int="must be a whole number >= 1", out_of_range="must be >= 1 (1: in this process)")


def _cmd_sweep(args: argparse.Namespace) -> int:
    from forcectl.studies.engine import SchedulerLost
    from forcectl.errors import StudyInterrupted
    from forcectl.studies.study import builtin_studies, load_study
    from forcectl.studies.sweep import rerun_series, run_study

    if args.list:
        for name in builtin_studies():
            st = load_study(name)
            print(f"{name:24s} {len(st.runs):6d} runs  {st.spec.description.split('. ')[0]}")
        return 0
    if not args.study:
        print("error: sweep needs a STUDY (a study file or a built-in name; --list shows them)", file=sys.stderr)
        return 2
    def announce(size) -> None:  # before any run is generated: a large study says what it will cost
        from forcectl.studies.study import LARGE_RUNS

        if size.runs > LARGE_RUNS and not args.quiet:
            print(f"note: a large study: {size.describe(args.workers or os.cpu_count() or 1)}", file=sys.stderr)

    study = load_study(args.study, args.set, announce=announce)
    out = _study_folder(args, study)
    try:
        res = run_study(study, out=out, scheduler=args.scheduler, workers=args.workers,
                        timeseries=True if args.timeseries else None, progress=not args.quiet)
    except StudyInterrupted as exc:
        from forcectl.errors import exit_status

        print(f"\n{exc}", file=sys.stderr)
        return exit_status(exc)
    except SchedulerLost as exc:
        print(f"\nerror: {exc}", file=sys.stderr)
        return 1
    print(_summary(res))
    written = [out / "runs.parquet"]
    if not args.no_figures and len(res.table):
        from forcectl.report.study_figures import save_study_figures

        written += save_study_figures(res, out, scheduler=None, rerun=rerun_series)
    if args.report:
        from forcectl.cli.common import report_after

        written.append(report_after(out, quiet=True, rerun=rerun_series))
    from forcectl.cli.common import closing_line

    print(closing_line(out, [str(Path(p).relative_to(out)) if Path(p).is_relative_to(out) else str(p)
                             for p in written if p is not None] + ["scenarios/<key>.yaml"]))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``forcectl sweep`` to the CLI (listed in :data:`forcectl.cli.main.COMMANDS`)."""
    sp = subparsers.add_parser(
        "sweep", help="run a study: grids and random draws over scenario keys, on Dask, resumable",
        description="Run every run of a study file (base scenario + axes) through Dask and write one Parquet "
                    "table (runs.parquet) with a row per run. Running the same command again resumes: "
                    "finished runs are kept and skipped.")
    sp.add_argument("study", nargs="?", help="study YAML file or built-in study name (see --list)")
    sp.add_argument("--list", action="store_true", help="list the built-in studies")
    sp.add_argument("--out", help="study folder (default runs/<study name>, or runs/<name>-set-<hash> with --set); "
                                  "the same study again resumes there, another one is refused")
    sp.add_argument("--overwrite", action="store_true",
                    help="allow --out to hold other files, another command's output or another study (they are "
                         "removed first: the study starts afresh)")
    sp.add_argument("--scheduler", metavar="ADDRESS",
                    help="Dask scheduler address (tcp://host:8786) or scheduler file; default: Dask's "
                         "scheduler-address configuration, else a local cluster on every core")
    sp.add_argument("--workers", type=_workers, default=None,
                    help="local worker processes (default: the number of cores; 1: in this process)")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the study file, e.g. --set samples=20 (repeatable)")
    sp.add_argument("--timeseries", action="store_true", help="keep every run's time series (timeseries/<key>.parquet)")
    sp.add_argument("--no-figures", action="store_true", dest="no_figures", help="do not draw the study figures")
    sp.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    sp.add_argument("--report", action="store_true",
                    help="also write <out>/report.html, the study's HTML report (forcectl report)")
    sp.set_defaults(func=_cmd_sweep)
