# neo-YQWG: the issue-14 option sweep's config (README, "Measured with the yaw compensation"):
# the resolved neo config with option set YQWG (A = no yaw compensation, Q_yaw 20; Y = the
# onboard yaw-rate compensator; Q = tracker Q_yaw 200; W = tracker.image_weight 2;
# G = onboard.wind_aware_goal 1).
name: neo-YQWG
prefix: tavn
model:
  tau_roll: 0.3655
  k_roll: 1.023
  tau_pitch: 0.3225
  k_pitch: 1.024
  drag_kd: 0.02454
  g: 9.81
limits:
  u_min:
  - -0.436
  - -0.436
  - -1.5
  - 5.0
  u_max:
  - 0.436
  - 0.436
  - 1.5
  - 20.0
camera:
  width: 752
  height: 480
  fx: 448.1
  fy: 448.1
  cx: 376.0
  cy: 240.0
  rate_hz: 30.0
  p_cb:
  - 0.15
  - 0.055
  - -0.06
  R_bc:
  - - 0.0
    - -0.3420201433256687
    - 0.9396926207859084
  - - -1.0
    - 0.0
    - 0.0
  - - 0.0
    - -0.9396926207859084
    - -0.3420201433256687
tracker:
  N: 20
  dt: 0.1
  rk4_substeps: 2
  Q:
  - 80.0
  - 80.0
  - 120.0
  - 10.0
  - 10.0
  - 200.0
  - 80.0
  - 80.0
  - 100.0
  R:
  - 50.0
  - 50.0
  - 10.0
  - 1.0
  P:
  - 160.0
  - 160.0
  - 240.0
  - 20.0
  - 20.0
  - 40.0
  - 160.0
  - 160.0
  - 200.0
  qp_max_iter: 60
  image_weight: 2.0
planner:
  N: 55
  rk4_substeps: 2
  Q:
  - 0.1
  - 0.1
  - 0.1
  - 0.0
  - 0.0
  - 0.5
  - 0.5
  - 0.5
  - 0.5
  R:
  - 150.0
  - 150.0
  - 5.0
  - 2.0
  h_x: 0.03
  u_ref:
  - 0.0
  - 0.0
  - 0.0
  - 9.81
  pixel_target:
  - 376.0
  - 240.0
  max_iter: 50
  qp_max_iter: 50
  tol: 1.0e-08
  H: null
observer:
  dt: 0.01
  q_vel: 0.1
  q_force: 0.3
  r_pos: 0.01
  r_vel: 0.02
  init_std_pos: 0.05
  init_std_vel: 0.1
  init_std_force: 1.0
  f_max: 5.0
onboard:
  control_hz: null
  state_timeout: 0.1
  replan_hz: 0.0
  replan_hz_max: 20.0
  replan_min_remaining: 1.0
  replan_max_iterations: 30
  init_iterations: 10
  meas_std:
  - 0.1
  - 0.1
  - 0.05
  - 0.02
  accel_std: 0.05
  yaw_accel_std: 0.01
  rate_prior_std:
  - 1.0
  - 1.0
  - 1.0
  - 0.1
  desired_view:
  - 0.0
  - 0.0
  - 4.0
  safe_thrust: null
  thrust_map:
    hover_throttle: 0.402
    c0: null
    c1: null
  wind_aware_goal: 1
  yaw_rate:
    gain: 0.6856
    tau: 0.6969
    tau_closed: 0.2
plant:
  mass: 3.42
  inertia:
  - 0.060887
  - 0.0687913
  - 0.148916
  k_f: 1.269e-05
  k_m: 0.016754
  rotor_drag: 0.00020673
  motor_tau: 0.0182
  omega_max: 1047.2
  dt: 0.001
  attitude:
    kp_roll: 70.0
    kd_roll: 25.0
    ki_roll: 2.0
    kp_pitch: 70.0
    kd_pitch: 22.0
    ki_pitch: 2.0
    kp_yaw_rate: 1.0
    integrator_limit: 0.3
  frame: null
  arm_length: 0.2895
  rotor_angles_deg:
  - 30.0
  - 90.0
  - 150.0
  - -150.0
  - -90.0
  - -30.0
  rotor_directions:
  - 1
  - -1
  - 1
  - -1
  - 1
  - -1
  rotors: null
sensors:
  position_std: 0.01
  attitude_std: 0.002
  velocity_std: 0.02
