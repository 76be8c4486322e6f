# random -- generalisation over the reachable workspace.
# Tests: random start (tendons uniform within the limits, 2 mm inside) and a reachable goal (the tip
# of a random configuration within the limits, >= 20 mm from the start tip); 1-3 spheres of radius
# 3-8 mm at 0.02-0.08 m/s crossing near the body along the start->goal motion (reference
# configuration lambda in [0, 1], backbone point xi 0.35-1), missing it by 0-15 mm, up to ~17 deg off
# horizontal, closest approach at 1.5-8 s; 20 % of them bounce elastically inside a 30x30x20 cm box
# (so they may come back). Random initial EKF estimate; default sensor.
name: random
description: "random start/goal, 1-3 spheres (3-8 mm, 0.02-0.08 m/s) crossing near the body"
start: {mode: random, limit_margin_m: 0.002}
goal: {mode: random, min_distance_m: 0.02}
estimate: {mode: random}
obstacles:
  count: [1, 3]
  radius_m: [0.003, 0.008]
  speed_m_s: [0.02, 0.08]
  bounce_prob: 0.2
  box_min_m: [-0.15, -0.15, 0.0]
  box_max_m: [0.15, 0.15, 0.2]
  ref_lambda: [0.0, 1.0]
  ref_xi: [0.35, 1.0]
  offset_m: [0.0, 0.015]
  elevation_rad: [0.0, 0.3]
  crossing_time_s: [1.5, 8.0]
  initial_clearance_m: [0.03, null]
sensor: {}
avoid_margin_m: 0.003
