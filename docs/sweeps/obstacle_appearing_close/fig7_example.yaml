# Written by scripts/fig7_success_region.py from obstacle_appearing_close's pair 11; arm_contacts: false for the ball drive alone.
name: fig7_example
description: 'Pair 11 of obstacle_appearing_close: only the arm contacts avoided the
  box.'
duration: 12.0
plant:
  time_step: 0.001
  use_sampled_output_ports: false
  penetration_allowance: 0.001
  stiction_tolerance: 0.0001
  contact_model: point
  discrete_contact_approximation: lagged
  sap_near_rigid_threshold: 1.0
  contact_surface_representation: polygon
  adjacent_bodies_collision_filters: true
walls:
- name: side_wall
  start: [-1.0, 0.38]
  end: [5.0, 0.38]
  thickness: 0.1
  height: 2.0
surfaces: []
world_file: ''
obstacles:
- name: box
  center: [0.9000108504896016, -0.09885199569007769]
  size: [0.3297450604217399, 0.5066475231978318, 0.8]
  yaw_deg: 0.0
  appear_time: 1.0633481126001778
initial:
  position: [0.0, 0.0]
  yaw_deg: 0.0
  lean_deg: [0.0, 0.0]
  velocity: [0.0, 0.0]
  yaw_rate_deg: 0.0
pushes: []
goal:
  position: [3.0, 0.0]
  yaw_deg: 0.0
body_controller:
  position_gain: 0.3129
  velocity_gain: 0.2642
  position_integral_gain: 0.05
  lean_gain: 127.85
  lean_rate_gain: 30.2
  yaw_gain: 4.0
  yaw_integral_gain: 0.3
  yaw_rate_gain: 1.6
  max_lean_command: 0.2
  max_ball_torque: 8.0
  max_yaw_torque: 6.0
  max_integral: 0.5
  update_period: 0.001
observer:
  bandwidth: 10.0
  gate: 0.4
  contact_margin: 0.03
  max_speed: 0.3
  hold_time: 0.4
  max_offset: 0.05
  update_period: 0.005
arm_controller:
  stiffness: [400.0, 400.0, 400.0]
  damping: [25.0, 25.0, 25.0]
  compensate_gravity: true
  braking_speed: 0.02
  braking_deceleration: 20.0
  braking_damping: 1200.0
  force_ramp_time: 0.03
  touch_gap: 0.003
  release_gap: 0.01
  obstacle_margin: 0.01
  update_period: 0.001
contact:
  mu: 0.6
  f_max: 50.0
  alpha: 30.0
  beta: 0.03
  penetration_weight: 3000.0
  slip_weight: 3.0
  friction_weight: 30.0
  min_normal_force: 0.0
  max_normal_force: 60.0
  force_scale: 30.0
  touch_down_speed: 0.1
  touch_down_deceleration: 20.0
  slack_penalty: 1000.0
  body_clearance: 0.03
  clearance_weight: 30000.0
  clearance_deceleration: 0.5
  hand_clearance: 0.01
schedule:
  force_threshold: 5.0
  min_duration: 0.1
controller: bilevel
arm_contacts: true
planner:
  speed: 0.5958849761494693
  acceleration: 0.5
  clearance: 0.45
  wall_clearance: 0.2
  sample_period: 0.05
  rate: 15.0
  replan_distance: 0.1
  replan_interval: 1.0
contact_implicit_mpc:
  horizon: 1.0
  num_intervals: 20
  rate: 15.0
  solver: active_set
  initial_iterations: 50
  sqp:
    iterations: 3
    proximal_weight: 0.01
    osqp_rho: 0.01
    osqp_eps: 0.0001
    osqp_max_iter: 4000
    piqp_eps_abs: 3.0e-05
    piqp_eps_rel: 3.0e-06
    piqp_eps_infeasible: 1.0e-08
    piqp_max_iter: 100
    active_set_delta: 1.0e-06
    active_set_eps: 1.0e-07
    active_set_max_iter: 10
    active_set_multiplier_updates: 30
  weights:
    momentum: 3.0
    angular_momentum: 3.0
    position: 0.1
    yaw: 0.3
    lean: 0.05
    arm: 0.3
    imbd_force: 60.0
    yaw_torque: 5.0
    joint_velocity: 3.0
    alpha: 1.0
    terminal_factor: 3.0
hybrid_mpc:
  horizon: 1.0
  num_intervals: 20
  rate: 200.0
  solver: active_set
  initial_iterations: 50
  sqp:
    iterations: 1
    proximal_weight: 0.01
    osqp_rho: 0.01
    osqp_eps: 0.0001
    osqp_max_iter: 4000
    piqp_eps_abs: 3.0e-05
    piqp_eps_rel: 3.0e-06
    piqp_eps_infeasible: 1.0e-08
    piqp_max_iter: 100
    active_set_delta: 1.0e-06
    active_set_eps: 1.0e-07
    active_set_max_iter: 10
    active_set_multiplier_updates: 30
  weights:
    momentum: 3.0
    angular_momentum: 3.0
    position: 0.1
    yaw: 0.3
    lean: 0.05
    arm: 0.3
    imbd_force: 60.0
    yaw_torque: 5.0
    joint_velocity: 3.0
    alpha: 1.0
    terminal_factor: 3.0
latency:
  contact_implicit: 0.06
  hybrid: 0.02
  worker_processes: true
  real_time: false
  max_plan_age: 0.05
  max_draft_age: 0.25
  worker_niceness: 10
plant_error:
  body_mass_offset: 0.0
  body_com_offset: [0.0, 0.0, 0.0]
estimate_noise:
  position_std: 0.0
  velocity_std: 0.0
  period: 0.001
  seed: 0
visualization:
  meshcat: true
  record_html: false
  publish_rate: 30.0
  target_realtime_rate: 0.0
