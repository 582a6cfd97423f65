# wbvla train-lmo --config examples/train_lmo.yaml   (command-line options override these)
# Every field of TrainLmoConfig; stage1/stage2 override LmoEnvConfig for that stage (docs/lmo.md).
controller: lmo
robot: x2
stages: [1, 2]
iterations: 320
iterations_stage2: 100
num_envs: 1024
threads: 2
checkpoint_every: 20
ppo:
  learning_rate: 1.0e-3
  init_std: 0.8
  hidden_dims: [256, 128, 64]
  symmetry: true
stage1:
  dr: {curriculum_start: 0.0, curriculum_step: 0.05}
  arms: {curriculum_start: 0.1}
stage2:
  commands: {cruise: [0.3, 0.3, 0.3]}
  reward_weights: {direction: -1.0}
