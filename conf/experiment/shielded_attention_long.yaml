# @package _global_
# Issue #21: `shielded_attention` for 200,000 frames (the paper's budget) collected from 20
# simulations at once (5 steps each per batch of 100; the same update-to-data ratio), which the
# batched simulation makes about as fast per frame as 150,000 from 10 (docs/throughput.md).
defaults:
  - shielded_attention

experiment_name: shielded_attention_long
env:
  num_envs: 20
budget:
  total_frames: 200000
