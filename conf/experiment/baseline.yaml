# @package _global_
# The paper's "DQN with static rewards": static reward, uniform replay, hard target updates.
defaults:
  - override /reward: static
  - override /replay: uniform

experiment_name: baseline
agent:
  target_update: hard
