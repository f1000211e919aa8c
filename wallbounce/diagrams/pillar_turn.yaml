# Beyond the paper (issue 21): turning a corner by pushing off a pillar. The robot passes a round
# pillar on its left at 0.6 m/s along +x and is to turn right, to a goal 2 m to the side: a push off
# the pillar (its normal turns with the hand round it) sends the robot towards the goal without the
# lean the ball drive needs to turn. With `arm_contacts: false` the same run is the ball-drive baseline.
name: pillar_turn
description: Passing a pillar at 0.6 m/s, turn right round the corner, pushing off the pillar.
duration: 4.0
controller: bilevel
surfaces:
  - name: pillar
    kind: cylinder
    size: [0.12, 2.0]
    position: [0.5, 0.45, 1.0]
initial:
  position: [0.0, 0.0]
  velocity: [0.6, 0.0]
goal:
  position: [0.6, -2.0]
planner:
  speed: 1.0
  acceleration: 1.0
  clearance: 0.45
  wall_clearance: 0.2
# As in obstacle_avoidance.yaml: a push is short; three SQP steps a tick let the contact-implicit MPC
# find the pillar within it, and arms held nearer their nominal pose.
schedule:
  min_duration: 0.1
contact_implicit_mpc:
  sqp:
    iterations: 3
  weights:
    arm: 0.3
hybrid_mpc:
  weights:
    arm: 0.3
# Each plan takes effect after about its solve time on a 2-core machine, fixed for reproducibility.
latency:
  contact_implicit: 0.06
  hybrid: 0.02
