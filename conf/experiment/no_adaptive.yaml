# @package _global_
# Ablation: SafeLane with fixed safety thresholds.
defaults:
  - full
  - override /reward: fixed_thresholds

experiment_name: no_adaptive
