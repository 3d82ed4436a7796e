# tavn-gen vehicle config: a 1.2 kg quadrotor with tight input limits (±0.35 rad, thrust 4-18 m/s^2).
# Units: SI, angles in radians. Example config for other vehicles than the NEO.
name: quad
prefix: tavn

# Controller model (paper eq. 2), identified from the quad-X plant below by
# `tavn-gen identify --config quad --write FILE`; for your vehicle use
# `tavn-gen identify --log FILE` (docs/bring-up.md).
model:
  tau_roll: 0.1781
  k_roll: 1.016
  tau_pitch: 0.1781
  k_pitch: 1.016
  drag_kd: 0.01943
  g: 9.81

# Box limits on u = [roll_cmd, pitch_cmd, yaw_rate_cmd, thrust_cmd].
limits:
  u_min: [-0.35, -0.35, -1.5, 4.0]
  u_max: [0.35, 0.35, 1.5, 18.0]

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

# Reference plant for host simulation: a quad-X (PX4 Iris class) with the rotor
# constants of the RotorS iris model and a mav_control_rw-style attitude PID.
plant:
  mass: 1.2
  inertia: [0.011, 0.011, 0.021]
  frame: quad_x               # rotors at 45, 135, -135, -45 deg; first ccw, alternating
  arm_length: 0.175
  k_f: 5.84e-6                # N/(rad/s)^2
  k_m: 0.06                   # m (reaction torque per unit thrust)
  rotor_drag: 8.06428e-5
  motor_tau: 0.0125
  omega_max: 1100.0
  dt: 0.001
  attitude:                   # PID on angular acceleration (rad/s^2 per rad), faster than the NEO's
    kp_roll: 150.0
    kd_roll: 26.0
    ki_roll: 4.0
    kp_pitch: 150.0
    kd_pitch: 26.0
    ki_pitch: 4.0
    kp_yaw_rate: 2.0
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

# Onboard core: the defaults, and the yaw-rate response r' = (gain·u − r)/tau of this
# quad's yaw loop (kp_yaw_rate 2 with rotor-drag damping), identified from its plant by
# `tavn-gen identify --config quad` (yaw-rate steps; R² 1.00000); the core inverts it so
# the yaw rate follows the tracker's command with tau_closed (firmware_host/README.md).
onboard:
  yaw_rate:
    gain: 0.8579
    tau: 0.4318
    tau_closed: 0.2
