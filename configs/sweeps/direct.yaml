# The ablation of the residual: PPO in direct control of the tendon speeds (no planner under it),
# started from a behaviour-cloned copy of the tuned planner (bc_warmstart in configs/hyperparams/ppo.yml),
# on `random`, against the residual agents at the same budget:
#   python -m cc_rl.sweep configs/sweeps/direct.yaml --root runs/comparison
description: direct PPO (behaviour-cloned from tuned, then PPO), 3 seeds x 2M steps
root: runs/comparison
defaults:
  algo: ppo
  scenario: random
  residual: false
  n_envs: 64
  eval_freq: 500000
  eval_episodes: 100
groups:
  - name: ppo-direct
    steps: 2000000
    seeds: [0, 1, 2]
evaluation:
  scenarios: [random, paper-body, transient]
  episodes: 100
  baselines: [tuned]
  model: best
