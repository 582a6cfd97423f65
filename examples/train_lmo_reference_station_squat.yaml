# An eighth leg of the reference controllers (docs/model_card_x2.md, "The station offset observed"): the
# station-pull leg (examples/train_lmo_reference_station_pull.yaml) continued with the squat recipe's height
# kernel (examples/train_lmo_reference_squat.yaml: exp(-200 e^2) instead of the table's exp(-4 e^2), squats in
# 40 % of the segments), to take back the 2 cm of squat depth the harder pull cost (height error 0.086 against
# the shipped leg's 0.066 m squatting), which is where box-loading's time-outs come from:
#   wbvla train-lmo --config examples/train_lmo_reference_station_squat.yaml --controller lmo \
#       --init reference/train-lmo/x2-lmo-station-pull --name x2-lmo-station-squat
robot: x2
stages: [2]
iterations: 200
num_envs: 1024
threads: 1
checkpoint_every: 20
ppo:
  learning_rate: 1.0e-3
  init_std: 0.8
  hidden_dims: [256, 128, 64]
  symmetry: true
stage2:
  observe_anchor: true
  gait_period_s: 0.8
  gait_reference_rad: 0.6
  # the stance foot's sweep at the cruise speed 0.3 (m/s, rad/s) over a 0.48 s stance: +-0.072 m or rad,
  # i.e. hip pitch 0.072 / 0.62 m, hip roll 0.072 / 0.60 m, hip yaw 0.072 / 0.97 (levers of the x2 leg)
  gait_sweep_rad: [0.12, 0.12, 0.075]
  reward_params: {track_k_lin: 10.0, track_k_yaw: 10.0, track_k_pos: 20.0, track_k_heading: 10.0,
                  track_k_height: 200.0}
  # stop-and-settle (lmo/env.py anchor; weights next to track_lin_x 1.8 and track_yaw 2.0 of the table)
  reward_weights: {track_position: 2.5, track_heading: 1.5}
  # x, y, yaw: leg 3 walked forward better than leg 2 but turned 0.14 of the command and yawed sideways
  # squats in 40 % of the segments (the table's 25 %), down to the interface's 0.15 m
  commands: {cruise: [0.3, 0.3, 0.3], axis_weights: [0.3, 0.35, 0.35], p_squat: 0.4}
  arms: {rate: [0.8, 2.2], amplitude: [1.0, 1.6]}
  # recovery stepping: the clock and the lift also run at a zero command while |g_xy| > 0.2 or |w| > 2 rad/s
  # and 0.8 s after (standing with the protocol's 2x, 1.5x arm replay alone: |g_xy| p95 0.17, |w| p95 1.6)
  recovery_tilt: 0.2
  recovery_rate: 2.0
  recovery_hold_s: 0.8
  # the CoM-sway protocol's disturbance instead of velocity kicks: torso force up to 150 N and yaw torque up
  # to 30 N m for 0.2 s every 2.5 s, from 80 % of that rising with the curriculum; the rest of the
  # randomisation table at half its ranges, as in leg 2
  dr:
    push_velocity_mps: 0.0
    push_force_n: 150.0
    push_torque_nm: 30.0
    push_duration_s: 0.2
    push_interval_s: 2.5
    push_curriculum_start: 0.8  # the station-pull leg trained at the full pushes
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
