# @package _global_
# SafeLane: adaptive reward, prioritized replay, double DQN, soft target updates.
defaults:
  - override /reward: adaptive
  - override /replay: prioritized
  - override /agent/target_updater: soft

experiment_name: full
agent:
  double_dqn: true
