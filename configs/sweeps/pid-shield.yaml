# The PID-Lagrangian under a shield: residual PPO-PID at cost limit 1 on the safety filter `tuned+cbf`,
# whose projection also applies to the agent's action (shield=True: the applied action is the filter's
# projection of base + residual, so that the agent cannot leave the filter's safe set), 3 seeds x 1 M
# env steps, the gains of configs/sweeps/pid-gains.yaml; judged on the constrained task's test episodes.
#   python -m cc_rl.experiments.sweep configs/sweeps/pid-shield.yaml
# About 10 min of one core per run (the filter projects twice per step: about 0.23 ms per env step).
description: PID-Lagrangian residual PPO at cost limit 1 on tuned+cbf with the filter as a shield
root: runs/pid-shield
defaults:
  algo: ppo-pid
  scenario: random
  base: tuned
  n_envs: 64
  hyperparams: {pid_kp: 1.0, pid_ki: 0.1, pid_kd: 0.1, n_steps: 64, batch_size: 512}
groups:
  - name: ppo-pid-residual-shield-limit1
    cost_limit: 1
    env_kwargs: {base_planner: tuned+cbf, shield: true}
    steps: 1000000
    eval_freq: 250000
    eval_episodes: 50
    seeds: [0, 1, 2]
evaluation:
  scenarios: [random, paper-body, transient]
  episodes: 100
  baselines: [tuned+cbf]
  model: best
  args: [--reward-mode, constrained]
