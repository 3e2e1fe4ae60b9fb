name: ur5-table-testbed
description: >-
  The ur5-table-raster task (a UR5 polishes the table z = 0.2 m with a 5-stroke raster at 20 N, probe
  held pointing down) with the test bed's imperfections of a465-testbed carried over to a second robot:
  a plant model the controller does not know (+15 % link masses and inertias, -20 % armature, +50 %
  viscous friction, the robot file's joint Coulomb friction 3 / 1 N m), a compliant table with contact
  friction, encoders quantised to 1.571e-5 rad, a force sensor with 0.2 N noise and 0.025 N resolution,
  torque limits. The model-error scenario on which the extensions beyond the paper are measured on a
  6-joint arm (docs/extensions.md).
robot: {model: ur5}
surface: {type: plane, normal: [0.0, 0.0, 1.0], point: [0.0, 0.0, 0.2]}
reference:
  t_i: 0.0
  t_f: 30.0
  path: {type: raster, start: [0.3, 0.0, 0.2], direction: [0.0, 1.0, 0.0], across: [1.0, 0.0, 0.0],
         length: 0.2, spacing: 0.025, passes: 5}
  force: {type: constant, value: 20.0}
  orientation: {mode: constant}
controller: {type: hybrid_observer}
# the table as a465-testbed's wall: k = 1e7 N/m, c = 5000 N s/m, contact friction mu = 0.1 regularised at
# 1 mm/s; joint Coulomb friction as F_c tanh(qdot / 1e-3 rad/s)
plant: {type: compliant, h: 0.0005, stiffness: 1.0e7, damping: 5000.0, friction: 0.1, friction_velocity: 0.001,
        coulomb: true, coulomb_velocity: 0.001}
timing: {T: 0.007, t_start: 0.0, t_end: 32.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
sensors:
  seed: 1
  encoder: {resolution: 1.571e-5, noise: 0.0}
  force: {noise: 0.2, resolution: 0.025, bias: 0.0, cutoff: null, delay: 0.0}
actuators: {saturate: true}
model_error:
  plant: {mass: 1.15, inertia: 1.15, com: 1.0, armature: 0.8, damping: 1.5, coulomb: 1.0}
  controller: {mass: 1.0, inertia: 1.0, com: 1.0, armature: 1.0, damping: 1.0, coulomb: 1.0}
