name: panda-ball
description: >-
  Gallery, 7 joints: a Panda circles on a ball with a sine force. The ball has radius 0.15 m and
  centre (0.55, 0, 0.15) m; the circle of radius 0.08 m lies on it 0.127 m above the centre; desired
  normal force 20 + 5 sin(2 pi t/20) N. The hand keeps its start orientation (pointing down,
  reference.orientation constant), the one redundant joint goes to the ready posture in the null space.
  (With orientation normal the tool tilts toward the robot on the near side of the ball and the arm
  passes close to a wrist singularity at t = 10 s.) The Panda's gains from its robot file (K_R = 10,
  k_d = 150), T = 7 ms, exact model, rigid contact; also runs on MuJoCo.
robot: {model: panda}
surface: {type: sphere, center: [0.55, 0.0, 0.15], radius: 0.15, outside: true}
reference:
  t_i: 0.0
  t_f: 20.0
  path: {type: circle, center: [0.55, 0.0, 0.2768857754044952], radius: 0.08, u: [0.0, 1.0, 0.0], v: [1.0, 0.0, 0.0]}
  force: {type: sine, mean: 20.0, amplitude: 5.0, period: 20.0}
  orientation: {mode: constant}
controller: {type: hybrid_observer}
plant: {type: rigid, h: 0.001, baumgarte: 50.0, coulomb: false}
timing: {T: 0.007, t_start: 0.0, t_end: 22.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
