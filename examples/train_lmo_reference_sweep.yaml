# The second leg of the shipped reference controllers (docs/model_card_x2.md): a long Stage II continued from
# the first leg (examples/train_lmo_reference.yaml), with the stepping reference's directional sweep on and
# Stage II's arm clips widened to cover the CoM-sway protocol's amplified replay (2x speed, 1.5x amplitude):
#   wbvla train-lmo --config examples/train_lmo_reference_sweep.yaml --controller lmo \
#       --init reference/train-lmo/x2-lmo --name x2-lmo-sweep
#   wbvla train-lmo --config examples/train_lmo_reference_sweep.yaml --controller velocity \
#       --init reference/train-lmo/x2-velocity --name x2-velocity-sweep
robot: x2
stages: [2]
iterations: 380
num_envs: 1024
threads: 1
checkpoint_every: 20
ppo:
  learning_rate: 1.0e-3
  init_std: 0.8
  hidden_dims: [256, 128, 64]
  symmetry: true
stage2:
  gait_period_s: 0.8
  gait_reference_rad: 0.6
  # the stance foot's sweep at the cruise speed 0.3 (m/s, rad/s) over a 0.48 s stance: +-0.072 m or rad,
  # i.e. hip pitch 0.072 / 0.62 m, hip roll 0.072 / 0.60 m, hip yaw 0.072 / 0.97 (levers of the x2 leg)
  gait_sweep_rad: [0.12, 0.12, 0.075]
  reward_params: {track_k_lin: 10.0, track_k_yaw: 10.0}
  commands: {cruise: [0.3, 0.3, 0.3]}
  arms: {rate: [0.8, 2.2], amplitude: [1.0, 1.6]}
  # stability first: pushes at the CoM-sway protocol's scale (up to 0.9 m/s, every 3 s), the rest of the
  # randomisation table at half its ranges (at the full table most Stage II episodes end in a fall within 4 s)
  dr:
    push_velocity_mps: 0.9
    torque_injection: 0.025
    actuation_offset_rad: 0.025
    link_mass_scale: [0.9, 1.1]
    com_offset_m: 0.05
    body_displacement_m: 0.05
    friction: [0.4, 2.0]
    restitution: [0.0, 0.5]
    torso_payload_kg: [-2.5, 7.5]
    hand_payload_kg: [-0.05, 0.3]
    kp_scale: [0.95, 1.05]
    kd_scale: [0.95, 1.05]
    init_joint_scale: [0.9, 1.1]
    action_lag_steps: [1, 4]
    joint_lag_steps: [0, 4]
    imu_lag_steps: [1, 5]
