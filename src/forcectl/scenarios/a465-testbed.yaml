name: a465-testbed
description: >-
  The experiment of Section 4 as the A465 test bed really was: the a465-paper reference (same path, force
  profile, gains and T = 7 ms) but started at rest in free space at a home pose, approached under the
  free-motion observer controller and switched to force control at t_i = 15 s; encoders quantised to
  1.571e-5 rad, a force sensor with 0.2 N noise and 0.025 N resolution, torque limits; a plant model the
  controller does not know (+15 % link masses and inertias, -20 % armature, +50 % viscous friction,
  2 N m joint Coulomb friction); a compliant, unilateral wall with contact friction. Observer gain
  k_d = 150 instead of the reference's 60 (see below). Compare with `forcectl reproduce --testbed`.
robot: {model: a465_3dof, branch: elbow_up}
surface: {type: plane, normal: [-1.0, 0.0, 0.0], point: [0.626, 0.0, 0.0]}
reference:
  t_i: 15.0
  t_f: 55.0
  path: {type: circle, center: [0.626, 0.0, 0.535], radius: 0.05, u: [0.0, 1.0, 0.0], v: [0.0, 0.0, 1.0]}
  force: {type: sine, mean: 45.0, amplitude: 30.0, period: 40.0}
# The reference's gains (see a465-paper) except k_d = 150 instead of 60. With model error the force
# integral holds a steady k_f dF (the normal part of the torques the controller's model misses) and the
# observer (26) turns it into a steady observation error z = -(k_d Lambda)^-1 H^-1 J_phi^T (dlambda + k_f dF):
# with k_d = 60 RMS z = 3.2e-3 rad and the joint-3 stick-slip at its velocity reversal (t ~ 34-37 s) spikes
# the force by ~30 N (RMS 3.7 N); k_d = 150 keeps T (k_d + Lambda) = 1.19 < 2 (explicit Euler of the
# observer) and k_d lambda_h > K_R (forcectl gains check), and gives RMS z ~ 1e-3 rad, RMS dlambda ~ 0.7 N.
controller: {type: hybrid_observer, Lambda: 20.0, K_R: 20.0, k_d: 150.0, k_f: 10.0, xi: 0.001, beta: 10.0}
# Wall: k = 1e7 N/m (7.5 um at 75 N: steel plate + probe + wrist sensor in series; the robot's own
# joint compliance is not modelled). With the A465's effective mass along the wall normal at the start
# pose (m_n ~ 16 kg) the contact mode is at ~126 Hz, above the 71 Hz Nyquist frequency of the 7 ms loop;
# c = 5000 N s/m is ~0.2 of critical. (At k = 1e6 N/m the mode is at 40 Hz, below Nyquist: on an exact,
# frictionless model with c = 0 the loop bounces on the wall, RMS force error 60 N.) Contact friction
# mu = 0.1 (lubricated metal probe),
# regularised at 1 mm/s. Joint Coulomb friction 2 N m (robot file, unknown to the controller) as
# F_c tanh(qdot / 1e-3 rad/s), the plants' default: friction builds up within a few 1e-4 rad of motion
# reversal, like a harmonic drive's pre-sliding; joint 3 still stick-slips at its reversal (force spikes of
# a few N). benchmarks/testbed_ablation.py runs this scenario with each effect removed or changed.
plant: {type: compliant, h: 0.0005, stiffness: 1.0e7, damping: 5000.0, friction: 0.1, friction_velocity: 0.001,
        coulomb: true, coulomb_velocity: 0.001}
timing: {T: 0.007, t_start: 0.0, t_end: 55.0}
initial: {observation_error: 0.01, velocity_estimate: 0.0, hold_torque: true}
metrics: {transient: 2.0}
limits: {max_observation_error: 0.5, max_velocity: 20.0, max_drift: 0.01, max_force: 10000.0, max_torque: 100000.0}
# home: upper arm vertical, forearm horizontal (tool 0.17 m from the wall); a straight 10 s move to the start
# of the circle, 2 mm beyond the wall so that the tool touches it despite its position errors; hold until t_i
approach: {home: [0.0, 0.0, 1.5708], path: cartesian, duration: 10.0, press: 0.002}
sensors:
  seed: 1
  encoder: {resolution: 1.571e-5, noise: 0.0}      # 400 000 counts per joint revolution (docs/robot.md)
  force: {noise: 0.2, resolution: 0.025, bias: 0.0, cutoff: null, delay: 0.0}
actuators: {saturate: true}                          # the robot's limits 39.5, 66.08, 39.5 N m
model_error:
  plant: {mass: 1.15, inertia: 1.15, com: 1.0, armature: 0.8, damping: 1.5, coulomb: 1.0}
  controller: {mass: 1.0, inertia: 1.0, com: 1.0, armature: 1.0, damping: 1.0, coulomb: 1.0}
