name: a465-groove
description: >-
  Gallery, m = 2: the A465 slides along a V-groove, pushing on both faces. The groove is two planes at
  90 degrees in the wall whose line of intersection is the y axis at x = 0.626 m, z = 0.535 m; the
  path (type edge) moves 0.1 m along that line and back. Desired normal force per face: 30 + 10 sin(2
  pi t/20) N on the upper face, 30 N on the lower face (a sine with one amplitude per constraint). The
  a465-paper gains, exact model, rigid contact; also runs on MuJoCo.
robot: {model: a465_3dof, branch: elbow_up}
surface:
  type: planes
  normals: [[-1.0, 0.0, -1.0], [-1.0, 0.0, 1.0]]
  points: [[0.626, 0.0, 0.535], [0.626, 0.0, 0.535]]
reference:
  t_i: 0.0
  t_f: 20.0
  path: {type: edge, start: [0.626, -0.05, 0.535], length: 0.1, back: true}
  force: {type: sine, mean: 30.0, amplitude: [10.0, 0.0], period: 20.0}
controller: {type: hybrid_observer, Lambda: 20.0, K_R: 20.0, k_d: 60.0, k_f: 10.0, xi: 0.001, beta: 10.0}
plant: {type: rigid, h: 0.001, baumgarte: 50.0, coulomb: false}
timing: {T: 0.007, t_start: 0.0, t_end: 22.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
