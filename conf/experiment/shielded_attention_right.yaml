# @package _global_
# Issue #21: `shielded_attention` with a reward that pays for the lane as highway-env's own does
# (right_lane_reward: its return, the target's, pays 0.1 for the rightmost lane beside 0.4 for
# speed; here 0.25 beside the progress term's 1.0, the same ratio).
defaults:
  - shielded_attention

experiment_name: shielded_attention_right
reward:
  right_lane_weight: 0.25
