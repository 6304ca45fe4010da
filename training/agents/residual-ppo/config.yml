algo: ppo
env_id: AsymBiped-v0
seed: 0
total_timesteps: 500000
n_envs: 64
env_kwargs:
  reset_scale_range:
  - 0.1
  - 10.0
max_episode_steps: 50
residual_scale: 0.02
hyperparams_file: /work/rl-run/training/hyperparams/residual_ppo.yml
hyperparams:
  n_timesteps: 500000.0
  policy: MlpPolicy
  n_envs: 64
  normalize: false
  n_steps: 32
  batch_size: 256
  n_epochs: 5
  gamma: 0.95
  gae_lambda: 0.9
  learning_rate: 0.00041793931100850214
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: dict(net_arch=[128, 128], log_std_init=-0.998)
eval_freq: 20000
n_eval_episodes: 32
checkpoint_freq: 50000
resume: null
command: /work/rl-run/asym_biped_env/__main__.py train --algo ppo --seed 0 --out /work/rl-run/runs/rl/residual-ppo/seed0
  --total-timesteps 500000 --config /work/rl-run/training/hyperparams/residual_ppo.yml
  --eval-freq 20000 --n-eval-episodes 32 --checkpoint-freq 50000 --no-progress --env-kwargs
  reset_scale_range=(0.1, 10.0) --residual-scale 0.02
versions:
  python: 3.11.7
  asym_biped: 0.1.0
  stable_baselines3: 2.9.2
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  numpy: 2.4.6
