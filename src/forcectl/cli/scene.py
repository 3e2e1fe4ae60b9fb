"""``forcectl scene``: the scenario's workpiece as a URDF, and robot + workpiece as MJCF, for other simulators.

    forcectl scene SCENARIO [--urdf FILE] [--mjcf FILE] [--extent M] [--thickness M] [--tip-radius M]
                            [--friction MU] [--set k=v]

``--urdf`` writes the workpiece alone (one fixed link; plane, plane set, ball, post); ``--mjcf`` the
scenario's robot model with a tool ball at its contact frame and the workpiece, as a MuJoCo model
(``franka-sim`` loads it through ``$FR3_MJCF``). At least one of them. Exit status 0, 2 on bad input
(an unexportable surface: a bowl, a bore, a custom ψ), 3 when a file cannot be written.
"""
from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


def _cmd_scene(args: argparse.Namespace) -> int:
    from pathlib import Path

    from forcectl.cli.common import closing_line
    from forcectl.errors import ModelError, OutputError
    from forcectl.scenario import load_scenario
    from forcectl.task.scene_export import scene_mjcf, workpiece_urdf
    from forcectl.task.surfaces import make_surface
    from forcectl.util.atomic import write_text

    if not args.urdf and not args.mjcf:
        print("error: forcectl scene needs --urdf FILE and/or --mjcf FILE", file=sys.stderr)
        return 2
    sc = load_scenario(args.scenario, args.set)
    surface = make_surface(sc.surface.model_dump())
    friction = args.friction
    if friction is None:
        friction = float(getattr(sc.plant, "friction", 0.0) or 0.0)
    texts = []
    try:
        if args.urdf:
            texts.append((args.urdf, workpiece_urdf(surface, name=sc.name, extent=args.extent,
                                                    thickness=args.thickness), "workpiece URDF"))
        if args.mjcf:
            from forcectl.model.robot import load_robot_spec

            robot = load_robot_spec(sc.robot)
            texts.append((args.mjcf, scene_mjcf(robot, surface, name=sc.name, extent=args.extent,
                                                thickness=args.thickness, tip_radius=args.tip_radius,
                                                friction=friction, timestep=sc.timing.T), "robot + workpiece MJCF"))
    except ModelError as exc:
        print(f"error: {sc.name}: {exc}", file=sys.stderr)
        return 2
    for path, text, what in texts:  # every target checked before anything is written
        if Path(path).is_dir():
            raise OutputError(f"{path} is a folder; give the file to write the {what} to")
    for path, text, what in texts:
        try:
            write_text(Path(path), text)
        except OSError as exc:
            raise OutputError(f"cannot write the {what} to {path}: {exc}") from exc
    print(closing_line([p for p, _, _ in texts], [w for _, _, w in texts]))
    return 0


def register(sub) -> None:
    """Add ``forcectl scene``."""
    sp = sub.add_parser("scene", help="write the scenario's workpiece as a URDF (and robot + workpiece as MJCF)")
    sp.add_argument("scenario", help="built-in scenario name or YAML file")
    sp.add_argument("--urdf", metavar="FILE", help="write the workpiece as a URDF (one fixed link)")
    sp.add_argument("--mjcf", metavar="FILE", help="write the robot model, a tool ball and the workpiece as MJCF")
    sp.add_argument("--extent", type=float, default=0.5,
                    help="half-size (m) of a plane's box along the plane, and half-length of a cylinder (default 0.5)")
    sp.add_argument("--thickness", type=float, default=0.05, help="thickness (m) of a plane's box (default 0.05)")
    sp.add_argument("--tip-radius", type=float, default=0.01,
                    help="MJCF: radius (m) of the tool ball whose pole is the contact point (default 0.01)")
    sp.add_argument("--friction", type=float, default=None,
                    help="MJCF: contact Coulomb coefficient (default the scenario's plant.friction, else 0)")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario value")
    sp.set_defaults(func=_cmd_scene)
