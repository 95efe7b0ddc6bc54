# Ablation: a single objective, progress and collision only.
defaults:
  - adaptive
  - _self_

name: single_objective
ttc_weight: 0.0
headway_weight: 0.0
cut_in_weight: 0.0
boundary_weight: 0.0
lane_change_weight: 0.0
repeat_lane_change_weight: 0.0
speed_change_weight: 0.0
