# The recipe of the shipped reference controllers x2-lmo and x2-velocity (docs/model_card_x2.md):
#   wbvla train-lmo --config examples/train_lmo_reference.yaml --controller lmo --name x2-lmo
#   wbvla train-lmo --config examples/train_lmo_reference.yaml --controller velocity --name x2-velocity
# The paper's recipe (examples/train_lmo.yaml) plus wbvla's sample-efficiency changes: a gait clock in the
# observation with its contact and swing-height terms, a stepping reference in the leg targets (the policy
# learns residuals about it), and tighter tracking kernels, so that standing still no longer earns most of
# the tracking reward.
robot: x2
stages: [1, 2]
iterations: 260
iterations_stage2: 70
num_envs: 1024
threads: 1
checkpoint_every: 20
ppo:
  learning_rate: 1.0e-3
  init_std: 0.8
  hidden_dims: [256, 128, 64]
  symmetry: true
stage1:
  gait_period_s: 0.8
  gait_reference_rad: 0.6
  reward_params: {track_k_lin: 10.0, track_k_yaw: 10.0}
  dr: {curriculum_start: 0.0, curriculum_step: 0.05}
  arms: {curriculum_start: 0.1}
stage2:
  gait_period_s: 0.8
  gait_reference_rad: 0.6
  reward_params: {track_k_lin: 10.0, track_k_yaw: 10.0}
  commands: {cruise: [0.3, 0.3, 0.3]}  # J_dir keeps its Stage II weight (-1) for lmo; velocity has none
