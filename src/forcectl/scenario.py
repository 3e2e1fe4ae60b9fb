"""Typed scenarios: YAML in and out, validation with key paths, and ``run(*, scenario)``.

A scenario fixes everything about one experiment: robot, surface, reference, controller gains,
plant, timing, initial conditions, metrics window and divergence limits. Unknown keys and bad
values are rejected, naming the key path (``controller.K_R: must be > 0``).
"""
from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
import yaml
from pydantic import (BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError, field_validator,
                      model_validator)

from forcectl.errors import ScenarioError

__all__ = [
    "Scenario",
    "load_scenario",
    "builtin_scenarios",
    "builtin_scenario_text",
    "apply_overrides",
    "scenario_to_yaml",
    "replace_plant",
    "resolve_relative_paths",
    "set_key",
]

Vec = Union[float, list[float]]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class FieldProblem(ValueError):
    """Raised by cross-field validators: ``key`` is the offending key relative to the model."""

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        super().__init__(message)


class _Strict(BaseModel):
    # strict: nothing is coerced (``k_d: true`` is not 1.0, ``"5"`` is not 5); every float finite
    model_config = ConfigDict(extra="forbid", validate_assignment=True, strict=True, allow_inf_nan=False)


def _positive(v: Vec, what: str = "value") -> Vec:
    vals = v if isinstance(v, list) else [v]
    if not vals:
        raise ValueError("must not be empty")
    for x in vals:
        if not np.isfinite(x) or x <= 0:
            raise ValueError(f"must be > 0 (got {x})")
    return v


class ToolSpec(_Strict):
    """A tool on the robot: an operational frame at an offset from ``robot.contact_frame`` (model/robot.py)."""

    translation: Vec3 = Field(description="offset of the tool's contact point from the contact frame's origin, in "
                                          "the contact frame's axes (m)")
    rpy: Vec3 = Field([0.0, 0.0, 0.0], description="rotation of the tool frame relative to the contact frame, "
                                                   "roll-pitch-yaw (rad); the tool axis is the tool frame's z")
    name: str = Field("tool", description="name of the added frame (must not exist in the URDF)")


class RobotSpec(_Strict):
    """The robot: a built-in or a robot parameter file (``load_robot`` in model/robot.py documents the file).

    A relative ``model`` path is resolved against the folder of the scenario file that names it (or
    the working directory for ``--set`` and in-memory scenarios) and stored absolute, so a saved
    ``scenario.yaml`` runs from anywhere.
    """

    model: str = Field("a465_3dof", description="built-in robot (a465_3dof, ur5, panda; ur5 and panda need the "
                                                "robots extra), or the path of a robot parameter YAML or of a "
                                                "URDF (relative to the scenario file)")
    contact_frame: str | None = Field(None, description="frame whose origin is the contact point (with tool: the "
                                                        "frame the tool is on); default: the parameter file's")
    tool: ToolSpec | None = Field(None, description="tool offset from contact_frame; default: the parameter "
                                                    "file's tool (null there: none)")
    branch: str | None = Field(None, description="IK branch (e.g. elbow_up); default of the robot if omitted")
    seed: list[float] | None = Field(None, description="joint configuration (rad) where the IK of the start pose "
                                                       "begins; default: the branch's seed")
    posture: list[float] | None = Field(None, description="n > 3: reference posture (rad) held in the null space "
                                                          "of the tool task; default: the parameter file's posture, "
                                                          "else the branch seed")

    controller_model: str | None = Field(
        None, description="the controller's own robot model when it is not `model`: a robot parameter file (e.g. "
                          "written by forcectl identify) or a built-in name; the plant keeps `model` (and "
                          "model_error.plant), the controller uses this file (and model_error.controller). "
                          "null: the controller's model is `model`")

    @field_validator("model")
    @classmethod
    def _resolve_model(cls, v: str) -> str:
        return _resolve_robot_path(v, Path.cwd())

    @field_validator("controller_model")
    @classmethod
    def _resolve_controller_model(cls, v: str | None) -> str | None:
        return None if v is None else _resolve_robot_path(v, Path.cwd())


def _builtin_robot_names() -> list[str]:
    root = resources.files("forcectl") / "robots"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def _resolve_robot_path(value: str, base: Path) -> str:
    """A built-in robot name as it is; a path made absolute against ``base`` (the scenario's folder)."""
    if not value or value in _builtin_robot_names():
        return value
    p = Path(value).expanduser()
    return str(p if p.is_absolute() else (base / p).resolve())


def _nonzero_vector(v: list[float] | None, message: str) -> list[float] | None:
    """``v`` unchanged when it is None or has a norm of at least 1e-12; else ``ValueError(message)``."""
    if v is not None and float(np.linalg.norm(v)) < 1e-12:
        raise ValueError(message)
    return v


class OrientationSpec(_Strict):
    """What the joint reference of an arm with n > 3 joints holds besides the contact point
    (task/redundancy.py): the tool orientation, and a posture in the null space (robot.posture)."""

    mode: Literal["auto", "constant", "normal", "none"] = Field(
        "auto", description="constant: the tool orientation of the start pose held; normal: the tool axis held along "
                            "the surface normal, into the surface (no spin about it); none: contact point and posture "
                            "only; auto: constant for n >= 6, none for n < 6. n = 3 (the A465): the contact point only")
    axis: Vec3 = Field([0.0, 0.0, 1.0], description="the tool axis in the contact frame's axes")
    direction: Vec3 | None = Field(None, description="mode constant: world direction of the tool axis at the start "
                                                     "pose (e.g. [0, 0, -1]: pointing down); default as the posture "
                                                     "puts it")

    @field_validator("axis", "direction")
    @classmethod
    def _nonzero(cls, v: list[float] | None) -> list[float] | None:
        return _nonzero_vector(v, "must be a non-zero vector")


class PlaneSpec(_Strict):
    """The plane nᵀ(x − p) = 0 (ψ = nᵀ(x − p), n normalised)."""

    type: Literal["plane"] = "plane"
    normal: Vec3 = Field(description="unit normal pointing to the free side (toward the robot)")
    point: Vec3 = Field(description="any point of the plane (m)")

    @field_validator("normal")
    @classmethod
    def _nonzero(cls, v: list[float]) -> list[float]:
        return _nonzero_vector(v, "normal must be non-zero")


class SphereSpec(_Strict):
    """A sphere: ``outside: true`` a ball (the robot outside), ``outside: false`` a bowl (inside)."""

    type: Literal["sphere"]
    center: Vec3 = Field(description="centre c (m)")
    radius: float = Field(gt=0, description="radius ρ (m)")
    outside: bool = Field(True, description="true: the robot is outside, ψ = ‖x − c‖ − ρ (a ball); false: "
                                            "inside, ψ = ρ − ‖x − c‖ (a bowl)")


class CylinderSpec(_Strict):
    """An infinite circular cylinder about an axis (a post or pipe outside, a bore inside)."""

    type: Literal["cylinder"]
    point: Vec3 = Field(description="any point of the axis (m)")
    axis: Vec3 = Field(description="direction of the axis (normalised; sign irrelevant)")
    radius: float = Field(gt=0, description="radius ρ (m)")
    outside: bool = Field(True, description="true: the robot is outside, ψ = ‖P(x − c)‖ − ρ; false: inside "
                                            "(a bore), ψ = ρ − ‖P(x − c)‖ (P = I − aaᵀ)")

    @field_validator("axis")
    @classmethod
    def _nonzero(cls, v: list[float]) -> list[float]:
        return _nonzero_vector(v, "axis must be non-zero")


class PlanesSpec(_Strict):
    """m planes at once, each a constraint row (m = 2: a groove or an edge; m = 3: a corner)."""

    type: Literal["planes"]
    normals: list[Vec3] = Field(min_length=1, description="one normal per constraint, pointing to the free side "
                                                          "(m = number of normals)")
    points: list[Vec3] = Field(min_length=1, description="one point of each plane (m)")

    @model_validator(mode="after")
    def _same_length(self) -> "PlanesSpec":
        if len(self.normals) != len(self.points):
            raise FieldProblem("points", f"{len(self.points)} points for {len(self.normals)} normals")
        for i, n in enumerate(self.normals):
            if float(np.linalg.norm(n)) < 1e-12:
                raise FieldProblem(f"normals.{i}", "normal must be non-zero")
        return self


class CustomSurfaceSpec(_Strict):
    """A user's surface class (plug-in): ``class: "module:Class"`` built as ``Class(**params)``.

    The class provides ``value(x)`` → ψ (m values), ``gradient(x)`` → ∇ψᵀ (m×3) and ``hessian(x)``
    (m×3×3) or ``hessian_vector(x, v)`` (m×3, ∇²ψ·v), optionally ``m`` (default 1) and ``flat``
    (see forcectl.task.surfaces.CustomSurface). Its derivatives are checked against finite differences
    at the start of the path. The rigid and compliant plants accept it; MuJoCo does not.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True, serialize_by_alias=True,
                              validate_by_name=True, validate_by_alias=True)

    type: Literal["custom"]
    class_: str = Field(alias="class", description="'package.module:Class' (importable) or 'file.py:Class' "
                                                   "(relative to the scenario file's folder)")
    params: dict[str, Any] = Field(default_factory=dict, description="keyword arguments of the class")

    @field_validator("class_")
    @classmethod
    def _resolve_class_file(cls, v: str) -> str:
        return _resolve_plugin_path(v, Path.cwd())  # a scenario file's own folder was applied on loading


SurfaceSpec = Annotated[Union[PlaneSpec, SphereSpec, CylinderSpec, PlanesSpec, CustomSurfaceSpec],
                        Field(discriminator="type")]


class CircleSpec(_Strict):
    """A circle x = c + r(sin θ u + cos θ v), θ = 2π·turns·s(t) with a quintic s on [t_i, t_f] (eq. 54)."""

    type: Literal["circle"] = "circle"
    center: Vec3 = Field(description="centre c (m)")
    radius: float = Field(gt=0, description="radius r (m)")
    u: Vec3 = Field(description="in-plane unit vector: x = c + r(sin θ u + cos θ v)")
    v: Vec3 = Field(description="in-plane unit vector; the path starts at c + r v")
    turns: float = Field(1.0, gt=0, description="number of turns")

    @model_validator(mode="after")
    def _spans_a_plane(self) -> "CircleSpec":
        u, v = np.asarray(self.u, dtype=float), np.asarray(self.v, dtype=float)
        for key, w in (("u", u), ("v", v)):
            if not float(np.linalg.norm(w)) > 1e-12:
                raise FieldProblem(key, f"must be a non-zero vector (got {w.tolist()})")
        sin_angle = float(np.linalg.norm(np.cross(u, v))) / (float(np.linalg.norm(u)) * float(np.linalg.norm(v)))
        if sin_angle < 1e-6:
            raise FieldProblem("v", f"u {u.tolist()} and v {v.tolist()} are parallel: the circle would be a line "
                                    f"(they must span the circle's plane)")
        return self


class PointSpec(_Strict):
    """A fixed point (static pushing)."""

    type: Literal["point"]
    point: Vec3 = Field(description="the contact point (m), on the surface")


class SegmentSpec(_Strict):
    """A straight segment start → end with a quintic time scaling on [t_i, t_f]."""

    type: Literal["segment"]
    start: Vec3 = Field(description="first point (m), on the surface")
    end: Vec3 = Field(description="last point (m), on the surface")
    back: bool = Field(False, description="return to start (there in the first half, back in the second)")


class PolylineSpec(_Strict):
    """Straight segments through waypoints, stopping at each (a quintic per segment, time by length)."""

    type: Literal["polyline"]
    waypoints: list[Vec3] = Field(min_length=2, description="the points visited in order (m), on the surface")
    closed: bool = Field(False, description="return to the first waypoint at the end")


class RasterSpec(_Strict):
    """The back-and-forth pattern of polishing and grinding on a plane (a polyline, stopping at corners)."""

    type: Literal["raster"]
    start: Vec3 = Field(description="first corner (m), on the surface")
    direction: Vec3 = Field(description="direction of the strokes (normalised), in the plane")
    across: Vec3 = Field(description="direction from one stroke to the next (normalised), in the plane, "
                                     "perpendicular to direction")
    length: float = Field(gt=0, description="length of a stroke (m)")
    spacing: float = Field(gt=0, description="distance between strokes (m)")
    passes: int = Field(ge=1, description="number of strokes")


class EdgeSpec(_Strict):
    """Motion along the intersection line of two planes (surface type planes, m = 2): a groove or an edge."""

    type: Literal["edge"]
    start: Vec3 = Field(description="start (m); the closest point of the intersection line is used")
    length: float = Field(description="distance travelled along n₁ × n₂ (m; negative: the other way)")
    back: bool = Field(False, description="return to the start")

    @field_validator("length")
    @classmethod
    def _nonzero(cls, v: float) -> float:
        if not np.isfinite(v) or v == 0:
            raise ValueError(f"must be finite and non-zero (got {v})")
        return v


PathSpec = Annotated[Union[CircleSpec, PointSpec, SegmentSpec, PolylineSpec, RasterSpec, EdgeSpec],
                     Field(discriminator="type")]


class SineForceSpec(_Strict):
    """λ_d = mean + amplitude·sin(2π(t − t_i)/period) (eq. 55); each a number or one per constraint."""

    type: Literal["sine"] = "sine"
    mean: Vec = Field(description="mean normal force (N): a number (every constraint) or one per constraint")
    amplitude: Vec = Field(description="amplitude (N): a number or one per constraint")
    period: Vec = Field(description="period (s): a number or one per constraint")

    _pos = field_validator("period")(classmethod(lambda cls, v: _positive(v)))


class ConstantForceSpec(_Strict):
    """λ_d constant."""

    type: Literal["constant"]
    value: Vec = Field(description="λ_d (N): a number (every constraint) or one per constraint")


ForceSpec = Annotated[Union[SineForceSpec, ConstantForceSpec], Field(discriminator="type")]


class ReferenceSpec(_Strict):
    t_i: float = Field(description="start of the path and of force control (s)")
    t_f: float = Field(description="end of the path (s)")
    path: PathSpec = Field(description="the desired contact-point path x_d(t) on the surface")
    force: ForceSpec = Field(description="the desired normal force λ_d(t) (N)")
    path_tolerance: float = Field(1e-6, gt=0, description="largest |φ(x_d(t))| accepted over the whole reference, "
                                                          "checked at every control sample (m)")
    orientation: OrientationSpec = Field(default_factory=OrientationSpec,
                                         description="tool orientation and posture of an arm with n > 3 joints")

    @model_validator(mode="after")
    def _order(self) -> "ReferenceSpec":
        if self.t_f <= self.t_i:
            raise FieldProblem("t_f", f"t_f ({self.t_f}) must be after t_i ({self.t_i})")
        return self


class _HybridLawSpec(_Strict):
    """Gains of the hybrid law (9), (19), (22), shared by the paper's controller and the
    given-velocity baselines (each subclass fixes ``type``)."""

    type: str
    Lambda: Vec = Field(20.0, description="Λ: gain of the sliding surface (9) and of the observer (25) (1/s); a number "
                                          "or one per joint")
    K_R: Vec = Field(20.0, description="K_R: velocity-error feedback of (22) (N·m·s/rad); a number or one per joint")
    k_f: float = Field(10.0, description="k_f: force-error integral feedback of (22) and (26)")
    xi: Vec = Field(0.001, description="ξ: weight of ΔF in the reference velocity (9); a number or one per constraint")
    beta: float = Field(10.0, description="β: constrained-position error gain of (9) (1/s); not given in the paper")

    _pos = field_validator("Lambda", "K_R", "xi", "k_f", "beta")(classmethod(lambda cls, v: _positive(v)))


class HybridObserverSpec(_HybridLawSpec):
    """The paper's controller (control/hybrid_observer.py): gains of (9), (22), (25)–(26)."""

    type: Literal["hybrid_observer"] = "hybrid_observer"
    k_d: float = Field(60.0, description="k_d: observer gain of (25)–(26) (1/s); needs k_d·λ_min(H) > λ_max(K_R)")

    _pos_kd = field_validator("k_d")(classmethod(lambda cls, v: _positive(v)))


    coulomb_compensation: bool = Field(
        False, description="an extension beyond the paper: add the controller model's Coulomb friction "
                           "F_c tanh(q̇_r / coulomb_velocity) to the torque (22) and to the force estimator's model "
                           "(for an identified model, forcectl identify); false: the paper's law, which has no "
                           "Coulomb term. The adaptive variant starts its Coulomb estimate from F_c instead of 0 "
                           "and uses adaptation.coulomb_velocity")
    coulomb_velocity: float = Field(0.005, gt=0, allow_inf_nan=False,
                                    description="v_c (rad/s) of the compensation's tanh(q̇_r / v_c); measured on the "
                                                "A465 test bed, 0.005 tracks 4× better than 0.05 (docs/identify.md)")
    contact_friction: float = Field(
        0.0, ge=0, allow_inf_nan=False,
        description="an extension beyond the paper: μ̂ of the surface's Coulomb friction, fed forward in contact as "
                    "μ̂ λ_d J_xᵀ t̂ (t̂ the unit sliding direction of J_x q̇_r, regularised at 1 mm/s); e.g. the "
                    "contact_friction forcectl identify reports from a run in contact. The adaptive variant starts "
                    "its μ̂ there. 0: none (the paper)")
    force_source: Literal["sensor", "estimated"] = Field(
        "sensor", description="where λ comes from: the force sensor (the paper), or `estimated` — an extension "
                              "beyond the paper: a generalised-momentum observer on joint torques and encoders "
                              "(control/force_estimation.py); the sensor is then ignored")
    force_estimator: "ForceEstimatorSpec" = Field(
        default_factory=lambda: ForceEstimatorSpec(), description="the estimator used when force_source is estimated")


class ForceEstimatorSpec(_Strict):
    """The generalised-momentum force observer (extension beyond the paper; control/force_estimation.py)."""

    bandwidth: float = Field(50.0, gt=0, allow_inf_nan=False,
                             description="K_O (rad/s): first-order bandwidth of the momentum residual; T*K_O must "
                                         "be < 2")


class AdaptationSpec(_Strict):
    """Online estimation of the model terms (extension beyond the paper; control/adaptive.py).

    θ̂ ← Π(θ̂ − T Γ Yᵀ Q(q̇_o − q̇_r)): each γ is a gain of Γ; 0 freezes that group.
    """

    gamma_inertial: float = Field(4.0, ge=0, allow_inf_nan=False,
                                  description="γ of each body's ten inertial parameters (Γ_i = γ s_i (PᵀP)⁻¹)")
    gamma_armature: float = Field(0.5, ge=0, allow_inf_nan=False, description="Γ of the armature (kg·m²)")
    gamma_viscous: float = Field(20.0, ge=0, allow_inf_nan=False, description="Γ of viscous friction (N·m·s/rad)")
    gamma_coulomb: float = Field(100.0, ge=0, allow_inf_nan=False, description="Γ of Coulomb friction (N·m)")
    coulomb_velocity: float = Field(0.05, gt=0, allow_inf_nan=False,
                                    description="v_c (rad/s) of the Coulomb column tanh(q̇_r / v_c)")
    inertial_bounds: Annotated[list[float], Field(min_length=2, max_length=2)] = Field(
        default_factory=lambda: [0.5, 2.0],
        description="[r_lo, r_hi]: pseudo-inertia eigenvalues kept in [r_lo λ_min(J₀), r_hi λ_max(J₀)] (0<r_lo<1<r_hi)")
    armature_max: float = Field(5.0, ge=0, allow_inf_nan=False, description="upper bound of the armature (kg·m²)")
    viscous_max: float = Field(50.0, ge=0, allow_inf_nan=False, description="upper bound of viscous friction")
    coulomb_max: float = Field(20.0, ge=0, allow_inf_nan=False, description="upper bound of Coulomb friction (N·m)")
    subspace: Literal["tangential", "full"] = Field(
        "tangential", description="adapt on Qŝ (directions along the surface) or on ŝ = q̇_o − q̇_r itself")
    in_free_motion: bool = Field(False, description="adapt also in free motion (m = 0), e.g. during the approach")
    coulomb_on: Literal["reference", "desired"] = Field(
        "reference", description="velocity of the Coulomb column tanh(·/v_c): q̇_r (default) or q̇_d (feed-forward)")
    force_component: Literal["removed", "friction_removed", "inertial_removed", "kept"] = Field(
        "inertial_removed", description="in contact, the part of the learnt correction Y(θ̂ − θ₀) that would change "
                                        "λ: removed, removed from its friction part only, removed from its rigid-body "
                                        "part only (the default: the friction applied in full), or kept")
    dead_zone: float | None = Field(
        None, ge=0, allow_inf_nan=False,
        description="δ (rad/s): no adaptation while ‖Q(q̇_o − q̇_r)‖ ≤ δ; null = k_d‖ρ/2‖ of the encoder steps ρ "
                    "(sensors.encoder.resolution; 0 with ideal encoders); 0 = none")
    inertial_gain: Literal["relative", "uniform"] = Field(
        "relative", description="s_i of Γ_i: relative = λ_max(J₀,i)/max_j λ_max(J₀,j) (each body's gain in proportion "
                                "to its nominal size), uniform = 1")
    gamma_contact: float = Field(0.2, ge=0, allow_inf_nan=False,
                                 description="Γ of the contact-friction coefficient μ̂ (column λ_d J_xᵀ t̂; 0 = no "
                                             "contact-friction term)")
    contact_velocity: float = Field(1e-3, gt=0, allow_inf_nan=False,
                                    description="v_ε (m/s) of t̂ = v_t / sqrt(|v_t|² + v_ε²)")
    contact_max: float = Field(1.0, ge=0, allow_inf_nan=False, description="upper bound of μ̂")

    @field_validator("inertial_bounds")
    @classmethod
    def _bounds(cls, v: list[float]) -> list[float]:
        if not (np.all(np.isfinite(v)) and 0 < v[0] < 1 < v[1]):
            raise ValueError(f"must satisfy 0 < r_lo < 1 < r_hi (got {v})")
        return v


class HybridObserverAdaptiveSpec(HybridObserverSpec):
    """Extension beyond the paper: the paper's controller with its model learnt online (control/adaptive.py)."""

    type: Literal["hybrid_observer_adaptive"]
    adaptation: AdaptationSpec = Field(default_factory=AdaptationSpec,
                                       description="gains and bounds of the online parameter estimate")


HybridObserverSpec.model_rebuild()
HybridObserverAdaptiveSpec.model_rebuild()

#: the name this spec had before ``controller`` became a union (kept for existing imports)
ControllerSpec = HybridObserverSpec


class FullStateSpec(_HybridLawSpec):
    """The law (22) with q̂ = q and the plant's true q̇ from a tachometer (control/full_state.py): the ideal."""

    type: Literal["full_state"]


class BackwardDifferenceSpec(_HybridLawSpec):
    """The law (22) with q̂ = q, q̇ ≈ (q_k − q_{k−1})/T (control/backward_difference.py)."""

    type: Literal["backward_difference"]


class DirtyDerivativeSpec(_HybridLawSpec):
    """The law (22) with q̂ = q and a first-order filtered derivative (control/dirty_derivative.py)."""

    type: Literal["dirty_derivative"]
    cutoff_hz: float = Field(10.0, gt=0, description="cut-off f_c of the filtered derivative (Hz)")


class ImpedanceSpec(_Strict):
    """Cartesian impedance, the force from a rest point λ_d/K_n inside the surface (control/impedance.py)."""

    type: Literal["impedance"]
    stiffness: float = Field(1000.0, gt=0, description="tangential stiffness K_t (N/m)")
    damping: float = Field(100.0, gt=0, description="tangential damping B_t (N·s/m)")
    stiffness_normal: float = Field(1000.0, gt=0, description="normal stiffness K_n (N/m)")
    damping_normal: float = Field(100.0, gt=0, description="normal damping B_n (N·s/m)")
    cutoff_hz: float = Field(10.0, gt=0, description="cut-off of the dirty derivative (Hz)")


class ParallelSpec(_Strict):
    """Parallel force/position control: PD on x plus PI on λ (control/parallel.py)."""

    type: Literal["parallel"]
    kp_position: float = Field(1000.0, gt=0, description="position stiffness K_P (N/m)")
    kd_position: float = Field(100.0, gt=0, description="position damping K_D (N·s/m)")
    kp_force: float = Field(0.2, ge=0, description="proportional force gain k_P (must be < 1 on a rigid wall)")
    ki_force: float = Field(10.0, gt=0, description="integral force gain k_I (1/s)")
    cutoff_hz: float = Field(10.0, gt=0, description="cut-off of the dirty derivative (Hz)")


#: every controller type, the paper's first
CONTROLLER_TYPES: tuple[str, ...] = ("hybrid_observer", "full_state", "backward_difference", "dirty_derivative",
                                     "impedance", "parallel", "hybrid_observer_adaptive")
CONTROLLER_SPECS: dict[str, type[_Strict]] = {
    "hybrid_observer": HybridObserverSpec, "full_state": FullStateSpec,
    "backward_difference": BackwardDifferenceSpec, "dirty_derivative": DirtyDerivativeSpec,
    "impedance": ImpedanceSpec, "parallel": ParallelSpec, "hybrid_observer_adaptive": HybridObserverAdaptiveSpec,
}
ControllerType = Literal["hybrid_observer", "full_state", "backward_difference", "dirty_derivative", "impedance",
                         "parallel", "hybrid_observer_adaptive"]


#: controller variants ``compare`` also runs: ``TYPE+estimated_force`` is TYPE with ``force_source: estimated``
ESTIMATED_FORCE = "+estimated_force"
COMPARE_ENTRIES: tuple[str, ...] = CONTROLLER_TYPES + ("hybrid_observer" + ESTIMATED_FORCE,
                                                       "hybrid_observer_adaptive" + ESTIMATED_FORCE)
#: ``ENTRY+nominal_model`` is ENTRY with the controller on robot.model instead of robot.controller_model (and no
#: coulomb_compensation): the same controller before identification (not in the default list)
NOMINAL_MODEL = "+nominal_model"
ALL_COMPARE_ENTRIES: tuple[str, ...] = COMPARE_ENTRIES + tuple(e + NOMINAL_MODEL for e in COMPARE_ENTRIES)
CompareEntry = Literal[ALL_COMPARE_ENTRIES]  # type: ignore[valid-type]


def _controller_tag(v: Any) -> str:
    """The controller type of a mapping or spec; ``hybrid_observer`` when omitted."""
    if isinstance(v, dict):
        return str(v.get("type", "hybrid_observer"))
    return str(getattr(v, "type", "hybrid_observer"))


AnyControllerSpec = Annotated[
    Union[
        Annotated[HybridObserverSpec, Tag("hybrid_observer")],
        Annotated[FullStateSpec, Tag("full_state")],
        Annotated[BackwardDifferenceSpec, Tag("backward_difference")],
        Annotated[DirtyDerivativeSpec, Tag("dirty_derivative")],
        Annotated[ImpedanceSpec, Tag("impedance")],
        Annotated[ParallelSpec, Tag("parallel")],
        Annotated[HybridObserverAdaptiveSpec, Tag("hybrid_observer_adaptive")],
    ],
    Discriminator(_controller_tag, custom_error_type="controller_type",
                  custom_error_message="unknown controller type; known: " + ", ".join(CONTROLLER_TYPES)),
]


class CompareSpec(_Strict):
    """What ``forcectl compare`` runs (see :mod:`forcectl.studies.compare` for how each spec is derived).

    ``controllers`` lists the controller types to run (default: all, the paper's first);
    ``overrides`` maps a controller type to the parameters to use for it instead of the derived ones,
    e.g. ``{dirty_derivative: {cutoff_hz: 30}}``.
    """

    controllers: list[CompareEntry] = Field(default_factory=lambda: list(COMPARE_ENTRIES), min_length=1,
                                            description="controller types (or TYPE+estimated_force) to run, in order")
    overrides: dict[ControllerType, dict[str, Any]] = Field(default_factory=dict, description="controller type → "
                                                            "parameters to use for it instead of the derived ones")

    @model_validator(mode="after")
    def _valid_overrides(self) -> "CompareSpec":
        for name, params in self.overrides.items():
            if "type" in params and params["type"] != name:
                raise FieldProblem(f"overrides.{name}.type", f"must be {name!r} (or omitted)")
            try:
                CONTROLLER_SPECS[name].model_validate({**params, "type": name})
            except ValidationError as exc:
                err = exc.errors()[0]
                key = ".".join(str(p) for p in err["loc"])
                msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"].removeprefix("Value error, ")
                raise FieldProblem(f"overrides.{name}.{key}", msg) from None
        return self


class RigidPlantSpec(_Strict):
    type: Literal["rigid"] = "rigid"
    h: float = Field(1e-3, gt=0, description="integration step (s); must divide T")
    baumgarte: float = Field(50.0, gt=0, description="Baumgarte α (1/s)")
    coulomb: bool = Field(False, description="apply the robot's Coulomb friction (unmodelled)")
    coulomb_velocity: float = Field(1e-3, gt=0, description="regularisation speed v_ε of the joint Coulomb "
                                                           "friction −F_c tanh(q̇/v_ε) (rad/s)")


class CompliantPlantSpec(_Strict):
    """Unilateral spring–damper contact with regularised Coulomb friction (plants/compliant.py)."""

    type: Literal["compliant"]
    h: float = Field(5e-4, gt=0, description="integration step (s); must divide T")
    stiffness: float = Field(1e7, gt=0, description="normal contact stiffness k (N/m); default a stiff wall "
                                                     "(7.5 µm at 75 N)")
    damping: float = Field(5e3, ge=0, description="normal contact damping c (N·s/m); default ≈ 0.2 of critical for "
                                                  "the A465 at the circle's start (m_n ≈ 16 kg)")
    friction: float = Field(0.1, ge=0, description="tangential Coulomb friction coefficient μ")
    friction_velocity: float = Field(1e-3, gt=0, description="regularisation speed v_ε of μλ·v/√(v²+v_ε²) (m/s)")
    coulomb: bool = Field(False, description="apply the robot's Coulomb friction in the joints (unmodelled)")
    coulomb_velocity: float = Field(1e-3, gt=0, description="regularisation speed v_ε of the joint Coulomb "
                                                           "friction −F_c tanh(q̇/v_ε) (rad/s)")


class MujocoPlantSpec(_Strict):
    """The same URDF simulated by MuJoCo against a wall geom (plants/mujoco.py, extra ``forcectl[mujoco]``)."""

    type: Literal["mujoco"]
    h: float = Field(1e-3, gt=0, description="MuJoCo timestep (s); must divide T")
    coulomb: bool = Field(False, description="apply the robot's Coulomb friction in the joints (unmodelled)")
    coulomb_model: Literal["tanh", "frictionloss"] = Field(
        "tanh", description="tanh: -F_c tanh(qdot/v_eps) as the other plants; frictionloss: MuJoCo's dry friction")
    coulomb_velocity: float = Field(1e-3, gt=0, description="v_eps of the tanh law (rad/s)")
    friction: float = Field(0.0, ge=0, description="contact Coulomb coefficient μ (0: frictionless, condim 1)")
    tip_radius: float = Field(0.005, gt=0, description="radius of the rounded tool tip, centred on the contact frame (m)")
    timeconst: float | None = Field(None, gt=0, description="contact solref time constant (s); default 2h, the stiffest "
                                                            "MuJoCo allows")
    dampratio: float = Field(1.0, gt=0, description="contact solref damping ratio (1: critical; stiff wall only)")
    solimp: Annotated[list[float], Field(min_length=5, max_length=5)] = Field(
        [0.99, 0.999, 0.001, 0.5, 2.0], description="contact solimp (d0, d_width, width, midpoint, power; stiff "
                                                    "wall only)")
    friction_timeconst: float | None = Field(None, gt=0, description="solref time constant of the friction "
                                                                     "directions (s); default: timeconst (stiff "
                                                                     "stiction); larger regularises stick–slip")
    integrator: Literal["implicitfast", "RK4"] = Field("implicitfast", description="MuJoCo's integrator")
    stiffness: float | None = Field(None, gt=0, description="normal stiffness k (N/m) of a Kelvin–Voigt wall like the "
                                                            "compliant plant's (MuJoCo direct solref); default None: "
                                                            "the stiff wall of timeconst/dampratio/solimp")
    damping: float = Field(5e3, ge=0, description="normal damping c (N·s/m) of the Kelvin–Voigt wall (used with "
                                                  "stiffness only)")
    friction_damping: float | None = Field(None, gt=0, description="slope c_f (N·s/m) of the Kelvin–Voigt wall's "
                                                                   "friction below the slip speed μλ/c_f; default: "
                                                                   "damping")

    @field_validator("solimp")
    @classmethod
    def _solimp(cls, v: list[float]) -> list[float]:
        d0, dw, width, mid, power = v
        if not (0 < d0 < 1 and 0 < dw < 1):
            raise ValueError(f"impedances d0 and d_width must lie in (0, 1) (got {d0}, {dw})")
        if width <= 0 or not (0 < mid < 1) or power < 1:
            raise ValueError(f"need width > 0, 0 < midpoint < 1, power >= 1 (got {width}, {mid}, {power})")
        return v

    @model_validator(mode="after")
    def _stable(self) -> "MujocoPlantSpec":
        if self.timeconst is not None and self.timeconst < 2 * self.h:
            raise FieldProblem("timeconst", f"timeconst = {self.timeconst} s is below 2h = {2 * self.h} s: MuJoCo "
                                            f"would clamp it (refsafe), the contact would not be what was asked")
        # (dampratio and solimp apply to the stiff wall only, damping to the Kelvin–Voigt wall only: they
        # have defaults, so a dumped scenario always carries them and they cannot be rejected here)
        if self.stiffness is not None:
            for key in ("timeconst", "friction_timeconst"):
                if getattr(self, key) is not None:
                    raise FieldProblem(key, f"{key} sets the stiff wall; with stiffness = {self.stiffness:g} N/m the "
                                            f"wall is the Kelvin–Voigt element (stiffness, damping, friction_damping)")
        elif self.friction_damping is not None:
            raise FieldProblem("friction_damping", "friction_damping belongs to the Kelvin–Voigt wall: set "
                                                   "plant.stiffness (N/m) too")
        return self


def _plant_tag(v: Any) -> str:
    """The plant type of a mapping or spec; ``rigid`` when omitted."""
    if isinstance(v, dict):
        return str(v.get("type", "rigid"))
    return str(getattr(v, "type", "rigid"))


PlantSpec = Annotated[
    Union[
        Annotated[RigidPlantSpec, Tag("rigid")],
        Annotated[CompliantPlantSpec, Tag("compliant")],
        Annotated[MujocoPlantSpec, Tag("mujoco")],
    ],
    Discriminator(_plant_tag),
]


def _nonnegative(v: Vec) -> Vec:
    vals = v if isinstance(v, list) else [v]
    if not vals:
        raise ValueError("must not be empty")
    for x in vals:
        if not np.isfinite(x) or x < 0:
            raise ValueError(f"must be >= 0 (got {x})")
    return v


class EncoderSpec(_Strict):
    """Joint encoders (plants/sensors.py): q_meas = ρ·round((q + n_q)/ρ)."""

    resolution: Vec = Field(0.0, description="quantisation step ρ per joint (rad); 0 = ideal. A465: 1.571e-5")
    noise: Vec = Field(0.0, description="white noise σ_q added before quantisation (rad)")

    _nonneg = field_validator("resolution", "noise")(classmethod(lambda cls, v: _nonnegative(v)))


class ForceSensorSpec(_Strict):
    """3-axis wrist force sensor (plants/sensors.py): low-pass, delay, bias, noise, quantisation."""

    noise: float = Field(0.0, ge=0, description="white noise σ per axis (N)")
    resolution: float = Field(0.0, ge=0, description="quantisation step per axis (N); 0 = none")
    bias: Vec = Field(0.0, description="constant offset (N): one number for all axes or [bx, by, bz] (world axes)")
    cutoff: float | None = Field(None, gt=0, description="first-order low-pass cut-off (Hz); null = no filter")
    delay: float = Field(0.0, ge=0, description="transport delay (s); a whole number of samples of timing.T")

    @field_validator("bias")
    @classmethod
    def _bias(cls, v: Vec) -> Vec:
        vals = v if isinstance(v, list) else [v]
        if len(vals) not in (1, 3) or not all(np.isfinite(x) for x in vals):
            raise ValueError(f"must be one finite number or three (got {v})")
        return v


class SensorsSpec(_Strict):
    """What the controller's measurements go through; absent = ideal sensors."""

    seed: int = Field(0, ge=0, description="seed of all sensor noise (same seed, same run)")
    encoder: EncoderSpec = Field(EncoderSpec(), description="joint encoders")
    force: ForceSensorSpec = Field(ForceSensorSpec(), description="the wrist force sensor")


class ActuatorsSpec(_Strict):
    """Torque saturation (plants/sensors.py); the saturated time goes into the metrics."""

    saturate: bool = Field(True, description="clip the commanded torque at the limits")
    torque_limits: list[float] | None = Field(None, description="per joint (N·m); null = the plant robot's limits")

    @field_validator("torque_limits")
    @classmethod
    def _lim(cls, v: list[float] | None) -> list[float] | None:
        if v is not None:
            _positive(v)
        return v


class PerturbSpec(_Strict):
    """Random model error: each factor is multiplied by 1 + r·u, u ~ U(−1, 1) from ``seed``."""

    seed: int = Field(0, ge=0, description="seed of the random factors")
    mass: float = Field(0.0, ge=0, lt=1, description="relative half-width r of the link masses")
    inertia: float = Field(0.0, ge=0, lt=1, description="relative half-width r of the link inertias")
    com: float = Field(0.0, ge=0, lt=1, description="relative half-width r of the centre-of-mass levers")
    armature: float = Field(0.0, ge=0, lt=1, description="relative half-width r of the reflected motor inertias")
    damping: float = Field(0.0, ge=0, lt=1, description="relative half-width r of the viscous friction")
    coulomb: float = Field(0.0, ge=0, lt=1, description="relative half-width r of the Coulomb friction")


class ModelScaleSpec(_Strict):
    """Scale factors of one robot model (model_error.py): a number, or one per link / joint."""

    mass: Vec = Field(1.0, description="link masses")
    inertia: Vec = Field(1.0, description="link rotational inertias about the centre of mass")
    com: Vec = Field(1.0, description="centre-of-mass levers")
    armature: Vec = Field(1.0, description="reflected motor inertias")
    damping: Vec = Field(1.0, description="viscous friction D")
    coulomb: Vec = Field(1.0, description="Coulomb friction")
    perturb: PerturbSpec | None = Field(None, description="random factors on top of the scale factors; null = none")

    _pos = field_validator("mass", "inertia")(classmethod(lambda cls, v: _positive(v)))
    _nonneg = field_validator("com", "armature", "damping", "coulomb")(classmethod(lambda cls, v: _nonnegative(v)))


class ModelErrorSpec(_Strict):
    """The plant's and the controller's robot models, each scaled from the nominal one."""

    plant: ModelScaleSpec = Field(ModelScaleSpec(), description="scale factors of the plant's (the true) model")
    controller: ModelScaleSpec = Field(ModelScaleSpec(), description="scale factors of the controller's model")


class ApproachSpec(_Strict):
    """Start in free space at ``home``; free-motion (m = 0) observer control until t_i, then force control.

    The move runs from timing.t_start for ``duration`` s to the start of the path pushed ``press`` m
    beyond the surface (so that contact is made despite position errors), and holds there until
    reference.t_i, when the controller switches to hybrid force control (sim/experiment.py).
    """

    home: list[float] = Field(min_length=1, description="joint home pose (rad)")
    path: Literal["cartesian", "joint"] = Field(
        "cartesian", description="cartesian: straight line of the contact point (IK); joint: joint-space quintic")
    duration: float = Field(gt=0, description="duration of the move (s), from timing.t_start")
    press: float = Field(0.002, ge=0, description="end point beyond the surface along its inward normal (m)")


class ExcitationSpec(_Strict):
    """A periodic joint trajectory in free space, to identify the robot's model (forcectl excite / identify).

    q_j(t) = offset_j + Σ_l [a_jl/(ω l) sin(ω l t) − b_jl/(ω l) cos(ω l t)], ω = 2π·frequency, t from
    timing.t_start (ident/excitation.py). The controller tracks it in free motion (m = 0) for the whole
    run; the surface stays in the plant (the trajectory keeps clear of it) and reference is not used.
    """

    frequency: float = Field(gt=0, allow_inf_nan=False, description="fundamental frequency f_f (Hz)")
    offset: list[float] = Field(min_length=1, description="q_0 per joint (rad)")
    a: list[list[float]] = Field(min_length=1, description="sine coefficients a_jl (rad/s), one row per joint")
    b: list[list[float]] = Field(min_length=1, description="cosine coefficients b_jl (rad/s), one row per joint")
    condition: float | None = Field(None, description="cond(W1) of the base regressor over one period at the "
                                                      "design (informational)")

    @model_validator(mode="after")
    def _shapes(self) -> "ExcitationSpec":
        n = len(self.offset)
        for key in ("a", "b"):
            rows = getattr(self, key)
            if len(rows) != n:
                raise FieldProblem(key, f"{len(rows)} rows given, offset has {n} joints")
            L = len(rows[0])
            if L < 1 or any(len(r) != L for r in rows):
                raise FieldProblem(key, "every row must have the same number (≥ 1) of harmonics")
            if not np.all(np.isfinite(rows)):
                raise FieldProblem(key, "must be finite")
        if len(self.a[0]) != len(self.b[0]):
            raise FieldProblem("b", f"{len(self.b[0])} harmonics, a has {len(self.a[0])}")
        if not np.all(np.isfinite(self.offset)):
            raise FieldProblem("offset", "must be finite")
        return self


#: the most plant integration steps per controller sample (T/h)
MAX_SUBSTEPS = 100_000
#: the longest run a scenario may ask for, in samples (about 8 days at T = 7 ms; see forcectl.sim.preflight)
MAX_SAMPLES = 100_000_000


class TimingSpec(_Strict):
    T: float = Field(0.007, gt=0, description="controller sample time (s)")
    t_start: float = Field(description="start of the run (s)")
    t_end: float = Field(description="end of the run (s)")

    @model_validator(mode="after")
    def _order(self) -> "TimingSpec":
        if self.t_end <= self.t_start:
            raise FieldProblem("t_end", f"t_end ({self.t_end}) must be after t_start ({self.t_start})")
        if self.t_end - self.t_start < self.T * (1.0 - 1e-9):
            raise FieldProblem("t_end", f"the run from t_start = {self.t_start:g} s to t_end = {self.t_end:g} s is "
                                        f"shorter than one sample of timing.T = {self.T:g} s")
        samples = (self.t_end - self.t_start) / self.T
        if not samples <= MAX_SAMPLES:
            raise FieldProblem("t_end", f"the run would have {samples:.3g} samples of T = {self.T:g} s; at most "
                                        f"{MAX_SAMPLES:.0e} are allowed (t_end - t_start <= {MAX_SAMPLES * self.T:.4g} s)")
        return self


class InitialSpec(_Strict):
    observation_error: Vec = Field(0.01, description="z(0) = q(0) − q̂(0) per joint (rad)")
    velocity_estimate: Vec = Field(0.0, description="q̇_o(0) (rad/s); v_o(0) = q̇_o(0) − k_d z(0)")
    hold_torque: bool = Field(True, description="torque held before the first sample: g(q0) − J_φᵀλ_d(t0)")


class MetricsSpec(_Strict):
    transient: float = Field(2.0, ge=0, description="metrics are computed for t ≥ t_i + transient (s)")
    v_tolerance: float = Field(1e-2, ge=0, description="relative tolerance for counting V increases per sample "
                                                       "(above the sampled-data floor of V; see compute_metrics)")


class LimitsSpec(_Strict):
    max_observation_error: float = Field(0.5, gt=0, description="the run stops as diverged when |z| exceeds this (rad)")
    max_velocity: float = Field(20.0, gt=0, description="... when |q̇| or |q̇_o| exceeds this (rad/s)")
    max_drift: float = Field(0.01, gt=0, description="... when |φ| exceeds this (m): drift on a rigid "
                                                             "plant, penetration or separation on a compliant one")
    max_force: float = Field(1e4, gt=0, description="... when |λ| exceeds this (N)")
    max_torque: float = Field(1e5, gt=0, description="... when the commanded |τ| exceeds this (N·m)")


class ContactLossSpec(_Strict):
    """Loss of contact in force control: λ_meas below ``threshold`` for ``duration``."""

    threshold: float = Field(gt=0, description="normal force (N) below which the tool counts as off the surface")
    duration: float = Field(ge=0, description="how long (s) λ_meas may stay below the threshold in force control")


class WorkspaceSpec(_Strict):
    """An axis-aligned box (world frame, m) the contact point x(q_meas) must stay in."""

    min: Vec3 = Field(description="lower corner [x, y, z] (m)")
    max: Vec3 = Field(description="upper corner [x, y, z] (m)")

    @model_validator(mode="after")
    def _ordered(self) -> "WorkspaceSpec":
        if any(not (a < b) for a, b in zip(self.min, self.max)):
            raise FieldProblem("max", f"every entry of max {self.max} must exceed min {self.min}")
        return self


class SafetySpec(_Strict):
    """Safety supervisor of ``forcectl deploy`` (hardware/safety.py); null limits are off."""

    action: Literal["brake"] = Field("brake", description="on a trip: do not send the command, brake the robot "
                                                          "(its safe mode: zero-velocity hold) and end the run")
    torque_limit: Vec | None = Field(None, description="|tau_i| allowed (N m), one for all joints or per joint")
    torque_rate_limit: Vec | None = Field(None, description="|tau_k - tau_k-1|/T allowed (N m/s)")
    max_normal_force: float | None = Field(None, gt=0, description="largest measured normal force lambda_meas (N)")
    contact_loss: ContactLossSpec | None = Field(None, description="trip on loss of contact while in force control")
    workspace: WorkspaceSpec | None = Field(None, description="box the contact point must stay in")
    watchdog: float | None = Field(None, gt=0, description="longest compute time of one controller update (s)")

    _pos = field_validator("torque_limit", "torque_rate_limit")(
        classmethod(lambda cls, v: v if v is None else _positive(v)))



def folder_name(v: str, empty: str = "must not be empty") -> str:
    """``v`` if it can name the folder runs/<v> (a scenario's or a study's name), else ValueError saying why."""
    if not v.strip():
        raise ValueError(empty)
    if "/" in v or "\\" in v or v in (".", "..") or v.startswith(".") or any(ord(c) < 32 for c in v):
        raise ValueError(f"{v!r} is not a valid name: it names the folder runs/<name>, so no path separators, "
                         f"no leading '.', no '..', no control characters")
    if len(v) > 200:
        raise ValueError(f"longer than 200 characters ({len(v)})")
    return v


class Scenario(_Strict):
    """One experiment, fully specified. See ``forcectl scenario show a465-paper``."""

    name: str = Field("scenario", description="name of the scenario (default output folder runs/<name>): no path separators, no '..'")
    description: str = Field("", description="what the scenario is, in words")
    robot: RobotSpec = Field(RobotSpec(), description="the robot model and its inverse-kinematics branch")
    surface: SurfaceSpec = Field(description="the contact surface ψ(x), a signed distance")
    reference: ReferenceSpec = Field(description="the desired path x_d(t) on the surface and force λ_d(t)")
    controller: AnyControllerSpec = Field(HybridObserverSpec(), description="the controller and its gains "
                                                                           "(hybrid_observer: the paper's)")
    plant: PlantSpec = Field(RigidPlantSpec(), description="the simulated robot and contact")
    timing: TimingSpec = Field(description="sample time and run interval")
    initial: InitialSpec = Field(InitialSpec(), description="the controller's initial state")
    metrics: MetricsSpec = Field(MetricsSpec(), description="how the run's metrics are computed")
    limits: LimitsSpec = Field(LimitsSpec(), description="bounds past which a run is declared diverged")
    sensors: SensorsSpec | None = Field(None, description="encoder and force-sensor models; null = ideal")
    actuators: ActuatorsSpec | None = Field(None, description="torque saturation; null = none")
    model_error: ModelErrorSpec | None = Field(None, description="scale / perturb the plant's and controller's models")
    approach: ApproachSpec | None = Field(None, description="free-space approach from a home pose before t_i")
    excitation: ExcitationSpec | None = Field(None, description="an identification run: a Fourier joint "
                                                                "trajectory in free space instead of the reference "
                                                                "(forcectl excite); null = none")
    compare: CompareSpec = Field(default_factory=CompareSpec,
                                 description="controllers and their parameters for `forcectl compare`")
    safety: SafetySpec | None = Field(None, description="safety supervisor of `forcectl deploy` (hardware/safety.py)")

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        return folder_name(v)

    @model_validator(mode="before")
    @classmethod
    def _robot_default_gains(cls, data: Any) -> Any:
        """Controller gains the scenario does not set come from the robot parameter file's ``gains``."""
        return _with_robot_gains(data)

    @model_validator(mode="after")
    def _consistent(self) -> "Scenario":
        T, h = self.timing.T, self.plant.h
        k = T / h
        if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
            raise FieldProblem("timing.T", f"timing.T = {T} s is not a whole multiple of plant.h = {h} s")
        if k > MAX_SUBSTEPS:
            raise FieldProblem("plant.h", f"plant.h = {h:g} s gives {k:.3g} integration steps per sample of "
                                          f"timing.T = {T:g} s; at most {MAX_SUBSTEPS:,} are allowed")
        return self

    @model_validator(mode="after")
    def _workpiece_consistent(self) -> "Scenario":
        from forcectl.task.workpiece import force_length_problem, surface_rows  # (m known without building: task/workpiece.py)

        m = surface_rows(self.surface.model_dump())
        if m is not None:
            bad = force_length_problem(self.reference.force.model_dump(), m)
            if bad is not None:
                raise FieldProblem(f"reference.force.{bad[0]}", bad[1])
            if self.reference.path.type == "edge" and (self.surface.type != "planes" or m != 2):
                raise FieldProblem("reference.path", "an edge path moves along the intersection of two planes: it "
                                                     "needs surface type planes with two normals (m = 2)")
        return self

    @model_validator(mode="after")
    def _pushing_on_rigid(self) -> "Scenario":
        """The rigid plant holds the tool on the surface in both directions (bilateral): a λ_d < 0 would
        pull on a real surface, which no contact can do, so it is refused there."""
        if self.plant.type != "rigid":
            return self
        f = self.reference.force
        if f.type == "constant":
            low, what, key = np.min(np.atleast_1d(f.value)), "value", "value"
        else:
            low = float(np.min(np.atleast_1d(f.mean) - np.abs(np.atleast_1d(f.amplitude))))
            what, key = "mean - |amplitude|", "mean"
        if low < 0:
            raise FieldProblem(f"reference.force.{key}", f"lambda_d reaches {float(low):g} N ({what}) < 0: a pulling "
                                                         f"force, which a real contact cannot exert; the rigid plant is "
                                                         f"bilateral and would follow it (use a force >= 0, or a "
                                                         f"unilateral plant: compliant or mujoco)")
        return self

    @model_validator(mode="after")
    def _testbed_consistent(self) -> "Scenario":
        T = self.timing.T
        if self.sensors is not None:
            d = self.sensors.force.delay / T
            if d > 1e6:
                raise FieldProblem("sensors.force.delay", f"{self.sensors.force.delay:g} s is {d:.3g} samples; at "
                                                          f"most 1e6 samples of delay are allowed")
            if abs(d - round(d)) > 1e-9 * max(1.0, d):
                raise FieldProblem("sensors.force.delay", f"{self.sensors.force.delay:g} s is not a whole number of "
                                                          f"samples of timing.T = {T:g} s ({d:.4g} samples)")
        if self.excitation is not None:
            if self.plant.type == "rigid":
                raise FieldProblem("excitation", "an excitation in free space needs a unilateral plant (plant.type "
                                                 "compliant or mujoco); the rigid plant holds the tool on the surface")
            if self.approach is not None:
                raise FieldProblem("excitation", "an excitation run starts at its own pose: remove approach")
        if self.approach is not None:
            if self.plant.type == "rigid":
                raise FieldProblem("approach", "an approach from free space needs a unilateral plant (plant.type "
                                               "compliant or mujoco); the rigid plant holds the tool on the surface")
            t_i, t0 = self.reference.t_i, self.timing.t_start
            if t0 >= t_i:
                raise FieldProblem("approach", f"an approach needs timing.t_start ({t0:g}) before reference.t_i ({t_i:g})")
            if t0 + self.approach.duration > t_i + 1e-12:
                raise FieldProblem("approach.duration", f"the move ({self.approach.duration:g} s from t_start = "
                                                        f"{t0:g} s) must end by reference.t_i = {t_i:g} s")
        return self

    # ------------------------------------------------------------------ I/O
    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "scenario") -> "Scenario":
        if not isinstance(data, dict):
            raise ScenarioError([("", f"{source}: a scenario must be a mapping, got {type(data).__name__}")])
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise ScenarioError(_problems(exc)) from None

    @classmethod
    def from_yaml(cls, text: str, source: str = "scenario") -> "Scenario":
        return cls.from_dict(_load_yaml(text, source), source)

    def to_dict(self) -> dict[str, Any]:
        d = self.model_dump(mode="json")
        # keys added after 0.1 are left out at their defaults, so older scenarios resolve (and hash) as before
        for path, default in _LATE_DEFAULTS:
            *parents, key = path
            node = d
            for p in parents:
                node = node.get(p) if isinstance(node, dict) else None
            if isinstance(node, dict) and key in node and node[key] == default:
                del node[key]
        return d

    def to_yaml(self) -> str:
        return scenario_to_yaml(self.to_dict())


#: (key path, default) of keys added after 0.1: :meth:`Scenario.to_dict` leaves them out at their default
_LATE_DEFAULTS: tuple[tuple[tuple[str, ...], Any], ...] = (
    (("excitation",), None), (("robot", "controller_model"), None),
    (("controller", "coulomb_compensation"), False), (("controller", "coulomb_velocity"), 0.005),
    (("controller", "contact_friction"), 0.0),
)


#: the controller keys a robot parameter file's ``gains`` may fill, per controller type
_GAIN_KEYS = {"hybrid_observer": ("Lambda", "K_R", "k_d", "k_f", "xi", "beta")}
_GAIN_KEYS["hybrid_observer_adaptive"] = _GAIN_KEYS["hybrid_observer"]  # the paper's law inside: the same gains
for _t in ("full_state", "backward_difference", "dirty_derivative"):
    _GAIN_KEYS[_t] = ("Lambda", "K_R", "k_f", "xi", "beta")


def _with_robot_gains(data: Any) -> Any:
    """``data`` with the robot's suggested gains in the controller keys it leaves unset.

    The gains come from the ``gains`` entry of the robot parameter file (``robot.model``); a
    robot that cannot be read is left for :func:`forcectl.sim.experiment.build` to report.
    """
    if not isinstance(data, dict):
        return data
    robot = data.get("robot", {})
    model = robot.get("model", "a465_3dof") if isinstance(robot, dict) else getattr(robot, "model", "a465_3dof")
    ctrl = data.get("controller", {})
    if not isinstance(ctrl, dict) or not isinstance(model, str):
        return data
    keys = _GAIN_KEYS.get(str(ctrl.get("type", "hybrid_observer")), ())
    if not keys or all(k in ctrl for k in keys):
        return data
    gains = _robot_gains(_resolve_robot_path(model, Path.cwd()))
    fill = {k: gains[k] for k in keys if k in gains and k not in ctrl}
    if not fill:
        return data
    return {**data, "controller": {**ctrl, **fill}}


def _robot_gains(model: str) -> dict[str, Any]:
    try:
        if model in _builtin_robot_names():
            text = (resources.files("forcectl") / "robots" / f"{model}.yaml").read_text()
        elif model.lower().endswith((".yaml", ".yml")) and Path(model).is_file():
            text = Path(model).read_text()
        else:
            return {}
        gains = (yaml.safe_load(text) or {}).get("gains") or {}
    except (OSError, yaml.YAMLError, AttributeError):
        return {}
    return gains if isinstance(gains, dict) else {}


def scenario_to_yaml(d: dict[str, Any]) -> str:
    return yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=100)


#: discriminator tags pydantic puts into error locations; they are not keys of the YAML
_TAGS = {"plane", "sphere", "planes", "cylinder", "custom", "circle", "point", "segment", "polyline", "raster",
         "edge", "sine", "constant", "rigid", "compliant",
         "mujoco", "hybrid_observer", "full_state", "backward_difference", "dirty_derivative", "impedance",
         "parallel"}


#: keys whose value is a discriminated union: pydantic inserts the chosen tag right after them
_UNION_KEYS = {"surface", "path", "force", "plant", "controller"}


_UNION_MEMBER = __import__("re").compile(r"^(float|int|str|bool|none|list\[.*\]|dict\[.*\]|constrained-.*|"
                                         r"tagged-union\[.*\]|lax-or-strict\[.*\])$")


def _yaml_path(loc: tuple) -> list[str]:
    """The YAML key path of a pydantic error location (union tags and validator names removed)."""
    out: list[str] = []
    after_union = False
    for p in loc:
        p = str(p)
        if p.startswith("function-") or _UNION_MEMBER.match(p):  # a union member (float | list[float]), not a key
            continue
        if after_union and p in _TAGS:
            after_union = False
            continue
        after_union = p in _UNION_KEYS
        out.append(p)
    return out


_TYPE_ERRORS = {"float_type", "int_type", "bool_type", "string_type", "list_type", "dict_type", "model_type",
                "finite_number", "float_parsing", "int_from_float", "literal_error", "model_attributes_type"}


def _yaml_type(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a mapping", type(None): "null"}.get(type(v), type(v).__name__)


def _problems(exc: ValidationError) -> list[tuple[str, str]]:
    out = []
    for err in exc.errors():
        loc = _yaml_path(err["loc"])
        msg = err["msg"]
        cause = (err.get("ctx") or {}).get("error")
        if isinstance(cause, FieldProblem):
            loc = loc + cause.key.split(".")
            msg = str(cause)
        elif err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        elif err["type"] in _TYPE_ERRORS:  # strict types: say what was given
            given = err.get("input")
            msg = f"{msg} (got {given!r}, {_yaml_type(given)})"
        key = ".".join(loc)
        if any(k == key for k, _ in out):  # the other member of a union failed too: the first message is enough
            continue
        out.append((key, msg))
    # a union whose list member failed at an index: that deeper message, not "should be a number"
    return [(k, m) for k, m in out if not (m.startswith("Input should be") and
                                           any(o.startswith(k + ".") for o, _ in out if k))]


def _load_yaml(text: str, source: str) -> Any:
    """YAML with duplicated keys refused (naming both lines): :func:`forcectl.util.yamlio.load`."""
    from forcectl.util.yamlio import load

    return load(text, source, lambda m: ScenarioError([("", m)]))


def _read_text(path: Path, what: str, error) -> str:
    from forcectl.util.yamlio import read_text

    return read_text(path, what, error)


def builtin_scenarios() -> list[str]:
    root = resources.files("forcectl") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def builtin_scenario_text(name: str) -> str:
    root = resources.files("forcectl") / "scenarios"
    f = root / f"{name}.yaml"
    if not f.is_file():
        raise ScenarioError([("", f"no built-in scenario {name!r}; known: {', '.join(builtin_scenarios())}")])
    return f.read_text()


def load_scenario(spec: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Load a built-in scenario by name or a YAML file by path, then apply ``key.path=value`` overrides."""
    s = str(spec)
    if s in builtin_scenarios():
        text, source = builtin_scenario_text(s), s
    else:
        p = Path(s)
        if not p.exists():
            raise ScenarioError([("", f"no scenario file {s!r} and no built-in of that name "
                                      f"(built-ins: {', '.join(builtin_scenarios())})")])
        text, source = _read_text(p, "scenario", lambda m: ScenarioError([("", m)])), str(p)
    data = _load_yaml(text, source)
    if s not in builtin_scenarios():
        data = resolve_relative_paths(data, Path(s).resolve().parent)
    if overrides:
        data = apply_overrides(data, overrides)
    return Scenario.from_dict(data, source)


def as_scenario(scenario: "Scenario | str | Path", overrides: list[str] | tuple[str, ...] | None = None) -> Scenario:
    """A :class:`Scenario` from a scenario object, a built-in name or a YAML path, with overrides applied.

    The overrides (``key.path=value``) are applied to an object through its dictionary, so that they are
    validated exactly as they are for a file.
    """
    if isinstance(scenario, Scenario):
        if not overrides:
            return scenario
        return Scenario.from_dict(apply_overrides(scenario.to_dict(), list(overrides)), scenario.name)
    return load_scenario(scenario, list(overrides or []))


def resolve_relative_paths(data: Any, base: Path) -> Any:
    """``data`` with its file paths (``robot.model``) made absolute against ``base``, the folder of the
    scenario file they appear in (a built-in robot name stays a name)."""
    if isinstance(data, dict) and isinstance(data.get("robot"), dict) and isinstance(data["robot"].get("model"), str):
        data = {**data, "robot": {**data["robot"], "model": _resolve_robot_path(data["robot"]["model"], base)}}
    if isinstance(data, dict) and isinstance(data.get("robot"), dict) and isinstance(
            data["robot"].get("controller_model"), str):
        data = {**data, "robot": {**data["robot"],
                                  "controller_model": _resolve_robot_path(data["robot"]["controller_model"], base)}}
    surf = data.get("surface") if isinstance(data, dict) else None
    if isinstance(surf, dict) and surf.get("type") == "custom" and isinstance(surf.get("class"), str):
        data = {**data, "surface": {**surf, "class": _resolve_plugin_path(surf["class"], base)}}
    return data


def _resolve_plugin_path(target: str, base: Path) -> str:
    """``file.py:Class`` with a relative file made absolute against ``base``; ``module:Class`` as it is."""
    mod, sep, cls = target.rpartition(":")
    if not sep or not mod.endswith(".py"):
        return target
    p = Path(mod).expanduser()
    return f"{p if p.is_absolute() else (base / p).resolve()}:{cls}"


def _typed_sections() -> dict[tuple[str, ...], tuple[str, dict[str, type[BaseModel]]]]:
    """The sections chosen by a ``type`` key: key path -> (the default type, type -> its spec)."""
    def tags(*specs: type[BaseModel]) -> dict[str, type[BaseModel]]:
        return {s.model_fields["type"].annotation.__args__[0]: s for s in specs}

    return {("plant",): ("rigid", dict(PLANT_SPECS)),
            ("controller",): ("hybrid_observer", dict(CONTROLLER_SPECS)),
            ("surface",): ("", tags(PlaneSpec, SphereSpec, CylinderSpec, PlanesSpec, CustomSurfaceSpec)),
            ("reference", "path"): ("circle", tags(CircleSpec, PointSpec, SegmentSpec, PolylineSpec, RasterSpec,
                                                   EdgeSpec)),
            ("reference", "force"): ("sine", tags(SineForceSpec, ConstantForceSpec))}


def set_key(data: dict[str, Any], path: str, value: Any) -> None:
    """Set the key ``path`` (``a.b.c``) of the mapping ``data`` in place, creating the sections on the way.

    Setting the ``type`` of a section chosen by its type (``plant``, ``controller``, ``surface``,
    ``reference.path``, ``reference.force``) to another type drops the keys of the old type that the
    new one does not take (``plant.type=compliant`` drops the rigid plant's ``baumgarte``), as
    ``--plant`` does; the keys both types take are kept.

    Raises
    ------
    ScenarioError
        A section on the way is not a mapping.
    """
    parts = path.split(".")
    node = data
    for i, p in enumerate(parts[:-1]):
        if not isinstance(node, dict):
            raise ScenarioError([(".".join(parts[:i]), f"is not a mapping, cannot set {path}")])
        if node.get(p) is None:  # absent or null (an optional section left out): created
            node[p] = {}
        node = node[p]
    if not isinstance(node, dict):
        raise ScenarioError([(".".join(parts[:-1]), f"is not a mapping ({node!r}), cannot set {path}")])
    section = _typed_sections().get(tuple(parts[:-1])) if parts[-1] == "type" else None
    if section is not None and isinstance(value, str):
        default, specs = section
        old = node.get("type", default)
        new = specs.get(value)
        if new is not None and old != value:
            taken = set(new.model_fields) | {f.alias for f in new.model_fields.values() if f.alias}
            for k in [k for k in node if k not in taken]:
                del node[k]
    node[parts[-1]] = value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Layer ``a.b.c=value`` overrides (values parsed as YAML) on a scenario mapping (:func:`set_key`:
    a section's ``type`` switched drops the keys the new type does not take)."""
    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError([(item, "an override must look like key.path=value")])
        key, raw = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not p for p in parts):
            raise ScenarioError([(item, "an override must look like key.path=value (no empty key)")])
        set_key(data, key, _load_yaml(raw, f"--set {key}"))
    return data


#: plant type → its spec (for :func:`replace_plant`)
PLANT_SPECS: dict[str, type[_Strict]] = {"rigid": RigidPlantSpec, "compliant": CompliantPlantSpec,
                                         "mujoco": MujocoPlantSpec}


def replace_plant(scenario: Scenario, plant_type: str) -> Scenario:
    """The same scenario on another plant (``forcectl run FILE --plant mujoco``).

    The new plant keeps the settings both plant types share: the step ``h``, the joints' Coulomb
    friction ``coulomb`` and its regularisation ``coulomb_velocity``, the contact friction
    coefficient ``friction`` (μ) and the wall's ``stiffness`` and ``damping`` (compliant → MuJoCo:
    the same Kelvin–Voigt wall) where both have them; everything else takes the new type's
    defaults. The name gets a ``-<type>`` suffix
    (so the run folder does not overwrite the original's).

    Raises
    ------
    ScenarioError
        An unknown plant type (naming the known ones).
    """
    if plant_type not in PLANT_SPECS:
        raise ScenarioError([("plant.type", f"unknown plant {plant_type!r}; known: {', '.join(PLANT_SPECS)}")])
    old = scenario.plant
    if old.type == plant_type:
        return scenario
    shared = (set(type(old).model_fields) & set(PLANT_SPECS[plant_type].model_fields)) - {"type"}
    keep = ("h", "coulomb", "coulomb_velocity", "friction", "stiffness", "damping")
    plant = {"type": plant_type, **{k: getattr(old, k) for k in sorted(shared) if k in keep}}
    data = scenario.to_dict()
    data["plant"] = plant
    data["name"] = f"{scenario.name}-{plant_type}"
    data["description"] = (scenario.description + f" [plant replaced: {old.type} -> {plant_type}]").strip()
    return Scenario.from_dict(data, f"{scenario.name} on {plant_type}")
