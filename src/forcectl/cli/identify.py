"""``forcectl identify``: a robot's dynamic parameters from its run folders (:mod:`forcectl.ident.fit`)."""
from __future__ import annotations

import json
from pathlib import Path


def _cmd_identify(args) -> int:
    import numpy as np
    import yaml

    from forcectl.errors import IdentificationError
    from forcectl.ident.filtering import ZeroPhaseFilter
    from forcectl.ident.fit import identified_parameters, identify, load_run
    from forcectl.ident.report import markdown_table, plant_contact_friction, plant_parameters, torque_figure
    from forcectl.model.robot import load_robot, robot_parameters
    from forcectl.util import outdir
    from forcectl.util.atomic import write_text
    from forcectl.util.jsonable import jsonable

    robot = load_robot(args.robot)
    params, _ = robot_parameters(args.robot)
    filt = ZeroPhaseFilter(cutoff=args.cutoff, order=args.order)
    opts = dict(filt=filt, trim=args.trim, reversal_velocity=args.reversal_velocity, with_force=not args.no_force)
    runs = [load_run(d, robot, **opts) for d in args.runs]
    folders = list(args.runs)
    if args.validate:
        validation = load_run(args.validate, robot, **opts)
        val_note = f"run {args.validate}"
    elif len(runs) > 1:
        validation = runs.pop()
        val_note = f"run {folders[-1]} (the last one given, held out)"
    else:  # one run: its last quarter is held out
        d = runs[0]
        cut = int(0.75 * len(d))
        validation = d.segment(slice(cut, len(d)), f"{d.name} (last quarter)")
        runs = [d.segment(slice(0, cut), f"{d.name} (first three quarters)")]
        val_note = f"the last quarter of {folders[0]} (held out)"
    ident = identify(robot, runs, validation=validation, coulomb_velocity=args.coulomb_velocity, gamma=args.gamma)
    if args.truth == "plant":
        truth_pi = plant_parameters(folders[0], robot)
        if ident.contact_friction is not None:
            contact_runs = [f for f, r in zip(folders, runs) if r.in_contact] or folders
            truth_pi = np.append(truth_pi, plant_contact_friction(contact_runs[0]))
        ident.truth = truth_pi
    ident.settings = {"cutoff_hz": args.cutoff, "order": args.order, "trim_s": args.trim,
                      "reversal_velocity": args.reversal_velocity, "gamma": args.gamma, "validation": val_note,
                      "robot": str(args.robot), "force": not args.no_force}
    out = Path(args.out or f"runs/{robot.name}-identified")
    outdir.prepare(out, key=outdir.command_key("identify", str(args.robot), *folders), command="forcectl identify",
                   explicit=bool(args.out), overwrite=args.overwrite)
    try:
        doc = identified_parameters(params, robot, ident)
        write_text(out / "robot.yaml", "# written by forcectl identify (see identify.json for the fit report)\n"
                   + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=110))
        write_text(out / "identify.json", json.dumps(jsonable(ident.to_dict()), indent=2))
        write_text(out / "parameters.md", markdown_table(ident) + "\n")
        fig = torque_figure(robot, ident, validation, title=f"{robot.name}: measured vs predicted torque on "
                                                             f"{validation.name}")
        fig.savefig(out / "torques.png", dpi=110)
    finally:
        outdir.release(out)
    print(f"{ident.base.r} base parameters of {ident.base.p} from {ident.samples} equations "
          f"({', '.join(ident.runs)}); cond(W1) = {ident.condition:.4g}; physical-consistency constraint "
          f"{'active' if ident.fit_info['constraint_active'] else 'inactive (the least-squares optimum is consistent)'}")
    rel = ident.residual_rms / np.maximum(ident.torque_rms, 1e-300)
    print("RMS residual per joint [N m]: " + ", ".join(f"{v:.3g} ({r:.1%})" for v, r in zip(ident.residual_rms, rel)))
    v = ident.validation
    print(f"validation on {val_note}: RMS residual " + ", ".join(f"{x:.3g}" for x in v["residual_rms"])
          + " N m (nominal model: " + ", ".join(f"{x:.3g}" for x in v["prior_residual_rms"]) + "; equations per joint "
          + ", ".join(str(c) for c in v["equations"]) + "; nan: no joint speed above --reversal-velocity)")
    if ident.contact_friction is not None:
        mu, smu = ident.contact_friction
        print(f"the surface's friction coefficient mu = {mu:.4g} +- {smu:.2g} (from the runs in contact; give it to "
              f"the controller with controller.contact_friction={mu:.4g})")
    if args.table:
        print(markdown_table(ident))
    print("give robot.yaml to the controller with robot.controller_model (and controller.coulomb_compensation)")
    if not np.all(np.isfinite(ident.beta_std)):
        raise IdentificationError("the standard deviations are not finite")
    from forcectl.cli.common import closing_line

    print(closing_line(out, ["robot.yaml", "identify.json", "parameters.md", "torques.png"]))
    return 0


def register(subparsers) -> None:
    """Add ``forcectl identify`` to the CLI (listed in :data:`forcectl.cli.main.COMMANDS`)."""
    sp = subparsers.add_parser(
        "identify", help="identify the robot's dynamic parameters from run folders (encoders and torques)",
        description="Estimate the base inertial parameters and the viscous and Coulomb friction per joint from the "
                    "encoder readings, applied torques and (in contact) force-sensor readings of run folders of "
                    "`forcectl run` or `deploy`, with q-dot and q-ddot from an offline zero-phase filter; fit "
                    "physically consistent link inertias; write a robot parameter file, the fit report and a "
                    "measured-vs-predicted torque figure.")
    sp.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders to fit (e.g. of an excitation scenario)")
    sp.add_argument("--robot", required=True, metavar="FILE",
                    help="the nominal robot (built-in name or parameter file): its kinematics, and the prior of the "
                         "parameters the data cannot separate")
    sp.add_argument("--validate", metavar="RUN_DIR", default=None,
                    help="run folder for validation, not fitted (default: the last RUN_DIR when several are given, "
                         "else the last quarter of the one given)")
    sp.add_argument("--out", help="output folder (default runs/<robot>-identified)")
    sp.add_argument("--overwrite", action="store_true", help="allow --out to hold other files")
    sp.add_argument("--cutoff", type=float, default=15.0, help="zero-phase Butterworth cut-off (Hz; default 15)")
    sp.add_argument("--order", type=int, default=4, help="Butterworth order (default 4)")
    sp.add_argument("--trim", type=float, default=1.0, help="seconds dropped at each end of a run (default 1)")
    sp.add_argument("--reversal-velocity", type=float, default=0.1, dest="reversal_velocity",
                    help="leave out a joint's equation where its speed is below this (rad/s; default 0.1)")
    sp.add_argument("--coulomb-velocity", type=float, default=1e-3, dest="coulomb_velocity",
                    help="v_c of the Coulomb column tanh(qdot / v_c) (rad/s; default 1e-3, the plants')")
    sp.add_argument("--gamma", type=float, default=1e-7,
                    help="relative weight of the LogDet divergence from the nominal model (default 1e-7)")
    sp.add_argument("--no-force", action="store_true", dest="no_force",
                    help="ignore the force sensor (runs in free space only)")
    sp.add_argument("--truth", choices=["plant"], default=None,
                    help="plant: compare with the simulated plant's model recorded in the first run's metrics.json "
                         "(simulation only)")
    sp.add_argument("--table", action="store_true", help="print the parameter table")
    sp.set_defaults(func=_cmd_identify)
