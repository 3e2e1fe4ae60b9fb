name: a465-pipe
description: >-
  Gallery, cylinder: the A465 sweeps an arc over a horizontal pipe at 30 N. The pipe's axis is along y
  through (0.7, 0, 0.535) m, radius 0.074 m; the arc, a circle of the pipe's cross-section with turns
  = 80/360, runs from 40 degrees above the pipe's robot-facing line to 40 degrees below it, the 30 N
  along the turning normal. The a465-paper gains, exact model, rigid contact; also runs on MuJoCo (the
  pipe is a capsule there).
robot: {model: a465_3dof, branch: elbow_up}
surface: {type: cylinder, point: [0.7, 0.0, 0.535], axis: [0.0, 1.0, 0.0], radius: 0.074, outside: true}
reference:
  t_i: 0.0
  t_f: 20.0
  path:
    type: circle
    center: [0.7, 0.0, 0.535]
    radius: 0.074
    u: [-0.6427876096865393, 0.0, -0.766044443118978]
    v: [-0.766044443118978, 0.0, 0.6427876096865393]
    turns: 0.2222222222222222
  force: {type: constant, value: 30.0}
controller: {type: hybrid_observer, Lambda: 20.0, K_R: 20.0, k_d: 60.0, k_f: 10.0, xi: 0.001, beta: 10.0}
plant: {type: rigid, h: 0.001, baumgarte: 50.0, coulomb: false}
timing: {T: 0.007, t_start: 0.0, t_end: 22.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
