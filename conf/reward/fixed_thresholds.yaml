# Ablation "no adaptive": the adaptive reward with thresholds that do not follow density or speed.
defaults:
  - adaptive
  - _self_

name: fixed_thresholds
threshold_density_gain: 0.0
threshold_speed_gain: 0.0
