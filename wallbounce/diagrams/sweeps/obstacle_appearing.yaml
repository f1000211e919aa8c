# Issue 19's obstacle family (paper VII-D): the box of obstacle_avoidance.yaml appears at a drawn time,
# a drawn distance ahead of the robot (its near face ahead of where the planner's speed profile puts the
# robot then), offset across the path, at a drawn size, with the robot driving at a drawn speed. Each
# draw runs with and without arm contacts (paired). Success: upright, and neither ball nor column ever
# touches the box or the wall; `not_returned`: not within 10 cm of the goal at 11.5 s.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/obstacle_appearing.yaml --output docs/sweeps/obstacle_appearing
name: obstacle_appearing
description: A box appears ahead beside a wall (time, distance, offset, size, speed); paired with and without arms.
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
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.0
  return_radius: 0.10
  return_delay: 11.5
trial_timeout: 1800.0
