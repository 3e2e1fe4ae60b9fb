# Universal Robots UR5 (6 revolute joints) from the URDF shipped by the Python package
# example-robot-data (pip install 'forcectl[robots]'); the URDF gives kinematics, link masses and
# inertias, joint limits (±2π, elbow ±π) and effort limits (150 / 28 N m). Everything below that a URDF
# does not hold is an ASSUMPTION of this file (E = estimate), not a measured UR5 value: replace it
# with your robot's identified values where you have them.
name: ur5
urdf: example-robot-data://ur_description/urdf/ur5_robot.urdf
# contact point: a rigid, massless probe 0.10 m along the flange's z axis (tool0); its tip is the contact
# point and its z axis the tool axis that the joint reference holds (E: your tool goes here)
contact_frame: tool0
tool: {name: tool_tip, translation: [0.0, 0.0, 0.10], rpy: [0.0, 0.0, 0.0]}
# reflected motor inertia J_m N^2, kg m^2: harmonic drives N ~ 100; rotor ~3e-5 (base, shoulder, elbow)
# and ~1e-5 kg m^2 (wrists)                                                                      (E)
armature: [0.3, 0.3, 0.3, 0.1, 0.1, 0.1]
# viscous friction D, N m s/rad (the URDF has 0)                                                 (E)
damping: [2.0, 2.0, 2.0, 0.5, 0.5, 0.5]
# Coulomb friction, N m: plants only (plant.coulomb: true), the controller does not model it     (E)
coulomb_friction: [3.0, 3.0, 3.0, 1.0, 1.0, 1.0]
# torque limits: the URDF's effort limits (150, 150, 150, 28, 28, 28 N m)
# IK: both seeds put the probe vertical (pointing down, -z) at (0.35, 0.11, 0.31) m, in front of the robot;
# elbow_up: elbow_joint > 0 (the forearm below the upper arm), elbow_down: elbow_joint < 0
branches:
  elbow_up:   {seed: [0.0, -1.9, 1.9, -1.5708, -1.5708, 0.0], joint: elbow_joint, sign: 1}
  elbow_down: {seed: [0.0024, -0.1111, -1.8989, 0.4391, -1.5708, 0.0], joint: elbow_joint, sign: -1}
default_branch: elbow_up
# null-space posture: none given, so the seed of the branch in use (with 6 joints and the 6-DOF pose task
# no redundancy is left; the posture picks the start pose and serves reference.orientation.mode: none)
# controller defaults for this robot at T = 7 ms (used where the scenario's controller section sets none):
# lambda_min(H) ~ 0.12 kg m^2 (the wrist), so k_d lambda_min(H) = 18 > K_R = 10; T (k_d + Lambda) = 1.19 < 2;
# T lambda_max(H^-1 (K_R + D)) ~ 0.63 < 2 (at the seed)
gains: {Lambda: 20.0, K_R: 10.0, k_d: 150.0, k_f: 10.0, xi: 0.001, beta: 10.0}
