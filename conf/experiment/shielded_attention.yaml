# @package _global_
# Issue #21, a third candidate: `shielded` with rl-agents' ego-attention network instead of the
# MLP (at 10,000 frames it was the one network change that raised the baseline's speed and return).
defaults:
  - shielded
  - override /agent/network: attention

experiment_name: shielded_attention
