# @package _global_
# SafeLane: adaptive reward, prioritized replay, double DQN, soft target updates.
defaults:
  - override /reward: adaptive
  - override /replay: prioritized

experiment_name: full
agent:
  double_dqn: true
  target_update: soft
