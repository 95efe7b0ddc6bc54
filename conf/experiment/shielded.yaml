# @package _global_
# Issue #21, a first candidate for the best agent: the static-reward baseline (the best of the
# paper's agents at 10,000 frames and at the paper's scale) trained on highway-v0 itself, the
# evaluation's env, with IDM braking and the TTC shield; 150,000 frames collected from 10
# simulations at once (one update per frame).
defaults:
  - baseline
  - override /env: highway
  - override /shield: ttc
  - override /budget: paper

experiment_name: shielded
env:
  num_envs: 10
budget:
  total_frames: 150000
greedy_eval:
  interval_frames: 5000
