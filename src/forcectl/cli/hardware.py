"""``forcectl serve`` and ``forcectl deploy`` (registered by :mod:`forcectl.cli.main`)."""
from __future__ import annotations

import signal
import sys
from pathlib import Path

__all__ = ["register"]


def _max_misses(text: str) -> int:
    """--max-misses: an integer 1..65535 (the WELCOME message carries it in 16 bits)."""
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be in 1..65535 (a 16-bit field of the protocol), got {v}")
    return v


def _port(text: str) -> int:
    """--port: a UDP port 0..65535 (0: any free port)."""
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be a UDP port in 0..65535 (0: any free port), got {v}")
    return v


def _host(text: str) -> str:
    """--host: a host name or address to listen on (no port, no scheme, no spaces)."""
    import argparse

    t = text.strip()
    if not t or any(c.isspace() or ord(c) < 32 for c in t) or "/" in t or (":" in t and not _ipv6(t)):
        raise argparse.ArgumentTypeError(f"must be a host name or an IP address to listen on, e.g. 127.0.0.1 "
                                         f"(the port goes in --port), got {text!r}")
    return t


def _ipv6(text: str) -> bool:
    import ipaddress

    try:
        return ipaddress.ip_address(text).version == 6
    except ValueError:
        return False


def _robot(text: str) -> str:
    """--robot: ``sim`` or ``udp://HOST:PORT`` with a port 1..65535."""
    import argparse
    from urllib.parse import urlparse

    if text == "sim":
        return text
    want = "expected udp://HOST:PORT (a port 1..65535) or sim"
    u = urlparse(text)
    if u.scheme != "udp" or u.path not in ("", "/") or u.query or u.fragment or u.username or not u.hostname:
        raise argparse.ArgumentTypeError(f"{want}, got {text!r}")
    try:
        port = u.port
    except ValueError:  # not a number, or out of 0..65535
        port = -1
    if port is None or not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{want}: the port of {text!r} is missing or out of range")
    return text


def _positive_ms(text: str) -> float:
    import argparse

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0 (got {text})")
    return v * 1e-3


def _cmd_serve(args) -> int:
    from forcectl.cli.common import _load
    from forcectl.hardware.server import Impairment, RobotServer

    sc = _load(args, args.scenario)
    try:
        imp = Impairment(drop=args.drop, delay=(args.delay_ms or 0.0) * 1e-3, delay_fraction=args.delay_fraction,
                         seed=args.impair_seed)
    except ValueError as exc:
        print(f"error: --drop/--delay: {exc}", file=sys.stderr)
        return 2
    try:
        server = RobotServer(sc, host=args.host, port=args.port, lockstep=args.lockstep, deadline=args.deadline_ms,
                             max_misses=args.max_misses, once=args.once, impairment=imp, log=args.log,
                             truth=not args.no_truth)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot listen on udp://{args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2

    def _term(signum, frame):
        raise SystemExit(143)

    signal.signal(signal.SIGTERM, _term)
    try:
        return server.serve()
    except KeyboardInterrupt:
        server.say("interrupted")
        return 130


def _cmd_deploy(args) -> int:
    from forcectl.cli.common import _written_names, closing_line, format_metrics_table
    from forcectl.hardware.deploy import Stall, deploy, format_timing

    sc = _load_deploy(args)
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-deploy"
    stall = Stall.parse(args.stall) if args.stall else None
    res = deploy(scenario=sc, robot=args.robot, out=out, lockstep=args.lockstep, deadline=args.deadline_ms,
                 max_misses=args.max_misses, stall=stall, figures=not args.no_figures)
    if not args.quiet:
        print(format_metrics_table({sc.name: res.metrics}, title=f"scenario {sc.name} deployed on {args.robot}"))
        print(format_timing(res.metrics["timing"]))
        print(closing_line(out, _written_names(out)))
    return int(res.meta["exit_status"])


def _load_deploy(args):
    from forcectl.cli.common import _load

    return _load(args, args.scenario)


def register(sub) -> None:
    sp = sub.add_parser("serve", help="run a scenario's plant as a robot on UDP (real time or lockstep)",
                        description="The scenario's plant (with its sensor and actuator models) as a robot speaking "
                                    "the forcectl wire protocol v1 on UDP. It keeps the clock: every T it publishes "
                                    "the measurement and applies the command that arrived in time; late commands "
                                    "are counted and the previous torque is held; after --max-misses consecutive "
                                    "misses (or without a client) it brakes (zero-velocity hold) and says why.")
    sp.add_argument("scenario", help="YAML file or built-in scenario name")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    sp.add_argument("--plant", choices=["rigid", "compliant", "mujoco"], default=None,
                    help="serve this plant instead of the scenario's")
    sp.add_argument("--host", type=_host, default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    sp.add_argument("--port", type=_port, default=47011, help="UDP port (default 47011; 0: any free port, printed)")
    sp.add_argument("--lockstep", action="store_true", help="wait for each command instead of keeping the clock")
    sp.add_argument("--deadline-ms", type=_positive_ms, default=None,
                    help="a command must arrive this long after its measurement (default T/2)")
    sp.add_argument("--max-misses", type=_max_misses, default=5,
                    help="consecutive late/missing commands before braking (1..65535: a 16-bit field of WELCOME)")
    sp.add_argument("--once", action="store_true", help="exit after the first session")
    sp.add_argument("--log", default=None, help="write the robot's per-sample log (CSV) here after each session")
    sp.add_argument("--no-truth", action="store_true", help="do not send the simulator's truth (as a real robot)")
    sp.add_argument("--drop", type=float, default=0.0, help="fault injection: drop this fraction of packets")
    sp.add_argument("--delay-ms", type=float, default=None, help="fault injection: delay commands by this much")
    sp.add_argument("--delay-fraction", type=float, default=1.0, help="fraction of commands delayed (default 1)")
    sp.add_argument("--impair-seed", type=int, default=0, help="seed of the injected faults")
    sp.set_defaults(func=_cmd_serve)

    sp = sub.add_parser("deploy", help="run the scenario's controller against a robot at the robot's rate",
                        description="The same controller `forcectl run` builds, against a robot (udp://HOST:PORT "
                                    "or the in-process simulated robot 'sim'), with absolute deadlines, a safety "
                                    "supervisor (scenario section `safety`) and per-cycle timing. Exit status: 0 ok, "
                                    "1 diverged, 2 bad input, 4 stopped for safety (supervisor trip, robot safe "
                                    "mode, robot lost), 130/143 interrupted.")
    sp.add_argument("scenario", help="YAML file or built-in scenario name")
    sp.add_argument("--robot", type=_robot, default="sim", help="udp://HOST:PORT or sim (default sim)")
    sp.add_argument("--out", help="output folder (default runs/<scenario name>-deploy)")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    sp.add_argument("--plant", choices=["rigid", "compliant", "mujoco"], default=None,
                    help="for --robot sim: this plant instead of the scenario's")
    sp.add_argument("--lockstep", action="store_true", help="--robot sim: lockstep instead of real time")
    sp.add_argument("--deadline-ms", type=_positive_ms, default=None, help="--robot sim: the robot's deadline")
    sp.add_argument("--max-misses", type=_max_misses, default=5,
                    help="--robot sim: consecutive misses before the robot brakes; any robot: consecutive lost "
                         "measurements before the robot counts as lost")
    sp.add_argument("--stall", default=None, metavar="T_AT:SECONDS",
                    help="fault injection: sleep SECONDS inside the controller update of the sample at T_AT")
    sp.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    sp.add_argument("--quiet", "-q", action="store_true", help="no tables")
    sp.set_defaults(func=_cmd_deploy)
