# Issue 19's obstacle family with the box appearing inside the planner's clearance (0.45 m), where
# the ball drive alone has too little room and a push off the wall should add what it lacks. The box
# appears 0.40-0.46 m ahead of the ball centre (its column's front 0.12 m nearer) at 1.0-1.3 s while
# the robot drives at 0.45-0.62 m/s beside the wall; it reaches across the path from the wall side
# outwards (centre 0.05-0.15 m away from the wall, 0.5-0.65 m wide), so the only way round is away from
# the wall. The ball drive must kill the forward speed within about 0.15-0.3 m and step 0.6-0.8 m aside
# on its lean alone (about 2 m/s^2 at the 0.2 rad lean limit, after the ball first rolls the wrong way
# to tip the body); a wall push of up to 30 N per hand adds about 1.4 m/s^2 (21 kg) at once, in the
# direction of the way round. The ranges were chosen from that reasoning before the run: nearer than
# obstacle_appearing_edge.yaml (0.46-0.51 m), which the planner could not handle before (a start within
# its clearance gave the straight line through the box), at the speeds of the edge band and a little
# below. The first run drew from 0.30 m: nearer than 0.40 m (the hands' reach ahead plus their radius)
# the box could appear around a hand, a contact no controller can avoid, so the range starts there.
# Paired; success and the rest as obstacle_appearing.yaml.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/obstacle_appearing_near.yaml --output docs/sweeps/obstacle_appearing_near --workers 1
name: obstacle_appearing_near
description: A box appears inside the planner's clearance beside a wall; paired with and without arms.
scenario: ../obstacle_avoidance.yaml
trials: 60
seed: 1921
paired: true
overrides:
  controller: bilevel
  duration: 12.0
vary:
  obstacle_appear_time: {uniform: [1.0, 1.3]}
  obstacle_distance: {uniform: [0.40, 0.46]}  # m ahead of the ball centre
  obstacle_lateral: {uniform: [-0.15, -0.05]}  # m, + towards the wall
  obstacle_length: {uniform: [0.3, 0.4]}
  obstacle_width: {uniform: [0.5, 0.65]}
  planner_speed: {uniform: [0.45, 0.62]}  # m/s
success:
  max_lean_deg: 20.0
  max_wall_penetration: 0.0
  return_radius: 0.10
  return_delay: 11.5
trial_timeout: 1800.0
