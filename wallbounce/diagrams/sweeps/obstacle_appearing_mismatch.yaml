# The obstacle_appearing family (obstacle_appearing.yaml, the same seed: pair k draws its parameters as there) under model mismatch and
# state-estimate noise: the plant's body up to 10 % heavier or lighter and its CoM up to 2 cm off, which
# the controllers do not know, and Gaussian noise on the state they read. Paired as the family is.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/obstacle_appearing_mismatch.yaml --output docs/sweeps/obstacle_appearing_mismatch
name: obstacle_appearing_mismatch
description: The obstacle_appearing family, the body up to 10 % off in mass and 2 cm in CoM, the state estimate noisy.
scenario: ../obstacle_avoidance.yaml
trials: 100
seed: 19
paired: true
overrides:
  controller: bilevel
  duration: 12.0
vary:
  obstacle_appear_time: {uniform: [1.0, 2.0]}
  obstacle_distance: {uniform: [0.4, 0.9]}   # m ahead of the ball centre: past the hands (0.37 m)
  obstacle_lateral: {uniform: [-0.15, 0.05]}  # m, + towards the wall
  obstacle_length: {uniform: [0.2, 0.4]}
  obstacle_width: {uniform: [0.5, 0.7]}
  planner_speed: {uniform: [0.4, 1.0]}  # m/s: with the box's size, its far face stays 0.7 m short of the goal
  # Model mismatch (the plant's body against the controllers' model) and state-estimate noise.
  body_mass_offset: {uniform: [-0.1, 0.1]}     # fraction of the body's mass
  body_com_offset_x: {uniform: [-0.02, 0.02]}  # m, body frame
  body_com_offset_y: {uniform: [-0.02, 0.02]}
  estimate_position_noise: {uniform: [0.0, 0.002]}  # std, m or rad
  estimate_velocity_noise: {uniform: [0.0, 0.02]}   # std, m/s or rad/s
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.0
  return_radius: 0.10
  return_delay: 11.5
trial_timeout: 1800.0
