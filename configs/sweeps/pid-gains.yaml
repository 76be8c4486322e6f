# Tuning the PID-Lagrangian on validation seeds (what Stooke et al. 2020 and OmniSafe tune: the gains,
# and the rollout length, which sets the number of dual updates): seed 0, cost limit 1, residual on
# `tuned`, 2 M env steps each; the default gains' run is baselines/models-pid/ppopid1_random_residual_tuned_seed0.
#   python -m cc_rl.experiments.sweep configs/sweeps/pid-gains.yaml --no-evaluation
#   python -m cc_rl.experiments.curves runs/pid-gains/* --out runs/pid-gains/curves     # the validation curves
# Selection (fixed before the runs): the lowest mean validation episode cost over the last two
# validations (1.5 M and 2 M steps); configs/sweeps/pid-front.yaml trains the front with the winner.
description: PID-Lagrangian gains and rollout length at cost limit 1, validation seeds only
root: runs/pid-gains
defaults:
  algo: ppo-pid
  scenario: random
  base: tuned
  cost_limit: 1
  n_envs: 64
  eval_freq: 500000
  eval_episodes: 100
  steps: 2000000
  seeds: [0]
groups:
  - name: gains-x10                     # kp, ki, kd ten times OmniSafe's: lambda reacts within a few rollouts
    hyperparams: {pid_kp: 1.0, pid_ki: 0.1, pid_kd: 0.1}
  - name: rollout-64                    # 4x the dual updates (488 in 2 M steps), the same samples per gradient step
    hyperparams: {n_steps: 64, batch_size: 512}
  - name: gains-x10-rollout-64
    hyperparams: {pid_kp: 1.0, pid_ki: 0.1, pid_kd: 0.1, n_steps: 64, batch_size: 512}
  - name: gains-x10-lambda10            # and the integral from 10, not 0.001: the penalised objective from the first update
    hyperparams: {pid_kp: 1.0, pid_ki: 0.1, pid_kd: 0.1, lambda_init: 10.0}
