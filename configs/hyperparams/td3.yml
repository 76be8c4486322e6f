# TD3 hyperparameters for cc_rl (rl-baselines3-zoo format); merge order and special keys: see sac.yml.
default:
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  n_envs: 1
  learning_rate: !!float 1e-3
  buffer_size: 300000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 10000
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: {net_arch: [256, 256]}

cc_rl/TendonArmAvoidResidual-v1:
  learning_starts: 5000
  policy_warmup: true         # warm-up = policy (zero residual) + Gaussian action noise, not uniform
  zero_init_actor: true
  noise_std: 0.2

cc_rl/TendonArmAvoid-v1:
  learning_starts: 10000
