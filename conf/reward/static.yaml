# The paper's baseline "DQN with static rewards": fixed penalties below fixed thresholds,
# not scaled by density or proximity.
defaults:
  - adaptive
  - _self_

name: static
penalty_density_gain: 0.0
proximity_scaling: false
threshold_density_gain: 0.0
threshold_speed_gain: 0.0
repeat_lane_change_weight: 0.0
