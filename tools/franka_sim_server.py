"""franka-sim on a forcectl scene, publishing the contact wrench where the FR3 publishes its estimate.

    python tools/franka_sim_server.py --mjcf SCENE.xml [--host 127.0.0.1] [--port 1337] [--urdf ROBOT.urdf]

Runs with the Python of an environment that has ``franka-sim`` (it pins numpy 1.26 and MuJoCo 3.2, so
it lives in its own virtual environment: ``.ci/run`` makes ``.venv-franka-sim``); it does not import
forcectl. What it does:

1. points franka-sim at ``--mjcf`` (``$FR3_MJCF``; ``forcectl scene SCENARIO --mjcf FILE`` writes one:
   the robot model, its tool ball and the scenario's workpiece), so franka-sim needs no download;
2. fills the state fields ``O_F_ext_hat_K`` and ``K_F_ext_hat_K``, which franka-sim 1.1.7 leaves at
   zero, with the wrench the tool exerts on the workpiece (MuJoCo's contact forces on the geom
   ``tool_ball``, about the end-effector point; the sign convention of libfranka issue 26: the wrench
   the robot applies to its environment). A real FR3 *estimates* this wrench from its joint torque
   sensors and its model, with a bias of a few newtons (docs/franka.md); here it is the simulator's
   exact contact force, so a test against this server checks the path from the robot state to
   λ_meas, not the estimate's bias;
3. reports the base's acceleration ``O_ddP_O`` = (0, 0, −9.81) m/s², as an upright FR3 does (franka-sim
   leaves it at zero): libfranka's ``Model.gravity(state)`` takes the gravity vector from it, and the
   adapter sends τ − g(q) with that g;
4. steps the physics once per published state (:func:`_install_stepped`; ``--wall-clock``: franka-sim's
   own pacing), so that the simulated robot's clock stays exact on a loaded machine; with
   ``--lockstep SECONDS`` it also waits, in torque control, for the client's answer to each state
   (:func:`_install_lockstep`): a functional test of the client, not of its timing;
5. serves on ``--host`` (any loopback address, e.g. 127.0.0.7, so that several servers can run on
   one machine: libfranka always connects to port 1337) until SIGINT / SIGTERM.

Everything else is franka-sim as installed: its libfranka protocol, its 1 kHz MuJoCo loop paced to
wall-clock time, its gravity compensation (``gravcomp`` on every body: the client commands τ − g(q)),
its torque clamp to the FR3's limits.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading


def _install_wrench(mujoco, mfs) -> None:
    """Wrap MujocoFrankaSim._read_and_publish_state: add the contact wrench to every published snapshot."""
    import numpy as np

    original = mfs.MujocoFrankaSim._read_and_publish_state
    force6 = np.zeros(6)
    gravity = [0.0, 0.0, -9.81]

    def publish(self) -> None:
        original(self)
        model, data = self.model, self.data
        tip = getattr(self, "_forcectl_tip", None)
        if tip is None:
            tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "tool_ball")
            if tip < 0:
                raise RuntimeError("the MJCF has no geom 'tool_ball' (write it with forcectl scene --mjcf)")
            self._forcectl_tip = tip
        snap = dict(self._state_snapshot)
        pose = np.asarray(snap["O_T_EE"], dtype=float).reshape(4, 4).T  # column-major on the wire
        p_ee = pose[:3, 3]
        f_robot = np.zeros(3)  # force and moment the tool applies to the workpiece, world frame
        m_robot = np.zeros(3)
        for i in range(data.ncon):
            c = data.contact[i]
            if tip not in (c.geom1, c.geom2):
                continue
            mujoco.mj_contactForce(model, data, i, force6)
            frame = np.asarray(c.frame, dtype=float).reshape(3, 3)  # rows: normal, tangent 1, tangent 2
            f = frame.T @ force6[:3]  # the force geom1 applies to geom2, world frame
            if c.geom2 == tip:
                f = -f  # the tool is geom2: the tool applies -f to geom1
            f_robot += f
            m_robot += np.cross(np.asarray(c.pos, dtype=float) - p_ee, f)
        wrench_o = np.concatenate([f_robot, m_robot])
        R = pose[:3, :3]
        wrench_k = np.concatenate([R.T @ f_robot, R.T @ m_robot])
        snap["O_F_ext_hat_K"] = wrench_o
        snap["K_F_ext_hat_K"] = wrench_k
        snap["O_ddP_O"] = gravity  # what an upright FR3 reports; libfranka's Model.gravity(state) reads it
        self._state_snapshot = snap

    mfs.MujocoFrankaSim._read_and_publish_state = publish


def _install_lockstep(mfs, timeout: float) -> None:
    """In torque control, step the physics only once the client answered the last state (or after ``timeout``).

    A test on a loaded machine otherwise measures the machine: a client stalled for 40 ms loses 40
    states, as it would on the real robot (whose own limit is 20). With this, each state is answered
    before the physics moves on; a command that does not come within ``timeout`` seconds is held for
    one step (and libfranka reports the lost cycle), so a dead client still cannot stop the clock.
    """
    import threading

    from franka_sim.control_modes import ControlMode

    original = mfs.MujocoFrankaSim.update_torques

    def update_torques(self, torques) -> None:
        original(self, torques)
        self.__dict__.setdefault("_forcectl_answer", threading.Event()).set()

    def wait_for_answer(self) -> None:
        answer = self.__dict__.setdefault("_forcectl_answer", threading.Event())
        in_torque = self.control_mode == ControlMode.TORQUE
        if in_torque and self.__dict__.get("_forcectl_sent_in_torque", False):
            answer.wait(timeout)
        answer.clear()
        self._forcectl_sent_in_torque = in_torque

    mfs.MujocoFrankaSim.update_torques = update_torques
    mfs.MujocoFrankaSim._forcectl_wait = wait_for_answer


def _install_stepped(mfs) -> None:
    """One physics step per published state: the robot's clock is the state count, whatever the load.

    franka-sim paces its physics loop to wall-clock time and publishes states from another thread at
    ~1 kHz; on a loaded machine the two drift apart (several physics steps between two states, or a
    state repeated), and a controller whose sample time is T = 1 ms then integrates the wrong time.
    Here the physics loop idles and the state broadcast advances the physics by one step (1 ms)
    before each state it sends, so that every state is 1 ms of simulated time after the one before,
    as on the real robot; a client that misses a state sees libfranka's duration jump, as on the real
    robot. Wall-clock time only sets how fast the simulated time passes.
    """
    import time

    def get_robot_state(self):
        if sys._getframe(1).f_code.co_name == "start_robot_state_transmission":
            wait = getattr(self, "_forcectl_wait", None)
            if wait is not None:
                wait()
            self.step(1)
        return self._state_snapshot

    def run_simulation(self) -> None:
        while self.running:
            time.sleep(0.05)

    mfs.MujocoFrankaSim.get_robot_state = get_robot_state
    mfs.MujocoFrankaSim.run_simulation = run_simulation


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mjcf", required=True, help="the robot + workpiece model (forcectl scene --mjcf)")
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    ap.add_argument("--port", type=int, default=1337, help="TCP command port (libfranka uses 1337)")
    ap.add_argument("--urdf", default=None, help="URDF served to libfranka's model (default franka-sim's FR3)")
    ap.add_argument("--lockstep", type=float, default=None, metavar="SECONDS",
                    help="in torque control, wait up to SECONDS for the client's command before each physics step")
    ap.add_argument("--wall-clock", action="store_true",
                    help="franka-sim's own pacing (physics at wall-clock time) instead of one step per state")
    args = ap.parse_args(argv)
    if not os.path.isfile(args.mjcf):
        print(f"error: no MJCF file {args.mjcf}", file=sys.stderr)
        return 2
    os.environ["FR3_MJCF"] = os.path.abspath(args.mjcf)

    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import mujoco
    from franka_sim import mujoco_franka_sim as mfs
    from franka_sim import FrankaSimServer

    _install_wrench(mujoco, mfs)
    if not args.wall_clock:
        _install_stepped(mfs)
        if args.lockstep is not None:
            _install_lockstep(mfs, args.lockstep)
    server = FrankaSimServer(host=args.host, port=args.port, enable_gripper=False, urdf_path=args.urdf,
                             physics="mujoco")
    stopping = threading.Event()

    def stop(signum, frame):
        stopping.set()
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    print(f"franka-sim serving {args.mjcf} on {args.host}:{args.port}", flush=True)
    try:
        server.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
