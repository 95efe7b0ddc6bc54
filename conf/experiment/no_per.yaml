# @package _global_
# Ablation: SafeLane with uniform replay.
defaults:
  - full
  - override /replay: uniform

experiment_name: no_per
