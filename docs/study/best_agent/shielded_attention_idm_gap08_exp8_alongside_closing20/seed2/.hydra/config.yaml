env:
  id: highway-v0
  lanes_count: 4
  vehicles_count: 50
  vehicles_density: 1.0
  duration: 40
  policy_frequency: 1
  simulation_frequency: 15
  actions: lateral
  longitudinal: auto
  idm_target_speed: 30.0
  idm_time_gap: 0.8
  idm_acceleration_exponent: 8.0
  num_envs: 10
  fast_sim: true
  observation_vehicles: 10
  observation_scales:
    x_scale: 100.0
    y_scale: 16.0
    speed_scale: 40.0
  features:
    perception_range: 100.0
    ttc_horizon: 10.0
    headway_horizon: 10.0
    density_radius: 50.0
reward:
  kind: safety
  name: static
  progress_weight: 1.0
  speed_range:
  - 20.0
  - 30.0
  right_lane_weight: 0.0
  collision_penalty: 5.0
  ttc_weight: 1.0
  headway_weight: 0.5
  cut_in_weight: 1.0
  boundary_weight: 1.0
  penalty_density_gain: 0.0
  proximity_scaling: false
  ttc_threshold: 2.0
  headway_threshold: 1.0
  threshold_density_gain: 0.0
  threshold_speed_gain: 0.0
  reference_density: 15.0
  reference_speed: 25.0
  lane_change_weight: 0.1
  repeat_lane_change_weight: 0.0
  lane_change_window: 5
  speed_change_weight: 0.1
  speed_change_scale: 5.0
replay:
  kind: uniform
  capacity: 50000
  store: loss
agent:
  network:
    kind: ego_attention
    embedding_sizes:
    - 64
    - 64
    heads: 2
    feature_size: 64
    output_sizes:
    - 64
    - 64
    dueling: false
  target_updater:
    kind: hard
    interval: 500
  gamma: 0.99
  lr: 0.001
  batch_size: 64
  loss_function: l2
  double_dqn: true
  max_grad_norm: 10.0
  compile: auto
  eps_start: 1.0
  eps_end: 0.05
  eps_decay_frames: 5000
logger:
  kind: csv
budget:
  total_frames: 150000
  frames_per_batch: 100
  init_random_frames: 1000
  updates_per_batch: 100
metrics:
  ttc_thresholds:
  - 1.5
  - 3.0
  headway_thresholds:
  - 1.0
shield:
  kind: ttc
  min_front_ttc: 3.0
  min_front_headway: 0.5
  min_rear_ttc: 3.0
  min_rear_headway: 0.5
  min_faster_ttc: 4.0
  merge_lookahead: 1.0
  merge_alongside: 8.0
  merge_closing: 20.0
experiment_name: shielded_attention_idm_gap08_exp8_alongside_closing20
seed: 2
progress_bar: false
threads: 1
resume: true
greedy_eval:
  interval_frames: 5000
  episodes: 5
  seed_offset: 100000
checkpoint:
  interval_frames: 1000
  keep: 3
