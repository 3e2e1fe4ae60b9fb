# Franka Research 3 (FR3, 7 revolute joints) from the URDF beside this file (fr3.urdf): its kinematics,
# link masses and inertias, joint position limits and effort limits (87 x4, 12 x3 N m) are Franka
# Robotics' franka_description (robots/fr3) as its xacro expands them (the URDF the franka-sim 1.1.7
# package serves to libfranka). Everything below that a URDF does not hold is an ASSUMPTION of this
# file (E = estimate), not an identified FR3 value. The ball-tipped probe of fr3.urdf (contact frame
# fr3_tcp, 0.110 m beyond the flange) is an assumption too: put your tool there.
#
# On the robot (forcectl deploy --robot franka://HOST) the FR3's own controller adds gravity
# compensation with its own model, so the adapter sends tau - g(q) with libfranka's g (docs/franka.md).
name: fr3
urdf: fr3.urdf
contact_frame: fr3_tcp
# reflected motor inertia J_m N^2, kg m^2 (the URDF has none; Franka publishes none): harmonic drives
# N ~ 100 with rotors of ~2e-5 kg m^2. 0.2 on every joint also keeps franka-sim's joint-impedance servo
# (KD = 200-450 N m s/rad, explicit at 1 ms) stable on this model (it chatters at 0.1)             (E)
armature: [0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2]
# viscous friction D, N m s/rad (the URDF's 0.003 is negligible; the FCI does not expose it)     (E)
damping: [1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5]
# Coulomb friction, N m: plants only (plant.coulomb: true), the controller does not model it      (E)
coulomb_friction: [0.8, 0.8, 0.8, 0.8, 0.5, 0.5, 0.5]
# torque limits: the URDF's effort limits (87 x4, 12 x3 N m)
# IK: the pose franka-sim starts in, the probe pointing down (-z) at about (0.54, 0, 0.20) m
branches:
  down: {seed: [0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785]}
default_branch: down
# null-space posture of the one redundant DOF (7 joints, 6-DOF pose task)
posture: [0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785]
