# PID-Lagrangian PPO (train.py --algo ppo-pid, cc_rl.experiments.lagrangian.PPOPIDLagrangian): ppo-lag.yml's PPO on
# r - lambda * cost in the constrained task, lambda by a PID controller on the episode cost's excess over
# cost_limit (Stooke, Achiam and Abbeel 2020) instead of dual ascent. Merge order: see sac.yml.
# Sized for the batched SB3 adapter: 64 envs x 256 steps = 16,384 env steps per update.
default:
  n_timesteps: !!float 3e6
  env_kwargs: {reward_mode: constrained}
  cost_limit: 25.0            # colliding steps per episode (OmniSafe's default limit; --cost-limit overrides)
  lambda_init: 0.001          # the integral term's start (OmniSafe's)
  # the PID (OmniSafe's CPPOPID defaults): lambda = kp * EMA(cost - limit) + integral of ki * (cost - limit)
  #   + kd * max(0, EMA(cost) now - d_delay rollouts ago), clipped to [0, penalty_max]; one update per rollout
  pid_kp: 0.1
  pid_ki: 0.01
  pid_kd: 0.01
  pid_d_delay: 10
  pid_delta_p_ema_alpha: 0.95
  pid_delta_d_ema_alpha: 0.95
  penalty_max: 100.0
  policy: MlpPolicy
  n_envs: 64
  n_steps: 256
  batch_size: 2048
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  normalize_reward: true      # VecNormalize on the (shaped) reward only
  policy_kwargs: {net_arch: {pi: [256, 256], vf: [256, 256]}, log_std_init: -0.5}

cc_rl/TendonArmAvoidResidual-v1:
  zero_init_actor: true       # zero action_net: the untrained agent's mean residual is 0 (= the base planner)
  # exploration: a large initial std (0.37 of the residual range = 0.74 of the motor limit per step).
  # gSDE (state-dependent noise held for sde_sample_freq steps) is the alternative, e.g.
  #   -params use_sde:True sde_sample_freq:16 "policy_kwargs:{..., log_std_init: -3.0}"
  # (the learnability benchmark's ablation compares them).
  policy_kwargs: {net_arch: {pi: [256, 256], vf: [256, 256]}, log_std_init: -1.0}

cc_rl/TendonArmAvoid-v1:
  # direct control: start from a copy of the tuned planner (behaviour cloning on its rollouts)
  bc_warmstart: {planner: tuned, steps: 102400, epochs: 10, learning_rate: !!float 1e-3, batch_size: 256}
  use_sde: true
  sde_sample_freq: 16
  policy_kwargs: {net_arch: {pi: [256, 256], vf: [256, 256]}, log_std_init: -3.0}
