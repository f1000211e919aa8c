# The default scenario: the shmoobot stands 0.5 m from a wall (ball centre to wall face) and is shoved
# towards it (paper VII-C set-up). Balance-only control until the MPC issues land.
name: default
description: Standing 0.5 m from a wall, shoved towards it for 0.2 s.
duration: 6.0
walls:
  - name: front_wall
    start: [0.55, -1.5]
    end: [0.55, 1.5]
    thickness: 0.1
    height: 2.0
initial:
  position: [0.0, 0.0]
pushes:
  - start: 1.0
    duration: 0.2
    magnitude: 40.0
    direction_deg: 0.0
    height: 0.7
