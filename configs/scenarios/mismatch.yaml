# mismatch -- robustness to a wrong model and a poor sensor.
# Tests: the true arm's tendon distance d and arc-length scale are each off by up to +-10 % (uniform),
# the tip tracker is noisier (8 mm) and drops 10 % of readings, the obstacle tracker adds 3 mm /
# 0.01 m/s Gaussian noise. Geometry as `random` with 1-2 spheres (no bouncing). Collisions and the
# goal are judged on the TRUE (mismatched) arm; the goal is reachable by the true arm.
name: mismatch
description: "true d and length +-10 %, 8 mm noise, 10 % missing readings, noisy obstacle tracker"
start: {mode: random, limit_margin_m: 0.002}
goal: {mode: random, min_distance_m: 0.02}
estimate: {mode: random}
obstacles:
  count: [1, 2]
  radius_m: [0.003, 0.008]
  speed_m_s: [0.02, 0.08]
  ref_lambda: [0.0, 1.0]
  ref_xi: [0.35, 1.0]
  offset_m: [0.0, 0.015]
  elevation_rad: [0.0, 0.3]
  crossing_time_s: [1.5, 8.0]
  initial_clearance_m: [0.03, null]
mismatch:
  tendon_distance_scale: [0.9, 1.1]
  length_scale: [0.9, 1.1]
sensor:
  tip_noise_std_m: 0.008
  missing_reading_prob: 0.1
  obstacle_position_noise_std_m: 0.003
  obstacle_velocity_noise_std_m_s: 0.01
avoid_margin_m: 0.003
