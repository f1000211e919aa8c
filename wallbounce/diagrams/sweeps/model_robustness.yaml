# A 40 N shove towards the wall while everything else the controller assumes is a little wrong: contact
# parameters, the body's mass and CoM (the plant's, against the controllers' model), the state estimate,
# the wall's distance and angle. Bi-level controller with arm contacts.
# Run: wallbounce sweep wallbounce/diagrams/sweeps/model_robustness.yaml --output runs/sweeps/model_robustness
name: model_robustness
description: 40 N shove with contact, model, estimate and wall errors; bi-level controller.
scenario: ../disturbance_rejection.yaml
trials: 100
seed: 21
overrides:
  controller: bilevel
  duration: 4.0
  latency: 0.02
vary:
  push_magnitude: {value: 40.0}
  push_start: {uniform: [0.3, 0.8]}
  push_duration: {uniform: [0.2, 0.4]}
  push_direction_deg: {uniform: [-15.0, 15.0]}
  wall_distance: {uniform: [0.46, 0.6]}  # m: nearer, a turned wall touches a hand at the start
  wall_angle_deg: {uniform: [-20.0, 20.0]}
  contact_f_max: {uniform: [40.0, 60.0]}
  contact_alpha: {uniform: [20.0, 40.0]}
  contact_beta: {uniform: [0.02, 0.04]}
  contact_mu: {uniform: [0.4, 0.8]}
  body_mass_offset: {normal: [0.0, 0.03]}
  body_com_offset_x: {uniform: [-0.01, 0.01]}
  body_com_offset_y: {uniform: [-0.01, 0.01]}
  estimate_position_noise: {uniform: [0.0, 0.002]}
  estimate_velocity_noise: {uniform: [0.0, 0.02]}
trial_timeout: 900.0
