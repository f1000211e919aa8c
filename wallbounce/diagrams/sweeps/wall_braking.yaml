# Issue 19's braking family (paper VII-B): the contact-model scenario's robot heads for a wall from a
# drawn speed and distance and is asked to hold 0.2 m from its start; it must brake, on the wall if it
# cannot in time with the ball drive. Each draw runs with and without arm contacts (paired).
# `not_returned`: not within 10 cm of the held point 2 s after the start.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/wall_braking.yaml --output docs/sweeps/wall_braking
name: wall_braking
description: Braking towards a wall from a range of speeds and distances; paired with and without arms.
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
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.01
  return_radius: 0.10
  return_delay: 2.0
trial_timeout: 900.0
