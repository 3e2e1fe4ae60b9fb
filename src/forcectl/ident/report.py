"""The identification's outputs: the parameter table, the torque figure, the true model of a simulated run."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from forcectl.errors import IdentificationError
from forcectl.ident.fit import Identification, RunData, nominal, prediction
from forcectl.model.robot import RobotModel

__all__ = ["markdown_table", "torque_figure", "plant_parameters", "plant_contact_friction"]


def plant_contact_friction(folder: str | Path) -> float:
    """The simulated plant's contact-friction coefficient μ (``plant.friction`` of the run's ``scenario.yaml``).

    Raises
    ------
    IdentificationError
        When the scenario has none.
    """
    import yaml

    path = Path(folder) / "scenario.yaml"
    try:
        return float(yaml.safe_load(path.read_text())["plant"]["friction"])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise IdentificationError(f"{path}: no plant.friction ({type(exc).__name__}: {exc})") from None


def plant_parameters(folder: str | Path, robot: RobotModel) -> np.ndarray:
    """π of the *simulated plant* recorded in a run's ``metrics.json`` (``meta.plant_model``).

    Only a simulated run has a true model to compare with; for a run on a robot (``deploy``) the
    recorded plant is the scenario's simulation, not the robot.

    Raises
    ------
    IdentificationError
        No ``metrics.json``, no plant model in it, or one of other joints than ``robot``'s.
    """
    import json

    path = Path(folder) / "metrics.json"
    try:
        meta = json.loads(path.read_text())["meta"]
        pm = meta["plant_model"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise IdentificationError(f"{path}: no plant model recorded ({type(exc).__name__}: {exc})") from None
    links = pm.get("links", [])
    if [ln.get("joint") for ln in links] != list(robot.joint_names):
        raise IdentificationError(f"{path}: the recorded plant's joints {[ln.get('joint') for ln in links]} are not "
                                  f"{robot.joint_names}")
    inertial = [pin.Inertia(float(ln["mass"]), np.asarray(ln["com"], float), np.asarray(ln["inertia_com"], float))
                .toDynamicParameters() for ln in links]
    return np.concatenate([np.concatenate(inertial), np.asarray(pm["armature"], float), np.asarray(pm["damping"], float),
                           np.asarray(pm["coulomb_friction"], float)])


def markdown_table(ident: Identification) -> str:
    """The base parameters as a Markdown table (estimate, σ, WLS, prior and, when known, the true value)."""
    rows = ident.table()
    has_true = any("true" in r for r in rows)
    head = ["base parameter", "identified", "σ", "WLS", "nominal (prior)"] + (["true", "error / σ"] if has_true else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [f"`{r['parameter']}`", f"{r['estimate']:.5g}", f"{r['std']:.2g}", f"{r['wls']:.5g}", f"{r['prior']:.5g}"]
        if has_true:
            cells += [f"{r['true']:.5g}", f"{r['error_in_std']:+.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def torque_figure(robot: RobotModel, ident: Identification, data: RunData, title: str = ""):
    """Measured y = τ + J_φᵀλ_meas against the identified model's Yπ̂ and the nominal model's, per joint."""
    from forcectl.results import figures  # noqa: F401  (selects a non-interactive backend)
    from matplotlib.figure import Figure

    pred = prediction(robot, ident.pi, data, ident.coulomb_velocity)
    prior = prediction(robot, nominal(ident.prior), data, ident.coulomb_velocity)
    n = robot.n
    fig = Figure(figsize=(9, 1.9 * n + 0.8), layout="constrained")
    axes = fig.subplots(n, 1, squeeze=False, sharex=True)[:, 0]
    for j in range(n):
        ax = axes[j]
        ax.plot(data.t, data.y[:, j], "k-", lw=1.2, label="measured τ + J_φᵀλ (filtered)")
        ax.plot(data.t, pred[:, j], "C3--", lw=0.9, label="identified model")
        ax.plot(data.t, prior[:, j], "C0:", lw=0.9, label="nominal model")
        e = data.y[:, j] - pred[:, j]
        ax.set_ylabel(f"τ{j + 1} [N·m]")
        ax.set_title(f"joint {j + 1}: RMS residual over all samples {np.sqrt(np.mean(e ** 2)):.3g} N·m (nominal "
                     f"{np.sqrt(np.mean((data.y[:, j] - prior[:, j]) ** 2)):.3g})", fontsize=9, loc="left")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def summary(ident: Identification) -> dict[str, Any]:
    """A few headline numbers of the fit (for the command's closing lines)."""
    return {"base_parameters": ident.base.r, "condition": ident.condition,
            "residual_rms": ident.residual_rms.tolist(),
            "validation_rms": None if ident.validation is None else ident.validation["residual_rms"]}
