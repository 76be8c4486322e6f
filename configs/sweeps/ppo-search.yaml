# A hyperparameter search for residual PPO on `random` (Optuna TPE + median pruning, trials on Ray):
#   python -m cc_rl.experiments.sweep configs/sweeps/ppo-search.yaml --optimize
#   python train.py --algo ppo --scenario random -conf runs/ppo-search/optimize/best_hyperparams.yml
# A trial's value is its best validation score (success rate - collision rate on 50 held-out episodes).
description: residual PPO hyperparameter search, 24 trials x 1M steps
root: runs/ppo-search
defaults:
  algo: ppo
  scenario: random
  base: tuned
  n_envs: 64
optimize:
  run: {steps: 1000000, eval_freq: 200000, eval_episodes: 50, seed: 0}
  n_trials: 24
  sampler_seed: 0
  pruner: {n_startup_trials: 4, n_warmup_steps: 400000}
  params:
    learning_rate: {low: 3.0e-5, high: 1.0e-3, log: true}
    n_epochs: {low: 3, high: 20, type: int}
    gamma: {choices: [0.98, 0.99, 0.995]}
    gae_lambda: {choices: [0.9, 0.95, 0.98]}
    clip_range: {choices: [0.1, 0.2, 0.3]}
