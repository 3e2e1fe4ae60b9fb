name: ur5-table-raster
description: >-
  Gallery, 6 joints: a UR5 polishes a table with a raster at a constant 20 N. The table is the plane
  z = 0.2 m; the raster covers 0.1 m x 0.2 m in front of the robot (5 strokes of 0.2 m along y, 25 mm
  apart along x, stopping at each corner), the probe held pointing down (reference.orientation
  constant) with the posture of the robot file in the null space. The UR5's gains from its robot file
  (K_R = 10, k_d = 150, Lambda = 20, k_f = 10), T = 7 ms, exact model, rigid contact; also runs on MuJoCo.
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
plant: {type: rigid, h: 0.001, baumgarte: 50.0, coulomb: false}
timing: {T: 0.007, t_start: 0.0, t_end: 32.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
