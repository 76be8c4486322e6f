# PPO-Lagrangian (train.py --algo ppo-lag, cc_rl.experiments.lagrangian.PPOLagrangian): PPO on r - lambda * cost in the
# constrained task (collisions do not end the episode; each colliding step costs 1), lambda by projected
# dual ascent on the episode cost against cost_limit. The PPO part is ppo.yml's; merge order: see sac.yml.
# Sized for the batched SB3 adapter: 64 envs x 256 steps = 16,384 env steps per update.
default:
  n_timesteps: !!float 3e6
  env_kwargs: {reward_mode: constrained}
  cost_limit: 25.0            # colliding steps per episode (OmniSafe's default limit; --cost-limit overrides)
  lambda_init: 0.001          # OmniSafe's defaults for the multiplier
  lambda_lr: 0.035
  lambda_optimizer: adam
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
