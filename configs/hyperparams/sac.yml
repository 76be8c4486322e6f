# SAC hyperparameters for cc_rl (rl-baselines3-zoo format). Sections are merged in the order
#   default  <  env id (cc_rl/TendonArmAvoid-v1 | cc_rl/TendonArmAvoidResidual-v1)  <  scenario name
# then -params/--hyperparams KEY:VALUE on the command line. Keys handled by train.py (not SB3 kwargs):
# n_timesteps, policy, n_envs, noise_type, noise_std, env_kwargs, zero_init_actor,
# actor_log_std_init, policy_warmup (see train.py's docstring for the residual-learning traps).
default:
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  n_envs: 1
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  learning_starts: 10000
  ent_coef: auto
  policy_kwargs: {net_arch: [256, 256]}

cc_rl/TendonArmAvoidResidual-v1:
  learning_starts: 5000       # warm-up runs the policy itself (policy_warmup), i.e. the planner + noise
  policy_warmup: true
  zero_init_actor: true       # the untrained agent is exactly the planner
  actor_log_std_init: -1.6    # initial exploration std ~0.2 of the residual range
  target_entropy: -6.0        # keep the residual's entropy low (dim 3; SB3 default would be -3)

cc_rl/TendonArmAvoid-v1:
  learning_starts: 10000      # direct control: the standard uniform random warm-up
