# The controller on the robot's computer: `wallbounce hardware wallbounce/diagrams/hardware.yaml`.
# The controller diagram of `scenario` (its controller, gains, walls and goal; the robot side owns
# the plant, pushes and duration) clocked by the robot's state messages on the LCM bus below.
scenario: disturbance_rejection.yaml
lcm:
  # Loopback multicast, ttl=0: nothing leaves this machine. A robot on a network needs ttl=1.
  url: "udpm://239.255.76.67:7667?ttl=0"
  state_channel: WALLBOUNCE_STATE
  command_channel: WALLBOUNCE_COMMAND
  status_channel: WALLBOUNCE_STATUS
# No state for this long (s): publish SAFE commands (the robot balances on its own, arms retracted).
state_timeout: 0.1
safe_command_rate: 20.0
status_rate: 10.0
poll_timeout: 0.02
# A state further ahead of the last one (s) is held back: dropped as an outlier unless the next state
# goes on from it (the robot's clock really moved).
max_utime_jump: 0.05
# A finite state outside these bounds is impossible (a corrupt or hostile sender): answered SAFE,
# counted as implausible, never stepped on.
plausibility:
  workspace_radius: 100.0   # m, ball position from the origin
  max_yaw: 1000.0           # rad
  max_lean_deg: 60.0        # fallen
  velocity_factor: 2.0      # times the model's joint and ball velocity limits
  max_lean_rate: 20.0       # rad/s, pitch and roll rates (the model states no limit for them)
  joint_margin: 0.5         # rad beyond the arm joint limits
# A state further ahead of the controller's clock (s) is jumped to: a controller slower than real
# time skips the ticks it cannot afford instead of falling further behind.
max_catch_up: 0.015
limits:
  # Empty: the model's actuator effort limits (8 N m ball drive, 6 N m yaw, 20/20/12 N m arms).
  max_torque: []
  # N m/s: ball drive x, y, yaw, then the six arm joints. Above what the controllers ask in the
  # shipped scenarios (a torque can swing its full range in a few milliseconds), so the limit
  # catches a broken command without shaping a good one.
  max_torque_rate: [2000.0, 2000.0, 1500.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0]
# The MPCs solve on the wall clock, each in a process of its own, from the newest state: no state
# waits for a solve; plans older than the scenario's latency.max_plan_age / max_draft_age make the
# controller hold position with its arms retracted. false: the scenario's fixed latencies (lockstep only).
real_time: true
# SCHED_FIFO priority of the loop while it answers the robot (1-99; 0: normal scheduling), as a
# robot runs its control loop; the MPC workers run below it. Refused by the OS (no CAP_SYS_NICE or
# RLIMIT_RTPRIO): one warning, normal priority.
real_time_priority: 50
