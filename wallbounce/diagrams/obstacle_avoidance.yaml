# Paper VII-D: goal 3 m ahead beside a wall; at T = 2 s a box appears in the path; the robot swerves
# around it, the bi-level controller pushing off the wall to do so (scripts/fig7_obstacle_avoidance.py).
name: obstacle_avoidance
description: Goal 3 m ahead beside a wall; an obstacle appears in the path at 2 s.
duration: 10.0
controller: bilevel
# The robot drives along the wall within arm's reach: the left hand (nominal pose) 4 cm off its face,
# where the contact-implicit MPC's soft contact still has a gradient to discover the wall by.
walls:
  - name: side_wall
    start: [-1.0, 0.38]
    end: [5.0, 0.38]
    thickness: 0.1
    height: 2.0
# Across the path from the wall outwards: the only way round is away from the wall, the way a push
# off it accelerates the robot.
obstacles:
  - name: box
    center: [1.6, 0.0]
    size: [0.3, 0.66, 0.8]
    appear_time: 2.0
initial:
  position: [0.0, 0.0]
goal:
  position: [3.0, 0.0]
# Each plan takes effect after about its solve time on a 2-core machine, fixed for reproducibility:
# three SQP steps of the contact-implicit MPC take about 55 ms. The controller's parameters are the
# defaults, as in every shipped scenario.
latency:
  contact_implicit: 0.06
  hybrid: 0.02
