# rl-baselines3-zoo format, keyed by env id. One timestep is one walking step.
# Found by `asym-biped search --algo sac` (optuna TPE, study 'sac'): 8 complete trials of 30000 walking steps each, trained with {'reset_scale_range': [0.1, 10.0]}.
# Objective: mean share of 50 steps walked over 32 seeded episodes at each of [1.0, 3.0, 5.0] x the paper's perturbation. Best: 0.589 (trial 3; {'x1': {'walked': 1.0, 'success': 1.0}, 'x3': {'walked': 0.569375, 'success': 0.5625}, 'x5': {'walked': 0.19625, 'success': 0.1875}}).
# The reference policy scores 0.429 on the same episodes ({'x1': {'walked': 1.0, 'success': 1.0}, 'x3': {'walked': 0.2225, 'success': 0.21875}, 'x5': {'walked': 0.06375, 'success': 0.0625}}).
AsymBiped-v0:
  n_timesteps: 200000.0
  policy: MlpPolicy
  n_envs: 16
  normalize: false
  learning_rate: 0.0008044762322729713
  buffer_size: 100000
  batch_size: 512
  learning_starts: 1000
  gamma: 0.9
  tau: 0.01
  train_freq: 1
  gradient_steps: 2
  ent_coef: auto
  policy_kwargs: dict(net_arch=[256, 256])
  target_entropy: -17.422747262887903
