# Issue 19's corridor family: the robot stands between two walls (scenarios/corridor.yaml), each wall's
# face at a drawn distance, and is shoved from a drawn direction and magnitude. Each draw runs with and
# without arm contacts (paired).
# Run: wallbounce sweep wallbounce/diagrams/sweeps/corridor.yaml --output docs/sweeps/corridor
name: corridor
description: Shoves between two walls of drawn distances; paired with and without arm contacts.
scenario: scenarios/corridor.yaml
trials: 100
seed: 193
paired: true
overrides:
  controller: bilevel
  duration: 4.0
  latency: 0.02
vary:
  wall_distance: {uniform: [0.35, 0.5]}  # m: the hands are 0.29 m to the sides
  other_wall_distance: {uniform: [0.35, 0.5]}
  push_direction_deg: {uniform: [-180.0, 180.0]}
  push_magnitude: {uniform: [20.0, 120.0]}
  push_start: {uniform: [0.3, 0.7]}
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.01
  return_radius: 0.10
  return_delay: 3.0
trial_timeout: 900.0
