"""``forcectl scenario list | show NAME``: the built-in scenarios."""
from __future__ import annotations

import sys


def _cmd_scenario(args) -> int:
    from forcectl.scenario import builtin_scenario_text, builtin_scenarios, load_scenario

    if args.action == "list":
        for name in builtin_scenarios():
            sc = load_scenario(name)
            first = sc.description.split(". ")[0].strip()
            print(f"{name:24s} {first}")
        return 0
    if not args.name:
        print("error: scenario show needs a NAME", file=sys.stderr)
        return 2
    print(builtin_scenario_text(args.name), end="")
    return 0


def register(sub) -> None:
    """Add ``forcectl scenario``."""
    sp = sub.add_parser("scenario", help="list or show built-in scenarios")
    sp.add_argument("action", choices=["list", "show"])
    sp.add_argument("name", nargs="?")
    sp.set_defaults(func=_cmd_scenario)
