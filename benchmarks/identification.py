"""Identify a test bed's robot from its own logs, then run the test bed with the identified model.

    python benchmarks/identification.py [--scenario a465-testbed] [--out runs/identification] [--workers 2]
                                        [--coulomb-velocity 0.005] [--reuse]

Beyond the paper (docs/identify.md). On one test-bed scenario (default ``a465-testbed``; also
``ur5-table-testbed``), with the forcectl commands a user would type:

1. ``forcectl excite SCENARIO``: a Fourier excitation in free space on the test bed's plant and sensors;
2. ``forcectl run`` of it, and ``forcectl compare SCENARIO`` of the paper's controller and the adaptive
   variant, with the force sensor and with ``force_source: estimated``, on the nominal model (their runs
   are in contact: the paper's is fitted too, the adaptive one is the held-out validation run);
3. ``forcectl identify EXCITATION_RUN PAPER_RUN --validate ADAPTIVE_RUN --truth plant``: the robot file,
   the surface's friction coefficient, the parameter table against the plant's true values;
4. ``forcectl compare SCENARIO --set robot.controller_model=robot.yaml --set controller.coulomb_compensation=true
   --set controller.contact_friction=MU``: the paper's controller and the adaptive variant (started from the
   identified model), each with its force sensor and with ``force_source: estimated``, against the same four
   on the nominal model (step 2's compare), side by side. (``ENTRY+nominal_model`` entries would run both in
   one compare; two compares share step 2's runs.)

Prints the table of RMS q̃, RMS ‖x − x_d‖, RMS Δλ and the estimated force's bias mean(λ̂ − λ), after the
transient, and the ratios the goal asks for. This is a measurement, not a test: it runs about ten test-bed
runs (tens of seconds to minutes each).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

#: the controllers compared, each on the nominal model (the scenario as it is) and on the identified one
CONTROLLERS = ["hybrid_observer", "hybrid_observer_adaptive", "hybrid_observer+estimated_force",
               "hybrid_observer_adaptive+estimated_force"]


def forcectl(*args: str) -> str:
    """Run one forcectl command (this checkout's), echo and return its standard output."""
    cmd = [sys.executable, "-c", "import sys; from forcectl.cli.main import main; sys.exit(main(sys.argv[1:]))",
           *args]
    print("$ forcectl " + " ".join(args), flush=True)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    print(proc.stdout, end="", flush=True)
    if proc.returncode != 0:
        print(proc.stderr, file=sys.stderr)
        raise SystemExit(f"forcectl {args[0]} failed ({proc.returncode})")
    return proc.stdout


def bias(folder: Path) -> float:
    """mean(λ̂ − λ) after the transient (the estimated force's bias), NaN without λ̂."""
    from forcectl.results.result import Result

    meta = json.loads((folder / "metrics.json").read_text())
    t_from = meta["metrics"].get("t_from", -np.inf)
    r = Result.from_csv(folder / "timeseries.csv")
    if "lambda_hat_error" not in r.signals:
        return float("nan")
    sel = r.t >= t_from
    return float(np.nanmean(r["lambda_hat_error"][sel]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="a465-testbed")
    ap.add_argument("--out", default="runs/identification")
    ap.add_argument("--workers", default="2")
    ap.add_argument("--coulomb-velocity", default="0.005", dest="coulomb_velocity",
                    help="controller.coulomb_velocity of the compensation (rad/s; default 0.005, the key's default)")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS),
                    help="comma-separated subset of the four compared controllers (hybrid_observer and "
                         "hybrid_observer_adaptive are needed: the fitted contact run and the validation run)")
    ap.add_argument("--excite", default="", help="extra options of forcectl excite, e.g. '--harmonics 3 --maxiter 40'")
    ap.add_argument("--reuse", action="store_true",
                    help="keep what an earlier run left in the output folder (the excitation scenario and run, the "
                         "nominal compare) instead of computing it again")
    args = ap.parse_args()
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    root = Path(args.out) / args.scenario
    root.mkdir(parents=True, exist_ok=True)
    exc = root / "excitation.yaml"
    if not (args.reuse and exc.is_file()):
        forcectl("excite", args.scenario, "--out", str(exc), "--overwrite", "--quiet", *args.excite.split())
    if not (args.reuse and (root / "excitation" / "metrics.json").is_file()):
        forcectl("run", str(exc), "--out", str(root / "excitation"), "--overwrite", "--quiet", "--no-figures")
    nominal = root / "nominal"
    if not (args.reuse and all((nominal / c / "metrics.json").is_file() for c in controllers)):
        forcectl("compare", args.scenario, "--controllers", ",".join(controllers), "--out", str(nominal),
                 "--overwrite", "--quiet", "--no-figures", "--workers", args.workers)
    import yaml

    model = yaml.safe_load((root / "excitation" / "scenario.yaml").read_text())["robot"]["model"]
    ident = root / "identified"
    forcectl("identify", str(root / "excitation"), str(nominal / "hybrid_observer"), "--validate",
                    str(nominal / "hybrid_observer_adaptive"), "--robot", model, "--truth", "plant", "--out",
                    str(ident), "--overwrite", "--table")
    mu = json.loads((ident / "identify.json").read_text())["contact_friction"]["estimate"]
    cmp = root / "compare"
    forcectl("compare", args.scenario, "--set", f"robot.controller_model={ident / 'robot.yaml'}", "--set",
             "controller.coulomb_compensation=true", "--set", f"controller.contact_friction={mu:.4g}", "--set",
             f"controller.coulomb_velocity={args.coulomb_velocity}", "--controllers", ",".join(controllers),
             "--out", str(cmp), "--overwrite", "--quiet", "--workers", args.workers)
    rows = {}
    for name in controllers:
        for label, folder in ((f"{name}, nominal", nominal / name), (f"{name}, identified", cmp / name)):
            m = json.loads((folder / "metrics.json").read_text())["metrics"]
            rows[label] = (m["rms_q_tilde"], m["rms_cartesian_error"], m["rms_delta_lambda"], bias(folder))
    print(f"\n{args.scenario}: identified (mu = {mu:.4g}) vs nominal model, after the transient")
    print(f"{'controller':52s} {'RMS q~':>10s} {'RMS |x-xd|':>11s} {'RMS dlam':>9s} {'bias lam^':>10s}")
    for name, (q, x, lam, b) in rows.items():
        print(f"{name:52s} {q:10.3e} {x:11.3e} {lam:9.3f} {b:10.3f}")
    p, pn = rows["hybrid_observer, identified"], rows["hybrid_observer, nominal"]
    print(f"\nRMS q~ nominal / identified: {pn[0] / p[0]:.2f} (goal >= 5); RMS dlambda identified / nominal: "
          f"{p[2] / pn[2]:.3f} (goal <= 1)")
    if "hybrid_observer+estimated_force" in controllers:
        e, en = rows["hybrid_observer+estimated_force, identified"], rows["hybrid_observer+estimated_force, nominal"]
        print(f"|bias| nominal / identified: {abs(en[3]) / abs(e[3]):.2f} (goal >= 5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
