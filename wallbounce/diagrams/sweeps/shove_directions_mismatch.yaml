# The shove_directions family (shove_directions.yaml, the same seed: pair k draws its parameters as there) under model mismatch and
# state-estimate noise: the plant's body up to 10 % heavier or lighter and its CoM up to 2 cm off, which
# the controllers do not know, and Gaussian noise on the state they read. Paired as the family is.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/shove_directions_mismatch.yaml --output docs/sweeps/shove_directions_mismatch
name: shove_directions_mismatch
description: The shove_directions family, the body up to 10 % off in mass and 2 cm in CoM, the state estimate noisy.
scenario: ../disturbance_rejection.yaml
trials: 100
seed: 191
paired: true
overrides:
  controller: bilevel
  duration: 4.0
  latency: 0.02
vary:
  push_direction_deg: {uniform: [-180.0, 180.0]}
  push_magnitude: {uniform: [20.0, 120.0]}
  push_start: {uniform: [0.3, 0.7]}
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
  return_delay: 3.0
trial_timeout: 900.0
