# rl-baselines3-zoo format, keyed by env id. One timestep is one walking step.
AsymBiped-v0:
  n_timesteps: !!float 1e5
  policy: MlpPolicy
  n_envs: 16
  normalize: false
  learning_rate: !!float 1e-3
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.98
  train_freq: 1
  gradient_steps: 4
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[64, 64])"
