# Tuned potential-field planner (the 'tuned' baseline). Generated; do not edit by hand.
planner:
  attraction_gain_1_s: 1.5771624934682846
  repulsion_gain: 2.140802437704395e-06
  influence_distance_m: 0.09870983074886834
  n_psp: 5
  damping: 0.001
  whole_body: true
found_by:
  command: python -m cc_rl.policies tune --candidates 32 --episodes 16 --seed 0
  method: seeded random search (Table I + candidates-1 draws), direct env, training
    seeds only
  search_space:
    repulsion_gain:
    - 1.0e-09
    - 1.0e-05
    influence_distance_m:
    - 0.02
    - 0.12
    attraction_gain_1_s:
    - 0.5
    - 5.0
    n_psp:
    - 1
    - 6
  scenarios:
  - paper-tip
  - paper-body
  - random
  - transient
  - mismatch
  episodes_per_scenario: 16
  train_reset_seeds: 100000*(0 % 10) + [0, 16)
  score: mean over scenarios of success_rate - collision_rate; ties by mean min clearance
  best_score: -0.1
leaderboard_top5:
- index: 15
  score: -0.1
  mean_min_clearance_m: 0.0025524645273077382
  planner:
    attraction_gain_1_s: 1.5771624934682846
    repulsion_gain: 2.140802437704395e-06
    influence_distance_m: 0.09870983074886834
    n_psp: 5
    damping: 0.001
    whole_body: true
  per_scenario:
    paper-tip:
      success_rate: 0.75
      collision_rate: 0.25
      mean_min_clearance_m: 0.004427659687362744
    paper-body:
      success_rate: 0.1875
      collision_rate: 0.6875
      mean_min_clearance_m: 0.0009961166843709983
    random:
      success_rate: 0.4375
      collision_rate: 0.5
      mean_min_clearance_m: 0.002917103601825683
    transient:
      success_rate: 0.5
      collision_rate: 0.5
      mean_min_clearance_m: 0.002635973095673127
    mismatch:
      success_rate: 0.25
      collision_rate: 0.6875
      mean_min_clearance_m: 0.0017854695673061396
- index: 28
  score: -0.125
  mean_min_clearance_m: 0.0017382565710559717
  planner:
    attraction_gain_1_s: 4.876829662203297
    repulsion_gain: 6.742806836065006e-06
    influence_distance_m: 0.03487640122324979
    n_psp: 6
    damping: 0.001
    whole_body: true
  per_scenario:
    paper-tip:
      success_rate: 0.8125
      collision_rate: 0.1875
      mean_min_clearance_m: 0.0026758985146363
    paper-body:
      success_rate: 0.1875
      collision_rate: 0.8125
      mean_min_clearance_m: 0.00013836161178089985
    random:
      success_rate: 0.375
      collision_rate: 0.5625
      mean_min_clearance_m: 0.0021865036394566645
    transient:
      success_rate: 0.5625
      collision_rate: 0.4375
      mean_min_clearance_m: 0.0024048922140029105
    mismatch:
      success_rate: 0.1875
      collision_rate: 0.75
      mean_min_clearance_m: 0.001285626875403084
- index: 23
  score: -0.225
  mean_min_clearance_m: 0.0030170019977777867
  planner:
    attraction_gain_1_s: 2.570203126890932
    repulsion_gain: 9.558418047801023e-06
    influence_distance_m: 0.11489436749377653
    n_psp: 6
    damping: 0.001
    whole_body: true
  per_scenario:
    paper-tip:
      success_rate: 0.5
      collision_rate: 0.4375
      mean_min_clearance_m: 0.005476115939268451
    paper-body:
      success_rate: 0.125
      collision_rate: 0.625
      mean_min_clearance_m: 0.001247127014084035
    random:
      success_rate: 0.1875
      collision_rate: 0.5
      mean_min_clearance_m: 0.0030402302475795997
    transient:
      success_rate: 0.625
      collision_rate: 0.375
      mean_min_clearance_m: 0.0033154287973348683
    mismatch:
      success_rate: 0.0625
      collision_rate: 0.6875
      mean_min_clearance_m: 0.0020061079906219803
- index: 30
  score: -0.275
  mean_min_clearance_m: 0.0014302540414884678
  planner:
    attraction_gain_1_s: 1.6975862253153167
    repulsion_gain: 1.6125838828239543e-06
    influence_distance_m: 0.11235301597834695
    n_psp: 2
    damping: 0.001
    whole_body: true
  per_scenario:
    paper-tip:
      success_rate: 0.5625
      collision_rate: 0.4375
      mean_min_clearance_m: 0.0024614006945113025
    paper-body:
      success_rate: 0.375
      collision_rate: 0.5625
      mean_min_clearance_m: 0.000393974452643773
    random:
      success_rate: 0.1875
      collision_rate: 0.75
      mean_min_clearance_m: 0.0014010284579600235
    transient:
      success_rate: 0.4375
      collision_rate: 0.5625
      mean_min_clearance_m: 0.0015648559966156472
    mismatch:
      success_rate: 0.125
      collision_rate: 0.75
      mean_min_clearance_m: 0.0013300106057115924
- index: 20
  score: -0.2875
  mean_min_clearance_m: 0.0022010480231562947
  planner:
    attraction_gain_1_s: 0.9747287580660329
    repulsion_gain: 5.867491133867289e-06
    influence_distance_m: 0.056511016824482854
    n_psp: 2
    damping: 0.001
    whole_body: true
  per_scenario:
    paper-tip:
      success_rate: 0.625
      collision_rate: 0.375
      mean_min_clearance_m: 0.004346334818954978
    paper-body:
      success_rate: 0.1875
      collision_rate: 0.625
      mean_min_clearance_m: 0.0014768581374507907
    random:
      success_rate: 0.125
      collision_rate: 0.75
      mean_min_clearance_m: 0.0014029805889408196
    transient:
      success_rate: 0.4375
      collision_rate: 0.5625
      mean_min_clearance_m: 0.002072469385602039
    mismatch:
      success_rate: 0.1875
      collision_rate: 0.6875
      mean_min_clearance_m: 0.0017065971848328467
