# Beyond the paper (issue 21): a table's top edge within reach. A table top (0.5 m high, 5 cm thick,
# just below the hands' 0.53 m with the arms nominal) stands ahead, its near edge 0.6 m from the ball
# centre (nearer, the leaning column met it); the robot is shoved towards it and may
# push on the edge, whose normal turns from the edge's front face to its top (the frame follows it).
# With `arm_contacts: false` the same run is the ball-drive baseline.
name: table_edge
description: Standing before a table, shoved towards it; the hands may push on its top edge.
duration: 4.0
controller: bilevel
surfaces:
  - name: table_top
    kind: box
    size: [0.8, 1.6, 0.05]
    position: [1.0, 0.0, 0.475]
initial:
  position: [0.0, 0.0]
pushes:
  - start: 0.5
    duration: 0.3
    magnitude: 45.0
    direction_deg: 0.0
    height: 0.7
latency:
  contact_implicit: 0.02
  hybrid: 0.02
