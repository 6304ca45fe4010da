# rl-baselines3-zoo format, keyed by env id. One timestep is one walking step.
AsymBiped-v0:
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  n_envs: 32
  normalize: false
  n_steps: 8
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: lin_7e-4
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"
