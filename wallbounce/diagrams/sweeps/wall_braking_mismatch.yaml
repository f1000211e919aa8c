# The wall_braking family (wall_braking.yaml, the same seed: pair k draws its parameters as there) under model mismatch and
# state-estimate noise: the plant's body up to 10 % heavier or lighter and its CoM up to 2 cm off, which
# the controllers do not know, and Gaussian noise on the state they read. Paired as the family is.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/wall_braking_mismatch.yaml --output docs/sweeps/wall_braking_mismatch
name: wall_braking_mismatch
description: The wall_braking family, the body up to 10 % off in mass and 2 cm in CoM, the state estimate noisy.
scenario: ../contact_model.yaml
trials: 100
seed: 192
paired: true
overrides:
  controller: bilevel
  duration: 2.5
  latency: 0.02
vary:
  initial_speed: {uniform: [0.2, 1.0]}
  wall_distance: {uniform: [0.5, 0.8]}
  # Model mismatch (the plant's body against the controllers' model) and state-estimate noise.
  body_mass_offset: {uniform: [-0.1, 0.1]}     # fraction of the body's mass
  body_com_offset_x: {uniform: [-0.02, 0.02]}  # m, body frame
  body_com_offset_y: {uniform: [-0.02, 0.02]}
  estimate_position_noise: {uniform: [0.0, 0.002]}  # std, m or rad
  estimate_velocity_noise: {uniform: [0.0, 0.02]}   # std, m/s or rad/s
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.01
  return_radius: 0.10
  return_delay: 2.0
trial_timeout: 900.0
