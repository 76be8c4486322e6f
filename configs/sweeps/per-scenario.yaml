# Does training on the scenario an agent is judged on help? The best configuration of the comparison
# (residual PPO on the tuned planner) trained on paper-body and on transient instead of random:
#   python -m cc_rl.experiments.sweep configs/sweeps/per-scenario.yaml --root runs/comparison
# Its evaluation uses the published table's test seeds (evaluate.py --seed 0), so each row compares
# directly with the random-trained agents' rows in baselines/results/.
description: residual PPO on tuned, trained per scenario (paper-body, transient), 3 seeds x 4M steps (2M, then continued)
root: runs/comparison
defaults:
  algo: ppo
  base: tuned
  n_envs: 64
  eval_freq: 500000
  eval_episodes: 100
groups:
  - name: "ppo-residual-tuned-{scenario}"
    grid: {scenario: [paper-body, transient]}
    steps: 4000000                      # first 2M; the validation curves were still rising, so continued
    seeds: [0, 1, 2]
evaluation:
  scenarios: [paper-body, transient]
  episodes: 100
  baselines: [tuned]
  model: best
