name: fr3-table
description: >-
  A Franka Research 3 polishes a table at T = 1 ms, the FCI's rate: from the pose it stands in
  (the probe 65 mm above the table z = 0.45 m, pointing down) it approaches in free space for 1.5 s,
  presses 0.5 mm into the table, switches to force control at t = 2 s and circles (radius 0.05 m,
  centre (0.50, 0, 0.45) m) at 10 N for 8 s, the probe held pointing down. Exact model, rigid contact
  offline; on the robot (forcectl deploy --robot franka://HOST) the safety section also sets the
  FR3's own collision thresholds (docs/franka.md). Gains chosen to pass `forcectl gains check
  --require practical` at T = 1 ms.
robot: {model: fr3}
surface: {type: plane, normal: [0.0, 0.0, 1.0], point: [0.5, 0.0, 0.45]}
reference:
  t_i: 2.0
  t_f: 10.0
  path: {type: circle, center: [0.5, 0.0, 0.45], radius: 0.05, u: [1.0, 0.0, 0.0], v: [0.0, 1.0, 0.0]}
  force: {type: constant, value: 10.0}
  orientation: {mode: constant, direction: [0.0, 0.0, -1.0]}
controller: {type: hybrid_observer, Lambda: 40.0, K_R: 20.0, k_d: 300.0, k_f: 10.0, xi: 0.001, beta: 10.0}
plant: {type: compliant, h: 0.0005, stiffness: 1.0e6, damping: 2000.0, friction: 0.1, friction_velocity: 0.001}
timing: {T: 0.001, t_start: 0.0, t_end: 11.0}
initial: {observation_error: 0.0, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 1.0}
approach: {home: [0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785], path: joint, duration: 1.5, press: 0.0025}
safety:
  torque_limit: [40.0, 40.0, 40.0, 40.0, 8.0, 8.0, 8.0]
  max_normal_force: 40.0
  contact_loss: {threshold: 1.0, duration: 0.1}
  workspace: {min: [0.3, -0.2, 0.40], max: [0.7, 0.2, 0.60]}
