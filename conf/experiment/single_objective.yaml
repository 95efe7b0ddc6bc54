# @package _global_
# Ablation: SafeLane with a single-objective reward (progress + collision).
defaults:
  - full
  - override /reward: single_objective

experiment_name: single_objective
