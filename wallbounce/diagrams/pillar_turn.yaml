# Beyond the paper (issue 21): turning a corner by pushing off a pillar. The robot arrives at 1 m/s
# along +x and is to turn right, to a goal 2 m to the side; a round pillar stands ahead on its left,
# where the left hand meets it, so a push off it turns the robot's momentum towards the goal. With
# `arm_contacts: false` the same run is the ball-drive baseline.
name: pillar_turn
description: Arriving at 1 m/s, turn right round a corner by pushing off a pillar on the left.
duration: 5.0
controller: bilevel
surfaces:
  - name: pillar
    kind: cylinder
    size: [0.12, 2.0]
    position: [0.85, 0.35, 1.0]
initial:
  position: [0.0, 0.0]
  velocity: [1.0, 0.0]
goal:
  position: [0.8, -2.0]
planner:
  speed: 1.0
  acceleration: 1.0
  clearance: 0.45
  wall_clearance: 0.2
schedule:
  min_duration: 0.1
latency:
  contact_implicit: 0.02
  hybrid: 0.02
