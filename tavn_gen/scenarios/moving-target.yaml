# moving-target: beyond the paper (its conclusion: "iteratively recompute the optimal
# trajectory ... to cope also with the case of a moving target").  paper-sim's start,
# tag, camera view and noise, but the tag drives sideways (along the wall, world +x) at
# constant velocity from t = 0, as on a slowly driving vehicle.  Fly it with
# `tavn-gen fly --scenario moving-target --replan 2`, or compare plan-once with
# re-planning: `tavn-gen experiment moving-target --replan 2 5`.
# Units: SI, angles in radians. Frames: docs/design.md §1 (world ENU, z up).
name: moving-target

start: [8.0, -12.0, 14.0, 0.0, 0.0, 1.918, 0.0, 0.0, 0.0]

target:
  position: [5.948112675780602, 5.908813041766038, 7.971919426697325]
  facing_yaw: -1.571592653589793
  size: 1.0
  tag_id: 0
  # m/s, world: sideways, parallel to the tag face (its normal points to -y)
  velocity: [0.7, 0.0, 0.0]
  yaw_rate: 0.0

desired_view: [0.0, 0.0, 4.0]

# Per detection (the one at t = 0 and every re-plan detection): white noise on the
# goal a detection implies (x, y, z in m, yaw in rad), as in paper-sim.
detection_noise:
  position_std: [0.05, 0.05, 0.05]
  yaw_std: 0.02

sensor_noise_scale: 1.0

wind:
  mean: [0.0, 0.0, 0.0]
  gust_std: 0.0
  gust_tau: 2.0
external_force:
  constant: [0.0, 0.0, 0.0]
  gust_std: 0.0
  gust_tau: 2.0

extra_time: 3.0

t_f_values: [7.5, 5.1]
trials: 5
