algo: sac
env_id: AsymBiped-v0
seed: 0
env_kwargs:
  reset_scale_range:
  - 0.1
  - 10.0
  observe_impact: true
  history_steps: 2
  plant_params:
  - {}
  - m3: 4.4
  - L1: 0.26125
    L2: 0.26125
    L4: 0.26030000000000003
    L5: 0.26030000000000003
max_episode_steps: 50
residual_scale: null
started_from: null
distilled_from:
  gait: sac:/work/runs/rl/sac/seed0
  torso_mass-20%: sac:/work/runs/rl/sac-lighter-torso/seed0
  leg_lengths-5%: sac:/work/runs/rl/sac-shorter-legs/seed0
distill:
  teachers:
    gait: sac:/work/runs/rl/sac/seed0
    torso_mass-20%: sac:/work/runs/rl/sac-lighter-torso/seed0
    leg_lengths-5%: sac:/work/runs/rl/sac-shorter-legs/seed0
  weights:
    gait: 2.0
  first_step_teacher: null
  first_step_within: null
  far_teachers: {}
  far_first_step_teacher: null
  history_steps: 2
  iterations: 12
  episodes: 512
  teacher_share: 0.5
  epochs: 20
  batch_size: 1024
  learning_rate: 0.001
  net_arch:
  - 256
  - 256
  env_kwargs:
    reset_scale_range:
    - 0.1
    - 10.0
    observe_impact: true
  eval_episodes: 64
  seed: 0
  max_episode_steps: 50
  torch_threads: 1
command: /work/main/asym_biped_env/__main__.py distill --teacher gait=sac:/work/runs/rl/sac/seed0
  torso_mass-20%=sac:/work/runs/rl/sac-lighter-torso/seed0 leg_lengths-5%=sac:/work/runs/rl/sac-shorter-legs/seed0
  --out /work/runs/rl/sac-mismatch-h2-impact-distilled/seed0 --seed 0 --iterations
  12 --episodes 512 --eval-episodes 64 --history-steps 2 --weight gait=2 --env-kwargs
  reset_scale_range=(0.1, 10.0) observe_impact=True
versions:
  python: 3.11.7
  asym_biped: 0.1.0
  stable_baselines3: 2.9.2
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  numpy: 2.4.6
