# @package _global_
# Issue #21, a second candidate: `shielded` with a reward that pays for overtaking. The progress
# term saturates at 25 m/s instead of 30 and weighs twice as much (0.4 per m/s above 20 m/s
# instead of 0.1): the traffic drives at 21-24 m/s, so only passing it earns the top of the range.
defaults:
  - shielded

experiment_name: shielded_speed
reward:
  progress_weight: 2.0
  speed_range: [20.0, 25.0]
