"""Tool-axis deviation and closure of q_d on a closed circle: before (minimum-norm position IK) vs after.

    python benchmarks/redundancy.py [--radius 0.1] [--duration 10] [--T 0.007]

For the built-in UR5 and Panda, a circle on a table z = const in front of the robot, sampled every T:

* before: the joint reference forcectl had for n > 3 (damped Gauss–Newton on the contact point
  only, warm-started from the previous sample, i.e. the minimum-norm IK);
* after: :class:`forcectl.task.redundancy.PoseReference` in each orientation mode.

Prints the largest tool-axis deviation from the start (deg), ‖q_d(end) − q_d(start)‖ (rad) and the
precompute time per sample (µs; the A465's square IK on the same number of samples for scale).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from forcectl.task.redundancy import tool_axis_deviation
from forcectl.task.reference import CirclePath, JointReference
from forcectl.model.robot import load_robot
from forcectl.task.surfaces import Plane

TABLES = {"ur5": (0.309, [0.40, 0.11]), "panda": (0.487, [0.40, 0.0])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=0.1)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--T", type=float, default=0.007)
    args = ap.parse_args()
    times = np.linspace(0.0, args.duration, int(round(args.duration / args.T)) + 1)  # both ends of the circle
    a465 = load_robot("a465_3dof")
    ref = JointReference(a465, CirclePath([0.626, 0, 0.535], 0.05, [0, 1, 0], [0, 0, 1], 0.0, args.duration))
    t0 = time.perf_counter()
    ref.precompute(times)
    t_a465 = (time.perf_counter() - t0) / len(times) * 1e6
    print(f"{len(times)} samples; A465 square IK {t_a465:.0f} us/sample")
    print(f"{'robot':6s} {'joint reference':24s} {'max tool-axis dev [deg]':>24s} {'|q_d(end)-q_d(0)| [rad]':>24s}"
          f" {'us/sample':>10s}")
    for name, (z, c) in TABLES.items():
        robot = load_robot(name)
        path = CirclePath([c[0], c[1], z], args.radius, [1, 0, 0], [0, 1, 0], 0.0, args.duration)
        t0 = time.perf_counter()
        qs, last = [], None
        for t in times:
            last = robot.inverse_kinematics(path.sample(float(t))[0], q_seed=last)
            qs.append(last)
        el = (time.perf_counter() - t0) / len(times) * 1e6
        qs = np.array(qs)
        print(f"{name:6s} {'before (min-norm IK)':24s} {np.degrees(tool_axis_deviation(robot, qs).max()):24.3e} "
              f"{np.linalg.norm(qs[-1] - qs[0]):24.3e} {el:10.0f}")
        for mode in ("constant", "normal", "none"):
            jr = JointReference(robot, path, orientation={"mode": mode}, surface=Plane([0, 0, 1], [0, 0, z]),
                                t_anchor=0.0)
            t0 = time.perf_counter()
            jr.precompute(times)
            el = (time.perf_counter() - t0) / len(times) * 1e6
            qs = np.array([jr(float(t))[0] for t in times])
            print(f"{name:6s} {'after, mode ' + mode:24s} {np.degrees(tool_axis_deviation(robot, qs).max()):24.3e} "
                  f"{np.linalg.norm(qs[-1] - qs[0]):24.3e} {el:10.0f}")


if __name__ == "__main__":
    main()
