# The cost-return front of the constrained task (baselines/results-constrained/front/):
# PID-Lagrangian residual PPO on the `tuned` field at cost limits of 0, 1, 5 and 25 colliding steps per
# episode, 3 seeds each, with configs/hyperparams/ppo-pid.yml's gains (OmniSafe's CPPOPID defaults).
#   python -m cc_rl.sweep configs/sweeps/pid-front.yaml          # embedded Ray, every CPU of this machine
#   python -m cc_rl.front runs/pid-front/evaluation-pid-front --out baselines/results-constrained/front
# Each run is 2 M env steps (about 10 min of one core); rerunning skips finished runs and resumes
# interrupted ones. The evaluation judges every validation-selected model and the planners on the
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
groups:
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
