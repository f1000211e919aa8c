# Paper VII-D: goal 3 m ahead beside a wall; at T = 2 s a box appears in the path; the robot swerves
# around it (the bi-level controller may push the wall to do so). Work in progress (issue 6): with the
# present tuning the robot does not clear the box (scripts/fig7_obstacle_avoidance.py measures it).
name: obstacle_avoidance
description: Goal 3 m ahead beside a wall; an obstacle appears in the path at 2 s.
duration: 9.0
controller: bilevel
walls:
  - name: side_wall
    start: [-1.0, 0.6]
    end: [5.0, 0.6]
    thickness: 0.1
    height: 2.0
obstacles:
  - name: box
    center: [1.6, -0.05]
    size: [0.3, 0.6, 0.8]
    appear_time: 2.0
initial:
  position: [0.0, 0.0]
goal:
  position: [3.0, 0.0]
# Accelerating at 1 m/s^2 to 0.5 m/s, the MPCs overshot the reference to 1.3 m/s and the robot fell
# before the box appeared; at 0.4 m/s^2 to 0.4 m/s it reaches the box upright.
planner:
  speed: 0.4
  acceleration: 0.4
latency:
  contact_implicit: 0.02
  hybrid: 0.02
