# Issue 19's obstacle family where the robot is fast when the box appears, to look for where the ball
# drive's swerve is too slow and a push off the wall is not. The ball drive can only swerve by first
# leaning (the ball rolls the wrong way first) and is limited by its lean; a push off the wall gives
# sideways force at once. So the arms should win where the time to the box is too short for the ball
# drive's swerve but not for a pushed one: nearer and/or faster than obstacle_appearing_near.yaml (all
# 20 pairs survived both ways there). That family's box appears at 1.0-1.3 s, when the planner (0.5
# m/s^2) has reached only 0.5-0.65 m/s whatever its commanded speed; this one draws the box at 1.8-2.0
# s, after the planner has reached even 0.9 m/s, 0.42-0.55 m ahead of the ball centre (>= 0.40 m: the
# hands' reach plus their radius, below which the box can appear around a hand), at 0.75-0.90 m/s
# (0.47-0.73 s to the box). Pilot (single trials run alone before the ranges were fixed; box centre
# 0.10 m from the wall, 0.35 m long, 0.58 m wide): appearing at 2.0 s, 0.42 m ahead at 0.75 m/s the
# ball drive survived and the arm contacts touched the box (8.9 mm); 0.42 m and 0.50 m at 0.90 m/s
# both failed both ways (1.3-14.8 mm); appearing at 1.15 s, 0.42 m at 0.85 m/s the ball drive survived.
# The band is the pilot's transition from surviving to failing, drawn once, not tuned further.
# Paired; success and the rest as obstacle_appearing.yaml.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/obstacle_appearing_fast.yaml --output docs/sweeps/obstacle_appearing_fast --workers 1
name: obstacle_appearing_fast
description: A box appears near ahead of a fast robot beside a wall; paired with and without arms.
scenario: ../obstacle_avoidance.yaml
trials: 60
seed: 1925
paired: true
overrides:
  controller: bilevel
  duration: 12.0
vary:
  obstacle_appear_time: {uniform: [1.8, 2.0]}  # s: after the planner reached its speed
  obstacle_distance: {uniform: [0.42, 0.55]}  # m ahead of the ball centre
  obstacle_lateral: {uniform: [-0.15, -0.05]}  # m, + towards the wall
  obstacle_length: {uniform: [0.3, 0.4]}
  obstacle_width: {uniform: [0.5, 0.65]}
  planner_speed: {uniform: [0.75, 0.90]}  # m/s
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.0
  return_radius: 0.10
  return_delay: 11.5
trial_timeout: 1800.0
