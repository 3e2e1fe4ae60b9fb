"""MuJoCo as an independent plant: the same URDF, a wall geom and a rounded tool tip.

The controller's equations (docs/method.md §2) are checked here against a physics engine nobody in this
project wrote. :class:`MujocoContactPlant` loads the URDF its :class:`~forcectl.model.robot.RobotModel`
came from into MuJoCo (``mujoco.MjSpec.from_file``) and edits the spec so that MuJoCo integrates

    H(q)q̈ + C(q,q̇)q̇ + D q̇ + g(q) + τ_c = τ + J_cᵀ(q) f_c                  (paper eq. 1)

with the plant model's own parameters, not the URDF's:

- **Inertias carried over exactly.** Every moving body gets the mass, centre of mass and
  rotational inertia Pinocchio holds for its joint (``model.inertias``, static child links
  already lumped in); static bodies get zero mass and are fused (``fusestatic``); the compiler
  never computes inertia from geoms (``inertiafromgeom="false"``) and every URDF geom (visual or
  collision) is deleted, so only the two contact geoms below exist and neither carries mass.
  A model with scaled or perturbed inertias (model error) is simulated as it is.
- **Armature, damping, friction.** ``dof_armature`` = the RobotModel's armature (reflected motor
  inertia, part of H), ``dof_damping`` = D (MuJoCo integrates it implicitly with the
  ``implicitfast`` integrator). The joints' Coulomb friction F_c (when ``coulomb`` is on) is, by
  default (``coulomb_model="tanh"``), the same smooth torque −F_c·tanh(q̇/v_ε) the rigid and
  compliant plants apply, added to ``qfrc_applied`` before every MuJoCo step, so that a plant
  swap changes the contact and the integrator, not the friction law; ``coulomb_model=
  "frictionloss"`` uses MuJoCo's own dry friction instead (a Coulomb constraint regularised only by
  its solref, i.e. practically hard stiction: on ``a465-testbed`` it makes joint 3 stick–slip at its
  velocity reversal, t ≈ 35–38 s, and the tool bounce off the wall).
- **Gravity** = the Pinocchio model's gravity; **timestep** = ``h`` (1 ms by default).
- **Tool tip.** A sphere of radius r (default 5 mm) whose centre is the contact frame x(q)
  (attached to the body of the frame's parent joint at the frame's placement).
- **Wall.** A ``plane`` geom for a :class:`~forcectl.task.surfaces.Plane`, a ``sphere`` geom for a
  :class:`~forcectl.task.surfaces.Sphere` with the robot outside, a ``capsule`` of half-length
  ``CYLINDER_HALF_LENGTH`` (its caps out of reach) for a :class:`~forcectl.task.surfaces.Cylinder` with
  the robot outside. Refused, with the reason: the inside of a sphere (a bowl) or of a cylinder (a
  bore) — MuJoCo's geoms are solids and a mesh collides as its convex hull — and a
  :class:`~forcectl.task.surfaces.CustomSurface`. The wall geom is placed r behind
  the scenario's surface (the plane moved by −r·n, the radius ρ − r), so MuJoCo's
  contact distance equals ψ(x(q)) = φ(q) exactly for every tool orientation: the contact point
  x(q) the controller regulates is on the scenario's surface exactly when the sphere touches the
  wall geom.
- **Contact.** One explicit contact pair (tip, wall) per constraint row (a
  :class:`~forcectl.task.surfaces.PlaneSet` gives one wall per plane) with its own parameters (no mixing
  of geom properties), elliptic friction cone, ``condim`` 1 (frictionless, as the rigid plant and
  the controller's model) when ``friction`` = 0, else 3 with Coulomb coefficient μ = ``friction``.

**What MuJoCo's contact is, in physical units.** Inside the friction cone MuJoCo's force on a
constraint row is f = R⁻¹(a_ref − a), a_ref = −B v − K d r, R = (1 − d)/d · Â
(``mj_makeImpedance``; Â the compiler's estimate of the contact-space inverse inertia, 0.059 kg⁻¹
for the A465's tip; d the solimp impedance), that is

    f = −(K d/R) r − (B/R) v − (1/R) a

a spring K d/R (N/m), a damper B/R (N·s/m) and an *inertance* 1/R (kg) on the contact coordinate
(:func:`kelvin_voigt_contact`, :meth:`MujocoContactPlant.wall_parameters`). Whether this is a wall
on the robot's mass or MuJoCo's mass-independent reference dynamics depends on 1/R against the
robot's effective mass along the normal, m_n = 1/(nᵀJ_xH⁻¹J_xᵀn) ≈ 16 kg on the A465's circle
(≈ 2–3 kg along the wall). Two walls are offered:

*Stiff wall* (default, ``stiffness=None``) — ``solref = (t_c, ζ)``, ``solimp``:

- ``solref = (0.002, 1.0)`` (the scenario default is t_c = 2h): t_c = 2h is the smallest time
  constant MuJoCo accepts (below 2h its ``refsafe`` rule clamps it, because the step would
  ring); ζ = 1 is
  critical damping, so an impact does not bounce. The contact's own dynamics (≈ 500 rad/s)
  are then far faster than the controller's 7 ms sampling.
- ``solimp = (0.99, 0.999, 0.001, 0.5, 2)``: impedance d from 0.99 at zero penetration to 0.999
  at 1 mm. In static equilibrium the soft constraint penetrates by about
  r = (1 − d)/d · d_w² t_c² · a₀, with a₀ = J_φH⁻¹J_φᵀ λ the normal acceleration the push would
  cause without the wall. On the A465 at the paper's start pose (J_φH⁻¹J_φᵀ ≈ 0.063 kg⁻¹) this
  predicts 1.1e-7 m at 45 N; measured (holding g − J_φᵀλ_d for 2 s): λ = 45.01 N, penetration
  1.07e-7 m, i.e. a wall of ≈ 4.2e8 N/m at h = 1 ms (K d/R = 4.16e8 N/m; 1.7e9 N/m at h = 0.5 ms)
  — practically rigid, as the paper's wall and the rigid plant. MuJoCo's defaults (solref 0.02,
  solimp 0.9/0.95) measured ≈ 2.6e6 N/m, 160× softer. Its inertance is 1/R ≈ 1700 kg ≫ m_n:
  the *hard* regime, where the contact follows a_ref (time constant t_c) whatever the robot's mass.
- Friction (μ > 0) on the stiff wall chatters; see below. ``friction_solref`` (scenario
  ``friction_timeconst``) sets the friction rows' time constant (``None``: ``solref``).

*Kelvin–Voigt wall* (``stiffness`` = k, ``damping`` = c, ``friction_damping`` = c_f, default c) —
the compliant plant's wall in MuJoCo. The pair gets the direct solref (−k(1 − d)Â, −c(1 − d)Â),
a constant impedance d = :data:`KV_IMPEDANCE` = 1e-4 and ``impratio`` = :data:`KV_IMPRATIO` = 100,
so that K d/R = k and B/R = c exactly and the inertance is 1/R ≈ 1.7 g (0.01 % of m_n); the friction
rows get the viscous core c_f (solreffriction), capped by the cone at μλ: regularised Coulomb
friction ‖f_t‖ = min(c_f‖v_t‖, μλ), sliding above μλ/c_f (0.9 mm/s at 45 N for c_f = 5000 N·s/m;
the compliant plant's μλv/√(v² + v_ε²) with v_ε = 1 mm/s has the slope μλ/v_ε = 4500 N·s/m at
45 N and the same cap), with an inertance 1/R_t ≈ 0.17 kg in the cone's interior. Measured at the
paper's start pose: static stiffness 1.0000e7 N/m (45 N at 4.499 µm + the 1 nm margin);
open loop from rest on the wall (push 45 N, then also 10 N along the wall: sliding), against the
compliant plant (k = 1e7 N/m, c = 5000 N·s/m, μ = 0.1) at the same h: final λ 53.47 vs 53.52 N,
sliding speed 0.1188 vs 0.1203 m/s, and the 126 Hz impact ringing agrees to 1.8 N at
h = 0.1 ms (9 N at 0.5 ms: MuJoCo's step is first order, RK4 is not). MuJoCo integrates this
wall explicitly (semi-implicit Euler), so the plant refuses an h at which the normal mode or the
friction core would be unstable at q0 (:meth:`MujocoContactPlant.kelvin_voigt_step_ratios`; the
test bed's wall, at its home pose, needs h < 0.9 ms with friction: step ratio 1.10 at 1 ms).
``replace_plant`` carries ``stiffness`` and ``damping`` over from a compliant scenario, so
``forcectl run a465-testbed --plant mujoco`` simulates the test bed's own wall.

Both walls: the pair's detection ``margin`` is :data:`CONTACT_MARGIN` = 1 nm, so a start point
computed by IK to 1e-13 m is seen in contact from the first sample (the wall is effectively 1 nm
further out: 1 % of the stiff wall's static penetration, 0.01 N on the 1e7 N/m wall).

**Why contact friction chatters on the stiff wall.** MuJoCo's contact forces solve a convex
problem: f = argmin ½fᵀ(A + R)f + fᵀ(a_u − a_ref) over the friction cone. While the tip slides,
the unconstrained minimiser has a tangential part beyond μf_n, and its projection onto the
elliptic cone *raises the normal force*, by ≈ μ/(1 + μ²)·(‖f_t⁺‖ − μf_n) in the cone's metric —
the convex relaxation of Coulomb friction (Anitescu's; in the hard limit it makes a sliding
contact separate at v_n = μ‖v_t‖). On the stiff wall the friction rows demand that sliding stop
within t_c: ‖f_t⁺‖ ≈ m_t B ‖v_t‖ with B = 2/t_c, ≈ 30 N at the circle's 8 mm/s against μλ = 4.5 N.
Each MuJoCo step the sliding tip gets a normal velocity ≈ μ‖v_t‖ away from the wall (measured
−v_n/‖v_t‖ ≈ 0.12 after contact steps), μ‖v_t‖h ≈ 0.4 µm per step against the wall's static
penetration of 0.03–0.1 µm, so the contact opens every other step and the controller's push
re-impacts at ≈ 85 N: on ``a465-testbed`` with μ = 0.1, RMS Δλ ≈ 47 N over [17, 55] s and 1245
contact losses. The compliant plant has no such coupling (its friction is a force law). On the
Kelvin–Voigt wall R ≫ A, the projection is in R's metric, and ``impratio`` = 100 divides the
excess normal force: ≈ (μ/impratio)(c_f‖v_t‖ − μλ), 0.04 N at 8 mm/s (0.6 N at 0.12 m/s,
measured 0.56 N).

Measured on ``a465-testbed`` (``--plant mujoco``, h = 0.5 ms carried from the compliant wall, μ =
0.1; RMS Δλ of the true force over [17, 20] s of 20 s runs, each candidate alone on the stiff
wall): stiff wall 4.98 N (max 62 N); pyramidal cone 21.0 N; ``impratio`` 10: 8.5 N; ``noslip``
10 iterations: 4.3 N; 1000 solver iterations at tolerance 1e-12: 6.5 N; ``diagexact``: 3.4 N;
condim 4: unchanged; ``friction_timeconst`` 0.1 s (soft stiction, 2.9 N on the test bed before
k_d = 150): 0.21 N; ``timeconst`` 0.013 s (static 1e7 N/m but still the hard regime: a 12 Hz
contact mode, not 126 Hz): 0.22 N (0.57 N before k_d = 150); Kelvin–Voigt wall (1e7 N/m,
5000 N·s/m): 0.10 N (0.45 N before k_d = 150); compliant plant 0.105 N (0.33 N); frictionless stiff
wall 0.066 N. Full runs, [17, 55] s: Kelvin–Voigt wall RMS Δλ 0.71 N, max 6.2 N, no contact loss
(compliant plant 0.69 N, max 6.8 N; frictionless stiff wall 0.63 N; stiff wall with μ = 0.1
47 N); the Kelvin–Voigt wall at h = 1 ms (friction step ratio 1.10): 5.1 N, now refused. ``a465-paper``
(stiff wall, frictionless) on MuJoCo is unchanged: RMS Δλ 8.8e-4 N over [17, 55] s.

Integrator: ``implicitfast`` (default) — MuJoCo's recommended semi-implicit Euler, with the
velocity-dependent passive forces (the viscous friction D) integrated implicitly and the
constraint forces from the soft-constraint model at the start of each step, which is the step
solref/solimp and ``refsafe`` are designed for; or ``RK4`` (4th order, the constraint forces
recomputed at each stage). On ``a465-paper`` (t ∈ [17, 18] s) they agree to three digits:
RMS Δλ 3.248e-4 N (implicitfast) against 3.249e-4 N (RK4); implicitfast is the cheaper.

Torque enters as ``qfrc_applied`` = τ held over the controller period (zero-order hold); torque
saturation belongs to the loop's actuator model, not here. MuJoCo's joint limits (from the URDF)
are kept as mechanical stops. The force returned is read from MuJoCo (``mj_contactForce`` in the
contact frame, rotated to the world frame); λᵢ ≥ 0 is the normal component of the contact
force on wall i. :meth:`measure` gives exact q and λ, which the loop's sensor models (if any) then
corrupt like any plant's.

MuJoCo is an optional dependency (``pip install 'forcectl[mujoco]'``); without it, building this
plant raises :class:`~forcectl.errors.DependencyError`. This module imports MuJoCo lazily.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from forcectl.errors import DependencyError, ModelError
from forcectl.model.robot import RobotModel
from forcectl.task.surfaces import Constraint, Cylinder, CustomSurface, Plane, PlaneSet, Sphere, Surface
from forcectl.plants.base import Measurement, PlantEvent, PlantState, substeps

if TYPE_CHECKING:  # pragma: no cover
    import mujoco as _mj

__all__ = ["MujocoContactPlant", "build_mujoco_model", "import_mujoco", "kelvin_voigt_contact", "DEFAULT_SOLREF",
           "DEFAULT_SOLIMP", "INTEGRATORS", "KV_IMPEDANCE", "KV_IMPRATIO"]

#: (time constant t_c = 2h at h = 1 ms, damping ratio ζ = 1): see the module docstring
DEFAULT_SOLREF: tuple[float, float] = (0.002, 1.0)
#: (d₀, d_width, width, midpoint, power): see the module docstring
DEFAULT_SOLIMP: tuple[float, float, float, float, float] = (0.99, 0.999, 0.001, 0.5, 2.0)
#: integrator names accepted by :class:`MujocoContactPlant`
INTEGRATORS = ("implicitfast", "RK4")

#: constant impedance d of the Kelvin–Voigt wall: MuJoCo's smallest (``mjMINIMP``), so that the
#: regulariser R = (1 − d)/d·Â is ≫ the contact-space inverse inertia A and the contact's inertance
#: 1/R (≈ 2 g on the A465) is negligible: MuJoCo's contact is then the spring–damper (module docstring)
KV_IMPEDANCE = 1e-4
#: ``impratio`` of the Kelvin–Voigt wall: the friction rows' R is R/impratio. It divides the normal
#: force that MuJoCo's soft elliptic cone adds while sliding, ≈ (μ/impratio)(c_f‖v_t‖ − μλ), by 100
#: and leaves the friction rows an inertance 1/R_t ≈ 0.17 kg (≈ 7 % of the A465's tangential mass)
KV_IMPRATIO = 100.0

#: contact detection margin (m): a start point computed by IK to 1e-13 m may lie a hair off the wall;
#: 1 nm (vs ≈ 1e-7 m static penetration at 45 N) makes MuJoCo see that contact from the first sample
CONTACT_MARGIN = 1e-9

#: a loss of contact is an event once the tip is this far off the wall (m). The stiff soft contact
#: can bounce by a few nanometres for a MuJoCo step (seen with contact friction while the free-motion
#: controller presses the tool into the wall before t_i); such bounces stay in the time series only.
SEPARATION_EVENT = 1e-6

_TIP, _WALL = "forcectl_tool_tip", "forcectl_wall"


def import_mujoco() -> Any:
    """The ``mujoco`` module, or a :class:`DependencyError` saying how to install it."""
    try:
        import mujoco
    except ImportError as exc:
        raise DependencyError(
            "the MuJoCo plant (plant.type: mujoco, --plant mujoco) needs the 'mujoco' package, "
            f"which is not installed ({exc}): pip install 'forcectl[mujoco]'"
        ) from exc
    return mujoco


#: the half-length (m) of the capsule that stands for an infinite cylinder (the tip never reaches its caps)
CYLINDER_HALF_LENGTH = 50.0


def _walls(surface: Surface | None) -> list[Plane | Sphere | Cylinder]:
    """One MuJoCo wall per constraint row ψᵢ: a Plane, each plane of a PlaneSet, an outside Sphere or Cylinder.

    Raises
    ------
    ModelError
        For a surface MuJoCo cannot represent, naming it and why: the inside of a sphere (a bowl) or of a
        cylinder (a bore), and a custom surface.
    """
    if surface is None:
        return []
    if isinstance(surface, Plane):
        return [surface]
    if isinstance(surface, PlaneSet):
        return list(surface.planes)
    if isinstance(surface, (Sphere, Cylinder)) and surface.sign > 0:
        return [surface]
    if isinstance(surface, (Sphere, Cylinder)):
        what = "sphere with the robot inside (a bowl)" if isinstance(surface, Sphere) else \
            "cylinder with the robot inside (a bore)"
        raise ModelError(f"the MuJoCo plant cannot represent a {what}: MuJoCo's primitive geoms are solids that "
                         f"collide from outside, and a mesh collides as its convex hull (a solid), so the tip "
                         f"would be expelled from the hollow; use plant.type rigid or compliant for "
                         f"{surface.describe()}")
    if isinstance(surface, CustomSurface):
        raise ModelError(f"the MuJoCo plant cannot represent a custom surface ({surface.target}): MuJoCo collides "
                         f"geoms, not a function ψ(x); use plant.type rigid or compliant")
    raise ModelError(f"the MuJoCo plant supports planes, and spheres and cylinders with the robot outside, not "
                     f"{surface.describe()}")


def kelvin_voigt_contact(stiffness: float, damping: float, friction_damping: float, diag_approx: float,
                         impedance: float = KV_IMPEDANCE, impratio: float = KV_IMPRATIO
                         ) -> tuple[list[float], list[float], list[float]]:
    """MuJoCo contact parameters that make a tip–wall pair the spring–damper wall k, c of the compliant plant.

    MuJoCo's contact force on a constraint row in the interior of the friction cone is
    f = R⁻¹(a_ref − a) with a_ref = −B v − K d r (``efc_aref``), R = (1 − d)/d · Â (``efc_R``,
    Â = ``efc_diagA``, the compiler's estimate of A at ``qpos0``), i.e.

        f = −(K d/R) r − (B/R) v − (1/R) a                                       (MuJoCo's soft constraint)

    a spring K d/R, a damper B/R and an inertance 1/R acting on the constraint coordinate (r the
    signed distance minus the margin, v, a its rates). With the direct solref format
    (−s₀, −s₁), K = s₀/d², B = s₁/d (``mj_makeImpedance``), and a constant impedance d
    (solimp d₀ = d_width = d), so

        s₀ = k (1 − d) Â,   s₁ = c (1 − d) Â   give   K d/R = k,   B/R = c   exactly,

    whatever d; a small d makes the inertance 1/R = d/((1 − d)Â) negligible against the robot's
    mass along the normal (the wall is then the compliant plant's Kelvin–Voigt element; at d → 1 the
    inertance dominates and MuJoCo's contact is the mass-independent reference dynamics instead).
    The friction rows (elliptic cone, no position term) get f_t = −c_f v_t − (1/R_t) a_t inside the
    cone, R_t = R/impratio, so s₁ᶠ = c_f (1 − d) Â / impratio gives the viscous core c_f, and the
    cone caps ‖f_t‖ ≤ μ f_n: regularised Coulomb friction sliding above ‖v_t‖ = μλ/c_f.

    Parameters
    ----------
    stiffness, damping
        k (N/m) and c (N·s/m) of the wall.
    friction_damping
        c_f (N·s/m), the slope of the friction force below the slip speed.
    diag_approx
        Â (1/kg), MuJoCo's ``efc_diagA`` of the pair (the tip body's translational
        ``body_invweight0``).
    impedance, impratio
        d and MuJoCo's ``impratio``.

    Returns
    -------
    solref, solreffriction, solimp
        For the pair (direct format; MuJoCo's ``opt.impratio`` must be ``impratio``).
    """
    scale = (1.0 - impedance) * diag_approx
    return ([-stiffness * scale, -damping * scale], [-1.0, -friction_damping * scale / impratio],
            [impedance, impedance, 0.001, 0.5, 2.0])


def _pin_joint_index(robot: RobotModel) -> dict[str, int]:
    m = robot.model
    return {m.names[i]: i for i in range(1, m.njoints)}


def _lock_joints(mujoco: Any, spec: Any, robot: RobotModel) -> None:
    """The robot's locked joints (model/robot.py, ``locked_joints``) removed from MuJoCo's model too.

    Each locked joint's body is moved to where the joint's value puts it (a slide: along the axis; a
    hinge: about the axis through the joint's anchor) and the joint deleted, with the equality
    constraints (URDF ``mimic``) that name a locked joint; the body then is static, so its mass is
    Pinocchio's (lumped into the parent by ``buildReducedModel``), as for fixed URDF joints.
    """
    locked = robot.locked_joints
    if not locked:
        return
    for eq in list(spec.equalities):
        if eq.name1 in locked or eq.name2 in locked:
            spec.delete(eq)
    for js in list(spec.joints):
        if js.name not in locked:
            continue
        v = float(locked[js.name])
        body = js.parent
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, np.asarray(body.quat, dtype=float))
        R = R.reshape(3, 3)
        axis = np.asarray(js.axis, dtype=float)
        axis = axis / np.linalg.norm(axis)
        if js.type == mujoco.mjtJoint.mjJNT_SLIDE:
            body.pos = np.asarray(body.pos, dtype=float) + R @ axis * v
        elif js.type == mujoco.mjtJoint.mjJNT_HINGE:
            qj = np.zeros(4)
            mujoco.mju_axisAngle2Quat(qj, axis, v)
            Rj = np.zeros(9)
            mujoco.mju_quat2Mat(Rj, qj)
            anchor = np.asarray(js.pos, dtype=float)
            body.pos = np.asarray(body.pos, dtype=float) + R @ (anchor - Rj.reshape(3, 3) @ anchor)
            qb = np.zeros(4)
            mujoco.mju_mulQuat(qb, np.asarray(body.quat, dtype=float), qj)
            body.quat = qb
        else:
            raise ModelError(f"{robot.name}: locked joint {js.name!r} is neither a hinge nor a slide in MuJoCo")
        spec.delete(js)


def build_mujoco_model(
    robot: RobotModel,
    surface: Surface | None,
    *,
    h: float = 1e-3,
    tip_radius: float = 0.005,
    frictionloss: bool = False,
    friction: float = 0.0,
    solref: Sequence[float] = DEFAULT_SOLREF,
    solimp: Sequence[float] = DEFAULT_SOLIMP,
    integrator: str = "implicitfast",
    friction_solref: Sequence[float] | None = None,
    stiffness: float | None = None,
    damping: float = 5e3,
    friction_damping: float | None = None,
) -> tuple["_mj.MjModel", np.ndarray]:
    """Compile the MuJoCo model of ``robot`` (its URDF, its parameters) against ``surface``.

    Parameters
    ----------
    robot
        The plant's robot model; ``robot.source`` must be the URDF it was built from.
    surface
        The wall (``Plane``, or ``Sphere`` with the robot outside); ``None`` for free space.
    h
        MuJoCo timestep (s).
    tip_radius
        Radius r of the rounded tool tip (m), centred on the contact frame.
    frictionloss
        Carry the robot's Coulomb friction over as MuJoCo ``frictionloss`` (MuJoCo's dry friction).
    friction
        Contact Coulomb coefficient μ (0: frictionless contact, ``condim`` 1).
    solref, solimp
        MuJoCo contact parameters of the tip–wall pair for the stiff wall (module docstring); ``solref``
        is also the joints' ``solref_friction`` (``frictionloss``).
    integrator
        ``"implicitfast"`` or ``"RK4"``.
    friction_solref
        solref of the stiff wall's friction directions (``None``: ``solref``).
    stiffness
        k (N/m): a Kelvin–Voigt wall of stiffness k instead of the stiff wall (:func:`kelvin_voigt_contact`;
        ``solref``, ``solimp`` and ``friction_solref`` then do not apply to the pair).
    damping
        c (N·s/m) of the Kelvin–Voigt wall (default 5000: the scenario's and the compliant plant's).
    friction_damping
        c_f (N·s/m) of the Kelvin–Voigt wall's friction (``None``: c).

    Returns
    -------
    model, qpos_address
        The compiled ``MjModel`` and, for Pinocchio's joint order, each joint's ``qpos``/``qvel``
        address in MuJoCo.

    Raises
    ------
    DependencyError
        MuJoCo is not installed.
    ModelError
        No URDF, a joint MuJoCo does not see as a hinge, an unsupported surface, a bad parameter.
    """
    mujoco = import_mujoco()
    if integrator not in INTEGRATORS:
        raise ModelError(f"MuJoCo integrator {integrator!r} is not supported; choose one of {list(INTEGRATORS)}")
    if not h > 0:
        raise ModelError(f"MuJoCo timestep h must be positive (got {h})")
    if not tip_radius > 0:
        raise ModelError(f"tool-tip radius must be positive (got {tip_radius})")
    if friction < 0:
        raise ModelError(f"contact friction coefficient must be ≥ 0 (got {friction})")
    if stiffness is not None:
        c_f = damping if friction_damping is None else friction_damping
        for name, value, ok in (("stiffness", stiffness, stiffness > 0), ("damping", damping, damping >= 0),
                                ("friction_damping", c_f, c_f > 0 or friction == 0)):
            if not (np.isfinite(value) and ok):
                need = "> 0" if name == "stiffness" else "≥ 0"
                raise ModelError(f"Kelvin–Voigt wall: {name} = {value} is out of range ({need}; "
                                 f"friction_damping > 0 when friction > 0)")
    src = Path(robot.source) if robot.source else None
    if src is None or src.suffix.lower() != ".urdf" or not src.is_file():
        raise ModelError(f"{robot.name}: the MuJoCo plant loads the robot's URDF, but the model's source "
                         f"{robot.source!r} is not a URDF file")
    try:
        spec = mujoco.MjSpec.from_file(str(src))
    except Exception as exc:  # MuJoCo raises ValueError on parse errors
        raise ModelError(f"MuJoCo cannot load {src}: {exc}") from exc

    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.fusestatic = True
    spec.compiler.discardvisual = False  # (the URDF default is True: it would drop the contact-free tip in free space)
    for g in list(spec.geoms):  # visual/collision geometry of the URDF: no mass, no contact, no mesh files
        spec.delete(g)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    _lock_joints(mujoco, spec, robot)

    pm = robot.model
    pin_index = _pin_joint_index(robot)
    seen: set[str] = set()
    body_of_joint: dict[int, Any] = {}
    for b in spec.bodies:
        if b.name == "world":
            continue
        joints = list(b.joints)
        if not joints:  # static: lumped into its moving parent by Pinocchio already
            b.mass = 0.0
            b.ipos = [0.0, 0.0, 0.0]
            b.inertia = [0.0, 0.0, 0.0]
            b.fullinertia = [np.nan] * 6
            b.explicitinertial = False
            continue
        if len(joints) > 1:
            raise ModelError(f"{robot.name}: MuJoCo body {b.name!r} has {len(joints)} joints; one expected")
        js = joints[0]
        if js.name not in pin_index:
            raise ModelError(f"{robot.name}: MuJoCo joint {js.name!r} is not in the Pinocchio model "
                             f"({list(pin_index)})")
        if js.type != mujoco.mjtJoint.mjJNT_HINGE:
            raise ModelError(f"{robot.name}: joint {js.name!r} is not a hinge in MuJoCo")
        i = pin_index[js.name]
        seen.add(js.name)
        body_of_joint[i] = b
        Y = pm.inertias[i]
        I = np.asarray(Y.inertia, dtype=float)
        b.mass = float(Y.mass)
        b.ipos = np.asarray(Y.lever, dtype=float)
        b.fullinertia = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
        b.explicitinertial = True
        iv = pm.joints[i].idx_v
        js.armature = float(pm.armature[iv])
        js.damping = [float(robot.damping[iv]), 0.0, 0.0]
        js.frictionloss = float(robot.coulomb_friction[iv]) if frictionloss else 0.0
        js.solref_friction = [float(solref[0]), float(solref[1])]
    missing = sorted(set(pin_index) - seen)
    if missing:
        raise ModelError(f"{robot.name}: joints {missing} of the Pinocchio model are missing in MuJoCo's model")

    spec.option.timestep = float(h)
    spec.option.gravity = np.asarray(pm.gravity.linear, dtype=float)
    spec.option.integrator = (mujoco.mjtIntegrator.mjINT_IMPLICITFAST if integrator == "implicitfast"
                              else mujoco.mjtIntegrator.mjINT_RK4)
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC

    # tool tip: a sphere centred on the contact frame, on the body of the frame's parent joint
    frame = pm.frames[robot.frame_id]
    if frame.parentJoint == 0:
        raise ModelError(f"{robot.name}: contact frame {robot.contact_frame!r} is fixed to the world")
    tip = body_of_joint[frame.parentJoint].add_geom()
    tip.name = _TIP
    tip.type = mujoco.mjtGeom.mjGEOM_SPHERE
    tip.size = [float(tip_radius), 0.0, 0.0]
    tip.pos = np.asarray(frame.placement.translation, dtype=float)
    tip.contype = 0
    tip.conaffinity = 0

    mu = float(friction)
    for i, wall_surface in enumerate(_walls(surface)):
        wall = spec.worldbody.add_geom()
        wall.name = f"{_WALL}{i}"
        wall.contype = 0
        wall.conaffinity = 0
        if isinstance(wall_surface, Plane):
            n = wall_surface.normal
            wall.type = mujoco.mjtGeom.mjGEOM_PLANE
            wall.size = [0.0, 0.0, 0.05]  # infinite plane
            wall.pos = wall_surface.point - tip_radius * n
            quat = np.zeros(4)
            mujoco.mju_quatZ2Vec(quat, n)  # the plane's local +z is the free side
            wall.quat = quat
        elif isinstance(wall_surface, Cylinder):  # robot outside: a long capsule, the tip only meets its side
            if wall_surface.radius <= tip_radius:
                raise ModelError(f"cylinder surface radius {wall_surface.radius} m must exceed the tool-tip radius "
                                 f"{tip_radius} m")
            wall.type = mujoco.mjtGeom.mjGEOM_CAPSULE
            wall.size = [wall_surface.radius - tip_radius, CYLINDER_HALF_LENGTH, 0.0]
            wall.pos = wall_surface.point
            quat = np.zeros(4)
            mujoco.mju_quatZ2Vec(quat, wall_surface.axis)  # the capsule's local z is its axis
            wall.quat = quat
        else:  # Sphere, robot outside
            if wall_surface.radius <= tip_radius:
                raise ModelError(f"sphere surface radius {wall_surface.radius} m must exceed the tool-tip radius "
                                 f"{tip_radius} m")
            wall.type = mujoco.mjtGeom.mjGEOM_SPHERE
            wall.size = [wall_surface.radius - tip_radius, 0.0, 0.0]
            wall.pos = wall_surface.center
        spec.add_pair(name=f"forcectl_contact{i}", geomname1=_TIP, geomname2=wall.name,
                      condim=3 if mu > 0 else 1, friction=[mu, mu, 0.0, 0.0, 0.0], margin=CONTACT_MARGIN,
                      solref=[float(solref[0]), float(solref[1])], solimp=[float(x) for x in solimp],
                      solreffriction=[0.0, 0.0] if friction_solref is None else [float(v) for v in friction_solref])
    try:
        model = spec.compile()
    except Exception as exc:
        raise ModelError(f"MuJoCo cannot compile the model of {robot.name}: {exc}") from exc
    if stiffness is not None and model.npair:
        # Â of the pair (efc_diagA) is the tip body's translational invweight0, which the compiler computes
        # from the masses: the direct solref is set on the compiled model (runtime parameters)
        tip_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, _TIP)
        A_hat = float(model.body_invweight0[model.geom_bodyid[tip_id], 0])
        kv_ref, kv_fric, kv_imp = kelvin_voigt_contact(float(stiffness), float(damping),
                                                       float(damping if friction_damping is None else friction_damping),
                                                       A_hat)
        model.pair_solref[:] = kv_ref
        model.pair_solreffriction[:] = kv_fric
        model.pair_solimp[:] = kv_imp
        model.opt.impratio = KV_IMPRATIO
    adr = np.empty(robot.n, dtype=int)
    for name, i in pin_index.items():
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        adr[pm.joints[i].idx_q] = model.jnt_qposadr[jid]
    if not np.array_equal(np.sort(adr), np.arange(robot.n)) or model.nq != robot.n or model.nv != robot.n:
        raise ModelError(f"{robot.name}: MuJoCo's joints ({model.nq}) do not map one-to-one onto the model's "
                         f"{robot.n}")
    return model, adr


class MujocoContactPlant:
    """The manipulator and its wall simulated by MuJoCo (module docstring), torque held over ``dt``.

    Parameters
    ----------
    robot
        The plant's own robot model (loaded from a URDF; its inertias, armature, D, F_c are used).
    constraint
        The plant's constraint (built on ``robot``); its surface becomes the wall. ``None`` for a
        robot in free space.
    q0, qdot0
        Initial state (on the surface, or at a home pose in free space).
    h
        MuJoCo timestep (s); ``dt`` of :meth:`step` must be a whole multiple of it.
    coulomb
        Apply the robot's Coulomb friction F_c, unmodelled by the controller.
    coulomb_model
        ``"tanh"`` (default): −F_c·tanh(q̇/v_ε) added to the applied torque at every MuJoCo step, as
        in the rigid and compliant plants; ``"frictionloss"``: MuJoCo's dry-friction constraint.
    coulomb_velocity
        v_ε (rad/s) of the tanh law.
    tip_radius
        Radius of the rounded tool tip (m).
    friction
        Contact Coulomb coefficient μ (0: frictionless).
    solref, solimp
        Contact parameters (defaults :data:`DEFAULT_SOLREF`, :data:`DEFAULT_SOLIMP`).
    integrator
        ``"implicitfast"`` (default) or ``"RK4"``.
    friction_solref
        solref of the friction directions (``None``: the contact's ``solref``, stiff stiction; a
        longer time constant regularises stick–slip, see the module docstring).
    stiffness
        k (N/m): simulate a Kelvin–Voigt wall (k, ``damping``, ``friction_damping``) like the compliant
        plant's instead of the stiff wall (``None``, default); ``solref``, ``solimp`` and
        ``friction_solref`` then do not apply to the contact (module docstring).
    damping
        c (N·s/m) of the Kelvin–Voigt wall (default 5000: the scenario's and the compliant plant's).
    friction_damping
        c_f (N·s/m): slope of the Kelvin–Voigt wall's friction below the slip speed μλ/c_f
        (``None``: ``damping``, MuJoCo's convention of friction rows sharing the contact's solref).
    tau0
        Torque held before the first :meth:`step` (what the measurement at t0 sees).
    t0
        Initial time (s).
    check_tolerance
        Construction check: MuJoCo's contact point and mass matrix must agree with Pinocchio's at
        q0 within this tolerance (m, kg·m²), else :class:`ModelError` (a URDF the two parse
        differently).

    Raises
    ------
    ModelError
        A bad parameter, a URDF MuJoCo and Pinocchio read differently, or a Kelvin–Voigt wall whose
        explicit step would be unstable at q0 (:meth:`kelvin_voigt_step_ratios` ≥ 1).

    Notes
    -----
    Events: ``contact_lost`` when the tip has left the wall (no pushing contact) by more than
    :data:`SEPARATION_EVENT` = 1 µm, ``contact_made`` when it pushes on the wall again; checked at
    every MuJoCo step, stamped with the time of the state at which MuJoCo evaluated the contact.
    """

    name = "mujoco"

    def __init__(
        self,
        robot: RobotModel,
        constraint: Constraint | None,
        q0: np.ndarray,
        qdot0: np.ndarray | None = None,
        *,
        h: float = 1e-3,
        coulomb: bool = False,
        coulomb_model: str = "tanh",
        coulomb_velocity: float = 1e-3,
        tip_radius: float = 0.005,
        friction: float = 0.0,
        solref: Sequence[float] = DEFAULT_SOLREF,
        solimp: Sequence[float] = DEFAULT_SOLIMP,
        integrator: str = "implicitfast",
        friction_solref: Sequence[float] | None = None,
        stiffness: float | None = None,
        damping: float = 5e3,
        friction_damping: float | None = None,
        tau0: np.ndarray | None = None,
        t0: float = 0.0,
        check_tolerance: float = 1e-9,
    ) -> None:
        self._mj = mujoco = import_mujoco()
        if constraint is not None and constraint.robot is not robot:
            raise ModelError("the plant's constraint must be built on the plant's own robot model")
        self.robot = robot
        self.constraint = constraint
        self.surface = constraint.surface if constraint is not None else None
        self.n = robot.n
        self.m = constraint.m if constraint is not None else 0
        self.h = float(h)
        self.tip_radius = float(tip_radius)
        if coulomb_model not in ("tanh", "frictionloss"):
            raise ModelError(f"coulomb_model must be 'tanh' or 'frictionloss' (got {coulomb_model!r})")
        if not coulomb_velocity > 0:
            raise ModelError(f"coulomb_velocity must be positive (got {coulomb_velocity})")
        #: F_c of the tanh law (None: no Coulomb friction, or MuJoCo's frictionloss)
        self._Fc = robot.coulomb_friction.copy() if coulomb and coulomb_model == "tanh" else None
        self._veps = float(coulomb_velocity)
        self.model, self._adr = build_mujoco_model(
            robot, self.surface, h=h, tip_radius=tip_radius,
            frictionloss=coulomb and coulomb_model == "frictionloss", friction=friction,
            solref=solref, solimp=solimp, integrator=integrator, friction_solref=friction_solref,
            stiffness=stiffness, damping=damping, friction_damping=friction_damping)
        self.friction = float(friction)
        #: Kelvin–Voigt wall (k, c, c_f) in N/m, N·s/m, N·s/m; None for the stiff wall
        self.kelvin_voigt: tuple[float, float, float] | None = (
            None if stiffness is None else
            (float(stiffness), float(damping), float(damping if friction_damping is None else friction_damping)))
        self.data = mujoco.MjData(self.model)
        self._tip = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, _TIP)
        #: MuJoCo geom id of the wall of constraint row i
        self._walls = {mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"{_WALL}{i}"): i
                       for i in range(len(_walls(self.surface)))}
        self._f6 = np.zeros(6)
        self.t = float(t0)
        self.data.time = self.t
        q0 = np.asarray(q0, dtype=float).reshape(self.n)
        self.data.qpos[self._adr] = q0
        self.data.qvel[self._adr] = 0.0 if qdot0 is None else np.asarray(qdot0, dtype=float).reshape(self.n)
        self.tau = np.zeros(self.n) if tau0 is None else np.array(tau0, dtype=float).reshape(self.n)
        self._apply()
        self.events: list[PlantEvent] = []
        self.lam = np.zeros(self.m)
        self._force = np.zeros(3)
        self._ncon = 0
        mujoco.mj_forward(self.model, self.data)
        self._check(q0, check_tolerance)
        if self.kelvin_voigt is not None and self.surface is not None:
            ratios = self.kelvin_voigt_step_ratios(q0)
            worst = max(ratios.values())
            if worst >= 1.0:
                k, c, c_f = self.kelvin_voigt
                listed = ", ".join(f"{name} {value:.2f}" for name, value in ratios.items())
                raise ModelError(
                    f"Kelvin–Voigt wall (k = {k:g} N/m, c = {c:g} N·s/m, c_f = {c_f:g} N·s/m): MuJoCo's step "
                    f"h = {self.h:g} s is too long for it at q0 (MuJoCo integrates the contact force explicitly; "
                    f"step ratios {listed} must be < 1): use h ≤ {0.9 * self.h / worst:.2g} s or a softer wall")
        self._read()
        self._touching = self._touching_now()

    # ------------------------------------------------------------------ checks
    def _check(self, q0: np.ndarray, tol: float) -> None:
        """MuJoCo and Pinocchio must agree on x(q0) and H(q0) (same URDF, same parameters)."""
        x_mj = self.data.geom_xpos[self._tip]
        x_pin = self.robot.contact_point(q0)
        if np.abs(x_mj - x_pin).max() > tol:
            raise ModelError(f"{self.robot.name}: MuJoCo places the contact point at {np.round(x_mj, 9).tolist()} m, "
                             f"Pinocchio at {np.round(x_pin, 9).tolist()} m (q0 = {np.round(q0, 6).tolist()})")
        H = self.mass_matrix()
        H_pin = self.robot.inertia(q0)
        err = float(np.abs(H - H_pin).max())
        if err > tol * max(1.0, float(np.abs(H_pin).max())):
            raise ModelError(f"{self.robot.name}: MuJoCo's mass matrix differs from Pinocchio's by {err:.3g} kg·m² "
                             f"at q0: the inertias were not carried over")

    def kelvin_voigt_step_ratios(self, q: np.ndarray) -> dict[str, float]:
        """How close MuJoCo's explicit step is to the stability limit of the Kelvin–Voigt wall at pose ``q``.

        MuJoCo computes the contact force from (q, v) at the start of the step, then integrates by
        semi-implicit Euler. For one mode of mass m, stiffness k and damping c this is stable iff
        h c/m < 2 and h² k/m + 2 h c/m < 4. With A = J_x H⁻¹ J_xᵀ (contact-space inverse inertia, m⁻¹
        along a direction) the ratios are

            normal   = (h² k + 2 h c)·a_n / 4,    a_n = nᵀ A n            (n: the wall normal at x(q))
            friction = h c_f · λ_max(P A P) / 2,  P = I − n nᵀ            (μ > 0 only)

        each < 1 for stability, evaluated for every wall (the worst is returned). A check at one
        pose (the plant checks q0), not a guarantee along the motion; the contact's inertance 1/R
        (which only adds mass) is left out.

        Returns
        -------
        dict
            ``{"normal": ..., "friction": ...}`` (``friction`` only with μ > 0); empty without a
            Kelvin–Voigt wall or a surface.
        """
        if self.kelvin_voigt is None or self.surface is None:
            return {}
        k, c, c_f = self.kelvin_voigt
        q = np.asarray(q, dtype=float).reshape(self.n)
        J = self.robot.contact_jacobian(q)
        A = J @ self.robot.inertia_inverse(q) @ J.T
        x = self.robot.contact_point(q)
        out = {"normal": 0.0} | ({"friction": 0.0} if self.friction > 0 else {})
        for g in np.atleast_2d(self.surface.gradient(x)):
            n = g / np.linalg.norm(g)
            out["normal"] = max(out["normal"], (self.h ** 2 * k + 2.0 * self.h * c) * float(n @ A @ n) / 4.0)
            if self.friction > 0:
                P = np.eye(3) - np.outer(n, n)
                out["friction"] = max(out["friction"], self.h * c_f * float(np.linalg.eigvalsh(P @ A @ P)[-1]) / 2.0)
        return out

    def wall_parameters(self) -> dict[str, float]:
        """The wall MuJoCo simulates, in physical units, from the compiled pair (first wall) at zero penetration.

        From f = −(K d/R) r − (B/R) v − (1/R) a (:func:`kelvin_voigt_contact`): ``stiffness`` K d/R (N/m,
        the static stiffness of either wall: the stiff wall's at its impedance d₀), ``damping`` B/R
        (N·s/m; a damper only where the inertance is negligible), ``inertance`` 1/R (kg) of the normal
        row and, with friction, ``friction_damping`` B_t/R_t and ``friction_inertance`` 1/R_t.
        """
        mj, m = self._mj, self.model
        if not m.npair:
            return {}
        tip_id = mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, _TIP)
        A_hat = float(m.body_invweight0[m.geom_bodyid[tip_id], 0])
        ref, fref, imp = m.pair_solref[0], m.pair_solreffriction[0], m.pair_solimp[0]
        d, dw = float(min(max(imp[0], 1e-4), 0.9999)), float(min(max(imp[1], 1e-4), 0.9999))

        def kb(r: np.ndarray) -> tuple[float, float]:
            if r[0] > 0:  # standard (timeconst, dampratio), refsafe as MuJoCo applies it
                tc = max(float(r[0]), 2.0 * m.opt.timestep)
                return 1.0 / (dw * dw * tc * tc * float(r[1]) ** 2), 2.0 / (dw * tc)
            return -float(r[0]) / (dw * dw), -float(r[1]) / dw

        R = (1.0 - d) / d * A_hat
        K, B = kb(ref)
        out = {"stiffness": K * d / R, "damping": B / R, "inertance": 1.0 / R}
        if m.pair_dim[0] > 1:
            R_t = R / m.opt.impratio
            B_t = kb(fref if (fref[0] or fref[1]) else ref)[1]
            out |= {"friction_damping": B_t / R_t, "friction_inertance": 1.0 / R_t}
        return out

    def mass_matrix(self) -> np.ndarray:
        """MuJoCo's dense H(q) at the current state, in Pinocchio's joint order (armature included).

        Uses ``mj_fullM`` on the sparse ``d.M`` (MuJoCo ≥ 4; needs a forward pass at this state).
        """
        M = np.zeros((self.model.nv, self.model.nv))
        self._mj.mj_fullM(self.model, self.data, M)
        a = self._adr
        return M[np.ix_(a, a)]

    def bias_forces(self) -> np.ndarray:
        """MuJoCo's ``qfrc_bias`` = C(q,q̇)q̇ + g(q) at the current state, Pinocchio's joint order."""
        return np.array(self.data.qfrc_bias[self._adr])

    def set_state(self, q: np.ndarray, qdot: np.ndarray) -> None:
        """Put the plant at (q, q̇) with the held torque and evaluate (for analysis and tests)."""
        self.data.qpos[self._adr] = q
        self.data.qvel[self._adr] = qdot
        self._mj.mj_forward(self.model, self.data)
        self._read()

    # ------------------------------------------------------------------ simulation
    def _contact(self) -> tuple[np.ndarray, np.ndarray, int]:
        """From MuJoCo's contacts: λ (normal force of each wall row, ≥ 0), the total force the robot
        exerts on the walls (world frame) and the number of tip–wall contacts."""
        d, f6 = self.data, self._f6
        lam = np.zeros(self.m)
        total = np.zeros(3)
        count = 0
        for k in range(d.ncon):
            c = d.contact[k]
            if c.exclude != 0 or c.efc_address < 0:
                continue
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            if g1 == self._tip and g2 in self._walls:
                row, sign = self._walls[g2], 1.0
            elif g2 == self._tip and g1 in self._walls:
                row, sign = self._walls[g1], -1.0
            else:
                continue
            self._mj.mj_contactForce(self.model, d, k, f6)
            # contact frame rows: the normal (from geom1 to geom2) and two tangents; f6[:3] is the
            # force geom1 exerts on geom2 in that frame, f6[0] ≥ 0 its normal component
            total += sign * (c.frame.reshape(3, 3).T @ f6[:3])
            lam[row] += f6[0]
            count += 1
        return lam, total, count

    def _read(self) -> None:
        d = self.data
        self.q = np.array(d.qpos[self._adr])
        self.qdot = np.array(d.qvel[self._adr])
        self._x = np.array(d.geom_xpos[self._tip])
        if self.surface is not None:
            self._phi = self.surface.value(self._x)
            self.lam, self._force, self._ncon = self._contact()
        else:
            self._phi = np.zeros(0)
            self._force = np.zeros(3)
            self._ncon = 0

    def _touching_now(self) -> bool:
        """In contact: every wall row pushes back (λᵢ > 0)."""
        return self._ncon > 0 and bool(np.all(self.lam > 0.0))

    def _update_touching(self, t: float) -> None:
        """Log ``contact_made`` when the wall pushes back again after a logged loss, ``contact_lost``
        when the tip is off the wall by more than :data:`SEPARATION_EVENT` (hysteresis)."""
        touching = self._touching_now()
        if touching == self._touching:
            return
        phi = self.surface.value(np.array(self.data.geom_xpos[self._tip]))
        if touching:
            self.events.append(PlantEvent(t, "contact_made", f"tool tip touches the wall, "
                                          f"λ = {np.round(self.lam, 4).tolist()} N, φ = {np.round(phi, 9).tolist()} m"))
            self._touching = True
        elif float(phi.min()) > SEPARATION_EVENT:
            self.events.append(PlantEvent(t, "contact_lost", f"tool tip left the wall: φ = "
                                          f"{np.round(phi, 9).tolist()} m > {SEPARATION_EVENT:g} m, λ = 0"))
            self._touching = False

    def _apply(self) -> None:
        """``qfrc_applied`` = τ, minus F_c·tanh(q̇/v_ε) at the current velocity when the tanh
        Coulomb law is on (held over one MuJoCo step)."""
        d, adr = self.data, self._adr
        if self._Fc is None:
            d.qfrc_applied[adr] = self.tau
        else:
            d.qfrc_applied[adr] = self.tau - self._Fc * np.tanh(d.qvel[adr] / self._veps)

    def step(self, tau: np.ndarray, dt: float) -> None:
        """Hold τ over [t, t + dt); dt must be a whole number of MuJoCo steps h."""
        nsteps = substeps(dt, self.h)
        mj, m, d = self._mj, self.model, self.data
        self.tau = np.array(tau, dtype=float).reshape(self.n)
        for j in range(nsteps):
            self._apply()
            mj.mj_step(m, d)
            if not np.all(np.isfinite(d.qvel)):
                break
            if j > 0 and self.surface is not None:
                # mj_step's forward pass evaluated the contact at the state of t + j h (the state
                # the previous step reached; approximately so for RK4, whose last stage is
                # evaluated at a predicted state): track loss/re-contact at MuJoCo's resolution
                self.lam, _, self._ncon = self._contact()
                self._update_touching(self.t + j * self.h)
        self.t += nsteps * self.h
        d.time = self.t
        self._apply()
        mj.mj_forward(m, d)  # contact force and λ at the current state with the held torque
        self._read()
        if self.surface is not None:
            self._update_touching(self.t)

    def measure(self) -> Measurement:
        """Exact joint positions and normal force λ (sensor models are applied by the loop)."""
        return Measurement(q=self.q.copy(), force=self.lam.copy())

    def truth(self) -> PlantState:
        """q, q̇, λ ≥ 0, φ = ψ(x) (signed distance of the tip point to the surface), x, and the force
        vector the robot exerts on the surface (world frame, from MuJoCo).

        ``extra["drift"]`` is the deepest penetration max(0, −φ) (m): what the loop's ``max_drift``
        bounds on this unilateral plant (being away from the wall, e.g. during an approach, is not a
        drift); ``extra["contacts"]`` the number of active tip–wall contacts.
        """
        pen = float(max(0.0, -float(self._phi.min()))) if self._phi.size else 0.0
        return PlantState(t=self.t, q=self.q, qdot=self.qdot, lam=self.lam, phi=self._phi, x=self._x,
                          force=self._force, extra={"drift": pen, "penetration": pen, "contacts": float(self._ncon)})
