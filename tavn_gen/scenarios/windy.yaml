# windy: beyond the paper.  paper-sim's start, tag, camera view and noise in a steady
# 2 m/s headwind (blowing from the tag towards the vehicle, world -y) with 1 m/s gusts
# (first-order Gauss-Markov, stationary std per axis, 2 s correlation time).  The
# vehicle has to lean into the wind (about 3 degrees nose down at hover for the neo), so
# the camera sees the tag off p_i at the level-hover goal of eq. 3.
# Fly it with `tavn-gen fly --scenario windy`, or `tavn-gen experiment windy`.
# Units: SI, angles in radians. Frames: world ENU, z up.
name: windy

start: [8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0]

target:
  position: [5.948112675780602, 5.908813041766038, 7.971919426697325]
  facing_yaw: -1.571592653589793
  size: 1.0
  tag_id: 0

desired_view: [0.0, 0.0, 4.0]

detection_noise:
  position_std: [0.05, 0.05, 0.05]
  yaw_std: 0.02

sensor_noise_scale: 1.0

# m/s, world: the mean wind, and the gust std of each axis
wind:
  mean: [0.0, -2.0, 0.0]
  gust_std: 1.0
  gust_tau: 2.0
external_force:
  constant: [0.0, 0.0, 0.0]
  gust_std: 0.0
  gust_tau: 2.0

extra_time: 3.0

t_f_values: [10.2, 7.5, 6.6, 5.1]
trials: 10
