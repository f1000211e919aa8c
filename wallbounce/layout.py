"""Named layouts of the MPC state and inputs (paper eq. 16), defined once and used everywhere.

State `x` (16): [m v (2), l (3), p_xy (2), psi theta phi (3), q_j (6)], where
  m v   linear momentum of the robot (total mass times ball-centre velocity), world x/y, kg m/s;
  l     angular momentum of the robot about the ball centre, world frame, kg m^2/s;
  p_xy  ball-centre position, world, m;
  psi theta phi  body yaw, pitch, roll (ZYX Euler angles), rad;
  q_j   arm joint angles, ARM_JOINTS order (left shoulder pitch, roll, elbow; right ...), rad.
"""

from __future__ import annotations

STATE_SIZE = 16
MOMENTUM = slice(0, 2)
ANGULAR_MOMENTUM = slice(2, 5)
BASE_MOMENTUM = slice(0, 5)  # h_b
POSITION = slice(5, 7)
EULER = slice(7, 10)  # psi, theta, phi
YAW, PITCH, ROLL = 7, 8, 9
BASE_POSE = slice(5, 10)  # q_b
ARM_POSITIONS = slice(10, 16)  # q_j
