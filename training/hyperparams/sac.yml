# rl-baselines3-zoo format, keyed by env id. One timestep is one walking step.
AsymBiped-v0:
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_envs: 16
  normalize: false
  learning_rate: !!float 3e-4
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.98
  tau: 0.02
  train_freq: 1             # one gradient step per vector step ...
  gradient_steps: 4         # ... of 16 walking steps
  ent_coef: auto
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-2.0)"
