# The ablation of the residual: PPO and SAC in direct control of the tendon speeds (no planner under
# it), started from a behaviour-cloned copy of the tuned planner (PPO: bc_warmstart in
# configs/hyperparams/ppo.yml; SAC: below), on `random`, against the residual agents at the same budget:
#   python -m cc_rl.experiments.sweep configs/sweeps/direct.yaml --root runs/comparison
description: direct PPO (3 seeds x 2M) and SAC (3 seeds x 600k), behaviour-cloned from tuned, then RL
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
  - name: sac-direct                    # as the residual SAC runs (16 envs, 1 gradient step per 16 env steps)
    algo: sac
    steps: 600000
    n_envs: 16
    eval_freq: 100000
    eval_episodes: 50
    hyperparams:
      gradient_steps: 1
      bc_warmstart: {planner: tuned, steps: 102400, epochs: 10, learning_rate: 1.0e-3, batch_size: 256}
      policy_warmup: true               # the warm-up runs the cloned planner, not uniform noise
      zero_init_actor: true             # (needed for actor_log_std_init; the cloning then fits the mean)
      actor_log_std_init: -1.6          # exploration std ~0.2 of the action range, as the residual
      target_entropy: -6.0              # as the residual: keep the entropy low (SB3 default -3)
    seeds: [0, 1, 2]
evaluation:
  scenarios: [random, paper-body, transient]
  episodes: 100
  baselines: [tuned]
  model: best
