# Issue 19's shove family: the disturbance scenario's robot, 0.5 m from a wall, shoved from every
# direction (towards the wall at 0 deg, along it at +-90, away from it at 180) and at a drawn
# magnitude and time. Each draw runs with and without arm contacts (paired).
# Run: wallbounce sweep wallbounce/diagrams/sweeps/shove_directions.yaml --output docs/sweeps/shove_directions
name: shove_directions
description: Shoves from every direction beside a wall; paired with and without arm contacts.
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
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.01
  return_radius: 0.10
  return_delay: 3.0
trial_timeout: 900.0
