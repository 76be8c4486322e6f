# The PID-Lagrangian on the best planner with less authority: residual PPO-PID at cost limit 1 on the
# MPC with residual_scale 0.25 and 0.5 (the residual moves each tendon speed by at most a quarter or half
# of the motor limit; configs/sweeps/pid-front.yaml's MPC group has full authority, 2, and spent the MPC's
# margin: cost 2.7 against the MPC's 0.2), 3 seeds x 1 M env steps, the gains of
# configs/sweeps/pid-gains.yaml; judged on the constrained task's test episodes.
#   python -m cc_rl.experiments.sweep configs/sweeps/pid-mpc-authority.yaml
# About 25 min of one core per run (the MPC base: about 1.5 ms of a core per env step).
description: PID-Lagrangian residual PPO at cost limit 1 on the MPC with residual scales 0.25 and 0.5
root: runs/pid-mpc-authority
defaults:
  algo: ppo-pid
  scenario: random
  env_kwargs: {base_planner: mpc}
  n_envs: 64
  cost_limit: 1
  steps: 1000000
  eval_freq: 250000
  eval_episodes: 50
  hyperparams: {pid_kp: 1.0, pid_ki: 0.1, pid_kd: 0.1, n_steps: 64, batch_size: 512}
groups:
  - name: "ppo-pid-residual-mpc-scale{residual_scale}-limit1"
    grid: {residual_scale: [0.5, 0.25]}
    seeds: [0, 1, 2]
evaluation:
  scenarios: [random, paper-body, transient]
  episodes: 100
  baselines: [mpc]
  model: best
  args: [--reward-mode, constrained]
