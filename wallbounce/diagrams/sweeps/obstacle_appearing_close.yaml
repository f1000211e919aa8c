# Issue 19's obstacle family narrowed to where arm contacts can matter (Fig. 7 as the paper claims it):
# the box of obstacle_avoidance.yaml appears early (1.0-1.3 s), close ahead (0.40-0.55 m to its near
# face from where the planner's profile puts the robot then), offset away from the wall so that the way
# round is away from it, with the robot driving at 0.45-0.60 m/s: under a second from the box at the
# commanded speed. The same vary keys as obstacle_appearing.yaml, narrower ranges (its pair 10, the one
# pair only the arm contacts survived there, lies inside). Each draw runs with and without arm contacts
# (paired); success and the rest as obstacle_appearing.yaml.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/obstacle_appearing_close.yaml --output docs/sweeps/obstacle_appearing_close --workers 1
name: obstacle_appearing_close
description: A box appears early and close ahead beside a wall; paired with and without arms.
scenario: ../obstacle_avoidance.yaml
trials: 32
seed: 1919
paired: true
overrides:
  controller: bilevel
  duration: 12.0
vary:
  obstacle_appear_time: {uniform: [1.0, 1.3]}
  obstacle_distance: {uniform: [0.40, 0.55]}  # m ahead of the ball centre: past the hands (0.37 m)
  obstacle_lateral: {uniform: [-0.15, -0.05]}  # m, + towards the wall
  obstacle_length: {uniform: [0.3, 0.4]}
  obstacle_width: {uniform: [0.5, 0.65]}
  planner_speed: {uniform: [0.45, 0.60]}  # m/s
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.0
  return_radius: 0.10
  return_delay: 11.5
trial_timeout: 1800.0
