# tavn-gen vehicle config: Asctec/RotorS NEO11 hexacopter with a VI-Sensor camera.
# Units: SI, angles in radians (camera pitch in the comment only). Frames: docs/design.md §1.
name: neo
prefix: tavn

# Controller model (paper eq. 2). Identified from the plant simulator by
# `tavn-gen identify` (roll/pitch step responses and constant-attitude drag
# flights); values written by `tavn-gen identify --write FILE`.
# mav_control_rw's neo11 values were tau 0.257/0.259, k 0.75/0.78, K_D 0.01.
model:
  tau_roll: 0.3655
  k_roll: 1.023
  tau_pitch: 0.3225
  k_pitch: 1.024
  drag_kd: 0.02454
  g: 9.81

# Box limits on u = [roll_cmd, pitch_cmd, yaw_rate_cmd, thrust_cmd].
limits:
  u_min: [-0.436, -0.436, -1.5, 5.0]
  u_max: [0.436, 0.436, 1.5, 20.0]

camera:
  width: 752
  height: 480
  fx: 448.1
  fy: 448.1
  cx: 376.0
  cy: 240.0
  rate_hz: 30.0
  p_cb: [0.15, 0.055, -0.06]
  # R_BC = Ry(+20 deg) * R_opt: optical axis pitched 20 deg below body x.
  R_bc:
    - [0.0, -0.3420201433256687, 0.9396926207859084]
    - [-1.0, 0.0, 0.0]
    - [0.0, -0.9396926207859084, -0.3420201433256687]

# Real-time NMPC tracker (paper eq. 5). Diagonal weights in state/control order.
tracker:
  N: 20
  dt: 0.1
  rk4_substeps: 2
  # (Q_yaw 200 flies better with the yaw-rate compensator, README issue 14, but on 1 of 20
  # random large-error OCPs the converged RTI then stops 1 % above IPOPT's optimum:
  # tests/test_tracker.py; not shipped)
  Q: [80.0, 80.0, 120.0, 10.0, 10.0, 20.0, 80.0, 80.0, 100.0]
  R: [50.0, 50.0, 10.0, 1.0]
  P: [160.0, 160.0, 240.0, 20.0, 20.0, 40.0, 160.0, 160.0, 200.0]
  qp_max_iter: 60   # PDAS iterations per QP; the PBVS start needs up to ~40 on one tick

# Optimal visual-servoing planner (paper eq. 4).
# Weights tuned on paper-sim (all four t_f): h_x = 0.03 keeps the tag within ~10-50 px
# of p_i for t_f >= 6.6 s; small position Q and R_attitude = 150 keep the attitude
# commands smooth (no roll bang at t_f = 5.1 s) for the tracker that follows them;
# R_thrust = 2 lets the plan climb/dip to offset the pitch (paper §V).
# RK4 with 2 substeps: re-simulated with 8 substeps the plan drifts < 1e-5 per step.
planner:
  N: 55
  rk4_substeps: 2
  Q: [0.1, 0.1, 0.1, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5]
  R: [150.0, 150.0, 5.0, 2.0]
  h_x: 0.03
  u_ref: [0.0, 0.0, 0.0, 9.81]
  pixel_target: [376.0, 240.0]   # p_i of eq. 4.d: the principal point (d_T^C on the optical axis)
  max_iter: 50
  qp_max_iter: 50
  tol: 1.0e-8

# Reference plant (docs/design.md §5, RotorS neo11.xacro and mav_control_rw attitude PID).
plant:
  mass: 3.42
  inertia: [0.060887, 0.0687913, 0.148916]
  arm_length: 0.2895
  rotor_angles_deg: [30.0, 90.0, 150.0, -150.0, -90.0, -30.0]
  rotor_directions: [1, -1, 1, -1, 1, -1]   # +1 ccw, -1 cw (seen from above)
  k_f: 1.269e-5
  k_m: 0.016754
  rotor_drag: 2.0673e-4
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

# State-estimate noise (standard deviations), seeded per flight.
sensors:
  position_std: 0.01
  attitude_std: 0.002
  velocity_std: 0.02

# Disturbance observer: Kalman filter on [p, v, f_ext] (f_ext per unit mass, random walk),
# fed with the state estimate; its f_ext goes to the tracker (paper eq. 5).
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

# Onboard core (firmware_host/tavn_onboard): the flight loop around the solvers.
onboard:
  state_timeout: 0.1          # s: a tick with an older state estimate commands the safe hover
  replan_hz: 0.0              # default re-plan rate for a runner (0 = plan once, as the paper)
  replan_hz_max: 20.0         # Hz: at most one re-plan every 5 control ticks
  replan_min_remaining: 1.0   # s: no re-plan when less than this remains before t_f
  init_iterations: 10         # RTI iterations at start-up (first tick of hold/mission/after safe)
  # target filter (constant velocity): default detection std (x, y, z m, facing yaw rad),
  # white acceleration noise, yaw acceleration noise, prior std of the rates
  meas_std: [0.1, 0.1, 0.05, 0.02]
  accel_std: 0.05
  yaw_accel_std: 0.01
  rate_prior_std: [1.0, 1.0, 1.0, 0.1]
  desired_view: [0.0, 0.0, 4.0]   # d_T^C (m) of the eq. 3 goal (a scenario may override it)
  # safe mode: level attitude at this thrust (m/s^2; absent = model.g)
  # the runner's thrust map (SET_ATTITUDE_TARGET.thrust = c0 + c1·T): for the simulated
  # NEO the throttle is the thrust fraction, T / T_max with T_max = 6 k_f ω_max² / m
  # = 24.41 m/s², so it hovers at 9.81 / 24.41 = 0.402; fit c0, c1 for a real vehicle
  thrust_map:
    hover_throttle: 0.402
  # The vehicle's yaw-rate response r' = (gain·u − r)/tau to a held ψ̇ command u, which the
  # model (ψ̇ = ψ̇_cmd) leaves out: identified from the plant by `tavn-gen identify` (yaw-rate
  # steps ±0.3, ±0.6 rad/s; R² 1.00000; `--write` updates gain and tau). The core inverts it
  # so the yaw rate follows the tracker's command with tau_closed (firmware_host/README.md);
  # leave the block out for the paper's command.
  yaw_rate:
    gain: 0.6856
    tau: 0.6969
    tau_closed: 0.2
