# Issue 19's obstacle family at the edge of its success region, where arm contacts made the difference
# (Fig. 7 as the paper claims it): obstacle_appearing_close.yaml's run survived both ways with the box
# 0.51 m ahead or more, failed both ways at 0.45 m or less, and only with arms at 0.47-0.50 m and
# 0.56-0.60 m/s. This family draws that band afresh (its own seed): the box appears at 1.0-1.3 s,
# 0.46-0.51 m ahead of where the planner's profile puts the robot then, offset away from the wall,
# the robot driving at 0.54-0.62 m/s. The same vary keys as obstacle_appearing.yaml, narrower ranges;
# paired; success and the rest as obstacle_appearing.yaml.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/obstacle_appearing_edge.yaml --output docs/sweeps/obstacle_appearing_edge --workers 1
name: obstacle_appearing_edge
description: A box appears close ahead at the edge of the success region beside a wall; paired with and without arms.
scenario: ../obstacle_avoidance.yaml
trials: 50
seed: 1920
paired: true
overrides:
  controller: bilevel
  duration: 12.0
vary:
  obstacle_appear_time: {uniform: [1.0, 1.3]}
  obstacle_distance: {uniform: [0.46, 0.51]}  # m ahead of the ball centre: past the hands (0.37 m)
  obstacle_lateral: {uniform: [-0.15, -0.05]}  # m, + towards the wall
  obstacle_length: {uniform: [0.3, 0.4]}
  obstacle_width: {uniform: [0.5, 0.65]}
  planner_speed: {uniform: [0.54, 0.62]}  # m/s
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.0
  return_radius: 0.10
  return_delay: 11.5
trial_timeout: 1800.0
