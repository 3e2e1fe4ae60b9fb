name: a465-paper-gains
description: >-
  The a465-paper experiment with the paper's literal gains K_R = 70 I and k_d = 8. On this model
  lambda_min(H) is about 0.38 kg m^2 at the start pose, so k_d*lambda_h = 3 < lambda_max(K_R) = 70: the
  observer's r-dynamics H r' = -(k_d H - K_R) r + ... are unstable in the constrained direction and the
  loop diverges within a fraction of a second. forcectl stops, names the time and the quantity, and
  keeps what it computed.
robot: {model: a465_3dof, branch: elbow_up}
surface: {type: plane, normal: [-1.0, 0.0, 0.0], point: [0.626, 0.0, 0.0]}
reference:
  t_i: 15.0
  t_f: 55.0
  path: {type: circle, center: [0.626, 0.0, 0.535], radius: 0.05, u: [0.0, 1.0, 0.0], v: [0.0, 0.0, 1.0]}
  force: {type: sine, mean: 45.0, amplitude: 30.0, period: 40.0}
controller: {type: hybrid_observer, Lambda: 20.0, K_R: 70.0, k_d: 8.0, k_f: 10.0, xi: 0.001, beta: 10.0}
plant: {type: rigid, h: 0.001, baumgarte: 50.0, coulomb: false}
timing: {T: 0.007, t_start: 15.0, t_end: 55.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
