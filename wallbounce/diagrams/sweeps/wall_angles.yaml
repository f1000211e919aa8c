# Issue 19's angle family: the disturbance scenario turned as a whole to a drawn heading (walls, push,
# the robot: only where world x points differs), the robot turned on the spot to a drawn yaw, and the
# wall turned about the robot (the shove meets it obliquely) at a drawn distance. Each draw runs with and
# without arm contacts (paired).
# Run: wallbounce sweep wallbounce/diagrams/sweeps/wall_angles.yaml --output docs/sweeps/wall_angles
name: wall_angles
description: Walls at any angle, the robot at any yaw, the whole scene at any heading; paired.
scenario: ../disturbance_rejection.yaml
trials: 100
seed: 194
paired: true
overrides:
  controller: bilevel
  duration: 4.0
  latency: 0.02
vary:
  scene_yaw_deg: {uniform: [-180.0, 180.0]}
  robot_yaw_deg: {uniform: [-180.0, 180.0]}
  wall_angle_deg: {uniform: [-60.0, 60.0]}
  wall_distance: {uniform: [0.55, 0.7]}  # m: a hand reaches 0.47 m from the ball centre at any yaw
  push_magnitude: {uniform: [20.0, 120.0]}
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.01
  return_radius: 0.10
  return_delay: 3.0
trial_timeout: 900.0
