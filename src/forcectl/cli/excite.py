"""``forcectl excite``: an excitation scenario for identification (:mod:`forcectl.ident.excitation`)."""
from __future__ import annotations

import sys
from pathlib import Path

from forcectl.errors import ForcectlError, ModelError, ScenarioError


def _source(spec: str, overrides: list[str]):
    """(scenario mapping, robot model, constraint or None, T, start pose or None, name) of a scenario or a robot."""
    from forcectl.model.robot import builtin_robots, load_robot, load_robot_spec
    from forcectl.scenario import Scenario, apply_overrides, builtin_scenarios, load_scenario
    from forcectl.ident.excitation import ROBOT_TEMPLATE
    from forcectl.task.surfaces import Constraint, make_surface

    p = Path(spec)
    is_robot = spec in builtin_robots() or (p.suffix.lower() in (".yaml", ".yml") and p.is_file()
                                            and _looks_like_robot_file(p))
    if spec in builtin_scenarios() or (p.is_file() and not is_robot):
        sc = load_scenario(spec, overrides)
        robot = load_robot_spec(sc.robot)
        constraint = Constraint(robot, make_surface(sc.surface.model_dump()))
        start = sc.approach.home if sc.approach is not None else None
        return sc.to_dict(), robot, constraint, sc.timing.T, start, sc.name
    if not is_robot:
        raise ForcectlError(f"{spec!r} is neither a built-in scenario ({', '.join(builtin_scenarios())}), a built-in "
                            f"robot ({', '.join(builtin_robots())}) nor a scenario or robot parameter file")
    robot = load_robot(spec)
    data = {"robot": {"model": spec}, **ROBOT_TEMPLATE, "timing": {"T": 0.007, "t_start": 0.0, "t_end": 1.0}}
    sc = Scenario.from_dict(apply_overrides(data, overrides), spec)
    return sc.to_dict(), robot, None, sc.timing.T, None, robot.name


def _looks_like_robot_file(path: Path) -> bool:
    import yaml

    try:
        d = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(d, dict) and "urdf" in d


def _cmd_excite(args) -> int:
    import numpy as np

    from forcectl.ident.excitation import ExcitationLimits, design_excitation, excitation_scenario
    from forcectl.scenario import Scenario
    from forcectl.util.atomic import write_text

    data, robot, constraint, T, start, name = _source(args.target, args.set)
    limits = ExcitationLimits(position_margin=args.position_margin, velocity_fraction=args.velocity_fraction,
                              max_velocity=args.max_velocity, torque_fraction=args.torque_fraction,
                              clearance=args.clearance)
    if not args.quiet:
        print(f"optimising a {args.harmonics}-harmonic excitation of {robot.name} at {args.frequency:g} Hz ...",
              file=sys.stderr)
    try:
        design = design_excitation(robot, frequency=args.frequency, harmonics=args.harmonics, offset=start,
                                   limits=limits, constraint=constraint, check_step=T, seed=args.seed,
                                   maxiter=args.maxiter)
    except ModelError as exc:
        raise ScenarioError([("excitation", str(exc))]) from None
    ex_name = args.name or f"{name}-excitation"
    sd = excitation_scenario(data, design, periods=args.periods, T=T, name=ex_name, transient=args.transient)
    sc = Scenario.from_dict(sd, ex_name)
    out = Path(args.out or f"{ex_name}.yaml")
    if out.exists() and not args.overwrite:
        from forcectl.errors import OutputError

        raise OutputError(f"{out} exists; use --overwrite to replace it", path=out)
    write_text(out, sc.to_yaml())
    chk = design.check
    print(f"cond(W1) = {design.condition:.4g} over one period (start {design.condition_start:.4g}; "
          f"{design.base.r} base parameters of {design.base.p})")
    print(f"limits used: velocity {max(chk['velocity']):.0%}, torque {max(chk['torque']):.0%} (of "
          f"{limits.torque_fraction:g} x the actuator limits, nominal model), joint limits "
          f"{'inside' if chk['position'] <= 0 else 'VIOLATED'} by {-chk['position']:.3g} rad"
          + ("" if chk["clearance"] is None else f", surface clearance {chk['clearance']:.3g} m"))
    print(f"peak |tau| (nominal) {np.round(chk['peak_torque'], 2).tolist()} N m, peak |qdot| "
          f"{np.round(chk['peak_velocity'], 3).tolist()} rad/s")
    print(f"run it with `forcectl run {out}` (or `forcectl deploy {out}`), then `forcectl identify RUN_DIR "
          f"--robot FILE`")
    from forcectl.cli.common import closing_line

    print(closing_line(out))
    return 0


def register(subparsers) -> None:
    """Add ``forcectl excite`` to the CLI (listed in :data:`forcectl.cli.main.COMMANDS`)."""
    sp = subparsers.add_parser(
        "excite", help="write an excitation scenario (a Fourier joint trajectory for identification)",
        description="Optimise a periodic Fourier-series joint trajectory in free space for identification "
                    "(minimum condition number of the base regressor within the joint, velocity and torque "
                    "limits and clear of the scenario's surface) and write a scenario that runs it with "
                    "`forcectl run` or `forcectl deploy`. From a scenario it keeps the robot, plant, sensors, "
                    "model error and gains; from a robot it uses a compliant plant with no surface in reach.")
    sp.add_argument("target", metavar="ROBOT_OR_SCENARIO",
                    help="built-in robot or scenario name, or a robot parameter / scenario YAML file")
    sp.add_argument("--out", help="scenario file to write (default <name>-excitation.yaml)")
    sp.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    sp.add_argument("--name", help="the scenario's name (default <source>-excitation)")
    sp.add_argument("--frequency", type=float, default=0.1, help="fundamental frequency f_f (Hz; default 0.1)")
    sp.add_argument("--harmonics", type=int, default=5, help="number of harmonics L >= 2 (default 5)")
    sp.add_argument("--periods", type=float, default=3.0, help="periods to run (default 3)")
    sp.add_argument("--torque-fraction", type=float, default=0.6, dest="torque_fraction",
                    help="peak nominal torque allowed, as a fraction of the actuator limits (default 0.6)")
    sp.add_argument("--velocity-fraction", type=float, default=0.5, dest="velocity_fraction",
                    help="peak velocity allowed, as a fraction of the URDF's velocity limits (default 0.5)")
    sp.add_argument("--max-velocity", type=float, default=2.0, dest="max_velocity",
                    help="peak velocity allowed in any case (rad/s; default 2)")
    sp.add_argument("--position-margin", type=float, default=0.1, dest="position_margin",
                    help="margin inside the joint limits (rad; default 0.1)")
    sp.add_argument("--clearance", type=float, default=0.05,
                    help="smallest distance of the contact point from the surface (m; default 0.05)")
    sp.add_argument("--transient", type=float, default=2.0, help="metrics.transient of the scenario (s; default 2)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the initial coefficients (default 0)")
    sp.add_argument("--maxiter", type=int, default=150, help="SLSQP iterations (default 150)")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the source scenario first (repeatable)")
    sp.add_argument("--quiet", "-q", action="store_true", help="no progress line")
    sp.set_defaults(func=_cmd_excite)
