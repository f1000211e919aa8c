# Beyond the paper (issue 21): turning out of a corridor at speed, round a pillar. The robot arrives at
# 1 m/s along +x and is to turn right into the opening, to a goal 1.5 m to the side: the ball drive
# alone brakes by leaning back (about 16 degrees) and runs on past the turn, its left hand striking the
# pillar standing 0.75 m ahead and 0.3 m to the left; with arm contacts the left hand pushes off the
# pillar, which brakes the robot and turns it, upright. The world is an SDFormat file beside this one
# (corridor_corner.sdf: its collision shapes are the scene's surfaces). With `arm_contacts: false` the
# same run is the ball-drive baseline.
name: pillar_turn
description: Arriving at 1 m/s, turn right out of a corridor, pushing off the pillar ahead.
duration: 4.0
controller: bilevel
world_file: corridor_corner.sdf
initial:
  position: [0.0, 0.0]
  velocity: [1.0, 0.0]
goal:
  position: [0.3, -1.5]
# Each plan takes effect after about its solve time on a 2-core machine, fixed for reproducibility.
latency:
  contact_implicit: 0.06
  hybrid: 0.02
