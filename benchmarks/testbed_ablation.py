"""Which part of the A465 test bed costs what: the a465-testbed scenario with one effect removed at a time.

    python benchmarks/testbed_ablation.py [--jobs 2] [--t-end 55] [--only NAME ...]

A study, not a test (each variant is a full 55 s run, ~30 s wall). Prints the metrics after the
transient (t ≥ t_i + 2 s) for:

* ``reference``      — a465-paper: exact model, rigid wall, ideal sensors, starts on the circle;
* ``testbed``        — a465-testbed as shipped (k_d = 150, joint Coulomb regularised at 1e-3 rad/s);
* ``reference-gains`` — the test bed with the reference's k_d = 60; ``…-smooth-coulomb`` also with the joint
  Coulomb friction regularised at 1e-2 rad/s;
* ``smooth-coulomb``, ``coulomb-3e-3`` — the joint Coulomb friction regularised at 1e-2, 3e-3 rad/s;
* ``no-model-error`` — the plant model equals the controller's;
* ``no-joint-coulomb`` — no Coulomb friction in the joints;
* ``no-contact-friction`` — μ = 0 on the wall;
* ``ideal-sensors``  — exact q and λ, no torque limits; ``sensor-seed-2`` — another noise realisation;
* ``exact``          — none of the above: only the approach and the compliant wall;
* ``wall-1e6``       — a softer wall, k = 1e6 N/m, c = 4000 N·s/m (ζ ≈ 0.5);
* ``wall-1e6-undamped`` — k = 1e6 N/m, c = 0: the contact mode (40 Hz) is below the loop's Nyquist frequency;
* ``reference-k_d-150`` — the exact-model reference with the test bed's k_d = 150.
"""
from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

VARIANTS: dict[str, tuple[str, list[str]]] = {
    "reference": ("a465-paper", []),
    "testbed": ("a465-testbed", []),
    "reference-gains": ("a465-testbed", ["controller.k_d=60.0"]),
    "reference-gains-smooth-coulomb": ("a465-testbed", ["controller.k_d=60.0", "plant.coulomb_velocity=0.01"]),
    "smooth-coulomb": ("a465-testbed", ["plant.coulomb_velocity=0.01"]),
    "coulomb-3e-3": ("a465-testbed", ["plant.coulomb_velocity=0.003"]),
    "no-model-error": ("a465-testbed", ["model_error=null"]),
    "no-joint-coulomb": ("a465-testbed", ["plant.coulomb=false"]),
    "no-contact-friction": ("a465-testbed", ["plant.friction=0.0"]),
    "ideal-sensors": ("a465-testbed", ["sensors=null", "actuators=null"]),
    "sensor-seed-2": ("a465-testbed", ["sensors.seed=2"]),
    "exact": ("a465-testbed", ["model_error=null", "plant.coulomb=false", "plant.friction=0.0", "sensors=null",
                               "actuators=null"]),
    "wall-1e6": ("a465-testbed", ["plant.stiffness=1.0e6", "plant.damping=4000.0"]),
    "wall-1e6-undamped": ("a465-testbed", ["plant.stiffness=1.0e6", "plant.damping=0.0"]),
    "reference-k_d-150": ("a465-paper", ["controller.k_d=150.0"]),
}

ROWS = [("rms_q_tilde", "RMS q~ [rad]"), ("rms_z", "RMS z [rad]"), ("rms_cartesian_error", "RMS |x-x_d| [m]"),
        ("rms_delta_lambda", "RMS dlambda [N]"), ("max_delta_lambda", "max |dlambda| [N]"),
        ("rms_velocity_error", "RMS qdot-qdot_o"), ("saturated_time", "saturated [s]")]


def _one(item: tuple[str, str, list[str], float | None]) -> tuple[str, dict[str, Any], float]:
    from forcectl.errors import DivergenceError
    from forcectl.sim.experiment import run
    from forcectl.scenario import load_scenario

    name, scenario, overrides, t_end = item
    ov = list(overrides) + ([f"timing.t_end={t_end}"] if t_end is not None else [])
    t0 = time.perf_counter()
    try:
        m = run(scenario=load_scenario(scenario, ov)).metrics
    except DivergenceError as exc:
        m = dict(exc.result.metrics) if exc.result is not None else {}
        m["status"] = f"diverged at {exc.time:.2f} s ({exc.quantity})"
    return name, m, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--t-end", type=float, default=None, help="shorter runs (default: the scenarios' 55 s)")
    ap.add_argument("--only", nargs="*", default=None, choices=list(VARIANTS))
    args = ap.parse_args(argv)
    names = args.only or list(VARIANTS)
    items = [(n, *VARIANTS[n], args.t_end) for n in names]
    results: dict[str, dict[str, Any]] = {}
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for name, m, wall in pool.map(_one, items):
            results[name] = m
            print(f"  {name}: {wall:.1f} s wall, {m.get('status', '?')}", file=sys.stderr)
    w = max(len(n) for n in names) + 2
    print("variant".ljust(w) + "".join(lbl.rjust(18) for _, lbl in ROWS))
    for n in names:
        m = results[n]
        cells = []
        for key, _ in ROWS:
            v = m.get(key)
            cells.append(("-" if v is None else f"{v:.3e}").rjust(18))
        print(n.ljust(w) + "".join(cells) + ("" if m.get("status") == "ok" else f"  [{m.get('status')}]"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
