# paper-sim: the simulation experiment of the paper (section V, docs/design.md §6).
# Units: SI, angles in radians. Frames: docs/design.md §1 (world ENU, z up).
name: paper-sim

# x0 = [px, py, pz, roll, pitch, yaw, vx, vy, vz]
start: [8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0]

# AprilTag 36h11 id 0 on a vertical wall. The centre is stored to full precision so
# that, with the neo camera mount and desired_view below, the noise-free goal of
# eq. 3 is exactly p = (6, 2, 9.4), yaw = 1.57 (facing_yaw = 1.57 - pi).
target:
  position: [5.948112675780602, 5.908813041766038, 7.971919426697325]
  facing_yaw: -1.571592653589793
  size: 1.0
  tag_id: 0

# d_T^C: the tag 4 m in front of the camera, on the optical axis (p_i = principal point).
desired_view: [0.0, 0.0, 4.0]

# The paper's w in R^4: white noise on the detected goal's x, y, z (m) and yaw (rad),
# one draw per trial. 5 cm / 0.02 rad: a 1 m tag detected from 8-17 m with subpixel
# corner refinement (docs/design.md §9: ~4 cm at 8 m).
detection_noise:
  position_std: [0.05, 0.05, 0.05]
  yaw_std: 0.02

# Multiplies the config's sensors.* standard deviations.
sensor_noise_scale: 1.0

# The paper's RotorS runs had no wind.
wind:
  mean: [0.0, 0.0, 0.0]
  gust_std: 0.0
  gust_tau: 2.0
external_force:
  constant: [0.0, 0.0, 0.0]
  gust_std: 0.0
  gust_tau: 2.0

# Seconds flown after t_f (hover at the goal, settling).
extra_time: 3.0

# Final times of the paper's table I: s_nom = 20.6 m / t_f.
t_f_values: [10.2, 7.5, 6.6, 5.1]
trials: 10
