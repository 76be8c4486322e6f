# paper-tip -- the paper's Fig. 6 (Ataka et al. 2016, section IV).
# Tests: tip-level avoidance while holding a fixed goal, starting from a random EKF estimate.
# Start: kappa = 7 1/m, phi = 0, s = 0.1 m (tip ~ (33.6, 0, 92.0) mm); goal: the tip of kappa = 7,
# phi = 120 deg (~ (-16.8, 29.1, 92.0) mm). Both jittered by +-1 mm per tendon (tip moves a few mm).
# One sphere, radius 5 mm, 0.04 m/s, horizontal straight line crossing near the tip's height next to
# the goal configuration (lambda 0.85-1), missing the reference point by 5-12 mm: an arm that ignores
# it collides (collision = centre within 20 mm of the backbone) or comes close; bending away avoids it.
# The obstacle starts far (initial clearance >= 40 mm; closest approach after 3-4 s) so the filter
# has converged before it matters -- the paper's stated assumption.
name: paper-tip
description: "Fig. 6: one 5 mm sphere at 0.04 m/s crossing near the tip's height beside a fixed goal"
start: {mode: fixed, q_m: [0.1, 0.10812, 0.09188], jitter_m: 0.001}
goal: {mode: fixed, q_m: [0.09188, 0.1, 0.10812], jitter_m: 0.001}
estimate: {mode: random}
obstacles:
  count: [1, 1]
  radius_m: [0.005, 0.005]
  speed_m_s: [0.04, 0.04]
  ref_lambda: [0.85, 1.0]
  ref_xi: [0.95, 1.0]
  offset_m: [0.005, 0.012]
  elevation_rad: [0.0, 0.0]
  crossing_time_s: [3.0, 4.0]
  initial_clearance_m: [0.04, null]
sensor: {}            # SensorConfig defaults: 5 mm tip noise, no missing readings, exact tracker
avoid_margin_m: 0.003
