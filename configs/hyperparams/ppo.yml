# PPO hyperparameters for cc_rl (rl-baselines3-zoo format); merge order and special keys: see sac.yml.
default:
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  n_envs: 8
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: {pi: [256, 256], vf: [256, 256]}, log_std_init: -0.5}

cc_rl/TendonArmAvoidResidual-v1:
  zero_init_actor: true       # zero action_net: the untrained agent's mean residual is 0 (= planner)
  policy_kwargs: {net_arch: {pi: [256, 256], vf: [256, 256]}, log_std_init: -1.6}
