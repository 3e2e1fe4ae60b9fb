name: a465-raster
description: >-
  Gallery, raster: the A465 polishes a 0.1 m square of the wall at 40 N. The back-and-forth pattern of
  polishing and grinding on the wall x = 0.626 m: 5 horizontal strokes of 0.1 m, 25 mm apart, top to
  bottom, stopping at each corner, at a constant 40 N. The a465-paper gains, exact model, rigid
  contact; also runs on MuJoCo.
robot: {model: a465_3dof, branch: elbow_up}
surface: {type: plane, normal: [-1.0, 0.0, 0.0], point: [0.626, 0.0, 0.0]}
reference:
  t_i: 0.0
  t_f: 30.0
  path: {type: raster, start: [0.626, -0.05, 0.585], direction: [0.0, 1.0, 0.0], across: [0.0, 0.0, -1.0],
         length: 0.1, spacing: 0.025, passes: 5}
  force: {type: constant, value: 40.0}
controller: {type: hybrid_observer, Lambda: 20.0, K_R: 20.0, k_d: 60.0, k_f: 10.0, xi: 0.001, beta: 10.0}
plant: {type: rigid, h: 0.001, baumgarte: 50.0, coulomb: false}
timing: {T: 0.007, t_start: 0.0, t_end: 32.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
