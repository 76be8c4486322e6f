# The cost-return front of the constrained task (baselines/results-constrained/front/):
# PID-Lagrangian residual PPO on the `tuned` field at cost limits of 0, 1, 5 and 25 colliding steps per
# episode, 3 seeds each, with the gains and rollout length configs/sweeps/pid-gains.yaml selected on
# validation seeds (kp 1, ki 0.1, kd 0.1: ten times OmniSafe's; 64-step rollouts: 4x the dual updates);
# and the same agent at limit 1 on the MPC (the planner that meets that limit alone), 1 M steps (the MPC
# base costs about 1.5 ms of a core per env step).
#   python -m cc_rl.experiments.sweep configs/sweeps/pid-front.yaml          # embedded Ray, every CPU of this machine
#   python -m cc_rl.experiments.front runs/pid-front/evaluation-pid-front --out baselines/results-constrained/front
# A run on `tuned` is 2 M env steps (about 7 min of one core), on the MPC about 30 min; rerunning
# skips finished runs and resumes interrupted ones. The evaluation judges every validation-selected model and the planners on the
# constrained task's test episodes (episode cost = colliding steps of the true body).
description: PID-Lagrangian residual PPO on tuned at cost limits 0, 1, 5 and 25 (the cost-return front)
root: runs/pid-front
defaults:
  algo: ppo-pid
  scenario: random
  base: tuned
  n_envs: 64
  eval_freq: 500000
  eval_episodes: 100
  hyperparams: {pid_kp: 1.0, pid_ki: 0.1, pid_kd: 0.1, n_steps: 64, batch_size: 512}
groups:
  - name: ppo-pid-residual-mpc-limit1   # first: the longest runs
    cost_limit: 1
    env_kwargs: {base_planner: mpc}
    steps: 1000000
    eval_freq: 250000
    eval_episodes: 50
    seeds: [0, 1, 2]
  - name: "ppo-pid-residual-tuned-limit{cost_limit}"
    grid: {cost_limit: [0, 1, 5, 25]}
    steps: 2000000
    seeds: [0, 1, 2]
evaluation:
  scenarios: [random, paper-body, transient]
  episodes: 100
  baselines: [tuned, tuned+cbf, mpc]
  model: best
  args: [--reward-mode, constrained]
