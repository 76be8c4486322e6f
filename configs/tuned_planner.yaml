# Tuned potential-field planner (the 'tuned' baseline). Generated; do not edit by hand.
planner:
  attraction_gain_1_s: 1.5771624934682846
  repulsion_gain: 2.140802437704395e-06
  influence_distance_m: 0.09870983074886834
  n_psp: 5
  damping: 0.001
  whole_body: true
found_by:
  command: python -m cc_rl.policies tune --candidates 32 --episodes 16 --seed 0 --out
    configs/tuned_planner.yaml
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
  mean_min_clearance_m: 0.002560396304366195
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
      mean_min_clearance_m: 0.004426522164230906
    paper-body:
      success_rate: 0.1875
      collision_rate: 0.6875
      mean_min_clearance_m: 0.000996383264132995
    random:
      success_rate: 0.4375
      collision_rate: 0.5
      mean_min_clearance_m: 0.0028905882289273523
    transient:
      success_rate: 0.5
      collision_rate: 0.5
      mean_min_clearance_m: 0.0026359731610011115
    mismatch:
      success_rate: 0.25
      collision_rate: 0.6875
      mean_min_clearance_m: 0.0018525147035386097
- index: 28
  score: -0.125
  mean_min_clearance_m: 0.0017384254527477536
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
      mean_min_clearance_m: 0.002675775484626601
    paper-body:
      success_rate: 0.1875
      collision_rate: 0.8125
      mean_min_clearance_m: 0.00013849310822115855
    random:
      success_rate: 0.375
      collision_rate: 0.5625
      mean_min_clearance_m: 0.0021873445477464666
    transient:
      success_rate: 0.5625
      collision_rate: 0.4375
      mean_min_clearance_m: 0.002404892078402306
    mismatch:
      success_rate: 0.1875
      collision_rate: 0.75
      mean_min_clearance_m: 0.0012856220447422357
- index: 23
  score: -0.2125
  mean_min_clearance_m: 0.0031101248429536463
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
      mean_min_clearance_m: 0.005532548558452021
    paper-body:
      success_rate: 0.125
      collision_rate: 0.625
      mean_min_clearance_m: 0.0013503842360329218
    random:
      success_rate: 0.1875
      collision_rate: 0.5
      mean_min_clearance_m: 0.0030545726498782564
    transient:
      success_rate: 0.625
      collision_rate: 0.375
      mean_min_clearance_m: 0.0033154288387127685
    mismatch:
      success_rate: 0.0625
      collision_rate: 0.625
      mean_min_clearance_m: 0.0022976899316922653
- index: 30
  score: -0.275
  mean_min_clearance_m: 0.0014288712261900209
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
      mean_min_clearance_m: 0.002461683408462251
    paper-body:
      success_rate: 0.375
      collision_rate: 0.5625
      mean_min_clearance_m: 0.0003945003702782526
    random:
      success_rate: 0.1875
      collision_rate: 0.75
      mean_min_clearance_m: 0.001401894192452253
    transient:
      success_rate: 0.4375
      collision_rate: 0.5625
      mean_min_clearance_m: 0.001564856082425791
    mismatch:
      success_rate: 0.125
      collision_rate: 0.75
      mean_min_clearance_m: 0.0013214220773315574
- index: 20
  score: -0.2875
  mean_min_clearance_m: 0.002201363910685596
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
      mean_min_clearance_m: 0.004346997631187675
    paper-body:
      success_rate: 0.1875
      collision_rate: 0.625
      mean_min_clearance_m: 0.0014777839063438794
    random:
      success_rate: 0.125
      collision_rate: 0.75
      mean_min_clearance_m: 0.0014044281600815052
    transient:
      success_rate: 0.4375
      collision_rate: 0.5625
      mean_min_clearance_m: 0.0020724700638949205
    mismatch:
      success_rate: 0.1875
      collision_rate: 0.6875
      mean_min_clearance_m: 0.0017051397919199992
