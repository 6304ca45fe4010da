algo: sac
env_id: AsymBiped-v0
seed: 0
total_timesteps: 200000
n_envs: 16
env_kwargs:
  reset_scale_range:
  - 0.1
  - 10.0
max_episode_steps: 50
residual_scale: null
hyperparams_file: /work/rl-run/training/hyperparams/sac.yml
hyperparams:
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
eval_freq: 20000
n_eval_episodes: 32
checkpoint_freq: 50000
resume: null
command: /work/rl-run/asym_biped_env/__main__.py train --algo sac --seed 0 --out /work/rl-run/runs/rl/sac/seed0
  --total-timesteps 200000 --config /work/rl-run/training/hyperparams/sac.yml --eval-freq
  20000 --n-eval-episodes 32 --checkpoint-freq 50000 --no-progress --env-kwargs reset_scale_range=(0.1,
  10.0)
versions:
  python: 3.11.7
  asym_biped: 0.1.0
  stable_baselines3: 2.9.2
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  numpy: 2.4.6
