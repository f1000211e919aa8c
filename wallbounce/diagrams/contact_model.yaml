# Paper VII-B (Fig. 6), in closed loop: heading for a wall 0.7 m ahead at 0.6 m/s, asked to hold 0.2 m
# from the start, the robot must brake on the wall. scripts/fig6_closed_loop.py runs it with
# `controller: contact_implicit` (the CI-MPC's soft-contact plan followed directly) and `bilevel`.
name: contact_model
description: Braking on a wall 0.7 m ahead from 0.6 m/s; CI-MPC alone against the bi-level MPC.
duration: 2.5
controller: bilevel
walls:
  - name: front_wall
    start: [0.75, -1.5]
    end: [0.75, 1.5]
    thickness: 0.1
    height: 2.0
initial:
  position: [0.0, 0.0]
  velocity: [0.6, 0.0]
goal:
  position: [0.2, 0.0]
latency:
  contact_implicit: 0.06
  hybrid: 0.02
