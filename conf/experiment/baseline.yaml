# @package _global_
# The paper's "DQN with static rewards": static reward, uniform replay, hard target updates.
defaults:
  - override /reward: static
  - override /replay: uniform
  - override /agent/target_updater: hard

experiment_name: baseline
