"""``forcectl serve`` and ``forcectl deploy`` (registered by :mod:`forcectl.cli.main`)."""
from __future__ import annotations

import signal
import sys

from forcectl.cli.common import whole_number

__all__ = ["register"]


#: --max-misses: an integer >= 1 (bounded against T later: max_misses·T <= 100 ms of held torque)
_max_misses = whole_number(1, 65535, not_int="must be an integer",
                           out_of_range="must be in 1..65535 and max_misses x T <= 100 ms")


def _limit(text: str) -> list[float]:
    """--torque-limit / --torque-rate-limit: one number or a comma-separated list, each finite and > 0."""
    import argparse
    import math

    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or a comma-separated list, got {text!r}") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise argparse.ArgumentTypeError(f"every value must be finite and > 0, got {text!r}")
    return vals


def _realtime(args, say) -> dict | None:
    """--realtime: SCHED_FIFO and mlockall where permitted; one line saying what was (not) granted."""
    if not getattr(args, "realtime", False):
        return None
    from forcectl.hardware.realtime import enter

    rep = enter(args.rt_priority)
    say(rep.line())
    return rep.as_dict()


#: --port: a UDP port 0..65535 (0: any free port)
_port = whole_number(0, 65535, out_of_range="must be a UDP port in 0..65535 (0: any free port)")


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
    """--robot: ``sim``, ``udp://HOST:PORT`` with a port 1..65535, or ``franka://HOST[?options]``."""
    import argparse
    from urllib.parse import urlparse

    if text == "sim":
        return text
    want = "expected udp://HOST:PORT (a port 1..65535), franka://HOST or sim"
    u = urlparse(text)
    if u.scheme == "franka":
        if not u.hostname or u.path not in ("", "/") or u.fragment or u.username:
            raise argparse.ArgumentTypeError(f"{want}, got {text!r}")
        return text  # its options are checked by the adapter (forcectl.hardware.franka)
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
                         corrupt=args.corrupt, truncate=args.truncate, duplicate=args.duplicate,
                         reorder=args.reorder, spoof=args.spoof, seed=args.impair_seed)
    except ValueError as exc:
        print(f"error: fault injection: {exc}", file=sys.stderr)
        return 2
    try:
        server = RobotServer(sc, host=args.host, port=args.port, lockstep=args.lockstep, deadline=args.deadline_ms,
                             max_misses=args.max_misses, once=args.once, impairment=imp, log=args.log,
                             truth=not args.no_truth, torque_limit=args.torque_limit,
                             torque_rate_limit=args.torque_rate_limit)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot listen on udp://{args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2

    def _term(signum, frame):
        raise SystemExit(143)

    signal.signal(signal.SIGTERM, _term)
    _realtime(args, server.say)
    try:
        return server.serve(gc_frozen=bool(args.realtime))
    except KeyboardInterrupt:
        server.say("interrupted")
        return 130


def _cmd_deploy(args) -> int:
    from forcectl.cli.common import _out_folder, _written_names, closing_line, format_metrics_table
    from forcectl.errors import ScenarioError
    from forcectl.hardware.deploy import Stall, deploy, format_timing
    from forcectl.hardware.simrobot import MAX_HOLD, check_max_misses

    sc = _load_deploy(args)
    stall = Stall.parse(args.stall) if args.stall else None
    try:  # every check before the session: the held-torque bound, then the folder (checked, locked, emptied)
        check_max_misses(args.max_misses, float(sc.timing.T), MAX_HOLD)
    except ValueError as exc:
        raise ScenarioError([("--max-misses", str(exc))]) from None
    out = _out_folder(args, f"{sc.name}-deploy", "deploy")
    _realtime(args, lambda text: print(f"forcectl deploy: {text}", file=sys.stderr, flush=True))
    res = deploy(scenario=sc, robot=args.robot, out=out, lockstep=args.lockstep, deadline=args.deadline_ms,
                 max_misses=args.max_misses, stall=stall, figures=not args.no_figures, realtime=args.realtime)
    if not args.quiet:
        print(format_metrics_table({sc.name: res.metrics}, title=f"scenario {sc.name} deployed on {args.robot}"))
        print(format_timing(res.metrics["timing"]))
        adapter = res.meta["deploy"].get("adapter")
        if adapter and "gravity" in adapter:
            print(f"{args.robot}: {adapter['gravity']}; torque rate limited in {adapter['rate_limited_samples']} "
                  f"samples")
        print(closing_line(out, _written_names(out)))
    return int(res.meta["exit_status"])


def _load_deploy(args):
    from forcectl.cli.common import _load

    return _load(args, args.scenario)


def register(sub) -> None:
    sp = sub.add_parser("serve", help="run a scenario's plant as a robot on UDP (real time or lockstep)",
                        description="The scenario's plant (with its sensor and actuator models) as a robot speaking "
                                    "the forcectl wire protocol v2 on UDP (CRC-32, session token). It keeps the "
                                    "clock: every T it publishes the measurement and applies the command that "
                                    "arrived in time and passed its checks, through its torque and torque-rate "
                                    "limits; late, missing or rejected commands are counted and the previous torque "
                                    "is held; after --max-misses consecutive misses (at most 100 ms) or without a "
                                    "client it brakes (zero-velocity hold, within the limits) and says why.")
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
                    help="consecutive late/missing commands before braking (default 5; max_misses x T, the "
                         "longest a torque is held, at most 100 ms)")
    sp.add_argument("--torque-limit", type=_limit, default=None, metavar="N_M[,...]",
                    help="|tau| the robot applies at most, per joint (default the robot file's torque_limits)")
    sp.add_argument("--torque-rate-limit", type=_limit, default=None, metavar="N_M_PER_S[,...]",
                    help="|dtau/dt| the robot applies at most (default the robot file's torque_rate_limits, "
                         "else 1000 N m/s as libfranka)")
    sp.add_argument("--realtime", action="store_true",
                    help="SCHED_FIFO, mlockall and the garbage collector frozen, where permitted (one line says "
                         "what was granted)")
    sp.add_argument("--rt-priority", type=int, default=80, help="SCHED_FIFO priority of --realtime (default 80)")
    sp.add_argument("--once", action="store_true", help="exit after the first session")
    sp.add_argument("--log", default=None, help="write the robot's per-sample log (CSV) here after each session")
    sp.add_argument("--no-truth", action="store_true", help="do not send the simulator's truth (as a real robot)")
    sp.add_argument("--drop", type=float, default=0.0, help="fault injection: drop this fraction of packets")
    sp.add_argument("--delay-ms", type=float, default=None, help="fault injection: delay commands by this much")
    sp.add_argument("--delay-fraction", type=float, default=1.0, help="fraction of commands delayed (default 1)")
    sp.add_argument("--corrupt", type=float, default=0.0, help="fault injection: flip one bit of this fraction "
                                                                 "of datagrams (both directions)")
    sp.add_argument("--truncate", type=float, default=0.0, help="fault injection: truncate this fraction")
    sp.add_argument("--duplicate", type=float, default=0.0, help="fault injection: duplicate this fraction")
    sp.add_argument("--reorder", type=float, default=0.0,
                    help="fault injection: hold this fraction back behind the next datagram")
    sp.add_argument("--spoof", type=float, default=0.0,
                    help="fault injection: for this fraction of samples, a command with a wrong session token "
                         "from the client's address")
    sp.add_argument("--impair-seed", type=int, default=0, help="seed of the injected faults")
    sp.set_defaults(func=_cmd_serve)

    sp = sub.add_parser("deploy", help="run the scenario's controller against a robot at the robot's rate",
                        description="The same controller `forcectl run` builds, against a robot (udp://HOST:PORT "
                                    "or the in-process simulated robot 'sim'), with absolute deadlines, a safety "
                                    "supervisor (scenario section `safety`) and per-cycle timing. Exit status: 0 ok, "
                                    "1 diverged, 2 bad input, 3 output folder unusable (checked before the "
                                    "session), 4 stopped for safety (supervisor trip, garbage measurement, robot "
                                    "safe mode, robot lost), 6 ran to the end with lost samples, 130/143 "
                                    "interrupted.")
    sp.add_argument("scenario", help="YAML file or built-in scenario name")
    sp.add_argument("--robot", type=_robot, default="sim",
                    help="udp://HOST:PORT, franka://HOST (libfranka: the Franka pages of the docs) or sim (default sim)")
    sp.add_argument("--out", help="output folder (default runs/<scenario name>-deploy, or "
                                  "runs/<scenario name>-deploy-set-<hash> with --set)")
    sp.add_argument("--overwrite", action="store_true", help="allow an --out that holds other files")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    sp.add_argument("--plant", choices=["rigid", "compliant", "mujoco"], default=None,
                    help="for --robot sim: this plant instead of the scenario's")
    sp.add_argument("--lockstep", action="store_true", help="--robot sim: lockstep instead of real time")
    sp.add_argument("--deadline-ms", type=_positive_ms, default=None, help="--robot sim: the robot's deadline")
    sp.add_argument("--max-misses", type=_max_misses, default=5,
                    help="--robot sim: consecutive misses before the robot brakes; any robot: consecutive lost "
                         "measurements before the robot counts as lost (max_misses x T <= 100 ms)")
    sp.add_argument("--realtime", action="store_true",
                    help="SCHED_FIFO, mlockall and the garbage collector frozen in the loop, where permitted "
                         "(one line says what was granted)")
    sp.add_argument("--rt-priority", type=int, default=80, help="SCHED_FIFO priority of --realtime (default 80)")
    sp.add_argument("--stall", default=None, metavar="T_AT:SECONDS",
                    help="fault injection: sleep SECONDS inside the controller update of the sample at T_AT")
    sp.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    sp.add_argument("--quiet", "-q", action="store_true", help="no tables")
    sp.set_defaults(func=_cmd_deploy)
