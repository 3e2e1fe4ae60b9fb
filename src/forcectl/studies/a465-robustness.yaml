name: a465-robustness
description: >-
  The paper's controller on the A465 reference (a465-paper: rigid wall, the circle and the sine force
  profile, 40 s, K_R = 20 I, k_d = 60) with the test bed's sensors (encoders quantised to 1.571e-5 rad,
  a force sensor with 0.2 N noise and 0.025 N resolution) and a plant the controller does not know:
  every link's mass and rotational inertia scaled by its own factor drawn from U(0.8, 1.2), the viscous
  friction by one factor from U(0.5, 1.5), and a new sensor-noise seed per run. 1000 runs on a Latin
  hypercube; `forcectl sweep a465-robustness --set samples=20` for a quick look.
base: a465-paper
set:
  - "sensors={seed: 0, encoder: {resolution: 1.571e-5}, force: {noise: 0.2, resolution: 0.025}}"
design: lhs
samples: 1000
seed: 2026
axes:
  model_error.plant.mass: {uniform: [0.8, 1.2], size: 3}
  model_error.plant.inertia: {uniform: [0.8, 1.2], size: 3}
  model_error.plant.damping: {uniform: [0.5, 1.5]}
  sensors.seed: {integers: [0, 1000000]}
figures:
  axes: [model_error.plant.mass, model_error.plant.damping]
  worst: 3
