# tavn-gen vehicle config: a light, fast multirotor (attitude lag tau ~ 0.09 s, K_D ~ 0.05).
# Units: SI, angles in radians. Example config for other vehicles than the NEO.
name: light
prefix: tavn

# Controller model (paper eq. 2). A light racer-class vehicle; replace by `tavn-gen identify` values.
model:
  tau_roll: 0.09
  k_roll: 1.0
  tau_pitch: 0.09
  k_pitch: 1.0
  drag_kd: 0.05
  g: 9.81

# Box limits on u = [roll_cmd, pitch_cmd, yaw_rate_cmd, thrust_cmd].
limits:
  u_min: [-0.6, -0.6, -2.0, 3.0]
  u_max: [0.6, 0.6, 2.0, 25.0]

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

# Reference plant for host simulation (a six-rotor stand-in scaled to the mass).
plant:
  mass: 0.8
  inertia: [0.005, 0.005, 0.009]
  arm_length: 0.12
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
