# Parameters of the built-in A465 model that a URDF cannot hold, with their provenance.
# F = found in public documentation; C = CAD-derived, unverified; E = estimate.
urdf: a465_3dof.urdf
contact_frame: tool_tip
# reflected motor inertia J_m N^2: small DC servo rotor ~3e-5 kg m^2 x 100^2        (E)
armature: [0.3, 0.3, 0.3]
# viscous friction D, N m s/rad (also in the URDF <dynamics damping>)                 (E)
damping: [5.0, 5.0, 5.0]
# Coulomb friction, N m: plant only, the controller does not model it                  (E)
coulomb_friction: [2.0, 2.0, 2.0]
# torque limits, N m (from a public URDF, provenance unknown)                          (F)
torque_limits: [39.5, 66.08, 39.5]
# torque-rate limit of the robot controller, N m/s (`forcectl serve` enforces it): not documented for the
# A465's servo amplifiers; chosen above what the paper's controller commands on the test bed (about
# 6200 N m/s at the impact), so that served runs equal `forcectl run`                  (E)
torque_rate_limits: 10000.0
# encoder resolution, rad (400 000 counts per joint revolution)                        (F)
encoder_resolution: 1.571e-5
# inverse-kinematics branches: a seed and the sign the named joint must have
branches:
  elbow_up:   {seed: [0.0, 0.55, 1.0], joint: joint3, sign: 1}
  elbow_down: {seed: [0.0, 1.3, -1.0], joint: joint3, sign: -1}
default_branch: elbow_up
