name: a465-bowl
description: >-
  Gallery, bowl: the A465 circles inside a sphere, pushing on its inner wall. The bowl is a sphere of
  radius 0.12 m centred at (0.55, 0, 0.65) m with the robot inside; the circle lies 0.07 m below the
  centre, where the bowl's circle has radius 0.0975 m; desired normal force 30 + 10 sin(2 pi t/20) N.
  The a465-paper gains, exact model, rigid contact. Not on MuJoCo: its geoms are solids and a mesh
  collides as its convex hull, so it has no hollow sphere.
robot: {model: a465_3dof, branch: elbow_up}
surface: {type: sphere, center: [0.55, 0.0, 0.65], radius: 0.12, outside: false}
reference:
  t_i: 0.0
  t_f: 20.0
  path: {type: circle, center: [0.55, 0.0, 0.58], radius: 0.09746794344808963, u: [0.0, 1.0, 0.0], v: [1.0, 0.0, 0.0]}
  force: {type: sine, mean: 30.0, amplitude: 10.0, period: 20.0}
controller: {type: hybrid_observer, Lambda: 20.0, K_R: 20.0, k_d: 60.0, k_f: 10.0, xi: 0.001, beta: 10.0}
plant: {type: rigid, h: 0.001, baumgarte: 50.0, coulomb: false}
timing: {T: 0.007, t_start: 0.0, t_end: 22.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
