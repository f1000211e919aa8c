# Paper VII-D: goal 3 m ahead beside a wall; at T = 2 s a box appears in the path; the robot swerves
# around it (the bi-level controller may push the wall to do so). Work in progress (issue 6): with the
# present tuning the robot falls in the swerve; `wallbounce run` reports it and stops the run.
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
  speed: 0.5
