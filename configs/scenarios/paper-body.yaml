# paper-body -- the paper's Fig. 7 (Ataka et al. 2016, section IV), its main claim.
# Tests: whole-body avoidance from a tip-only sensor: the sphere crosses near the MIDDLE of the body,
# where tip-only repulsion does not help. Same start, goal, estimate and sensor as paper-tip.
# The mid-body can only move ~2 cm sideways, so the line misses the reference mid-body point
# (xi 0.45-0.6 of the goal-side configuration) by 6-12 mm laterally: avoidable by bending away, hit
# (or nearly) by an arm that ignores it. Obstacle starts far (>= 40 mm clearance, closest at 3-4 s).
name: paper-body
description: "Fig. 7: one 5 mm sphere at 0.04 m/s crossing near mid-body beside a fixed goal"
start: {mode: fixed, q_m: [0.1, 0.10812, 0.09188], jitter_m: 0.001}
goal: {mode: fixed, q_m: [0.09188, 0.1, 0.10812], jitter_m: 0.001}
estimate: {mode: random}
obstacles:
  count: [1, 1]
  radius_m: [0.005, 0.005]
  speed_m_s: [0.04, 0.04]
  ref_lambda: [0.85, 1.0]
  ref_xi: [0.45, 0.6]
  offset_m: [0.006, 0.012]
  elevation_rad: [0.0, 0.0]
  crossing_time_s: [3.0, 4.0]
  initial_clearance_m: [0.04, null]
sensor: {}
avoid_margin_m: 0.003
