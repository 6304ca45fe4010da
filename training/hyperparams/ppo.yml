# rl-baselines3-zoo format, keyed by env id. One timestep is one walking step.
# Found by `asym-biped search --algo ppo` (optuna TPE, study 'ppo'): 16 complete trials of 100000 walking steps each, trained with {'reset_scale_range': [0.1, 10.0]}.
# Objective: mean share of 50 steps walked over 32 seeded episodes at each of [1.0, 3.0, 5.0] x the paper's perturbation. Best: 0.529 (trial 14; {'x1': {'walked': 0.97125, 'success': 0.96875}, 'x3': {'walked': 0.4525, 'success': 0.4375}, 'x5': {'walked': 0.16375, 'success': 0.15625}}).
# The reference policy scores 0.429 on the same episodes ({'x1': {'walked': 1.0, 'success': 1.0}, 'x3': {'walked': 0.2225, 'success': 0.21875}, 'x5': {'walked': 0.06375, 'success': 0.0625}}).
AsymBiped-v0:
  n_timesteps: 1000000.0
  policy: MlpPolicy
  n_envs: 64
  normalize: false
  n_steps: 16
  batch_size: 256
  n_epochs: 5
  gamma: 0.9
  gae_lambda: 0.9
  learning_rate: 0.0011615463286697228
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: dict(net_arch=[128, 128], log_std_init=-0.005)
