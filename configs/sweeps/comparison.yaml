# The published comparison v2's agents (what baselines/publish.sh trains), as one sweep:
#   python -m cc_rl.experiments.sweep configs/sweeps/comparison.yaml                # embedded Ray, every CPU of this machine
#   python -m cc_rl.experiments.sweep configs/sweeps/comparison.yaml --address auto # a running Ray cluster
# Each run is train.py on `random` with the batched SB3 adapter and validation on held-out seeds;
# rerunning skips finished runs and resumes interrupted ones. Keys: see `python -m cc_rl.experiments.sweep --help`
# and the docstring of cc_rl.experiments.sweep.
description: comparison v2 agents (residual PPO, PPO-Lagrangian, SAC and TD3 on both bases)
root: runs/comparison
defaults:
  algo: ppo
  scenario: random
  base: tuned
  n_envs: 64
  eval_freq: 500000
  eval_episodes: 100
groups:
  - name: ppo-residual-tuned            # trained to a plateau (the validation curves flatten from ~4M)
    steps: 10000000
    seeds: [0, 1, 2, 3, 4]
  - name: "ppo-lag-residual-tuned-limit{cost_limit}"   # the constrained task, episode cost = colliding steps
    algo: ppo-lag
    grid: {cost_limit: [2, 25, 100]}
    steps: 2000000
    seeds: [0, 1, 2]
  - name: "{algo}-residual-{base}"      # off-policy agents: 16 batched envs, one gradient step per 16 env steps
    grid: {algo: [td3], base: [tuned, paper]}
    steps: 600000
    n_envs: 16
    eval_freq: 100000
    eval_episodes: 50
    hyperparams: {gradient_steps: 1}
    seeds: [0, 1, 2]
  - name: "{algo}-residual-{base}"      # SAC: the same, twice as long (first trained to 600k, then continued)
    grid: {algo: [sac], base: [tuned, paper]}
    steps: 1200000
    n_envs: 16
    eval_freq: 100000
    eval_episodes: 50
    hyperparams: {gradient_steps: 1}
    seeds: [0, 1, 2]
evaluation:                             # every validation-selected model and the planners on test seeds
  scenarios: [random, paper-body, transient]
  episodes: 100
  baselines: [paper, tuned, mpc]
  model: best
