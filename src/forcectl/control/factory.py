"""Build a baseline controller from its scenario spec (``controller.type`` ≠ ``hybrid_observer``).

:func:`forcectl.sim.experiment.make_controller` dispatches here; the paper's controller is built
there directly. Each spec is the pydantic model of :mod:`forcectl.scenario` with the same name.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from forcectl.errors import ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint
from forcectl.control.backward_difference import BackwardDifferenceController
from forcectl.control.dirty_derivative import DirtyDerivativeController
from forcectl.control.full_state import FullStateController
from forcectl.control.hybrid_law import ForceRef, HybridGains, JointRef
from forcectl.control.impedance import ImpedanceController
from forcectl.control.parallel import ParallelController

__all__ = ["BASELINES", "make_baseline", "hybrid_gains"]

#: baseline controller types and their classes
BASELINES: dict[str, type] = {
    "full_state": FullStateController,
    "backward_difference": BackwardDifferenceController,
    "dirty_derivative": DirtyDerivativeController,
    "impedance": ImpedanceController,
    "parallel": ParallelController,
}


def hybrid_gains(spec: Any) -> HybridGains:
    """Λ, K_R, k_f, ξ, β of a hybrid-law spec as :class:`HybridGains`."""
    return HybridGains(Lambda=np.asarray(spec.Lambda, float), K_R=np.asarray(spec.K_R, float), k_f=spec.k_f,
                       xi=np.asarray(spec.xi, float), beta=spec.beta)


def make_baseline(
    spec: Any,
    robot: RobotModel,
    constraint: Constraint | None,
    joint_reference: JointRef,
    force_reference: ForceRef | None,
    T: float,
    qdot0: np.ndarray,
    tachometer: Callable[[], np.ndarray] | None = None,
) -> Any:
    """The baseline named by ``spec.type`` on the controller's own model.

    Parameters
    ----------
    spec
        A baseline spec of :mod:`forcectl.scenario` (``FullStateSpec``, ``ImpedanceSpec``, ...).
    robot, constraint, joint_reference, force_reference, T
        As for every controller.
    qdot0
        Initial velocity estimate (the scenario's ``initial.velocity_estimate``).
    tachometer
        The velocity sensor of ``full_state`` (required for it, unused by the others).

    Raises
    ------
    ModelError
        For an unknown type, bad gains, or ``full_state`` without a tachometer.
    """
    kind = spec.type
    if kind == "full_state":
        if tachometer is None:
            raise ModelError("full_state needs a tachometer (in simulation: the plant's true velocity)")
        return FullStateController(robot, constraint, joint_reference, force_reference, hybrid_gains(spec), T,
                                   tachometer=tachometer)
    if kind == "backward_difference":
        return BackwardDifferenceController(robot, constraint, joint_reference, force_reference, hybrid_gains(spec),
                                            T, qdot0=qdot0)
    if kind == "dirty_derivative":
        return DirtyDerivativeController(robot, constraint, joint_reference, force_reference, hybrid_gains(spec), T,
                                         cutoff_hz=spec.cutoff_hz, qdot0=qdot0)
    if kind == "impedance":
        return ImpedanceController(robot, constraint, joint_reference, force_reference, T,
                                   stiffness=spec.stiffness, damping=spec.damping,
                                   stiffness_normal=spec.stiffness_normal, damping_normal=spec.damping_normal,
                                   cutoff_hz=spec.cutoff_hz, qdot0=qdot0)
    if kind == "parallel":
        return ParallelController(robot, constraint, joint_reference, force_reference, T,
                                  kp_position=spec.kp_position, kd_position=spec.kd_position,
                                  kp_force=spec.kp_force, ki_force=spec.ki_force, cutoff_hz=spec.cutoff_hz,
                                  qdot0=qdot0)
    raise ModelError(f"unknown baseline controller {kind!r}; known: {', '.join(BASELINES)}")
