# transient -- avoidance before the filter has converged (breaks the paper's "obstacle starts far").
# Tests: the EKF starts 4-8 mm off per tendon (random signs; the start keeps 8 mm inside the limits
# so the offset is not clipped) while one 5 mm sphere at 0.04 m/s is already near the body: initial
# clearance 5-30 mm, closest approach to the start configuration's body (xi 0.5-1) after 0.5-1.2 s,
# missing it by 4-12 mm. Random reachable goal >= 20 mm away; default sensor.
name: transient
description: "EKF starts 4-8 mm/tendon off while a sphere is already near the body"
start: {mode: random, limit_margin_m: 0.008}
goal: {mode: random, min_distance_m: 0.02}
estimate: {mode: offset, offset_m: [0.004, 0.008]}
obstacles:
  count: [1, 1]
  radius_m: [0.005, 0.005]
  speed_m_s: [0.04, 0.04]
  ref_lambda: [0.0, 0.2]
  ref_xi: [0.5, 1.0]
  offset_m: [0.004, 0.012]
  elevation_rad: [0.0, 0.0]
  crossing_time_s: [0.5, 1.2]
  initial_clearance_m: [0.005, 0.03]
sensor: {}
avoid_margin_m: 0.003
