# rl-baselines3-zoo format, keyed by env id. One timestep is one walking step.
AsymBiped-v0:
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  n_envs: 32
  normalize: false          # the observation is already scaled by observation_scale
  n_steps: 64               # x n_envs = 2048 walking steps per update
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"
