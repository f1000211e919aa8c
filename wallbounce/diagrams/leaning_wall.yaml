# Beyond the paper (issue 21): paper VII-C's shove towards a wall, the wall leaning 20 degrees from
# vertical (its top further away). The face passes 0.55 m ahead of the ball centre at the hands'
# height (0.53 m, arms nominal); the box is raised along the face so that its lower edge (0.25 m
# above the floor) stays clear of the ball. The hands' contact frame and
# friction pyramid follow the face's normal (-cos 20, 0, sin 20). With `arm_contacts: false` the
# same run is the ball-drive baseline.
name: leaning_wall
description: Standing before a wall leaning 20 degrees back, shoved towards it.
duration: 4.0
controller: bilevel
surfaces:
  - name: leaning_wall
    kind: box
    size: [0.1, 3.0, 1.6]
    position: [0.775, 0.0, 1.002]
    rpy_deg: [0.0, 20.0, 0.0]
initial:
  position: [0.0, 0.0]
pushes:
  - start: 0.5
    duration: 0.3
    magnitude: 60.0
    direction_deg: 0.0
    height: 0.7
latency:
  contact_implicit: 0.02
  hybrid: 0.02
