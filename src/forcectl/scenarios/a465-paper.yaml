name: a465-paper
description: >-
  The experiment of Section 4 of Gudino-Lau & Arteaga, simulated on an exact model: the CRS A465
  (joints 1-3) pushes on the rigid wall x = 0.626 m while its tool draws the circle of eq. (54) with the
  force profile of eq. (55). The paper's Lambda, k_f, xi and T = 7 ms; K_R = 20 I and k_d = 60 instead
  of the paper's 70 I and 8, because on this inertia the paper's pair violates k_d*lambda_h > lambda_max(K_R)
  and diverges (see the a465-paper-gains scenario). beta (not given in the paper) = 10.
robot: {model: a465_3dof, branch: elbow_up}
surface: {type: plane, normal: [-1.0, 0.0, 0.0], point: [0.626, 0.0, 0.0]}
reference:
  t_i: 15.0
  t_f: 55.0
  path: {type: circle, center: [0.626, 0.0, 0.535], radius: 0.05, u: [0.0, 1.0, 0.0], v: [0.0, 0.0, 1.0]}
  force: {type: sine, mean: 45.0, amplitude: 30.0, period: 40.0}
controller: {type: hybrid_observer, Lambda: 20.0, K_R: 20.0, k_d: 60.0, k_f: 10.0, xi: 0.001, beta: 10.0}
plant: {type: rigid, h: 0.001, baumgarte: 50.0, coulomb: false}
timing: {T: 0.007, t_start: 15.0, t_end: 55.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
