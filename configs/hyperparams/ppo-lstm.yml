# Recurrent PPO (sb3-contrib's RecurrentPPO, --algo ppo-lstm) for cc_rl, rl-baselines3-zoo format; merge order
# and special keys: see sac.yml. The same budget per update as ppo.yml (64 envs x 256 steps); the LSTM
# (128 units, actor and critic each their own) sits between the observation and the 256-unit heads.
default:
  n_timesteps: !!float 3e6
  policy: MlpLstmPolicy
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
  normalize_reward: true
  policy_kwargs: {net_arch: {pi: [256], vf: [256]}, lstm_hidden_size: 128, log_std_init: -0.5}

cc_rl/TendonArmAvoidResidual-v1:
  zero_init_actor: true       # the untrained agent's mean residual is 0 (= the base planner), as in ppo.yml
  policy_kwargs: {net_arch: {pi: [256], vf: [256]}, lstm_hidden_size: 128, log_std_init: -1.0}

cc_rl/TendonArmAvoid-v1:
  use_sde: false
  policy_kwargs: {net_arch: {pi: [256], vf: [256]}, lstm_hidden_size: 128, log_std_init: -1.0}
