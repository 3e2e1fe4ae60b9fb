# Franka Emika Panda (7 revolute joints) from the URDF shipped by the Python package example-robot-data
# (pip install 'forcectl[robots]'); the URDF gives kinematics, link masses and inertias, joint limits and
# effort limits (87 / 12 N m). Everything below that a URDF does not hold is an ASSUMPTION of this file
# (E = estimate), not a measured Panda value: replace it with your robot's identified values.
name: panda
urdf: example-robot-data://panda_description/urdf/panda.urdf
# the gripper's two prismatic finger joints are locked closed (0 m); their links' inertia is lumped into
# the hand. Contact point: the URDF's TCP between the finger tips (0.1034 m beyond the hand flange), tool
# axis its z axis
locked_joints: {panda_finger_joint1: 0.0, panda_finger_joint2: 0.0}
contact_frame: panda_hand_tcp
# reflected motor inertia, kg m^2 (the URDF has none)                                             (E)
armature: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
# viscous friction D, N m s/rad (the URDF's 0.003 is negligible)                                  (E)
damping: [1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5]
# Coulomb friction, N m: plants only (plant.coulomb: true), the controller does not model it      (E)
coulomb_friction: [0.8, 0.8, 0.8, 0.8, 0.5, 0.5, 0.5]
# torque limits: the URDF's effort limits (87 x4, 12 x3 N m)
# IK: Franka's "ready" pose, hand pointing down (-z) at (0.307, 0, 0.487) m
branches:
  ready: {seed: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]}
default_branch: ready
# null-space posture of the one redundant DOF (7 joints, 6-DOF pose task): the ready pose
posture: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
# controller defaults at T = 7 ms: lambda_min(H) ~ 0.11 kg m^2, so k_d lambda_min(H) = 16 > K_R = 10;
# T (k_d + Lambda) = 1.19 < 2; T lambda_max(H^-1 (K_R + D)) ~ 0.7 < 2
gains: {Lambda: 20.0, K_R: 10.0, k_d: 150.0, k_f: 10.0, xi: 0.001, beta: 10.0}
