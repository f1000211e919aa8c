# The corridor family's base (../corridor.yaml): the disturbance scenario's robot standing between two
# walls running along x, each face 0.4 m from the ball centre, shoved sideways at 0.5 s.
name: corridor
description: Standing in a corridor between two walls, shoved sideways; the bi-level controller.
duration: 4.0
controller: bilevel
walls:
  - name: left_wall
    start: [-2.0, 0.45]
    end: [2.0, 0.45]
    thickness: 0.1
    height: 2.0
  - name: right_wall
    start: [-2.0, -0.45]
    end: [2.0, -0.45]
    thickness: 0.1
    height: 2.0
initial:
  position: [0.0, 0.0]
pushes:
  - start: 0.5
    duration: 0.3
    magnitude: 60.0
    direction_deg: 90.0
    height: 0.7
latency:
  contact_implicit: 0.02
  hybrid: 0.02
