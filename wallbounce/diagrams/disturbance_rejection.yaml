# Paper VII-C: 0.5 m from a wall (ball centre to wall face), commanded to stay, shoved towards the
# wall; the bi-level controller may push off the wall with an arm.
name: disturbance_rejection
description: Standing 0.5 m from a wall, shoved towards it; the bi-level controller (Fig. 4).
duration: 4.0
controller: bilevel
walls:
  - name: front_wall
    start: [0.55, -1.5]
    end: [0.55, 1.5]
    thickness: 0.1
    height: 2.0
initial:
  position: [0.0, 0.0]
pushes:
  - start: 0.5
    duration: 0.3
    magnitude: 60.0
    direction_deg: 0.0
    height: 0.7
# Each plan takes effect after about its solve time measured on a 2-core machine (scripts/bench_ci_mpc.py:
# three SQP steps, about 55 ms; bench_hybrid_mpc.py), fixed so that the run does not depend on how busy
# the machine is. Negative values use the solve time measured on each tick instead.
latency:
  contact_implicit: 0.06
  hybrid: 0.02
