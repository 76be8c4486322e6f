# The v1 learnability benchmark and its ablations (baselines/learnability/), as one sweep:
#   python -m cc_rl.experiments.sweep configs/sweeps/learnability.yaml --no-evaluation
#   python -m cc_rl.experiments.learnability --root runs/learnability --eval-only ...   # the 500-episode reports
# Each ablation changes one ingredient of the default (cc_rl.experiments.learnability.ABLATIONS says what it tests).
description: residual PPO on the tuned base, 3 seeds x 3M steps, one seed of each ablation (small-net three)
root: runs/learnability
defaults:
  algo: ppo
  scenario: random
  base: tuned
  steps: 3000000
  n_envs: 64
  eval_freq: 500000
  eval_episodes: 100
groups:
  - name: residual-ppo-tuned
    seeds: [0, 1, 2]
  - name: ablation-no-penalty
    env_kwargs: {reward_mode: constrained}
  - name: ablation-scale-0.5
    residual_scale: 0.5
  - name: ablation-base-paper
    base: paper
  - name: ablation-small-std
    hyperparams: {policy_kwargs: {net_arch: {pi: [256, 256], vf: [256, 256]}, log_std_init: -1.6}}
  - name: ablation-gsde
    hyperparams: {use_sde: true, sde_sample_freq: 16, policy_kwargs: {net_arch: {pi: [256, 256], vf: [256, 256]}, log_std_init: -3.0}}
  - name: ablation-raw-obs
    hyperparams: {obs_ablation: raw}
  # the speed issue's training throughput: 64x64 networks instead of 256x256, three seeds (about 5x
  # the env steps per second; the benchmark's verdict is reached as with the default)
  - name: ablation-small-net
    seeds: [0, 1, 2]
    hyperparams: {policy_kwargs: {net_arch: {pi: [64, 64], vf: [64, 64]}, log_std_init: -1.0}}
